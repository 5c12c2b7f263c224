"""Starting the real ``vrimit`` in a child process for a test that signals it as a terminal would, and
finding the processes it started."""

from __future__ import annotations

import os
import signal


def sigint_at_default() -> None:
    """``preexec_fn``: SIGINT at its default in the child whatever the parent does with it, so Ctrl-C reaches
    the child's own handler even when the suite runs as a background job (which ignores SIGINT, and a child
    inherits an ignored signal through exec)."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def children(pid: int) -> list[int]:
    """The child processes of ``pid`` (of any of its threads), but multiprocessing's resource tracker, which
    outlives its parent by design (it ends when the parent's end of its pipe closes)."""
    found = []
    try:
        tasks = os.listdir(f"/proc/{pid}/task")
    except FileNotFoundError:  # it ended
        return []
    for task in tasks:
        try:
            with open(f"/proc/{pid}/task/{task}/children") as f:
                listed = [int(c) for c in f.read().split()]
        except FileNotFoundError:
            continue
        for child in listed:
            try:
                with open(f"/proc/{child}/cmdline", "rb") as f:
                    if b"resource_tracker" not in f.read():
                        found.append(child)
            except FileNotFoundError:  # it ended meanwhile
                pass
    return found


def descendants(pid: int) -> list[int]:
    """``children`` of ``pid`` and theirs, down the tree: an engine is the child of its client's forkserver."""
    found = children(pid)
    for child in list(found):
        found += descendants(child)
    return found


def alive(pid: int) -> bool:
    """Whether ``pid`` runs: a zombie (exited, not yet reaped) counts as gone, and so does one reaped while
    it is looked at (an engine's forkserver reaps it at once)."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().rsplit(")", 1)[1].split()[0] != "Z"
    except (FileNotFoundError, ProcessLookupError):
        return False
