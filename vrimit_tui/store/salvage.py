"""Rows a recovery is about to cut, copied first into a dated folder beside the store.

Rows past the committed ends are an interrupted save, never part of a saved episode, but they
may still be somebody's data. Before a recovery cuts them, it writes them to
``<store>.recovered/<UTC time>/``: one ``.npy`` file per array (``data-state.npy``), and
``info.json`` saying which rows they were, why they were cut, and the marker of the save they
belonged to, if any. Nothing is cut unless the copy is complete (and on disk, when durable).
"""

from __future__ import annotations

import json
import time
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from vrimit_tui.errors import StoreError
from vrimit_tui.store import fsio
from vrimit_tui.store.arrays import RowsUnreadable, read_rows, zsync

if TYPE_CHECKING:
    from zarr import AsyncArray

RECOVERED_SUFFIX = ".recovered"


def recovered_root(store_path: Path) -> Path:
    """``<store>.recovered``, beside the store: where cut rows are kept."""
    return store_path.parent / f"{store_path.name}{RECOVERED_SUFFIX}"


def _new_folder(root: Path) -> Path:
    stamp = time.strftime("%Y%m%dT%H%M%SZ", time.gmtime())
    for n in range(1, 1000):
        folder = root / (stamp if n == 1 else f"{stamp}-{n}")
        try:
            folder.mkdir(parents=True)
        except FileExistsError:
            continue
        return folder
    raise OSError(f"no free folder name under {root}")


def keep_cut_rows(store_path: Path, arrays: dict[str, AsyncArray], cuts: dict[str, tuple[int, int]], *,
                  reason: str, details: dict[str, Any], durable: bool) -> Path:
    """Copy rows ``cuts[key] = (start, end)`` of each array into a new dated folder; returns the folder.

    Raises StoreError (nothing is cut then) when the rows cannot be read or written.
    """
    keys = sorted(cuts)
    try:
        rows = zsync(read_rows(arrays, [(k, *cuts[k]) for k in keys]))
    except RowsUnreadable as exc:
        raise StoreError(f"{store_path}: the rows an interrupted save left cannot be read ({exc}), so they "
                         "cannot be kept; the store was not modified") from None
    root = recovered_root(store_path)
    try:
        folder = _new_folder(root)
        for key, block in zip(keys, rows, strict=True):
            np.save(folder / f"{key.replace('/', '-')}.npy", block, allow_pickle=False)
        info = {"store": str(store_path.resolve()), "reason": reason,
                "cut_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
                "rows": {k: list(cuts[k]) for k in keys}, **details}
        (folder / "info.json").write_text(json.dumps(info, indent=1) + "\n", encoding="utf-8")
        if durable:
            fsio.fsync_tree(folder)
            fsio.fsync_path(root)
            fsio.fsync_path(root.parent)
    except OSError as exc:
        raise StoreError(f"{store_path}: cannot keep the rows an interrupted save left in {root} ({exc}); "
                         "nothing was cut: free some space or make it writable, then open the store again") from None
    return folder
