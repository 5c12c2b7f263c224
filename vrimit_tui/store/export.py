"""Export a selection of demos in the format a training tool reads: a new vrimit zarr store (Diffusion
Policy's ReplayBuffer layout), a LeRobot v3.0 dataset, or a robomimic hdf5 file (docs/export.md).

Every format is written beside its destination and renamed into place, so a failed or killed export
leaves nothing half-written there; the copies a killed export left beside it are removed by the next
export into that folder. Each export is marked as vrimit's own (``MARK_NAME``, ``MARK_ATTR``), and
``overwrite`` replaces only such an export, unchanged since, that no writer holds: never a recorded
store, an export someone saved into, or an arbitrary directory. A destination link is followed once.
"""

from __future__ import annotations

import hashlib
import json
import os
import re
import time
from collections.abc import Iterable
from pathlib import Path
from typing import Final

from vrimit_tui.errors import ConfigError, StoreError
from vrimit_tui.store import fsio
from vrimit_tui.store.commit import iso_utc, read_holder, read_marker
from vrimit_tui.store.compaction import NEW_TAG, sibling
from vrimit_tui.store.errors import ForeignDirectoryError
from vrimit_tui.store.store import DemoStore, SuccessFilter

FORMATS: Final[tuple[str, ...]] = ("zarr", "lerobot", "robomimic")
MARK_NAME: Final = ".vrimit-export"
"""The file inside a directory export (zarr, LeRobot) that says vrimit wrote it, and what it held then."""
MARK_ATTR: Final = "vrimit_export"
"""The root attribute of a robomimic export that says the same."""
_OLD_TAG = "vrimit-replaced"
_FINGERPRINTED = {"zarr": (".zattrs", "meta/.zattrs"), "lerobot": ("meta/info.json",)}
"""Files whose content an export's mark records: a writer opening, saving to or relabelling a zarr export
rewrites one of them, and so does a LeRobot tool appending to a dataset."""
_PARTIAL = re.compile(r"^\..+\.(?:vrimit-new|vrimit-replaced)(?:-(?:zarr|lerobot|robomimic))?-(\d+)$")
"""A hidden copy beside a destination that an export (or a store's create) builds and names by its pid."""


def _fingerprint(dest: Path, fmt: str) -> dict[str, str]:
    out = {}
    for rel in _FINGERPRINTED[fmt]:
        try:
            out[rel] = hashlib.sha256((dest / rel).read_bytes()).hexdigest()
        except OSError:
            out[rel] = ""
    return out


def _mark(new: Path, fmt: str) -> None:
    """Sign the finished export ``new`` as vrimit's own, so that only it may be replaced later."""
    record = {"format": fmt, "exported": iso_utc(time.time()), "pid": os.getpid()}
    if fmt == "robomimic":
        import h5py

        with h5py.File(new, "a") as f:
            f.attrs[MARK_ATTR] = fsio.dumps(record)
        return
    fsio.write_json(new / MARK_NAME, dict(record, fingerprint=_fingerprint(new, fmt)), durable=False)


def _why_not_ours(dest: Path, fmt: str) -> str | None:
    """None when ``dest`` is an export of ``fmt`` that vrimit wrote and nothing changed since; else why not."""
    if fmt == "robomimic":
        import h5py

        if not (dest.is_file() and h5py.is_hdf5(dest)):
            return f"is not a {fmt} export"
        try:
            with h5py.File(dest, "r") as f:
                raw = f.attrs.get(MARK_ATTR)
        except OSError:
            return f"is not a {fmt} export vrimit can read"
        mark = _loads(raw)
        return None if isinstance(mark, dict) and mark.get("format") == fmt else \
            "is an HDF5 file vrimit did not export"
    if not dest.is_dir():
        return f"is not a {fmt} export"
    try:
        mark = fsio.read_json(dest / MARK_NAME)
    except StoreError:
        mark = None
    if not isinstance(mark, dict) or mark.get("format") != fmt:
        try:
            read_marker(dest)
        except StoreError:
            return f"is not a {fmt} export vrimit wrote"
        return "is a vrimit demo store that no export wrote (recorded demos)"
    if mark.get("fingerprint") != _fingerprint(dest, fmt):
        return "has been written to since vrimit exported it (it holds more than the export)"
    return None


def _loads(raw: object) -> object:
    if isinstance(raw, bytes):
        raw = raw.decode(errors="replace")
    try:
        return json.loads(raw) if isinstance(raw, str) else None
    except json.JSONDecodeError:
        return None


def _check_dest(dest: Path, fmt: str, overwrite: bool) -> bool:
    """True when ``dest`` holds an earlier export to replace; raises if it holds anything else."""
    if not dest.exists() or (dest.is_dir() and not any(dest.iterdir())):
        return False
    if not overwrite:
        raise ForeignDirectoryError(f"{dest} already exists; export never overwrites unless told (--overwrite)")
    why = _why_not_ours(dest, fmt)
    if why is not None:
        raise ForeignDirectoryError(f"{dest} exists and {why}; --overwrite only replaces a {fmt} export vrimit "
                                    "wrote itself, so it is left as it is: choose another destination")
    return True


def remove_orphans(folder: Path) -> list[str]:
    """Delete the hidden partial copies in ``folder`` that exports (and store creations) killed mid-way
    left behind: those named by a process that is gone. Returns their names."""
    removed = []
    try:
        entries = list(os.scandir(folder))
    except OSError:
        return removed
    for entry in entries:
        m = _PARTIAL.match(entry.name)
        if m is None or int(m.group(1)) == os.getpid() or fsio.pid_alive(int(m.group(1))):
            continue
        _remove(Path(entry.path))
        removed.append(entry.name)
    return removed


def _put_in_place(new: Path, dest: Path, fmt: str, replace: bool) -> None:
    """Rename the finished export ``new`` to ``dest``, replacing an earlier export there.

    A directory being replaced is locked (the store writer lock) from the last check to the rename, so a
    writer that opens it meanwhile is refused, and one that holds it refuses the export."""
    old = sibling(dest, f"{_OLD_TAG}-{os.getpid()}")
    lock = None
    try:
        if replace and dest.is_dir():
            lock = fsio.DirLock.try_acquire(dest)
            if lock is None:
                raise fsio.locked_error(dest, read_holder(dest))
            why = _why_not_ours(dest, fmt)
            if why is not None:
                raise ForeignDirectoryError(f"{dest} {why}; refusing to replace it")
        if replace:
            os.rename(dest, old)
        elif dest.is_dir():
            dest.rmdir()  # an empty directory
        os.rename(new, dest)
    except OSError as exc:
        raise StoreError(f"cannot export to {dest}: {exc}") from None
    finally:
        if lock is not None:
            lock.release()
        _remove(new)
    fsio.fsync_path(dest.parent)
    _remove(old)


def _remove(path: Path) -> None:
    if path.is_dir() and not path.is_symlink():
        fsio.remove_tree(path)
    elif path.exists() or path.is_symlink():
        path.unlink()


def export_demos(
    store: DemoStore, dest: str | os.PathLike[str], fmt: str = "zarr", *, ids: Iterable[str] | None = None,
    overwrite: bool = False, task: str | None = None, status: str | None = "kept", label: str | None = None,
    success: SuccessFilter | None = None, source: str | None = None,
) -> list[str]:
    """Write the selected episodes (``ids`` in their order, else store order) to ``dest`` as ``fmt``;
    returns the exported ids."""
    if fmt not in FORMATS:
        raise ConfigError(f"export format must be one of {', '.join(FORMATS)}, got {fmt!r}")
    # A link is followed once: the export replaces what it points at, never the link itself.
    dest = Path(os.path.realpath(dest))
    if dest.resolve() == store.path.resolve() or store.path.resolve() in dest.resolve().parents:
        raise ConfigError(f"export destination {dest} must lie outside the store {store.path}")
    replace = _check_dest(dest, fmt, overwrite)
    filters = {"task": task, "status": status, "label": label, "success": success, "source": source}
    try:
        dest.parent.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise StoreError(f"cannot export to {dest}: {exc}") from None
    remove_orphans(dest.parent)
    new = sibling(dest, f"{NEW_TAG}-{fmt}-{os.getpid()}")
    _remove(new)
    if fmt == "zarr":
        exported = store.export(new, ids=ids, **filters)
    else:
        infos = store.select(ids, **filters)
        if not infos:
            raise StoreError(f"{store.path}: no episode matches the selection; nothing exported")
        episodes = [store.get_episode(i.id, with_traj=False, with_raw=False) for i in infos]
        try:
            if fmt == "lerobot":
                from vrimit_tui.store.export_lerobot import write_lerobot

                write_lerobot(episodes, new)
            else:
                from vrimit_tui.store.export_robomimic import write_robomimic

                write_robomimic(episodes, new)
        except OSError as exc:
            _remove(new)
            raise StoreError(f"cannot export to {dest}: {exc}") from None
        except BaseException:
            _remove(new)
            raise
        exported = [i.id for i in infos]
    try:
        _mark(new, fmt)
    except BaseException:
        _remove(new)
        raise
    _put_in_place(new, dest, fmt, replace)
    return exported
