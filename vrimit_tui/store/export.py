"""Export a selection of demos in the format a training tool reads: a new vrimit zarr store (Diffusion
Policy's ReplayBuffer layout), a LeRobot v3.0 dataset, or a robomimic hdf5 file (docs/export.md).

Every format is written beside its destination and renamed into place, so a failed or killed export
leaves nothing half-written there. An existing destination is refused unless ``overwrite`` is given,
and even then only when it holds an export of the same format (never an arbitrary directory).
"""

from __future__ import annotations

import os
from collections.abc import Iterable
from pathlib import Path
from typing import Final

from vrimit_tui.errors import ConfigError, StoreError
from vrimit_tui.store import fsio
from vrimit_tui.store.commit import read_marker
from vrimit_tui.store.compaction import NEW_TAG, sibling
from vrimit_tui.store.errors import ForeignDirectoryError
from vrimit_tui.store.store import DemoStore, SuccessFilter

FORMATS: Final[tuple[str, ...]] = ("zarr", "lerobot", "robomimic")
_OLD_TAG = "vrimit-replaced"


def _is_export(dest: Path, fmt: str) -> bool:
    """Whether ``dest`` holds an export of ``fmt``, the only thing ``overwrite`` may replace."""
    if fmt == "zarr":
        try:
            read_marker(dest)
        except StoreError:
            return False
        return True
    if fmt == "lerobot":
        info = fsio.read_json(dest / "meta" / "info.json") if (dest / "meta" / "info.json").is_file() else None
        return isinstance(info, dict) and "codebase_version" in info
    import h5py

    return dest.is_file() and h5py.is_hdf5(dest)


def _check_dest(dest: Path, fmt: str, overwrite: bool) -> bool:
    """True when ``dest`` holds an earlier export to replace; raises if it holds anything else."""
    if not dest.exists() or (dest.is_dir() and not any(dest.iterdir())):
        return False
    if not overwrite:
        raise ForeignDirectoryError(f"{dest} already exists; export never overwrites unless told (--overwrite)")
    if not _is_export(dest, fmt):
        raise ForeignDirectoryError(f"{dest} exists and is not a {fmt} export; refusing to replace it")
    return True


def _put_in_place(new: Path, dest: Path, replace: bool) -> None:
    """Rename the finished export ``new`` to ``dest``, replacing an earlier export there."""
    old = sibling(dest, f"{_OLD_TAG}-{os.getpid()}")
    try:
        if replace:
            os.rename(dest, old)
        elif dest.is_dir():
            dest.rmdir()  # an empty directory
        os.rename(new, dest)
    except OSError as exc:
        raise StoreError(f"cannot export to {dest}: {exc}") from None
    finally:
        _remove(new)
    fsio.fsync_path(dest.parent)
    _remove(old)


def _remove(path: Path) -> None:
    if path.is_dir():
        fsio.remove_tree(path)
    elif path.exists():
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
    dest = Path(dest)
    if dest.resolve() == store.path.resolve() or store.path.resolve() in dest.resolve().parents:
        raise ConfigError(f"export destination {dest} must lie outside the store {store.path}")
    replace = _check_dest(dest, fmt, overwrite)
    filters = {"task": task, "status": status, "label": label, "success": success, "source": source}
    try:
        dest.parent.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise StoreError(f"cannot export to {dest}: {exc}") from None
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
    _put_in_place(new, dest, replace)
    return exported
