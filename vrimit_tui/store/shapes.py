"""Publishing a save's array shapes in one atomic step, so a plain zarr reader never sees half a save.

Diffusion Policy's ReplayBuffer asserts that every ``data/`` array is as long as
``meta/episode_ends[-1]``; those are separate ``.zarray`` files, and renaming them one by one
leaves a window (milliseconds on a busy ext4: each rename may wait for the journal) in which a
kill leaves them out of step. So each array's ``.zarray`` is a relative symlink to
``meta/episode_ends/.vrimit-shapes/current/<group>-<name>.zarray``, and ``current`` is itself a
symlink to one generation folder (``g000042``) holding the metadata of every array. A save
writes the next generation beside it (before its commit, so the flush before the commit covers
it), then replaces ``current`` in one rename: every shape changes at once, for any reader, and a
kill leaves all of them old or all new. The folder lives inside an array's directory, where zarr
never lists anything, so readers see only groups and arrays.

zarr itself writes a ``.zarray`` by renaming a regular file over it (a resize, Diffusion Policy's
``add_episode``): that array then simply leaves the scheme until ``link_arrays`` takes it back in,
with no visible change. Where the file system has no symlinks, ``prepare`` returns None and the
caller renames the files one by one (``arrays.publish_shapes``).
"""

from __future__ import annotations

import contextlib
import os
import re
import time
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

from vrimit_tui.store import fsio

if TYPE_CHECKING:
    from zarr import AsyncArray

SHAPES_DIR = "meta/episode_ends/.vrimit-shapes"
CURRENT = "current"
_GEN = re.compile(r"^g(\d{6,})$")


@dataclass(frozen=True, slots=True)
class Prepared:
    """A generation written and waiting to become ``current``."""

    root: Path
    name: str
    previous: str | None


def _file_name(key: str) -> str:
    return key.replace("/", "-") + ".zarray"


def _link_target(key: str) -> str:
    depth = key.count("/") + 1
    return "/".join([".."] * depth + [SHAPES_DIR, CURRENT, _file_name(key)])


def _metadata_bytes(arr: AsyncArray) -> dict[str, bytes]:
    from zarr.core.buffer import default_buffer_prototype

    return {k: v.to_bytes() for k, v in arr.metadata.to_buffer_dict(default_buffer_prototype()).items()}


def _current(root: Path) -> str | None:
    try:
        name = os.readlink(root / CURRENT)
    except OSError:
        return None
    return name if _GEN.match(name) else None


def _free_name(root: Path) -> str:
    numbers = [int(m.group(1)) for e in os.scandir(root) if (m := _GEN.match(e.name))]
    return f"g{max(numbers, default=-1) + 1:06d}"


def _switch(root: Path, name: str) -> None:
    tmp = root / f"{CURRENT}.{os.getpid()}{fsio.TMP_SUFFIX}"
    with contextlib.suppress(FileNotFoundError):
        tmp.unlink()
    os.symlink(name, tmp)
    os.replace(tmp, root / CURRENT)


def link_arrays(path: Path, arrays: Mapping[str, AsyncArray]) -> bool:
    """Make each array's ``.zarray`` the symlink into ``current``, changing nothing a reader sees: a regular
    file's bytes go into the current generation first; an array not yet created (no ``.zarray``) gets a link
    that resolves only once a generation holding it is current. False where symlinks cannot be made."""
    root = path / SHAPES_DIR
    try:
        current = _current(root)
        if current is None:
            root.mkdir(exist_ok=True)
            current = _free_name(root)
            if (root / CURRENT).is_dir() and not (root / CURRENT).is_symlink():
                os.rename(root / CURRENT, root / current)  # a copy that followed the link (shutil.copytree)
            else:
                (root / current).mkdir()
            _switch(root, current)
        for key in arrays:
            link = path / key / ".zarray"
            target = _link_target(key)
            with contextlib.suppress(OSError):
                if os.readlink(link) == target:
                    continue
            link.parent.mkdir(parents=True, exist_ok=True)
            if link.is_file():
                fsio.atomic_write_bytes(root / current / _file_name(key), link.read_bytes(), durable=False)
            tmp = link.with_name(f".zarray.{os.getpid()}{fsio.TMP_SUFFIX}")
            with contextlib.suppress(FileNotFoundError):
                tmp.unlink()
            os.symlink(target, tmp)
            os.replace(tmp, link)
    except OSError:
        return False
    return True


def prepare(path: Path, arrays: Mapping[str, AsyncArray]) -> Prepared | None:
    """Write the next generation: the metadata of every array in ``arrays`` (their new shapes), and the
    attributes of an array not created yet. None where the store's arrays are not linked (no symlinks)."""
    root = path / SHAPES_DIR
    if not link_arrays(path, arrays):
        return None
    previous = _current(root)
    number = int(_GEN.match(previous).group(1)) + 1 if previous else 0  # type: ignore[union-attr]
    name = f"g{number:06d}"
    folder = root / name
    fsio.remove_tree(folder)  # a generation a killed writer left half-written
    folder.mkdir()
    if previous is not None:  # an array linked once and missing from ``arrays`` keeps its shape, never dangles
        with contextlib.suppress(OSError):
            for entry in os.scandir(root / previous):
                if entry.name not in {_file_name(k) for k in arrays}:
                    (folder / entry.name).write_bytes(Path(entry.path).read_bytes())
    for key, arr in arrays.items():
        files = _metadata_bytes(arr)
        (folder / _file_name(key)).write_bytes(files[".zarray"])
        attrs = path / key / ".zattrs"
        if not attrs.exists():
            fsio.atomic_write_bytes(attrs, files[".zattrs"], durable=False)
    return Prepared(root, name, previous)


def switch(prepared: Prepared) -> float:
    """Make ``prepared`` the current generation in one rename; drop the generations before the previous one
    (a reader may still be resolving a link through that). Returns the seconds the rename took."""
    t0 = time.perf_counter()
    _switch(prepared.root, prepared.name)
    took = time.perf_counter() - t0
    keep = {prepared.name, prepared.previous, CURRENT}
    with contextlib.suppress(OSError):
        for entry in os.scandir(prepared.root):
            if entry.name not in keep and _GEN.match(entry.name):
                fsio.remove_tree(Path(entry.path))
    return took
