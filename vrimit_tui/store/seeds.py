"""Scene seeds handed out to the recorders of one store, never twice: two apps on one store, or an app
and ``vrimit collect``, each claim the lowest seed of the task that is neither in the store nor claimed.

A claim is a file named after the seed in a folder beside the store (``.STORE.seeds/``), created with
O_EXCL — the one atomic step — and holding the claimer's pid; a claim whose process is gone is
stale and taken over. A claimer keeps its claims until it ``release``s them (the app at its end),
so a scene skipped with ``n`` is not handed to it again, and a seed once saved is in the store.
"""

from __future__ import annotations

import contextlib
import os
from pathlib import Path

from vrimit_tui.errors import ConfigError, StoreError
from vrimit_tui.store.fsio import pid_alive
from vrimit_tui.tasks.seeds import EVAL_SEED_BASE


def _claims_dir(store_path: Path) -> Path:
    return store_path.parent / f".{store_path.name}.seeds"


def stored_seeds(store_path: Path, task: str) -> set[int]:
    """Seeds of the store's episodes of ``task`` (kept or discarded: a discarded scene was shown too)."""
    from vrimit_tui.store.store import DemoStore

    if not store_path.exists():
        return set()
    try:
        with DemoStore.open(store_path) as store:
            return {i.seed for i in store.episodes(task=task) if i.seed is not None}
    except StoreError:
        return set()


class SeedClaims:
    """This process's claims on the seeds of one store (see the module docstring)."""

    def __init__(self, store_path: Path, task: str) -> None:
        self.store_path = Path(store_path)
        self.task = task
        self.held: set[int] = set()

    def _try(self, seed: int) -> bool:
        folder = _claims_dir(self.store_path)
        path = folder / str(seed)
        for _ in range(2):
            try:
                fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o644)
            except FileExistsError:
                try:
                    pid = int(path.read_text() or "0")
                except (OSError, ValueError):
                    pid = 0
                if pid == os.getpid() or (pid and pid_alive(pid)):
                    return pid == os.getpid() and seed in self.held
                with contextlib.suppress(FileNotFoundError):
                    path.unlink()  # stale: its claimer is gone
                continue
            except FileNotFoundError:
                folder.mkdir(parents=True, exist_ok=True)
                continue
            with os.fdopen(fd, "w") as f:
                f.write(str(os.getpid()))
            self.held.add(seed)
            return True
        return False

    def claim(self, seed: int) -> int:
        """Claim ``seed`` itself (an operator asked for it), whether or not another claimer holds it."""
        if self._try(seed):
            return seed
        self.held.add(seed)
        return seed

    def next(self, at_least: int = 0) -> int:
        """Claim and return the lowest seed ≥ ``at_least`` that is in neither the store nor a live claim
        (this claimer's own included, so a skipped scene does not come back)."""
        used = stored_seeds(self.store_path, self.task) | self.held
        for seed in range(at_least, EVAL_SEED_BASE):
            if seed not in used and self._try(seed):
                return seed
        raise ConfigError(f"demo seeds are used up to {EVAL_SEED_BASE - 1}; start a new store")

    def release(self) -> None:
        """Give up every claim (at the session's end: what it saved is in the store by then)."""
        folder = _claims_dir(self.store_path)
        for seed in self.held:
            with contextlib.suppress(OSError):
                if (folder / str(seed)).read_text() == str(os.getpid()):
                    (folder / str(seed)).unlink()
        self.held.clear()
        with contextlib.suppress(OSError):
            folder.rmdir()  # only when empty
