"""Shared by the Ray tests: a toy demo store, a tiny Figure 4, its local reference, and finding Ray workers."""

from __future__ import annotations

import functools
import os
import signal
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np

from vrimit_tui.learning.toy import ToyReach
from vrimit_tui.store.episode import Episode
from vrimit_tui.store.store import DemoStore

# Ray reads this at import: "0" keeps a test instance (and Ray's multi-node test cluster) on loopback.
os.environ.setdefault("RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER", "0")

TOY = ToyReach()
RAY_INIT = {"include_dashboard": False, "logging_level": "ERROR", "object_store_memory": 150 * 1024 * 1024}


def toy_store(path: Path, demos: int = 3) -> Path:
    """``demos`` kept, successful reach demos of the toy problem in a real zarr store."""
    with DemoStore.open(path, writable=True, create=True) as store:
        for k, (states, actions) in enumerate(TOY.demos(demos, seed=3)):
            n = len(states)
            store.append_episode(Episode(
                task="reach", state_names=TOY.state_names, action_names=TOY.action_names,
                state=states.astype(np.float32), action=actions.astype(np.float32), t_s=np.arange(n) * 0.1,
                lost=np.zeros(n, bool), operator="toy", source="synthetic", success=True, seed=k))
    return path


def fig4_config(store: Path, out: Path, *, equal_steps: bool = True):
    """A Figure 4 at the smallest size that still trains, augments and evaluates every arm twice, and
    tests each arm's chosen checkpoint on 2 held-out episodes (the default 100 cost a minute a run)."""
    from vrimit_tui.learning.fig4 import Fig4Config
    from vrimit_tui.learning.train import TrainConfig

    return Fig4Config(task="reach", out=out, store=store, demos=(2,), seeds=(0,), epochs=4, eval_every=2,
                      episodes=2, test_episodes=2, per_state=2, stage1_epochs=4, equal_steps=equal_steps, workers=1,
                      train=TrainConfig(hidden=(32, 32)))


@functools.lru_cache(maxsize=1)
def local_fig4() -> tuple[Path, dict[str, Any]]:
    """The store and the result of ``fig4_config`` on the local backend, computed once per test session."""
    from vrimit_tui.learning.fig4 import run_fig4

    root = Path(tempfile.mkdtemp(prefix="vrimit-ray-reference-"))
    store = toy_store(root / "demos")
    return store, run_fig4(fig4_config(store, root / "fig4-local"))


def outcomes(result: dict[str, Any]) -> list[dict[str, Any]]:
    """What a Figure 4 computed, without wall times or the paths of where it ran."""
    arms = ("bc", "bc_aug", "bc_equal_steps")
    out = []
    for cell in result["cells"]:
        row = {"demos": cell["demos"], "seed": cell["seed"]}
        for arm in arms:
            if arm in cell:
                row[arm] = {k: v for k, v in cell[arm].items() if k != "wall_s"}
        if "augmentation" in cell:
            row["augmentation"] = {k: v for k, v in cell["augmentation"].items()
                                   if k not in ("demo_store", "augmented_store", "stage1_checkpoint")}
        out.append(row)
    return out


def pids_titled(title: str) -> list[int]:
    """Processes whose title (Ray names a busy worker ``ray::FUNCTION``) is ``title``."""
    found = []
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            argv0 = (entry / "cmdline").read_bytes().split(b"\0")[0]
        except OSError:
            continue
        if argv0 == title.encode():
            found.append(int(entry.name))
    return found


class Killer(threading.Thread):
    """Kills (SIGKILL) the first process titled ``title`` it sees, once: a worker dying mid-task."""

    def __init__(self, title: str) -> None:
        super().__init__(daemon=True)
        self.title = title
        self.killed: list[int] = []
        self.done = threading.Event()

    def run(self) -> None:
        while not self.done.is_set():
            for pid in pids_titled(self.title):
                try:
                    os.kill(pid, signal.SIGKILL)
                except ProcessLookupError:
                    continue
                self.killed.append(pid)
                return
            time.sleep(0.02)

    def stop(self) -> list[int]:
        self.done.set()
        self.join(timeout=5)
        return self.killed
