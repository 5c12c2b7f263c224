"""Changing a store beside a recording engine: a writer that waits out a save, and what a compaction frees.

The engine takes the store's writer lock only while it saves a demo (tens of ms); a label or a
discard made meanwhile from the operator app should wait for it rather than fail. Someone who
holds the lock for long (another ``vrimit demos`` command, a compaction) still gets the usual
one-line ``StoreLockedError`` naming the holder, once ``wait_s`` has passed.
"""

from __future__ import annotations

import contextlib
import os
import time
from collections.abc import Iterator
from pathlib import Path

from vrimit_tui.store.errors import StoreLockedError
from vrimit_tui.store.fsio import dir_bytes
from vrimit_tui.store.layout import ARRAYS, SPACES
from vrimit_tui.store.store import DemoStore

WRITE_WAIT_S = 3.0
"""How long a writer waits for another writer's lock before giving up [s] (a save takes tens of ms)."""
_RETRY_S = 0.05


@contextlib.contextmanager
def writing(path: str | os.PathLike[str], *, wait_s: float = WRITE_WAIT_S) -> Iterator[DemoStore]:
    """The store at ``path`` opened for writing, waiting up to ``wait_s`` for the writer lock; closed after."""
    deadline = time.monotonic() + wait_s
    while True:
        try:
            store = DemoStore.open(path, writable=True)
            break
        except StoreLockedError:
            if time.monotonic() >= deadline:
                raise
            time.sleep(_RETRY_S)
    with store:
        yield store


def reclaimable_bytes(store: DemoStore) -> int:
    """About how many bytes ``compact`` would free: each array's files on disk, shared out by the rows that
    discarded episodes hold in it (chunks are compressed, so this is an estimate, not a promise)."""
    infos = store.episodes()
    if not any(i.status == "discarded" for i in infos):
        return 0
    rows = {space: [0, 0] for space in SPACES}
    for info in infos:
        for space in SPACES:
            start, end = getattr(info.spans, space)
            rows[space][0] += end - start
            if info.status == "discarded":
                rows[space][1] += end - start
    total = 0.0
    for spec in ARRAYS:
        every, dropped = rows[spec.space]
        if every:
            total += dir_bytes(Path(store.path) / spec.key) * dropped / every
    return round(total)
