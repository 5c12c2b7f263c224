"""The engine's shared-memory telemetry segments, named as vrimit's with their owner, so orphans are found.

A segment is ``/dev/shm/vrimit-tel-<pid>-<start ticks>-<random>``: the process that created it and when
that process started. An app killed by a signal (SIGHUP on a dropped SSH link, SIGKILL) never unlinks
its segment; the next ``EngineProcess`` start removes every segment whose owner is gone (a pid that no
longer runs, or one the system reused for a process that started at another time).
"""

from __future__ import annotations

import contextlib
import os
import re
import secrets
from multiprocessing.shared_memory import SharedMemory
from pathlib import Path
from typing import Final

from vrimit_tui.jobs.process import process_start_ticks

PREFIX: Final = "vrimit-tel-"
SHM_DIR: Final = Path("/dev/shm")
_NAME = re.compile(rf"^{PREFIX}(\d+)-(\d+|x)-[0-9a-f]+$")


def create_segment(size: int) -> SharedMemory:
    """A new segment of ``size`` bytes named for this process."""
    ticks = process_start_ticks(os.getpid())
    for _ in range(8):
        name = f"{PREFIX}{os.getpid()}-{'x' if ticks is None else ticks}-{secrets.token_hex(4)}"
        try:
            return SharedMemory(name=name, create=True, size=size)
        except FileExistsError:
            continue
    raise FileExistsError(f"no free shared-memory name for {PREFIX}{os.getpid()}")


def remove_orphans(folder: Path = SHM_DIR) -> list[str]:
    """Unlink the segments in ``folder`` whose owner process is gone; returns their names."""
    removed: list[str] = []
    if not Path("/proc").is_dir():
        return removed  # no start times to tell a live owner from a gone one: remove nothing
    try:
        names = os.listdir(folder)
    except OSError:
        return removed
    for name in names:
        m = _NAME.match(name)
        if m is None:
            continue
        pid, ticks = int(m.group(1)), m.group(2)
        now = process_start_ticks(pid)
        alive = now is not None and (ticks == "x" or int(ticks) == now)
        if not alive:
            with contextlib.suppress(FileNotFoundError):
                os.unlink(folder / name)
                removed.append(name)
    return removed
