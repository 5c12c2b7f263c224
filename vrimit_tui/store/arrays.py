"""The zarr layer of the demo store: creating the groups and arrays, and moving rows in and out.

zarr is imported inside the functions only, so modules that just list a store never load it.
Rows go through zarr's asynchronous API so the arrays of one save proceed concurrently.
"""

from __future__ import annotations

import asyncio
import contextlib
import functools
import os
import time
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from vrimit_tui.store import fsio
from vrimit_tui.store.commit import Ends, Schema, new_marker
from vrimit_tui.store.episode import Episode, EpisodeInfo
from vrimit_tui.store.errors import StoreCorruptError
from vrimit_tui.store.layout import ARRAYS, COMMIT_KEY, GROUPS, MARKER_KEY, MIRRORS, WRITER_KEY, ArraySpec
from vrimit_tui.store.options import StoreOptions

if TYPE_CHECKING:
    from zarr import AsyncArray


def zsync(coro: Any) -> Any:
    """Run a zarr coroutine on zarr's own event loop (what zarr's synchronous API does)."""
    from zarr.core.sync import sync

    return sync(coro)


def column_count(spec: ArraySpec, schema: Schema) -> int | None:
    """The column count of ``spec`` under ``schema``; None for a one-dimensional array."""
    if spec.cols == "state":
        return len(schema.state_names)
    if spec.cols == "action":
        return len(schema.action_names)
    if spec.cols == "joints":
        return schema.n_joints
    return None


def _compressor() -> Any:
    import numcodecs

    # lz4 with byte shuffle: ~GB/s on floats, so a save stays well inside its time budget.
    return numcodecs.Blosc(cname="lz4", clevel=5, shuffle=numcodecs.Blosc.SHUFFLE)


def init_layout(path: Path, *, generation: int, commit: dict[str, Any], created: str, durable: bool,
                options: StoreOptions) -> None:
    """Create the empty groups, the ``episode_ends`` mirrors and the vrimit attributes in a new directory."""
    import zarr
    from zarr.storage import LocalStore

    path.mkdir()
    zstore = LocalStore(path)
    root = zarr.open_group(zstore, mode="w-", zarr_format=2)
    for group in GROUPS:
        root.create_group(group)
    for key, _space in MIRRORS:
        zarr.create_array(zstore, name=key, shape=(0,), chunks=(options.ends_chunk,), dtype="int64",
                          compressors=None, zarr_format=2)
    fsio.write_json(path / "data" / ".zattrs", {}, durable=False)
    fsio.write_json(path / "meta" / ".zattrs", {COMMIT_KEY: commit}, durable=False)
    root_attrs = {MARKER_KEY: new_marker(generation, created), WRITER_KEY: fsio.Holder.me().to_json()}
    fsio.write_json(path / ".zattrs", root_attrs, durable=False)
    if durable:
        fsio.fsync_tree(path)


def _array_args(spec: ArraySpec, schema: Schema, options: StoreOptions) -> dict[str, Any]:
    """What ``zarr.create_array`` is given for the empty episode array ``spec`` under ``schema``."""
    names = {"state": list(schema.state_names), "action": list(schema.action_names)}
    cols = column_count(spec, schema)
    rows = options.chunk_rows(spec.space)
    return {"name": spec.key, "shape": (0,) if cols is None else (0, cols),
            "chunks": (rows,) if cols is None else (rows, cols), "dtype": spec.dtype, "compressors": _compressor(),
            "zarr_format": 2, "attributes": {"names": names[spec.cols]} if spec.cols in names else {}}


def create_episode_arrays(path: Path, schema: Schema, options: StoreOptions, keys: Sequence[str] | None = None) -> None:
    """Create (or replace) the empty episode arrays (only ``keys`` when given), their widths and column
    names taken from ``schema``."""
    import zarr
    from zarr.storage import LocalStore

    zstore = LocalStore(path)
    for spec in ARRAYS:
        if keys is None or spec.key in keys:
            zarr.create_array(zstore, overwrite=True, **_array_args(spec, schema, options))


def planned_episode_arrays(path: Path, schema: Schema, options: StoreOptions,
                           keys: Sequence[str] | None = None) -> dict[str, AsyncArray]:
    """The empty episode arrays ``create_episode_arrays`` makes, but with nothing written: rows written
    through them land in chunk files no reader sees, since an array exists for zarr only once its
    ``.zarray`` does, which ``publish_shapes`` writes."""
    import zarr
    from zarr.core.array import AsyncArray
    from zarr.storage import MemoryStore, StorePath

    zstore = _array_store_class()(path)
    memory = MemoryStore()
    out = {}
    for spec in ARRAYS:
        if keys is None or spec.key in keys:
            metadata = zarr.create_array(memory, **_array_args(spec, schema, options)).metadata
            out[spec.key] = AsyncArray(metadata=metadata, store_path=StorePath(zstore, spec.key),
                                       config={"write_empty_chunks": True})
    return out


@functools.cache
def _array_store_class() -> type:
    """zarr's LocalStore, minus rewrites of unchanged attribute files.

    A resize rewrites ``.zattrs`` with the same bytes as ``.zarray``'s companion; every rewrite is
    a temp file + rename, which on ext4 costs ~0.2 ms, a tenth of a save over the 15 arrays.
    """
    from zarr.storage import LocalStore

    class ArrayStore(LocalStore):
        async def set(self, key: str, value: Any) -> None:
            if key.endswith(".zattrs"):
                try:
                    if (self.root / key).read_bytes() == value.to_bytes():
                        return
                except FileNotFoundError:
                    pass
            await super().set(key, value)

    return ArrayStore


async def open_arrays(path: Path, keys: Sequence[str], read_only: bool) -> dict[str, AsyncArray]:
    """Open the arrays ``keys`` of the store at ``path``, all at once."""
    from zarr.api.asynchronous import open_array

    zstore = _array_store_class()(path, read_only=read_only)
    mode = "r" if read_only else "r+"

    async def one(key: str) -> AsyncArray:
        try:
            return await open_array(store=zstore, path=key, zarr_format=2, mode=mode)
        except Exception as exc:  # zarr raises many kinds on metadata it cannot parse
            raise StoreCorruptError(f"{path}: the zarr metadata of {key} cannot be read ({type(exc).__name__}: "
                                    f"{exc}); the store is damaged") from None

    # Writing every chunk, even an all-zero one, spares zarr a full compare per chunk, and keeps
    # "a chunk file exists for every written row range" true (what the fsync after a save relies on,
    # and what `verify` checks in episodes saved without checksums).
    arrays = await asyncio.gather(*(one(k) for k in keys))
    return {k: a.with_config({"write_empty_chunks": True}) for k, a in zip(keys, arrays, strict=True)}


async def append_rows(arrays: dict[str, AsyncArray], writes: Sequence[tuple[str, int, np.ndarray]]) -> None:
    """Grow each array and write its new rows; the arrays proceed concurrently."""

    async def one(key: str, start: int, rows: np.ndarray) -> None:
        arr = arrays[key]
        end = start + len(rows)
        if arr.shape[0] > end:
            await _shrink(arr, end)
        elif arr.shape[0] < end:
            await arr.resize((end, *arr.shape[1:]), delete_outside_chunks=False)
        await arr.setitem(slice(start, start + len(rows)), rows)

    await asyncio.gather(*(one(*w) for w in writes))


def grown(arr: AsyncArray, rows: int) -> AsyncArray:
    """``arr`` as if it had ``rows`` rows, its stored metadata untouched: what is written through it
    beyond the stored shape stays unseen by every reader until ``publish_shapes``."""
    return type(arr)(metadata=arr.metadata.update_shape((rows, *arr.shape[1:])), store_path=arr.store_path,
                     config=arr.config)


async def write_beyond(arrays: dict[str, AsyncArray], writes: Sequence[tuple[str, int, np.ndarray]]
                       ) -> dict[str, AsyncArray]:
    """Write each ``(key, start, rows)`` through ``arrays[key]`` grown to ``start + len(rows)`` rows, the arrays
    concurrently; returns the grown arrays, for ``publish_shapes``."""

    async def one(key: str, start: int, rows: np.ndarray) -> AsyncArray:
        view = grown(arrays[key], start + len(rows))
        await view.setitem(slice(start, start + len(rows)), rows)
        return view

    views = await asyncio.gather(*(one(*w) for w in writes))
    return {w[0]: v for w, v in zip(writes, views, strict=True)}


def publish_shapes(views: Sequence[AsyncArray]) -> float:
    """Write the metadata of each of ``views`` (its new shape; a new array's attributes too), in that order.

    Every file is written to a temporary name first; then they are renamed into place back to back,
    so a reader (or a kill) finds some shapes new and some old only within those renames. Returns
    the seconds between the first and the last rename.
    """
    from zarr.core.buffer import default_buffer_prototype

    attrs, shapes = [], []
    try:
        for view in views:
            folder = Path(view.store_path.store.root) / view.store_path.path
            files = view.metadata.to_buffer_dict(default_buffer_prototype())
            for name, out in ((".zattrs", attrs), (".zarray", shapes)):
                data = files[name].to_bytes()
                target = folder / name
                with contextlib.suppress(OSError):
                    if name == ".zattrs" and target.read_bytes() == data:
                        continue
                tmp = folder / f"{name}.{os.getpid()}{fsio.TMP_SUFFIX}"
                tmp.write_bytes(data)
                out.append((tmp, target))
        t0 = time.perf_counter()
        for tmp, target in (*attrs, *shapes):
            os.replace(tmp, target)
        return time.perf_counter() - t0
    finally:
        for tmp, _target in (*attrs, *shapes):
            with contextlib.suppress(FileNotFoundError):
                tmp.unlink()


class RowsUnreadable(Exception):
    """The rows of one array could not be read: a chunk that does not decode, a file gone mid-read."""

    def __init__(self, key: str, cause: BaseException | str) -> None:
        super().__init__(f"{key}: {cause if isinstance(cause, str) else f'{type(cause).__name__}: {cause}'}")
        self.key = key


def chunk_files(arr: AsyncArray, a: int, b: int) -> list[tuple[int, str, Path]]:
    """(first row, ``key/name``, file) of each chunk holding rows ``[a, b)`` of ``arr``."""
    c = int(arr.chunks[0])
    sep = getattr(arr.metadata, "dimension_separator", ".")
    key = arr.store_path.path
    folder = Path(arr.store_path.store.root) / key
    out = []
    for i in range(a // c, (b - 1) // c + 1) if b > a else ():
        name = sep.join([str(i)] + ["0"] * (arr.ndim - 1))
        out.append((i * c, f"{key}/{name}", folder / name))
    return out


def torn_chunks(arr: AsyncArray, a: int, b: int) -> list[str]:
    """What is wrong with the blosc chunk files holding rows ``[a, b)`` whose size is not the one their
    header states: an emptied or truncated file. They are never handed to blosc, which on some code
    paths copies the size its header states and so reads past the end of a short buffer."""
    compressor = getattr(arr.metadata, "compressor", None)
    if getattr(compressor, "codec_id", None) != "blosc":
        return []
    torn = []
    for _row, name, file in chunk_files(arr, a, b):
        try:
            with open(file, "rb") as f:
                head = f.read(16)
                size = os.fstat(f.fileno()).st_size
        except FileNotFoundError:
            continue  # a chunk never written reads as fill values; whether that is damage is the checksum's call
        if size < 16:
            torn.append(f"chunk file {name} holds {size} bytes, too few for a blosc chunk")
        elif (stated := int.from_bytes(head[12:16], "little")) != size:
            torn.append(f"chunk file {name} is truncated or overwritten: {size} bytes where its header states {stated}")
    return torn


async def read_rows(arrays: dict[str, AsyncArray], reads: Sequence[tuple[str, int, int]]) -> list[np.ndarray]:
    """Rows ``[start, end)`` of each ``(key, start, end)``, read concurrently; RowsUnreadable names the
    array that failed."""

    async def one(key: str, a: int, b: int) -> np.ndarray:
        arr = arrays[key]
        torn = torn_chunks(arr, a, b)
        if torn:
            raise RowsUnreadable(key, "; ".join(torn))
        try:
            return await arr.getitem(slice(a, b))
        except Exception as exc:  # codecs raise anything on bytes they did not write (blosc: RuntimeError)
            raise RowsUnreadable(key, exc) from exc

    return list(await asyncio.gather(*(one(*r) for r in reads)))


def on_disk_rows(arr: AsyncArray) -> int:
    """The rows of ``arr`` its chunk files can hold: its shape, bounded by the last chunk on disk.

    The shape is only a number in ``.zarray``; one that says 10^12 rows must not make a recovery read
    (or zarr's resize walk) rows that were never written. Rows past the last chunk file are fill values."""
    c = int(arr.chunks[0])
    sep = getattr(arr.metadata, "dimension_separator", ".")
    folder = Path(arr.store_path.store.root) / arr.store_path.path
    last = -1
    try:
        with os.scandir(folder) as entries:
            for entry in entries:
                head = entry.name.split(sep, 1)[0]
                if head.isdigit():
                    last = max(last, int(head))
    except OSError:
        return 0
    return min(int(arr.shape[0]), (last + 1) * c)


async def _shrink(arr: AsyncArray, n: int) -> None:
    """Cut ``arr`` to ``n`` rows, removing the chunk files past the new end itself: zarr's own cut walks every
    chunk the old shape spans, which for a shape its metadata inflated (10^12 rows) would never end."""
    c = int(arr.chunks[0])
    sep = getattr(arr.metadata, "dimension_separator", ".")
    folder = Path(arr.store_path.store.root) / arr.store_path.path
    first_gone = -(-n // c)
    with os.scandir(folder) as entries:
        names = [e.name for e in entries if e.name.split(sep, 1)[0].isdigit()]
    for name in names:
        if int(name.split(sep, 1)[0]) >= first_gone:
            with contextlib.suppress(FileNotFoundError):
                os.unlink(folder / name)
    await arr.resize((n, *arr.shape[1:]), delete_outside_chunks=False)


async def resize(arrays: dict[str, AsyncArray], rows: dict[str, int]) -> None:
    """Cut (or grow) each array ``key`` to ``rows[key]`` rows."""

    async def one(key: str, n: int) -> None:
        arr = arrays[key]
        if n < arr.shape[0]:
            await _shrink(arr, n)
        else:
            await arr.resize((n, *arr.shape[1:]))

    await asyncio.gather(*(one(k, n) for k, n in rows.items()))


def check_widths(path: Path, arrays: dict[str, AsyncArray], schema: Schema) -> None:
    """StoreCorruptError unless every array is as wide as the commit's schema says."""
    for spec in ARRAYS:
        cols = column_count(spec, schema)
        want = () if cols is None else (cols,)
        if spec.key in arrays and tuple(arrays[spec.key].shape[1:]) != want:
            raise StoreCorruptError(f"{path}: {spec.key} has rows of shape {tuple(arrays[spec.key].shape[1:])} "
                                    f"where the commit's schema says {want}; the store is damaged")


def episode_blocks(ep: Episode, starts: Ends) -> dict[str, np.ndarray]:
    """The rows ``ep`` adds to each array, for a save whose rows start at ``starts``."""
    return {
        "data/state": ep.state, "data/action": ep.action, "data/t_s": ep.t_s, "data/lost": ep.lost,
        "traj/t_ns": ep.traj_t_ns, "traj/q_rad": ep.traj_q_rad, "traj/q_cmd_rad": ep.traj_q_cmd_rad,  # type: ignore[dict-item]
        "traj/gripper_cmd": ep.traj_gripper_cmd, "traj/lost": ep.traj_lost, "raw/bytes": ep.raw_bytes,
        "raw/packet_ends": ep.raw_ends + starts[3], "raw/t_recv_ns": ep.raw_t_recv_ns,
    }


def assemble_episode(info: EpisodeInfo, rec: dict[str, Any], schema: Schema, path: Path,
                     reads: list[tuple[str, int, int]], got: list[np.ndarray]) -> Episode:
    """The Episode ``info`` (commit record ``rec``) from the rows ``got`` for the non-empty ``reads``."""
    rows: dict[str, np.ndarray] = {}
    it = iter(got)
    for key, a, b in reads:
        rows[key] = next(it) if b > a else np.zeros((0,), np.dtype(next(s.dtype for s in ARRAYS if s.key == key)))
        if rows[key].shape[0] != b - a:
            raise StoreCorruptError(f"{path}: {key} is shorter than the saved episodes; the store is damaged")
    nj = schema.n_joints
    has_traj = "traj/t_ns" in rows and info.n_ticks > 0
    return Episode(
        task=info.task, state_names=schema.state_names, action_names=schema.action_names,
        state=rows["data/state"], action=rows["data/action"], t_s=rows["data/t_s"], lost=rows["data/lost"],
        traj_t_ns=rows.get("traj/t_ns", np.zeros(0, np.int64)),
        traj_q_rad=rows["traj/q_rad"].reshape(-1, nj) if has_traj else None,
        traj_q_cmd_rad=rows["traj/q_cmd_rad"].reshape(-1, nj) if has_traj else None,
        traj_gripper_cmd=rows.get("traj/gripper_cmd", np.zeros(0, np.float32)),
        traj_lost=rows.get("traj/lost", np.zeros(0, bool)),
        raw_bytes=rows.get("raw/bytes", np.zeros(0, np.uint8)),
        raw_ends=rows["raw/packet_ends"] - info.spans.raw_bytes[0] if "raw/packet_ends" in rows
        else np.zeros(0, np.int64),
        raw_t_recv_ns=rows.get("raw/t_recv_ns", np.zeros(0, np.int64)),
        operator=info.operator, source=info.source, success=info.success, label=info.label, seed=info.seed,
        demo_rate_hz=info.demo_rate_hz, created_unix_s=float(rec.get("created_unix_s") or 0.0), id=info.id,
        status=info.status,
    )


def flush_rows(path: Path, arrays: dict[str, AsyncArray], writes: list[tuple[str, int, np.ndarray]]) -> None:
    """Flush the chunk files a save wrote: one syncfs where Linux has it, else fsync each file."""
    if fsio.sync_filesystem(path):
        return
    for key, start, rows in writes:
        for _row, _name, file in chunk_files(arrays[key], start, start + len(rows)):
            with contextlib.suppress(FileNotFoundError):
                fsio.fsync_path(file)
        fsio.fsync_path(path / key)


def remove_temp_files(path: Path) -> int:
    """Delete the temporary files (ours and zarr's ``.partial``) an interrupted write left; returns how many."""
    count = 0
    dirs = [path] + [path / g for g in GROUPS]
    dirs += [path / k for k, _s in MIRRORS] + [path / s.key for s in ARRAYS]
    dirs.append(path / "meta" / "episode_ends" / ".vrimit-shapes")
    with contextlib.suppress(OSError):
        dirs += [d for d in (path / "data").iterdir() if d.is_dir()]  # other tools' arrays too
    for d in dict.fromkeys(dirs):
        try:
            entries = list(os.scandir(d))
        except (FileNotFoundError, NotADirectoryError):
            continue
        for entry in entries:
            if entry.name.endswith((fsio.TMP_SUFFIX, ".partial")) and not entry.is_dir(follow_symlinks=False):
                with contextlib.suppress(FileNotFoundError):
                    os.unlink(entry.path)
                    count += 1
    return count
