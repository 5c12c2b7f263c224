"""A store writer for the kill tests: ``python -m store_helpers.writer MODE STORE [N]``, run from tests/.

Mode ``hold STORE SECONDS`` holds the writer lock that long (as an engine's save does, only longer).
Modes ``save-loop`` and ``compact-loop`` write until killed and print one line per committed
step (flushed), so the parent knows what must survive; ``save-loop`` also prints ``saving`` as it
starts each save, so the parent can kill it inside one. ``crash-POINT`` opens a prepared store
and SIGKILLs itself at one exact point of a save or a compact, by wrapping the store function
that runs next.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

from store_helpers.episodes import make_episode
from vrimit_tui.store import fsio, shapes
from vrimit_tui.store import store as store_mod
from vrimit_tui.store.store import DemoStore


def say(line: str) -> None:
    sys.stdout.write(line + "\n")
    sys.stdout.flush()


def die() -> None:
    os.kill(os.getpid(), signal.SIGKILL)


def next_seed(store: DemoStore) -> int:
    return max((i.seed or 0 for i in store.episodes()), default=0) + 1


def save_loop(store: DemoStore) -> None:
    seed = next_seed(store)
    say("ready")
    while True:
        episode = make_episode(seed)
        say(f"saving {seed}")
        episode_id = store.append_episode(episode)
        say(f"saved {episode_id} {seed}")
        seed += 1


def compact_loop(store: DemoStore) -> None:
    seed = next_seed(store)
    say("ready")
    while True:
        ids = [store.append_episode(make_episode(seed + k)) for k in range(3)]
        seed += 3
        store.discard(ids[1])
        say(f"discarded {ids[1]}")
        say("compact-start")
        report = store.compact()
        say(f"compacted {report.generation}")


def arm(point: str) -> None:
    """Replace the function that runs right after ``point`` by a SIGKILL of this process."""
    if point == "after-rows":
        store_mod.DemoStore._write_pending = lambda self, *a, **k: die()  # type: ignore[method-assign]
    elif point == "after-pending":
        store_mod.DemoStore._write_commit = lambda self, *a, **k: die()  # type: ignore[method-assign]
    elif point == "after-commit":
        store_mod.DemoStore._publish = lambda self, *a, **k: die()  # type: ignore[method-assign]
    elif point == "after-switch":
        real_switch = store_mod.switch

        def switch_then_die(prepared: shapes.Prepared) -> float:
            real_switch(prepared)
            die()
            return 0.0

        store_mod.switch = switch_then_die  # type: ignore[assignment]
    elif point == "mid-publish":
        # Where the file system has no symlinks, the shapes are renamed into place one by one.
        shapes.link_arrays = lambda *a, **k: False  # type: ignore[assignment]
        real_replace = os.replace
        done = []

        def replace(src: object, dst: object) -> None:
            if str(dst).endswith(".zarray"):
                done.append(dst)
                if len(done) == 3:  # data/state and data/action have their new shapes, data/t_s not yet
                    die()
            real_replace(src, dst)  # type: ignore[arg-type]

        os.replace = replace  # type: ignore[assignment]
    elif point == "compact-before-swap":
        fsio.exchange_dirs = lambda a, b: die()  # type: ignore[assignment]
    elif point == "compact-after-swap":
        real = fsio.exchange_dirs

        def swap_then_die(a: Path, b: Path) -> bool:
            real(a, b)
            die()
            return True

        fsio.exchange_dirs = swap_then_die  # type: ignore[assignment]
    elif point in ("compact-fallback-between", "compact-fallback-ok"):
        fsio.exchange_dirs = lambda a, b: False  # type: ignore[assignment]
        real_rename = os.rename

        def rename(src: object, dst: object) -> None:
            if point == "compact-fallback-between" and str(src).endswith(".vrimit-compact"):
                die()
            real_rename(src, dst)  # type: ignore[arg-type]

        store_mod.os.rename = rename  # type: ignore[assignment]
    else:
        raise SystemExit(f"unknown crash point {point}")


def main() -> None:
    mode, path = sys.argv[1], Path(sys.argv[2])
    if mode == "hold":
        with DemoStore.open(path, writable=True):
            say("locked")
            time.sleep(float(sys.argv[3]))
        return
    store = DemoStore.open(path, writable=True, create=True, unfinished="keep")
    if mode == "save-loop":
        save_loop(store)
    elif mode == "compact-loop":
        compact_loop(store)
    elif mode.startswith("crash-"):
        point = mode.removeprefix("crash-")
        seed = next_seed(store)
        say("ready")
        arm(point)
        if point.startswith("compact"):
            store.compact()
        else:
            store.append_episode(make_episode(seed))
        say("survived")
    else:
        raise SystemExit(f"unknown mode {mode}")


if __name__ == "__main__":
    main()


def hold_lock(path: Path, seconds: float) -> subprocess.Popen[str]:
    """Start a process that holds ``path``'s writer lock for ``seconds``; returns once it holds it."""
    proc = subprocess.Popen([sys.executable, "-m", "store_helpers.writer", "hold", str(path), str(seconds)],
                            cwd=Path(__file__).resolve().parents[1], stdout=subprocess.PIPE, text=True)
    assert proc.stdout is not None and proc.stdout.readline().strip() == "locked"
    return proc
