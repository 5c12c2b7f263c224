"""The demo store: episodes in a zarr format 2 directory, Diffusion Policy ReplayBuffer layout.

Crash safety rests on one rule: the commit record (``meta/.zattrs``, replaced atomically) is
the only truth. A save appends rows beyond the committed ends, marks them complete
(``data/.zattrs``), then publishes a new commit; rows past the committed ends are an unfinished
save, which the next writer recovers or truncates. Compact and export build a complete new store
beside the old one and swap it in with one atomic rename. One writer holds a ``flock`` on the
store directory; readers take no lock and check the generation so a swap never mixes two stores.
Listing reads two small JSON files and no zarr at all (zarr is imported only to touch arrays).
"""

from __future__ import annotations

import asyncio
import contextlib
import functools
import json
import os
import shutil
import time
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from types import TracebackType
from typing import TYPE_CHECKING, Any, Literal

import numpy as np

from vrimit_tui.errors import ConfigError, StoreError
from vrimit_tui.store import fsio
from vrimit_tui.store.episode import SOURCES, STATUSES, Episode, EpisodeInfo, Quality, Spans, check_text, normalized
from vrimit_tui.store.errors import (
    ForeignDirectoryError,
    SchemaMismatchError,
    StoreCorruptError,
    UnfinishedSaveError,
    UnknownEpisodeError,
)
from vrimit_tui.store.layout import (
    ARRAYS,
    COMMIT_KEY,
    FORMAT_NAME,
    FORMAT_VERSION,
    GROUPS,
    MARKER_KEY,
    MIRRORS,
    PENDING_KEY,
    SPACES,
    WRITER_KEY,
    ArraySpec,
    Space,
)
from vrimit_tui.store.quality import QualityConfig, compute_quality

if TYPE_CHECKING:
    from zarr import AsyncArray

Unfinished = Literal["keep", "recover", "discard"]
SuccessFilter = Literal["yes", "no", "unknown"]
Ends = tuple[int, int, int, int]
"""Exclusive row ends in the four spaces (data, traj, raw_packets, raw_bytes)."""
_ZERO: Ends = (0, 0, 0, 0)
_SPACE_INDEX: dict[str, int] = {s: i for i, s in enumerate(SPACES)}
_COMPACT_TAG = "vrimit-compact"
_COMPACT_OLD_TAG = "vrimit-compact-old"
_NEW_TAG = "vrimit-new"


@dataclass(frozen=True, slots=True)
class StoreOptions:
    """How a store is written. Chunk sizes apply when arrays are created (they live in ``.zarray``)."""

    durable: bool = True
    """fsync rows, commit and directories before a save returns (survives power loss, not only a kill)."""
    data_chunk_rows: int = 1024
    """Rows per chunk of ``data/*`` (~13 demos of 78 pairs)."""
    traj_chunk_rows: int = 16384
    """Rows per chunk of ``traj/*`` (16 s of control ticks at 1 kHz)."""
    raw_chunk_packets: int = 16384
    """Datagrams per chunk of ``raw/packet_ends`` and ``raw/t_recv_ns``."""
    raw_chunk_bytes: int = 1 << 18
    """Bytes per chunk of ``raw/bytes`` (256 KiB: a save re-encodes at most one partial chunk)."""
    ends_chunk: int = 4096
    """Episodes per chunk of the ``episode_ends`` arrays."""
    copy_batch_bytes: int = 32 << 20
    """Most bytes compact/export hold in memory at once, so memory stays flat on big stores."""
    quality: QualityConfig = field(default_factory=QualityConfig)

    def __post_init__(self) -> None:
        for name in ("data_chunk_rows", "traj_chunk_rows", "raw_chunk_packets", "raw_chunk_bytes", "ends_chunk"):
            value = getattr(self, name)
            if not isinstance(value, int) or not 16 <= value <= 1 << 26:
                raise ConfigError(f"store {name} must be an integer in [16, 2^26], got {value!r}")
        if not isinstance(self.copy_batch_bytes, int) or self.copy_batch_bytes < 1 << 16:
            raise ConfigError(f"store copy_batch_bytes must be an integer >= 65536, got {self.copy_batch_bytes!r}")

    def chunk_rows(self, space: Space) -> int:
        return {"data": self.data_chunk_rows, "traj": self.traj_chunk_rows,
                "raw_packets": self.raw_chunk_packets, "raw_bytes": self.raw_chunk_bytes}[space]


@dataclass(frozen=True, slots=True)
class Schema:
    """The state and action fields every episode of a store shares."""

    state_names: tuple[str, ...]
    action_names: tuple[str, ...]

    @property
    def n_joints(self) -> int:
        return len(self.action_names) - 1

    def to_json(self) -> dict[str, Any]:
        return {"state_names": list(self.state_names), "action_names": list(self.action_names)}


@dataclass(frozen=True, slots=True)
class UnfinishedSave:
    """A save whose rows were all written before its writer died, but which was never committed."""

    id: str
    task: str
    n_pairs: int
    created: str

    def describe(self) -> str:
        return f"episode {self.id} (task {self.task}, {self.n_pairs} pairs, recorded {self.created})"


@dataclass(frozen=True, slots=True)
class CompactReport:
    """What ``compact`` did."""

    dropped_ids: tuple[str, ...]
    kept: int
    generation: int
    bytes_before: int
    bytes_after: int
    atomic_swap: bool
    """True when the new copy was swapped in by one renameat2(RENAME_EXCHANGE)."""

    def to_json(self) -> dict[str, Any]:
        return {"dropped": len(self.dropped_ids), "dropped_ids": list(self.dropped_ids), "kept": self.kept,
                "generation": self.generation, "bytes_before": self.bytes_before, "bytes_after": self.bytes_after,
                "atomic_swap": self.atomic_swap}


# -- helpers ---------------------------------------------------------------------------------------
def _dumps(obj: Any) -> str:
    return json.dumps(obj, separators=(",", ":"), allow_nan=False)


def _sibling(path: Path, tag: str) -> Path:
    return path.parent / f".{path.name}.{tag}"


def _iso(unix_s: float) -> str:
    ms = round((unix_s % 1.0) * 1000) % 1000
    return time.strftime("%Y-%m-%dT%H:%M:%S", time.gmtime(unix_s)) + f".{ms:03d}Z"


def _zsync(coro: Any) -> Any:
    """Run a zarr coroutine on zarr's own event loop (what zarr's synchronous API does)."""
    from zarr.core.sync import sync

    return sync(coro)


def _cols(spec: ArraySpec, schema: Schema) -> int | None:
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


def _marker(generation: int, created: str) -> dict[str, Any]:
    return {"format": FORMAT_NAME, "version": FORMAT_VERSION, "generation": generation, "created": created}


def _read_marker(path: Path) -> dict[str, Any]:
    """The store marker at ``path``, or ForeignDirectoryError / StoreError saying what is there."""
    attrs = fsio.read_json(path / ".zattrs")
    marker = attrs.get(MARKER_KEY) if isinstance(attrs, dict) else None
    if not isinstance(marker, dict) or marker.get("format") != FORMAT_NAME:
        if (path / ".zgroup").exists() or (path / "zarr.json").exists():
            raise ForeignDirectoryError(f"{path} is a zarr store but not a vrimit demo store; refusing to touch it")
        raise ForeignDirectoryError(
            f"{path} is not a vrimit demo store (no {FORMAT_NAME} marker); refusing to touch it")
    version = marker.get("version")
    if not isinstance(version, int) or version > FORMAT_VERSION:
        raise StoreError(f"{path} was written by a newer vrimit (store format {version}); this one reads "
                         f"format {FORMAT_VERSION}: upgrade vrimit")
    if not isinstance(marker.get("generation"), int):
        raise StoreCorruptError(f"{path}/.zattrs has no valid generation; the store is damaged")
    return marker


def _is_complete_copy(path: Path) -> bool:
    """True for a store directory whose commit is final (a compact/export copy that was finished)."""
    try:
        _read_marker(path)
        meta = fsio.read_json(path / "meta" / ".zattrs")
    except StoreError:
        return False
    commit = meta.get(COMMIT_KEY) if isinstance(meta, dict) else None
    return isinstance(commit, dict) and commit.get("building") is False


def _remove_tree(path: Path) -> None:
    shutil.rmtree(path, ignore_errors=True)


def _dir_bytes(path: Path) -> int:
    total = 0
    for root, _dirs, files in os.walk(path):
        for name in files:
            with contextlib.suppress(OSError):
                total += os.stat(os.path.join(root, name)).st_size
    return total


def _finish_interrupted_swap(path: Path) -> str | None:
    """Put a store back at ``path`` after a kill between the two renames of a non-atomic swap."""
    new, old = _sibling(path, _COMPACT_TAG), _sibling(path, _COMPACT_OLD_TAG)
    if not old.is_dir():
        return None
    lock = fsio.DirLock.try_acquire(old)
    if lock is None:
        raise fsio.locked_error(path, _holder(old))
    try:
        if _is_complete_copy(new):
            os.rename(new, path)
            message = f"{path}: finished a compaction that was interrupted while swapping the new copy in"
        else:
            os.rename(old, path)
            message = f"{path}: undid a compaction that was interrupted while swapping; the store is as before"
        fsio.fsync_path(path.parent)
    finally:
        lock.release()
    return message


def _holder(path: Path) -> fsio.Holder | None:
    try:
        attrs = fsio.read_json(path / ".zattrs")
    except StoreError:
        return None
    return fsio.Holder.from_json(attrs.get(WRITER_KEY)) if isinstance(attrs, dict) else None


def _init_layout(path: Path, *, generation: int, commit: dict[str, Any], created: str, durable: bool,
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
    root_attrs = {MARKER_KEY: _marker(generation, created), WRITER_KEY: fsio.Holder.me().to_json()}
    fsio.write_json(path / ".zattrs", root_attrs, durable=False)
    if durable:
        _fsync_tree(path)


def _fsync_tree(path: Path) -> None:
    for root, _dirs, files in os.walk(path):
        for name in files:
            fsio.fsync_path(Path(root) / name)
        fsio.fsync_path(Path(root))


def _create_episode_arrays(path: Path, schema: Schema, options: StoreOptions) -> None:
    import zarr
    from zarr.storage import LocalStore

    zstore = LocalStore(path)
    names = {"state": list(schema.state_names), "action": list(schema.action_names)}
    for spec in ARRAYS:
        cols = _cols(spec, schema)
        rows = options.chunk_rows(spec.space)
        attributes = {"names": names[spec.cols]} if spec.cols in names else {}
        zarr.create_array(
            zstore, name=spec.key, shape=(0,) if cols is None else (0, cols),
            chunks=(rows,) if cols is None else (rows, cols), dtype=spec.dtype, compressors=_compressor(),
            zarr_format=2, attributes=attributes, overwrite=True,
        )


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


async def _open_arrays(path: Path, keys: Sequence[str], read_only: bool) -> dict[str, AsyncArray]:
    from zarr.api.asynchronous import open_array

    zstore = _array_store_class()(path, read_only=read_only)
    mode = "r" if read_only else "r+"
    # Writing every chunk, even an all-zero one, spares zarr a full compare per chunk, and keeps
    # "a chunk file exists for every written row range" true (what the fsync after a save relies on).
    arrays = await asyncio.gather(*(open_array(store=zstore, path=k, zarr_format=2, mode=mode) for k in keys))
    return {k: a.with_config({"write_empty_chunks": True}) for k, a in zip(keys, arrays, strict=True)}


async def _append_rows(arrays: dict[str, AsyncArray], writes: Sequence[tuple[str, int, np.ndarray]]) -> None:
    """Grow each array and write its new rows; the arrays proceed concurrently."""

    async def one(key: str, start: int, rows: np.ndarray) -> None:
        arr = arrays[key]
        if arr.shape[0] != start + len(rows):
            await arr.resize((start + len(rows), *arr.shape[1:]), delete_outside_chunks=arr.shape[0] > start)
        await arr.setitem(slice(start, start + len(rows)), rows)

    await asyncio.gather(*(one(*w) for w in writes))


async def _read_rows(arrays: dict[str, AsyncArray], reads: Sequence[tuple[str, int, int]]) -> list[np.ndarray]:
    return list(await asyncio.gather(*(arrays[k].getitem(slice(a, b)) for k, a, b in reads)))


async def _resize(arrays: dict[str, AsyncArray], rows: dict[str, int]) -> None:
    await asyncio.gather(*(arrays[k].resize((n, *arrays[k].shape[1:])) for k, n in rows.items()))


def _parse_commit(meta: Any, path: Path) -> dict[str, Any]:
    commit = meta.get(COMMIT_KEY) if isinstance(meta, dict) else None
    if not isinstance(commit, dict):
        raise StoreCorruptError(f"{path}/meta/.zattrs holds no commit record; the store is damaged")
    try:
        ok = (isinstance(commit["generation"], int) and isinstance(commit["seq"], int)
              and isinstance(commit["next_serial"], int) and isinstance(commit["episodes"], list))
    except KeyError:
        ok = False
    if not ok:
        raise StoreCorruptError(f"{path}/meta/.zattrs has a malformed commit record; the store is damaged")
    return commit


def _info_from_record(rec: dict[str, Any], index: int, prev: Ends, path: Path) -> EpisodeInfo:
    try:
        ends = tuple(int(e) for e in rec["ends"])
        if len(ends) != 4 or any(e < p for e, p in zip(ends, prev, strict=True)):
            raise ValueError("ends go backwards")
        return EpisodeInfo(
            id=str(rec["id"]), index=index, task=str(rec["task"]), operator=str(rec["operator"]),
            label=str(rec["label"]), status=rec["status"], success=rec["success"], source=rec["source"],
            created=str(rec["created"]), duration_s=float(rec["duration_s"]), n_pairs=ends[0] - prev[0],
            n_ticks=ends[1] - prev[1], n_packets=ends[2] - prev[2], n_raw_bytes=ends[3] - prev[3],
            demo_rate_hz=float(rec["demo_rate_hz"]), seed=rec["seed"], quality=Quality.from_json(rec["quality"]),
            spans=Spans(*((p, e) for p, e in zip(prev, ends, strict=True))),
        )
    except (KeyError, TypeError, ValueError) as exc:
        raise StoreCorruptError(f"{path}: episode record {index} is malformed ({exc}); the store is damaged") from None


def _matches(info: EpisodeInfo, *, task: str | None, status: str | None, label: str | None,
             success: SuccessFilter | None, source: str | None) -> bool:
    if task is not None and info.task != task:
        return False
    if status is not None and info.status != status:
        return False
    if label is not None and info.label != label:
        return False
    if source is not None and info.source != source:
        return False
    if success is not None:
        want = {"yes": True, "no": False, "unknown": None}[success]
        if info.success is not want:
            return False
    return True


def _check_filters(status: str | None, success: str | None, source: str | None) -> None:
    if status is not None and status not in STATUSES:
        raise ConfigError(f"status filter must be one of {', '.join(STATUSES)}, got {status!r}")
    if success is not None and success not in ("yes", "no", "unknown"):
        raise ConfigError(f"success filter must be yes, no or unknown, got {success!r}")
    if source is not None and source not in SOURCES:
        raise ConfigError(f"source filter must be one of {', '.join(SOURCES)}, got {source!r}")


class DemoStore:
    """A demo store directory. ``open``/``create`` it; use as a context manager so the lock is released.

    Readers (``writable=False``) take no lock and always see committed episodes only. A writer
    holds the store's single writer lock until ``close``.
    """

    def __init__(self, path: Path, *, writable: bool, options: StoreOptions, lock: fsio.DirLock | None) -> None:
        self.path = path
        self.writable = writable
        self.options = options
        self._lock = lock
        self.notices: list[str] = []
        """Things an operator should know about this store (recoveries, removed partial saves)."""
        self.unfinished: UnfinishedSave | None = None
        """A complete but uncommitted save, waiting for ``recover_unfinished``/``discard_unfinished``."""
        self._pending: dict[str, Any] | None = None
        self._commit: dict[str, Any] = {}
        self._commit_stat: tuple[int, int, int] | None = None
        self._infos: list[EpisodeInfo] = []
        self._by_id: dict[str, int] = {}
        self._arrays: dict[str, AsyncArray] | None = None
        self._arrays_key: tuple[int, int] | None = None
        self._encoded: list[str] | None = None
        self._holder: fsio.Holder | None = None

    # -- opening -------------------------------------------------------------------------------
    @classmethod
    def create(cls, path: str | os.PathLike[str], *, options: StoreOptions | None = None) -> DemoStore:
        """Create an empty store at ``path`` (absent or an empty directory) and open it for writing."""
        path = Path(path)
        opts = options or StoreOptions()
        if (path.exists() or path.is_symlink()) and (not path.is_dir() or any(path.iterdir())):
            try:
                _read_marker(path)
            except StoreError:
                raise ForeignDirectoryError(
                    f"{path} exists and is not an empty directory; refusing to overwrite it") from None
            raise StoreError(f"{path} is already a demo store: open it instead of creating it")
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise StoreError(f"cannot create a demo store at {path}: {exc}") from None
        tmp = _sibling(path, f"{_NEW_TAG}-{os.getpid()}")
        _remove_tree(tmp)
        commit = {"generation": 0, "seq": 0, "next_serial": 1, "building": False, "schema": None, "episodes": []}
        try:
            _init_layout(tmp, generation=0, commit=commit, created=_iso(time.time()), durable=opts.durable,
                         options=opts)
            # Built aside and renamed in: a killed create never leaves a half store at ``path``.
            os.rename(tmp, path)
        except OSError as exc:
            _remove_tree(tmp)
            raise StoreError(f"cannot create a demo store at {path}: {exc}") from None
        if opts.durable:
            fsio.fsync_path(path.parent)
        return cls.open(path, writable=True, options=opts)

    @classmethod
    def open(
        cls, path: str | os.PathLike[str], *, writable: bool = False, create: bool = False,
        unfinished: Unfinished = "keep", options: StoreOptions | None = None,
    ) -> DemoStore:
        """Open the store at ``path``. ``create`` (writers only) makes it when absent.

        ``unfinished`` says what a writer does with a complete save a crashed writer left
        uncommitted: keep it waiting (``unfinished`` is set; saving is refused until resolved),
        ``recover`` it, or ``discard`` it. Incomplete leftovers are always removed, with a notice.
        """
        if unfinished not in ("keep", "recover", "discard"):
            raise ConfigError(f"unfinished must be keep, recover or discard, got {unfinished!r}")
        if create and not writable:
            raise ConfigError("create=True needs writable=True")
        path = Path(path)
        opts = options or StoreOptions()
        notices: list[str] = []
        if not path.exists():
            message = _finish_interrupted_swap(path) if writable else None
            if message is not None:
                notices.append(message)
            elif _sibling(path, _COMPACT_OLD_TAG).is_dir():
                raise StoreError(f"{path} is mid-compaction (or a compaction was interrupted); open it for "
                                 "writing (e.g. `vrimit demos recover`) to finish it")
            elif create:
                return cls.create(path, options=opts)
            else:
                raise StoreError(f"no demo store at {path} (it does not exist)")
        if not path.is_dir():
            raise ForeignDirectoryError(f"{path} is a file, not a demo store; refusing to touch it")
        if create and not any(path.iterdir()):
            return cls.create(path, options=opts)
        _read_marker(path)
        lock = None
        if writable:
            lock = fsio.DirLock.try_acquire(path)
            if lock is None:
                raise fsio.locked_error(path, _holder(path))
        store = cls(path, writable=writable, options=opts, lock=lock)
        store.notices.extend(notices)
        try:
            store._load()
            if writable:
                store._repair(unfinished)
                store._take_over()
            else:
                store._inspect_pending()
        except BaseException:
            store.close()
            raise
        return store

    def close(self) -> None:
        """Release the writer lock (readers hold nothing). Idempotent."""
        if self._lock is not None:
            self._lock.release()
            self._lock = None
        self._arrays = None

    def __enter__(self) -> DemoStore:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.close()

    def __repr__(self) -> str:
        mode = "writer" if self.writable else "reader"
        return f"DemoStore({str(self.path)!r}, {mode}, {len(self._infos)} episodes)"

    # -- the commit record ---------------------------------------------------------------------
    def _load(self) -> None:
        """Read the commit; a marker/commit generation mismatch means a swap raced us: read again."""
        for _ in range(5):
            marker = _read_marker(self.path)
            meta_path = self.path / "meta" / ".zattrs"
            try:
                st = os.stat(meta_path)
            except FileNotFoundError:
                raise StoreCorruptError(f"{self.path} has no commit record (meta/.zattrs); the store is damaged") \
                    from None
            commit = _parse_commit(fsio.read_json(meta_path), self.path)
            if commit["generation"] == marker["generation"]:
                break
            time.sleep(0.01)
        else:
            raise StoreCorruptError(f"{self.path}: marker and commit disagree on the generation; the store is damaged")
        if commit.get("building") is not False:
            raise StoreError(f"{self.path} is an unfinished copy left by compact or export, not a store")
        self._encoded = None
        self._set_commit(commit, (st.st_ino, st.st_mtime_ns, st.st_size))

    def _set_commit(self, commit: dict[str, Any], stat: tuple[int, int, int] | None,
                    changed: int | None = None) -> None:
        """Adopt ``commit``. ``changed``: the one record that differs from the current commit (an
        append or a metadata update), so a save does not re-parse a thousand records."""
        records = commit["episodes"]
        if changed is None:
            infos: list[EpisodeInfo] = []
            prev = _ZERO
            for i, rec in enumerate(records):
                info = _info_from_record(rec, i, prev, self.path)
                infos.append(info)
                s = info.spans
                prev = (s.data[1], s.traj[1], s.raw_packets[1], s.raw_bytes[1])
            by_id = {info.id: i for i, info in enumerate(infos)}
        else:
            infos, by_id = self._infos[: len(records)], dict(self._by_id)
            prev = _ZERO
            if changed > 0:
                s = infos[changed - 1].spans
                prev = (s.data[1], s.traj[1], s.raw_packets[1], s.raw_bytes[1])
            info = _info_from_record(records[changed], changed, prev, self.path)
            if changed == len(infos):
                infos.append(info)
            else:
                infos[changed] = info
            by_id[info.id] = changed
        if len(by_id) != len(infos):
            raise StoreCorruptError(f"{self.path}: two episodes share an id; the store is damaged")
        self._commit, self._commit_stat, self._infos, self._by_id = commit, stat, infos, by_id

    def refresh(self) -> None:
        """Re-read the commit if another process changed it (readers; cheap when nothing changed)."""
        if self.writable:
            return
        try:
            st = os.stat(self.path / "meta" / ".zattrs")
        except FileNotFoundError:
            st = None
        if st is None or (st.st_ino, st.st_mtime_ns, st.st_size) != self._commit_stat:
            self._load()

    def _ends(self) -> Ends:
        if not self._infos:
            return _ZERO
        s = self._infos[-1].spans
        return (s.data[1], s.traj[1], s.raw_packets[1], s.raw_bytes[1])

    @property
    def generation(self) -> int:
        """Bumped by every compact: the store's arrays were rewritten."""
        return int(self._commit["generation"])

    @property
    def schema(self) -> Schema | None:
        s = self._commit.get("schema")
        if not s:
            return None
        return Schema(tuple(s["state_names"]), tuple(s["action_names"]))

    def __len__(self) -> int:
        self.refresh()
        return len(self._infos)

    def _write_commit(self, commit: dict[str, Any], changed: int | None = None) -> None:
        """Publish ``commit``: the one atomic step that makes a save or a metadata change happen.

        Each record's JSON is kept encoded, so a save encodes one record, not a thousand.
        """
        records = commit["episodes"]
        if self._encoded is None or changed is None or len(self._encoded) < min(changed, len(records)):
            self._encoded = [_dumps(r) for r in records]
        elif changed == len(self._encoded):
            self._encoded.append(_dumps(records[changed]))
        else:
            self._encoded[changed] = _dumps(records[changed])
        del self._encoded[len(records):]
        head = _dumps({k: v for k, v in commit.items() if k != "episodes"})
        text = f'{{"{COMMIT_KEY}":{head[:-1]},"episodes":[{",".join(self._encoded)}]}}}}'
        fsio.atomic_write_bytes(self.path / "meta" / ".zattrs", text.encode(), durable=self.options.durable)
        self._set_commit(commit, None, changed)

    def _next_commit(self, episodes: list[dict[str, Any]], **changes: Any) -> dict[str, Any]:
        commit = dict(self._commit)
        commit.update(changes)
        commit["episodes"] = episodes
        commit["seq"] = int(self._commit["seq"]) + 1
        return commit

    # -- writer bookkeeping --------------------------------------------------------------------
    def _take_over(self) -> None:
        """Name this process as the writer, for the message another writer gets."""
        attrs = fsio.read_json(self.path / ".zattrs")
        self._holder = fsio.Holder.me()
        attrs[WRITER_KEY] = self._holder.to_json()
        fsio.write_json(self.path / ".zattrs", attrs, durable=False)

    def writer(self) -> fsio.Holder | None:
        """The process holding the writer lock right now, or None."""
        if self._lock is not None:
            return self._holder
        return _holder(self.path) if fsio.is_locked(self.path) else None

    def _need_writer(self) -> None:
        if not self.writable or self._lock is None:
            raise StoreError(f"demo store {self.path} is open read-only (or closed); open it with writable=True")

    def _need_resolved(self) -> None:
        if self.unfinished is not None:
            raise UnfinishedSaveError(
                f"{self.path}: an interrupted save of {self.unfinished.describe()} is complete but not committed: "
                "recover it (`vrimit demos recover`) or discard it (`vrimit demos recover --discard`) first"
            )

    def _zarrays(self) -> dict[str, AsyncArray]:
        key = (self.generation, int(self._commit["seq"]))
        if self._arrays is None or (not self.writable and self._arrays_key != key):
            keys = [k for k, _s in MIRRORS]
            keys += [spec.key for spec in ARRAYS if (self.path / spec.key / ".zarray").exists()]
            self._arrays = _zsync(_open_arrays(self.path, keys, read_only=not self.writable))
            self._arrays_key = key
        return self._arrays

    def _inspect_pending(self) -> None:
        """Find a save whose rows are complete but which was never committed (``unfinished``)."""
        attrs = fsio.read_json(self.path / "data" / ".zattrs")
        pending = attrs.get(PENDING_KEY) if isinstance(attrs, dict) else None
        try:
            rec = pending["record"]  # type: ignore[index]
            ends = [int(e) for e in rec["ends"]]
            starts = tuple(int(e) for e in pending["starts"])  # type: ignore[index]
            episode_id = str(rec["id"])
        except (KeyError, TypeError, ValueError):
            # No marker, or one too damaged to recover from: its rows are truncated like any tail.
            self._pending = {} if pending is not None else None
            return
        self._pending = pending
        if episode_id in self._by_id or starts != self._ends() or len(ends) != 4:
            return
        if not self.writable and fsio.is_locked(self.path):
            return  # a live writer is between its rows and its commit: not a crash
        self.unfinished = UnfinishedSave(episode_id, str(rec.get("task")), ends[0] - starts[0], str(rec.get("created")))
        if not self.writable:
            self.notices.append(f"{self.path}: an interrupted save of {self.unfinished.describe()} waits to be "
                                "recovered or discarded by a writer")

    def _repair(self, unfinished: Unfinished) -> None:
        """Make the directory match the commit after whatever a killed writer left behind.

        The integrity check comes first and only reads, so a damaged store is left as it is.
        """
        self._inspect_pending()
        committed = self._ends()
        if self._infos:
            rows = {k: a.shape[0] for k, a in self._zarrays().items()}
            for spec in ARRAYS:
                need = committed[_SPACE_INDEX[spec.space]]
                if rows.get(spec.key, 0) < need:
                    raise StoreCorruptError(
                        f"{self.path}: {spec.key} holds {rows.get(spec.key, 0)} rows but the saved episodes need "
                        f"{need}; data was removed outside vrimit. The store was not modified"
                    )
        for tag in (_COMPACT_TAG, _COMPACT_OLD_TAG):
            leftover = _sibling(self.path, tag)
            if leftover.is_dir():
                _remove_tree(leftover)
                self.notices.append(f"{self.path}: removed {leftover.name} left by an interrupted compaction "
                                    "(the store itself was complete)")
        temp = self._remove_temp_files()
        if temp:
            self.notices.append(f"{self.path}: removed {temp} temporary file(s) of an interrupted write")
        if not self._infos and self.unfinished is None:
            # No episode yet: any arrays are leftovers of a killed first save; the next save makes them.
            for spec in ARRAYS:
                if (self.path / spec.key).exists():
                    _remove_tree(self.path / spec.key)
        self._arrays = None
        arrays = self._zarrays()
        rows = {k: a.shape[0] for k, a in arrays.items()}
        if self.unfinished is not None:
            target = tuple(int(e) for e in self._pending["record"]["ends"])  # type: ignore[index]
            complete = all(rows.get(s.key, 0) == target[_SPACE_INDEX[s.space]] for s in ARRAYS)
            if not complete:
                self.unfinished = None
            elif unfinished == "recover":
                self.recover_unfinished()
                return
            elif unfinished == "discard":
                self.discard_unfinished()
                return
            else:
                self.notices.append(f"{self.path}: an interrupted save of {self.unfinished.describe()} is complete; "
                                    "recover it or discard it")
                return
        tail = {s.key: committed[_SPACE_INDEX[s.space]] for s in ARRAYS
                if rows.get(s.key, 0) > committed[_SPACE_INDEX[s.space]]}
        if tail:
            pairs = rows.get("data/state", 0) - committed[0]
            _zsync(_resize(arrays, tail))
            self.notices.append(f"{self.path}: removed an incomplete save ({pairs} pairs) left by an interrupted "
                                "writer; every saved episode is intact")
        self._sync_mirrors(check=True)

    def _remove_temp_files(self) -> int:
        count = 0
        dirs = [self.path] + [self.path / g for g in GROUPS]
        dirs += [self.path / k for k, _s in MIRRORS] + [self.path / s.key for s in ARRAYS]
        for d in dirs:
            try:
                entries = list(os.scandir(d))
            except (FileNotFoundError, NotADirectoryError):
                continue
            for entry in entries:
                if entry.name.endswith((fsio.TMP_SUFFIX, ".partial")) and entry.is_file():
                    with contextlib.suppress(FileNotFoundError):
                        os.unlink(entry.path)
                        count += 1
        return count

    def _sync_mirrors(self, *, check: bool = False) -> None:
        """Rewrite the ``episode_ends`` arrays from the commit and drop the pending marker."""
        arrays = self._zarrays()
        ends = np.array([[s.data[1], s.traj[1], s.raw_packets[1]] for s in (i.spans for i in self._infos)],
                        dtype=np.int64).reshape(-1, 3)
        if check:
            current = _zsync(_read_rows(arrays, [(k, 0, arrays[k].shape[0]) for k, _s in MIRRORS]))
            if all(np.array_equal(c, ends[:, i]) for i, c in enumerate(current)):
                self._clear_pending()
                return
            self.notices.append(f"{self.path}: rebuilt the episode_ends arrays from the commit record (a writer "
                                "was interrupted after committing)")
        if len(ends):
            _zsync(_append_rows(arrays, [(k, 0, ends[:, i].copy()) for i, (k, _s) in enumerate(MIRRORS)]))
        else:
            _zsync(_resize(arrays, {k: 0 for k, _s in MIRRORS}))
        self._clear_pending()

    def _clear_pending(self) -> None:
        if self._pending is not None:
            fsio.write_json(self.path / "data" / ".zattrs", {}, durable=False)
            self._pending = None

    def _write_pending(self, record: dict[str, Any], starts: Ends) -> None:
        # Not fsynced on its own: the flush of the rows that follows covers it, and a pending marker
        # lost to a power cut only turns a recoverable save into a truncated one (never committed).
        pending = {"record": record, "starts": list(starts)}
        fsio.write_json(self.path / "data" / ".zattrs", {PENDING_KEY: pending}, durable=False)
        self._pending = pending

    def recover_unfinished(self) -> str:
        """Commit the complete save a crashed writer left; returns its episode id."""
        self._need_writer()
        if self.unfinished is None or self._pending is None:
            raise StoreError(f"{self.path} has no unfinished save to recover")
        record = dict(self._pending["record"])
        episodes = [*self._commit["episodes"], record]
        serial = max(int(self._commit["next_serial"]), int(str(record["id"]).rsplit("-", 1)[-1]) + 1)
        self._write_commit(self._next_commit(episodes, next_serial=serial))
        self.notices.append(f"{self.path}: recovered {self.unfinished.describe()} from an interrupted save")
        self.unfinished = None
        self._sync_mirrors()
        return str(record["id"])

    def discard_unfinished(self) -> None:
        """Drop the rows of an unfinished save and its marker."""
        self._need_writer()
        if self.unfinished is None:
            raise StoreError(f"{self.path} has no unfinished save to discard")
        description = self.unfinished.describe()
        self.unfinished = None
        self._truncate_to_commit()
        self.notices.append(f"{self.path}: discarded the unfinished save of {description}")

    def _truncate_to_commit(self) -> None:
        arrays = self._zarrays()
        committed = self._ends()
        tail = {s.key: committed[_SPACE_INDEX[s.space]] for s in ARRAYS
                if s.key in arrays and arrays[s.key].shape[0] > committed[_SPACE_INDEX[s.space]]}
        if tail:
            _zsync(_resize(arrays, tail))
        self._sync_mirrors()

    # -- saving --------------------------------------------------------------------------------
    def append_episode(self, episode: Episode) -> str:
        """Save one episode; returns its new id. Returns only once the episode is committed (and
        fsynced when ``durable``). A bad episode raises EpisodeError and leaves the store unchanged."""
        self._need_writer()
        self._need_resolved()
        ep = normalized(episode)
        schema = Schema(ep.state_names, ep.action_names)
        current = self.schema
        if current != schema and self._infos:
            raise SchemaMismatchError(
                f"{self.path} holds episodes with state {list(current.state_names)} and action "
                f"{list(current.action_names)}; this {ep.task!r} episode has state {list(schema.state_names)} and "
                f"action {list(schema.action_names)}. Save it into another store"
            )
        if current != schema or not (self.path / ARRAYS[0].key / ".zarray").exists():
            # The first episode of a (possibly emptied) store fixes the array widths.
            _create_episode_arrays(self.path, schema, self.options)
            self._arrays = None
            if current != schema:
                self._write_commit(self._next_commit(list(self._commit["episodes"]), schema=schema.to_json()))
        quality = compute_quality(ep, self.options.quality)
        starts = self._ends()
        serial = int(self._commit["next_serial"])
        episode_id = f"ep-{serial:05d}"
        created = ep.created_unix_s or time.time()  # 0 = not set: the episode is from now
        blocks = _episode_blocks(ep, starts)
        ends: Ends = (starts[0] + ep.n_pairs, starts[1] + ep.n_ticks, starts[2] + ep.n_packets,
                      starts[3] + int(ep.raw_bytes.shape[0]))
        record = {
            "id": episode_id, "task": ep.task, "operator": ep.operator, "label": ep.label, "status": ep.status,
            "success": ep.success, "source": ep.source, "created": _iso(created), "created_unix_s": created,
            "duration_s": ep.duration_s(), "demo_rate_hz": ep.demo_rate_hz,
            "seed": ep.seed, "quality": quality.to_json(), "ends": list(ends),
        }
        try:
            writes = self._write_rows(starts, blocks)
            self._write_pending(record, starts)
            if self.options.durable:
                # Rows (and the pending marker) reach the disk before the commit that points at them.
                self._flush_rows(writes)
        except OSError as exc:
            with contextlib.suppress(Exception):
                self._truncate_to_commit()
            raise StoreError(f"saving to {self.path} failed ({exc}); the store keeps its previous episodes") from None
        episodes = [*self._commit["episodes"], record]
        self._write_commit(self._next_commit(episodes, next_serial=serial + 1), changed=len(episodes) - 1)
        self._sync_mirrors()
        return episode_id

    def _write_rows(self, starts: Ends, blocks: dict[str, np.ndarray]) -> list[tuple[str, int, np.ndarray]]:
        arrays = self._zarrays()
        writes = []
        for spec in ARRAYS:
            rows = blocks[spec.key]
            if len(rows):
                writes.append((spec.key, starts[_SPACE_INDEX[spec.space]], rows))
        _zsync(_append_rows(arrays, writes))
        return writes

    def _flush_rows(self, writes: list[tuple[str, int, np.ndarray]]) -> None:
        """Flush the files a save wrote: one syncfs where Linux has it, else fsync each file."""
        if fsio.sync_filesystem(self.path):
            return
        for key, start, rows in writes:
            self._fsync_rows(key, start, start + len(rows))

    def _fsync_rows(self, key: str, start: int, end: int) -> None:
        spec = next(s for s in ARRAYS if s.key == key)
        c = self.options.chunk_rows(spec.space)
        suffix = "" if spec.cols is None else ".0"
        folder = self.path / key
        for i in range(start // c, (end - 1) // c + 1):
            # zarr skips chunks that are all fill value, so a chunk file may rightly be absent.
            with contextlib.suppress(FileNotFoundError):
                fsio.fsync_path(folder / f"{i}{suffix}")
        fsio.fsync_path(folder / ".zarray")
        fsio.fsync_path(folder)

    # -- metadata updates ----------------------------------------------------------------------
    def _update(self, episode_id: str, **changes: Any) -> EpisodeInfo:
        self._need_writer()
        index = self._index_of(episode_id)
        episodes = list(self._commit["episodes"])
        rec = dict(episodes[index])
        if all(rec.get(k) == v for k, v in changes.items()):
            return self._infos[index]
        rec.update(changes)
        episodes[index] = rec
        self._write_commit(self._next_commit(episodes), changed=index)
        return self._infos[index]

    def label(self, episode_id: str, label: str) -> EpisodeInfo:
        """Set an episode's operator label (one metadata commit, no data rewrite)."""
        try:
            check_text(label, "label")
        except StoreError as exc:
            raise ConfigError(exc.message) from None
        return self._update(episode_id, label=label)

    def set_success(self, episode_id: str, success: bool | None) -> EpisodeInfo:
        """Record whether the demo achieved its task (None = not judged)."""
        if success is not None and not isinstance(success, bool):
            raise ConfigError(f"success must be True, False or None, got {success!r}")
        return self._update(episode_id, success=success)

    def discard(self, episode_id: str) -> EpisodeInfo:
        """Mark an episode discarded; its data stays until ``compact`` and ``restore`` brings it back."""
        return self._update(episode_id, status="discarded")

    def restore(self, episode_id: str) -> EpisodeInfo:
        """Mark a discarded episode kept again."""
        return self._update(episode_id, status="kept")

    # -- reading -------------------------------------------------------------------------------
    def _index_of(self, episode_id: str) -> int:
        index = self._by_id.get(episode_id)
        if index is None:
            have = f"{self._infos[0].id} … {self._infos[-1].id}" if self._infos else "no episodes"
            raise UnknownEpisodeError(f"no episode {episode_id!r} in {self.path} (it holds {have})")
        return index

    def info(self, episode_id: str) -> EpisodeInfo:
        """The metadata of one episode."""
        self.refresh()
        return self._infos[self._index_of(episode_id)]

    def episodes(
        self, *, task: str | None = None, status: str | None = None, label: str | None = None,
        success: SuccessFilter | None = None, source: str | None = None,
    ) -> list[EpisodeInfo]:
        """Metadata of the episodes matching every given filter, in store order."""
        _check_filters(status, success, source)
        self.refresh()
        return [i for i in self._infos
                if _matches(i, task=task, status=status, label=label, success=success, source=source)]

    def get_episode(self, episode_id: str, *, with_traj: bool = True, with_raw: bool = True) -> Episode:
        """One episode's data and metadata, read consistently even while a writer saves or compacts."""
        for _ in range(5):
            self.refresh()
            info = self._infos[self._index_of(episode_id)]
            generation = self.generation
            reads = [(s.key, *getattr(info.spans, s.space)) for s in ARRAYS
                     if (with_traj or s.space != "traj") and (with_raw or not s.space.startswith("raw"))]
            arrays = self._zarrays()
            try:
                got = _zsync(_read_rows(arrays, [r for r in reads if r[2] > r[1]]))
            except (KeyError, FileNotFoundError, ValueError, IndexError):
                got = None
            if self.writable or _read_marker(self.path)["generation"] == generation:
                if got is None:
                    raise StoreCorruptError(f"{self.path}: cannot read the rows of {episode_id}; the store is damaged")
                return self._assemble(info, reads, got)
            self._arrays = None
        raise StoreError(f"{self.path} kept being compacted while {episode_id} was read; try again")

    def _assemble(self, info: EpisodeInfo, reads: list[tuple[str, int, int]], got: list[np.ndarray]) -> Episode:
        schema = self.schema
        assert schema is not None  # an episode exists, so the schema does
        rows: dict[str, np.ndarray] = {}
        it = iter(got)
        for key, a, b in reads:
            rows[key] = next(it) if b > a else np.zeros((0,), np.dtype(next(s.dtype for s in ARRAYS if s.key == key)))
            if rows[key].shape[0] != b - a:
                raise StoreCorruptError(f"{self.path}: {key} is shorter than the saved episodes; the store is damaged")
        nj = schema.n_joints
        rec = self._commit["episodes"][info.index]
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

    # -- compact and export --------------------------------------------------------------------
    def compact(self) -> CompactReport:
        """Drop discarded episodes for good: build a complete new store beside this one, then swap it
        in atomically. Nothing is deleted before the new copy is complete and on disk."""
        self._need_writer()
        self._need_resolved()
        keep = [i for i in self._infos if i.status != "discarded"]
        dropped = tuple(i.id for i in self._infos if i.status == "discarded")
        before = _dir_bytes(self.path)
        if not dropped:
            return CompactReport((), len(keep), self.generation, before, before, atomic_swap=True)
        tmp = _sibling(self.path, _COMPACT_TAG)
        _remove_tree(tmp)
        generation = self.generation + 1
        try:
            _build_copy(self, keep, tmp, generation=generation, next_serial=int(self._commit["next_serial"]),
                        created=str(_read_marker(self.path)["created"]))
        except OSError as exc:
            _remove_tree(tmp)
            raise StoreError(f"compacting {self.path} failed ({exc}); the store is unchanged") from None
        new_lock = fsio.DirLock.try_acquire(tmp, wait_s=0.0)
        if new_lock is None:
            raise StoreError(f"cannot lock the new copy {tmp}")
        atomic = fsio.exchange_dirs(tmp, self.path)
        trash = tmp
        if not atomic:
            # No atomic exchange here: two renames, undone or finished by the next writer if killed between.
            trash = _sibling(self.path, _COMPACT_OLD_TAG)
            os.rename(self.path, trash)
            fsio.fsync_path(self.path.parent)
            os.rename(tmp, self.path)
        fsio.fsync_path(self.path.parent)
        assert self._lock is not None
        self._lock.release()
        self._lock = new_lock
        _remove_tree(trash)
        self._arrays = None
        self._load()
        return CompactReport(dropped, len(keep), generation, before, _dir_bytes(self.path), atomic_swap=atomic)

    def export(
        self, dest: str | os.PathLike[str], *, ids: Iterable[str] | None = None, task: str | None = None,
        status: str | None = "kept", label: str | None = None, success: SuccessFilter | None = None,
        source: str | None = None,
    ) -> list[str]:
        """Write a new store at ``dest`` holding the selected episodes (ids and metadata kept).

        ``dest`` must not exist (or be an empty directory); the copy is built aside and renamed in,
        so a killed export leaves nothing at ``dest``. Returns the exported ids.
        """
        dest = Path(dest)
        if dest.exists() and (not dest.is_dir() or any(dest.iterdir())):
            raise ForeignDirectoryError(f"{dest} already exists; export writes a new store and never overwrites")
        if dest.resolve() == self.path.resolve() or self.path.resolve() in dest.resolve().parents:
            raise ConfigError(f"export destination {dest} must lie outside the store {self.path}")
        try:
            dest.parent.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise StoreError(f"cannot export to {dest}: {exc}") from None
        wanted = set(ids) if ids is not None else None
        tmp = _sibling(dest, f"{_NEW_TAG}-{os.getpid()}")
        for _ in range(3):
            selected = [i for i in self.episodes(task=task, status=status, label=label, success=success, source=source)
                        if wanted is None or i.id in wanted]
            if wanted is not None and len(selected) != len(wanted):
                missing = sorted(wanted - {i.id for i in selected})
                raise UnknownEpisodeError(f"{self.path}: no episode(s) {', '.join(missing)} match the selection")
            if not selected:
                raise StoreError(f"{self.path}: no episode matches the selection; nothing exported")
            generation = self.generation
            _remove_tree(tmp)
            _build_copy(self, selected, tmp, generation=0, next_serial=int(self._commit["next_serial"]),
                        created=_iso(time.time()))
            if self.writable or _read_marker(self.path)["generation"] == generation:
                break
            self._arrays = None
        else:
            _remove_tree(tmp)
            raise StoreError(f"{self.path} kept being compacted during the export; try again")
        try:
            os.rename(tmp, dest)
        except OSError as exc:
            _remove_tree(tmp)
            raise StoreError(f"cannot export to {dest}: {exc}") from None
        fsio.fsync_path(dest.parent)
        return [i.id for i in selected]

    def disk_bytes(self) -> int:
        """Bytes the store's files take."""
        return _dir_bytes(self.path)


def _episode_blocks(ep: Episode, starts: Ends) -> dict[str, np.ndarray]:
    return {
        "data/state": ep.state, "data/action": ep.action, "data/t_s": ep.t_s, "data/lost": ep.lost,
        "traj/t_ns": ep.traj_t_ns, "traj/q_rad": ep.traj_q_rad, "traj/q_cmd_rad": ep.traj_q_cmd_rad,  # type: ignore[dict-item]
        "traj/gripper_cmd": ep.traj_gripper_cmd, "traj/lost": ep.traj_lost, "raw/bytes": ep.raw_bytes,
        "raw/packet_ends": ep.raw_ends + starts[3], "raw/t_recv_ns": ep.raw_t_recv_ns,
    }


def _row_bytes(spec: ArraySpec, schema: Schema) -> int:
    return np.dtype(spec.dtype).itemsize * (_cols(spec, schema) or 1)


def _batches(infos: Sequence[EpisodeInfo], schema: Schema, budget: int) -> list[list[EpisodeInfo]]:
    """Runs of episodes adjacent in the source, each small enough to hold in memory at once."""
    per_space = {s: sum(_row_bytes(a, schema) for a in ARRAYS if a.space == s) for s in SPACES}
    out: list[list[EpisodeInfo]] = []
    size = 0
    for info in infos:
        nbytes = sum(per_space[s] * (getattr(info.spans, s)[1] - getattr(info.spans, s)[0]) for s in SPACES)
        adjacent = bool(out) and out[-1][-1].index + 1 == info.index
        if adjacent and size + nbytes <= budget:
            out[-1].append(info)
            size += nbytes
        else:
            out.append([info])
            size = nbytes
    return out


def _build_copy(src: DemoStore, infos: Sequence[EpisodeInfo], dest: Path, *, generation: int, next_serial: int,
                created: str) -> None:
    """Write a complete store at ``dest`` holding ``infos`` of ``src``; its commit is written last."""
    schema = src.schema
    assert schema is not None  # callers pass at least one episode, so the source has a schema
    opts = src.options
    commit = {"generation": generation, "seq": 0, "next_serial": next_serial, "building": True,
              "schema": schema.to_json(), "episodes": []}
    _init_layout(dest, generation=generation, commit=commit, created=created, durable=False, options=opts)
    _create_episode_arrays(dest, schema, opts)
    keys = [k for k, _s in MIRRORS] + [s.key for s in ARRAYS]
    dst_arrays = _zsync(_open_arrays(dest, keys, read_only=False))
    src_arrays = src._zarrays()
    records = []
    offset = list(_ZERO)
    for batch in _batches(infos, schema, opts.copy_batch_bytes):
        first, last = batch[0].spans, batch[-1].spans
        lo = [first.data[0], first.traj[0], first.raw_packets[0], first.raw_bytes[0]]
        hi = [last.data[1], last.traj[1], last.raw_packets[1], last.raw_bytes[1]]
        reads = [(s.key, lo[_SPACE_INDEX[s.space]], hi[_SPACE_INDEX[s.space]]) for s in ARRAYS]
        nonempty = [r for r in reads if r[2] > r[1]]
        got = dict(zip([r[0] for r in nonempty], _zsync(_read_rows(src_arrays, nonempty)), strict=True))
        if "raw/packet_ends" in got:
            got["raw/packet_ends"] = got["raw/packet_ends"] - lo[3] + offset[3]
        writes = [(s.key, offset[_SPACE_INDEX[s.space]], got[s.key]) for s in ARRAYS if s.key in got]
        _zsync(_append_rows(dst_arrays, writes))
        for info in batch:
            rec = dict(src._commit["episodes"][info.index])
            spans = (info.spans.data, info.spans.traj, info.spans.raw_packets, info.spans.raw_bytes)
            rec["ends"] = [offset[i] + (spans[i][1] - lo[i]) for i in range(4)]
            records.append(rec)
        offset = [offset[i] + hi[i] - lo[i] for i in range(4)]
    ends = np.array([r["ends"][:3] for r in records], dtype=np.int64).reshape(-1, 3)
    if len(ends):
        _zsync(_append_rows(dst_arrays, [(k, 0, ends[:, i].copy()) for i, (k, _s) in enumerate(MIRRORS)]))
    commit = dict(commit, building=False, episodes=records)
    fsio.write_json(dest / "meta" / ".zattrs", {COMMIT_KEY: commit}, durable=False)
    if opts.durable:
        _fsync_tree(dest)

