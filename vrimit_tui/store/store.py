"""The demo store: episodes in a zarr format 2 directory, Diffusion Policy ReplayBuffer layout.

Crash safety rests on one rule: the commit record (``meta/.zattrs``, replaced atomically) is
the only truth. A save writes its rows beyond the committed ends and beyond the arrays' shapes
(unseen by any reader), marks them complete (``data/.zattrs``), publishes a new commit, and only
then the arrays' new shapes, all in one rename (``shapes``), so a plain zarr reader such as
Diffusion Policy's never finds them out of step; rows past the committed ends are an unfinished
save, which the next writer recovers or drops. Compact and export build a complete new store
beside the old one and swap it in with one atomic rename. One writer holds a ``flock`` on the
store directory; readers take no lock and check the generation so a swap never mixes two stores.
Listing reads two small JSON files and no zarr at all (zarr is imported only to touch arrays).

This module holds ``DemoStore`` (opening, the commit it holds, saving, recovery, queries,
metadata updates); the parts it rests on live beside it: ``commit`` (the commit record and the
marker), ``arrays`` (zarr), ``shapes`` (publishing), ``compaction`` (store copies and the swap),
``options``, ``fsio``.
"""

from __future__ import annotations

import contextlib
import errno
import os
import time
from collections.abc import Callable, Iterable
from pathlib import Path
from types import TracebackType
from typing import TYPE_CHECKING, Any, Literal

import numpy as np

from vrimit_tui.errors import ConfigError, StoreError
from vrimit_tui.store import fsio
from vrimit_tui.store.arrays import (
    RowsUnreadable,
    append_rows,
    assemble_episode,
    check_widths,
    chunk_files,
    create_episode_arrays,
    episode_blocks,
    flush_rows,
    grown,
    init_layout,
    on_disk_rows,
    open_arrays,
    planned_episode_arrays,
    publish_shapes,
    read_rows,
    remove_temp_files,
    resize,
    write_beyond,
    zsync,
)
from vrimit_tui.store.commit import (
    SPACE_INDEX,
    ZERO_ENDS,
    Ends,
    Schema,
    UnfinishedSave,
    info_from_record,
    iso_utc,
    parse_commit,
    read_holder,
    read_marker,
)
from vrimit_tui.store.compaction import (
    COMPACT_OLD_TAG,
    COMPACT_TAG,
    NEW_TAG,
    CompactReport,
    build_copy,
    finish_interrupted_swap,
    sibling,
    swap_in,
)
from vrimit_tui.store.episode import (
    SOURCES,
    STATUSES,
    Episode,
    EpisodeInfo,
    RecordingKey,
    check_text,
    normalized,
)
from vrimit_tui.store.errors import (
    ForeignDirectoryError,
    ForeignEpisodesError,
    SchemaMismatchError,
    StoreCorruptError,
    StoreGoneError,
    UnfinishedSaveError,
    UnknownEpisodeError,
)
from vrimit_tui.store.foreign import (
    ForeignEpisodes,
    adoption_details,
    fill_writes,
    find_foreign,
    other_arrays,
    pending_hint,
    read_foreign,
)
from vrimit_tui.store.integrity import (
    CRC_KEY,
    DamagedEpisode,
    VerifyReport,
    damaged_error,
    episode_crc32,
    inspect_episode,
    mismatched,
    record_crc32,
    rows_crc32,
)
from vrimit_tui.store.layout import ARRAYS, COMMIT_KEY, GROUPS, MIRRORS, PENDING_KEY, WRITER_KEY
from vrimit_tui.store.options import StoreOptions
from vrimit_tui.store.quality import compute_quality
from vrimit_tui.store.salvage import keep_cut_rows
from vrimit_tui.store.shapes import Prepared, prepare, switch

if TYPE_CHECKING:
    from zarr import AsyncArray

__all__ = ["CompactReport", "DemoStore", "Foreign", "ForeignEpisodes", "Schema", "StoreOptions", "SuccessFilter",
           "Unfinished", "UnfinishedSave", "VerifyReport"]

Unfinished = Literal["keep", "recover", "discard"]
Foreign = Literal["refuse", "keep", "set-aside"]
SuccessFilter = Literal["yes", "no", "unknown"]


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


_METADATA_RESERVE_BYTES = 256 * 1024
"""Room a save keeps for the metadata files it replaces (each array's, the marker, the commit) [bytes]."""


def _publish_order(key: str) -> tuple[int, bool, str]:
    """Diffusion Policy's arrays first (``data/*``, then ``meta/episode_ends``), each group's ends after its rows."""
    group = key.split("/", 1)[0]
    return GROUPS.index(group) if group in GROUPS else len(GROUPS), key.endswith("/episode_ends"), key


def _mib(n: int) -> str:
    return f"{n / 2**20:.2f} MiB"


def real_path(path: str | os.PathLike[str]) -> Path:
    """``path`` with its symbolic links resolved (once, when a store is opened): a store reached through a
    link is compacted, locked and repaired where it lies, never by replacing the link. Unchanged without links."""
    given = Path(path)
    real = Path(os.path.realpath(given))
    return given if real == Path(os.path.abspath(given)) else real


def _need_writable_dir(path: Path) -> None:
    """A clear StoreError, before anything is written, for a store that cannot be written here."""
    if os.access(path, os.W_OK | os.X_OK):
        return
    try:
        read_only = bool(os.statvfs(path).f_flag & os.ST_RDONLY)
    except OSError:
        read_only = False
    why = "lies on a read-only file system" if read_only else "is not writable by this user"
    raise StoreError(f"demo store {path} {why}: saving, labelling and compacting need write access. Commands that "
                     "only read it work (list, show, verify, export, train); or copy it somewhere writable")


def save_failed(path: Path, exc: OSError) -> StoreError:
    """The error of a save the file system refused, in words an operator can act on."""
    if exc.errno in (errno.ENOSPC, errno.EDQUOT):
        why = "no space left on the disk" if exc.errno == errno.ENOSPC else "the disk quota is exceeded"
        return StoreError(f"saving to {path} failed: {why}. The store keeps its previous episodes and nothing "
                          "of this one: free some space and save again, or save into a store on another disk")
    return StoreError(f"saving to {path} failed ({exc.strerror or exc}); the store keeps its previous episodes")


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
        self.foreign: ForeignEpisodes | None = None
        """Whole episodes another tool appended, waiting for ``adopt_foreign`` (writers opened with
        ``foreign="keep"``)."""
        self._pending: dict[str, Any] | None = None
        self._commit: dict[str, Any] = {}
        self._commit_stat: tuple[int, int, int] | None = None
        self._infos: list[EpisodeInfo] = []
        self._by_id: dict[str, int] = {}
        self._arrays: dict[str, AsyncArray] | None = None
        self._arrays_key: tuple[int, int] | None = None
        self._encoded: list[str] | None = None
        self._holder: fsio.Holder | None = None
        self._unfinished_rows: dict[str, AsyncArray] = {}
        self.last_publish_s: float | None = None
        """Seconds between the first and the last rename of the shape files the last save published."""

    # -- opening -------------------------------------------------------------------------------
    @classmethod
    def create(cls, path: str | os.PathLike[str], *, options: StoreOptions | None = None) -> DemoStore:
        """Create an empty store at ``path`` (absent or an empty directory) and open it for writing."""
        path = real_path(path)
        opts = options or StoreOptions()
        if (path.exists() or path.is_symlink()) and (not path.is_dir() or any(path.iterdir())):
            try:
                read_marker(path)
            except StoreError:
                raise ForeignDirectoryError(
                    f"{path} exists and is not an empty directory; refusing to overwrite it") from None
            raise StoreError(f"{path} is already a demo store: open it instead of creating it")
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise StoreError(f"cannot create a demo store at {path}: {exc}") from None
        tmp = sibling(path, f"{NEW_TAG}-{os.getpid()}")
        fsio.remove_tree(tmp)
        commit = {"generation": 0, "seq": 0, "next_serial": 1, "building": False, "schema": None, "episodes": []}
        try:
            init_layout(tmp, generation=0, commit=commit, created=iso_utc(time.time()), durable=opts.durable,
                         options=opts)
            # Built aside and renamed in: a killed create never leaves a half store at ``path``.
            os.rename(tmp, path)
        except OSError as exc:
            fsio.remove_tree(tmp)
            if exc.errno in (errno.ENOTEMPTY, errno.EEXIST) and (path / ".zattrs").is_file():
                return cls.open(path, writable=True, options=opts)  # another process created it meanwhile
            raise StoreError(f"cannot create a demo store at {path}: {exc}") from None
        if opts.durable:
            fsio.fsync_path(path.parent)
        return cls.open(path, writable=True, options=opts)

    @classmethod
    def open(
        cls, path: str | os.PathLike[str], *, writable: bool = False, create: bool = False,
        unfinished: Unfinished = "keep", foreign: Foreign = "refuse", options: StoreOptions | None = None,
    ) -> DemoStore:
        """Open the store at ``path``. ``create`` (writers only) makes it when absent.

        ``unfinished`` says what a writer does with a complete save a crashed writer left
        uncommitted: keep it waiting (``unfinished`` is set; saving is refused until resolved),
        ``recover`` it, or ``discard`` it. Incomplete leftovers are cut, after a copy into
        ``<store>.recovered/`` that the notice names. ``foreign``: what a writer does when another
        tool appended whole episodes: ``refuse`` to open (ForeignEpisodesError, nothing changed), or
        ``keep`` them waiting (``foreign`` is set; saving is refused until ``adopt_foreign``), or ``set-aside``:
        copy their rows into ``<store>.recovered/`` and cut them (the way out when they cannot be taken in).
        """
        if unfinished not in ("keep", "recover", "discard"):
            raise ConfigError(f"unfinished must be keep, recover or discard, got {unfinished!r}")
        if foreign not in ("refuse", "keep", "set-aside"):
            raise ConfigError(f"foreign must be refuse, keep or set-aside, got {foreign!r}")
        if create and not writable:
            raise ConfigError("create=True needs writable=True")
        path = real_path(path)
        opts = options or StoreOptions()
        notices: list[str] = []
        if not path.exists():
            message = finish_interrupted_swap(path) if writable else None
            if message is not None:
                notices.append(message)
            elif sibling(path, COMPACT_OLD_TAG).is_dir():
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
        read_marker(path)
        lock = None
        if writable:
            _need_writable_dir(path)
            lock = fsio.DirLock.try_acquire(path)
            if lock is None:
                raise fsio.locked_error(path, read_holder(path))
        store = cls(path, writable=writable, options=opts, lock=lock)
        store.notices.extend(notices)
        try:
            store._load()
            if writable:
                store._repair(unfinished, foreign)
                store._take_over()
            else:
                store._inspect_pending()
                store._hint_foreign()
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
            marker = read_marker(self.path)
            meta_path = self.path / "meta" / ".zattrs"
            try:
                st = os.stat(meta_path)
            except FileNotFoundError:
                raise StoreCorruptError(f"{self.path} has no commit record (meta/.zattrs); the store is damaged") \
                    from None
            commit = parse_commit(fsio.read_json(meta_path), self.path)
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
            prev = ZERO_ENDS
            for i, rec in enumerate(records):
                info = info_from_record(rec, i, prev, self.path)
                infos.append(info)
                s = info.spans
                prev = (s.data[1], s.traj[1], s.raw_packets[1], s.raw_bytes[1])
            by_id = {info.id: i for i, info in enumerate(infos)}
        else:
            infos, by_id = self._infos[: len(records)], dict(self._by_id)
            prev = ZERO_ENDS
            if changed > 0:
                s = infos[changed - 1].spans
                prev = (s.data[1], s.traj[1], s.raw_packets[1], s.raw_bytes[1])
            info = info_from_record(records[changed], changed, prev, self.path)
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
            return ZERO_ENDS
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
            self._encoded = [fsio.dumps(r) for r in records]
        elif changed == len(self._encoded):
            self._encoded.append(fsio.dumps(records[changed]))
        else:
            self._encoded[changed] = fsio.dumps(records[changed])
        del self._encoded[len(records):]
        head = fsio.dumps({k: v for k, v in commit.items() if k != "episodes"})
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
        return read_holder(self.path) if fsio.is_locked(self.path) else None

    def _need_writer(self) -> None:
        if not self.writable or self._lock is None:
            raise StoreError(f"demo store {self.path} is open read-only (or closed); open it with writable=True")
        self._need_still_here()

    def _need_still_here(self) -> None:
        """StoreError, before anything is written, when the locked directory is no longer at ``path``: deleted
        or moved away meanwhile. Writing on would make a half store there (zarr creates missing folders)."""
        assert self._lock is not None
        try:
            here = os.path.samestat(os.fstat(self._lock.fd), os.stat(self.path))
        except FileNotFoundError:
            here = False
        if not here:
            raise StoreGoneError(
                f"demo store {self.path} was deleted or moved away while this process had it open for writing: "
                "nothing was saved there, and nothing more will be. Save into another store (the episodes saved "
                "before the deletion went with the directory)")

    def _need_resolved(self) -> None:
        if self.unfinished is not None:
            raise UnfinishedSaveError(
                f"{self.path}: an interrupted save of {self.unfinished.describe()} is complete but not committed: "
                "recover it (`vrimit demos recover`) or discard it (`vrimit demos recover --discard`) first"
            )
        if self.foreign is not None:
            raise ForeignEpisodesError(self.foreign.refusal(self.path))

    def _zarrays(self) -> dict[str, AsyncArray]:
        key = (self.generation, int(self._commit["seq"]))
        if self._arrays is None or (not self.writable and self._arrays_key != key):
            keys = [k for k, _s in MIRRORS]
            keys += [spec.key for spec in ARRAYS if (self.path / spec.key / ".zarray").exists()]
            if self.writable:
                keys += list(other_arrays(self.path))
            self._arrays = zsync(open_arrays(self.path, keys, read_only=not self.writable))
            self._arrays_key = key
            if not self.writable and self._infos:
                # A writer between its commit and its publish: the rows are on disk beyond the old shapes.
                ends = self._ends()
                have = {k: a.shape[0] for k, a in self._arrays.items()}
                lagging = {s.key: ends[SPACE_INDEX[s.space]] for s in ARRAYS
                           if ends[SPACE_INDEX[s.space]] > have.get(s.key, 0)}
                if lagging:
                    self._arrays.update(self._grown_rows(self._arrays, lagging))
        return self._arrays

    def _inspect_pending(self) -> None:
        """Find a save whose rows are complete but which was never committed (``unfinished``)."""
        attrs = fsio.read_json(self.path / "data" / ".zattrs")
        pending = attrs.get(PENDING_KEY) if isinstance(attrs, dict) else None
        try:
            rec = pending["record"]  # type: ignore[index]
            starts = tuple(pending["starts"])  # type: ignore[index]
            if not all(type(e) is int for e in starts):
                raise ValueError("starts must be integers")
            # The record becomes a commit record if recovered: it must parse as one now.
            info = info_from_record(rec, len(self._infos), self._ends(), self.path)
            int(info.id.removeprefix("ep-"))
        except (KeyError, TypeError, ValueError, StoreError):
            # No marker, or one too damaged to recover from: its rows are truncated like any tail.
            self._pending = {} if pending is not None else None
            return
        self._pending = pending
        episode_id = info.id
        if episode_id in self._by_id or starts != self._ends():
            return
        if not self.writable and fsio.is_locked(self.path):
            return  # a live writer is between its rows and its commit: not a crash
        self.unfinished = UnfinishedSave(episode_id, info.task, info.n_pairs, info.created)
        if not self.writable:
            self.notices.append(f"{self.path}: an interrupted save of {self.unfinished.describe()} waits to be "
                                "recovered or discarded by a writer")

    def _hint_foreign(self) -> None:
        """Tell a reader about episodes another tool appended (JSON only: listing loads no zarr)."""
        extra = pending_hint(self.path, len(self._infos))
        if extra:
            self.notices.append(f"{self.path}: meta/episode_ends lists {extra} episode(s) more than vrimit saved "
                                f"(another tool appended them); `vrimit demos adopt --store {self.path}` takes them in")

    def _repair(self, unfinished: Unfinished, foreign: Foreign) -> None:
        """Make the directory match the commit after whatever a killed writer left behind.

        The checks come first and only read, so a damaged store, or one another tool appended whole
        episodes to, is left as it is. Rows past the commit are cut only once copied aside.
        """
        self._inspect_pending()
        committed = self._ends()
        arrays = self._zarrays()
        rows = {k: a.shape[0] for k, a in arrays.items()}
        short = {s.key: committed[SPACE_INDEX[s.space]] for s in ARRAYS
                 if self._infos and rows.get(s.key, 0) < committed[SPACE_INDEX[s.space]]}
        if short:
            self._publish_lagging(arrays, short)
            self._arrays = None
            arrays = self._zarrays()
        # Sizes past the last chunk file are only numbers in .zarray: nothing there to read, copy or keep.
        rows = {k: on_disk_rows(a) for k, a in arrays.items()}
        self.foreign = find_foreign(self.path, arrays, [i.spans.data[1] for i in self._infos])
        if self.foreign is not None and foreign == "set-aside":
            self._set_aside_foreign(arrays, rows)
            self._arrays = None
            arrays = self._zarrays()
            rows = {k: on_disk_rows(a) for k, a in arrays.items()}
        elif self.foreign is not None:
            if foreign == "refuse" or self.foreign.unadoptable is not None:
                raise ForeignEpisodesError(self.foreign.refusal(self.path))
            self.unfinished = None  # the other tool wrote its rows where the unfinished save's were
        for tag in (COMPACT_TAG, COMPACT_OLD_TAG):
            leftover = sibling(self.path, tag)
            if leftover.is_dir():
                fsio.remove_tree(leftover)
                self.notices.append(f"{self.path}: removed {leftover.name} left by an interrupted compaction "
                                    "(the store itself was complete)")
        temp = remove_temp_files(self.path)
        if temp:
            self.notices.append(f"{self.path}: removed {temp} temporary file(s) of an interrupted write")
        if not self._infos and self.unfinished is None and self.foreign is None:
            # No episode yet: any arrays are leftovers of a killed first save; the next save makes them.
            leftover = {k: 0 for k, n in rows.items() if n and any(s.key == k for s in ARRAYS)}
            if leftover:
                where = self._cut(arrays, leftover, rows, "the first save into this store was interrupted")
                self.notices.append(f"{self.path}: removed the rows of an interrupted first save; they are kept in "
                                    f"{where}")
            for spec in ARRAYS:
                if (self.path / spec.key).exists():
                    fsio.remove_tree(self.path / spec.key)
        self._arrays = None
        arrays = self._zarrays()
        rows = {k: on_disk_rows(a) for k, a in arrays.items()}
        if self.unfinished is not None:
            if not self._unfinished_complete(arrays):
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
        keep = {s.key: committed[SPACE_INDEX[s.space]] for s in ARRAYS}
        if self.foreign is not None:
            # The other tool's rows stay; an optional array it wrote only part of is cut back like any tail.
            keep.update({s.key: self.foreign.end for s in ARRAYS
                         if s.space == "data" and rows.get(s.key, 0) >= self.foreign.end})
        shapes = {k: int(a.shape[0]) for k, a in arrays.items()}
        tail = {k: n for k, n in keep.items() if shapes.get(k, 0) > n}
        if tail:
            pairs = max(0, rows.get("data/state", 0) - keep["data/state"])
            where = self._cut(arrays, tail, rows, "an interrupted save: rows past the committed ends")
            if where is None:
                self.notices.append(f"{self.path}: cut back arrays whose metadata claimed rows no chunk file holds "
                                    f"({', '.join(sorted(tail))}); every saved episode is intact")
            else:
                self.notices.append(f"{self.path}: removed an incomplete save ({pairs} pairs) left by an interrupted "
                                    f"writer; every saved episode is intact, and the rows cut are kept in {where}")
        if self.foreign is None:
            self._extend_other_arrays(arrays)
            self._sync_mirrors(check=True)

    def _set_aside_foreign(self, arrays: dict[str, AsyncArray], rows: dict[str, int]) -> None:
        """Copy every ``data/`` row past the saved episodes and the ends another tool appended to
        ``meta/episode_ends`` into ``<store>.recovered/``, then cut them."""
        found = self.foreign
        assert found is not None
        end = self._ends()[0]
        tail = {k: end for k in arrays if k.startswith("data/") and rows[k] > end}
        if rows.get("meta/episode_ends", 0) > len(self._infos):
            tail["meta/episode_ends"] = len(self._infos)
        where = self._cut(arrays, tail, rows, "episodes another tool appended, set aside (vrimit demos adopt "
                          f"--set-aside): {found.describe()}" + (f"; {found.unadoptable}" if found.unadoptable else ""))
        self.foreign = None
        self.unfinished = None
        self.notices.append(f"{self.path}: set aside {found.describe()}: their rows are kept in {where} (one .npy per "
                            "array, meta-episode_ends.npy their ends) and were cut from the store")

    def _grown_rows(self, arrays: dict[str, AsyncArray], ends: dict[str, int]) -> dict[str, AsyncArray]:
        """Each array ``key`` grown to ``ends[key]`` rows without writing anything (see ``arrays.grown``); an
        array whose ``.zarray`` was never written (a first save) as ``planned_episode_arrays`` makes it."""
        missing = [k for k in ends if k not in arrays]
        schema = self.schema
        if missing and schema is None:
            raise StoreCorruptError(f"{self.path}: {missing[0]} is missing and the commit has no schema; the store is "
                                    "damaged. The store was not modified")
        base = {**(planned_episode_arrays(self.path, schema, self.options, keys=missing) if missing else {}),
                **{k: arrays[k] for k in ends if k in arrays}}
        return {k: grown(base[k], n) for k, n in ends.items()}

    def _rows_match(self, views: dict[str, AsyncArray],
                    checks: list[tuple[str, int, int, dict[str, Any], int]]) -> bool:
        """Whether each ``(key, a, b, record, raw_bytes_start)``'s rows ``[a, b)`` read through ``views`` have the
        record's checksum (a record without checksums never matches)."""
        try:
            got = zsync(read_rows(views, [(k, a, b) for k, a, b, _r, _s in checks]))
        except RowsUnreadable:
            return False
        return all(record_crc32(rec).get(k) == rows_crc32(k, rows, start)
                   for (k, _a, _b, rec, start), rows in zip(checks, got, strict=True))

    def _publish_lagging(self, arrays: dict[str, AsyncArray], short: dict[str, int]) -> None:
        """Publish the shapes a writer killed between its commit and its ``_publish`` left short: only the last
        saved episode's rows may lag, and they must read back with its checksums; else StoreCorruptError, and
        nothing is changed."""
        last = self._infos[-1]
        rec = self._commit["episodes"][last.index]
        checks = []
        for spec in ARRAYS:
            if spec.key in short:
                a, b = getattr(last.spans, spec.space)
                have = arrays[spec.key].shape[0] if spec.key in arrays else 0
                checks.append((spec.key, a, b, rec, last.spans.raw_bytes[0]) if have >= a else None)
        views = self._grown_rows(arrays, short)
        if None in checks or not self._rows_match(views, [c for c in checks if c is not None and c[2] > c[1]]):
            key = next(iter(short))
            have = arrays[key].shape[0] if key in arrays else 0
            raise StoreCorruptError(f"{self.path}: {key} holds {have} rows but the saved episodes need {short[key]}; "
                                    "data was removed outside vrimit. The store was not modified")
        self._publish_now(views)
        self.notices.append(f"{self.path}: a writer was stopped after committing {last.id} and before publishing its "
                            f"arrays' new lengths; published them ({', '.join(sorted(short))})")

    def _unfinished_complete(self, arrays: dict[str, AsyncArray]) -> bool:
        """Whether every row of the unfinished save reads back with its record's checksums (its rows lie beyond
        the arrays' shapes; a writer before this layout grew the shapes first). Keeps the grown arrays."""
        rec = self._pending["record"]  # type: ignore[index]
        starts = [int(e) for e in self._pending["starts"]]  # type: ignore[index]
        target = [int(e) for e in rec["ends"]]
        spans = {s.key: (starts[SPACE_INDEX[s.space]], target[SPACE_INDEX[s.space]]) for s in ARRAYS}
        try:
            views = self._grown_rows(arrays, {k: b for k, (_a, b) in spans.items()})
        except StoreError:
            return False
        checks = [(k, a, b, rec, starts[3]) for k, (a, b) in spans.items() if b > a]
        self._unfinished_rows = views
        return self._rows_match(views, checks)

    def _extend_other_arrays(self, arrays: dict[str, AsyncArray]) -> None:
        """Bring other tools' ``data/`` arrays left shorter than the saved episodes up to their length with
        their fill value (a vrimit before this one never extended them)."""
        writes = fill_writes(arrays, other_arrays(self.path), self._ends()[0])
        if writes:
            zsync(append_rows(arrays, writes))
            grown_by = ", ".join(f"{k} by {len(r)} rows" for k, _a, r in writes)
            self.notices.append(f"{self.path}: extended {grown_by} to the saved episodes' length with their fill "
                                "value (not vrimit's arrays; Diffusion Policy's ReplayBuffer refuses arrays of unequal "
                                "length)")

    def _cut(self, arrays: dict[str, AsyncArray], tail: dict[str, int], rows: dict[str, int],
             reason: str) -> Path | None:
        """Cut each array ``key`` back to ``tail[key]`` rows, once the rows cut that are on disk (``rows``) are
        copied into ``<store>.recovered/``; returns the folder that holds them (None: there were none)."""
        details: dict[str, Any] = {"committed_ends": list(self._ends()), "commit_seq": int(self._commit["seq"])}
        if self._pending:
            details["unfinished_save"] = self._pending
        cuts = {k: (n, rows[k]) for k, n in tail.items() if rows.get(k, 0) > n}
        folder = None
        if cuts:
            folder = keep_cut_rows(self.path, arrays, cuts, reason=reason, details=details,
                                   durable=self.options.durable)
        zsync(resize(arrays, tail))
        return folder

    def _sync_mirrors(self, *, check: bool = False) -> None:
        """Rewrite the ``episode_ends`` arrays from the commit and drop the pending marker."""
        arrays = self._zarrays()
        ends = np.array([[s.data[1], s.traj[1], s.raw_packets[1]] for s in (i.spans for i in self._infos)],
                        dtype=np.int64).reshape(-1, 3)
        if check:
            try:
                current = zsync(read_rows(arrays, [(k, 0, on_disk_rows(arrays[k])) for k, _s in MIRRORS]))
                if any(on_disk_rows(arrays[k]) != arrays[k].shape[0] for k, _s in MIRRORS):
                    current = None  # a length its chunks do not hold: rebuilt
            except RowsUnreadable:
                current = None  # a damaged mirror: rebuilt from the commit like a stale one
            if current is not None and all(np.array_equal(c, ends[:, i]) for i, c in enumerate(current)):
                self._clear_pending()
                return
            self.notices.append(f"{self.path}: rebuilt the episode_ends arrays from the commit record (a writer "
                                "was interrupted after committing, or they were damaged)")
        if len(ends):
            zsync(append_rows(arrays, [(k, 0, ends[:, i].copy()) for i, (k, _s) in enumerate(MIRRORS)]))
        else:
            zsync(resize(arrays, {k: 0 for k, _s in MIRRORS}))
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
        serial = max(int(self._commit["next_serial"]), int(str(record["id"]).removeprefix("ep-")) + 1)
        self._write_commit(self._next_commit(episodes, next_serial=serial))
        self.notices.append(f"{self.path}: recovered {self.unfinished.describe()} from an interrupted save")
        self.unfinished = None
        self._publish_now(self._unfinished_rows)
        self._arrays = None
        self._sync_mirrors()
        return str(record["id"])

    def discard_unfinished(self) -> None:
        """Drop the rows of an unfinished save (copied into ``<store>.recovered/`` first) and its marker."""
        self._need_writer()
        if self.unfinished is None:
            raise StoreError(f"{self.path} has no unfinished save to discard")
        description = self.unfinished.describe()
        starts = [int(e) for e in self._pending["starts"]]  # type: ignore[index]
        views = self._unfinished_rows
        cuts = {s.key: (starts[SPACE_INDEX[s.space]], int(views[s.key].shape[0])) for s in ARRAYS
                if views[s.key].shape[0] > starts[SPACE_INDEX[s.space]]}
        where = None
        if cuts:
            details = {"committed_ends": list(self._ends()), "commit_seq": int(self._commit["seq"]),
                       "unfinished_save": self._pending}
            where = keep_cut_rows(self.path, views, cuts, reason="an unfinished save was discarded", details=details,
                                  durable=self.options.durable)
        self.unfinished = None
        self._truncate_to_commit(keep_copy=False)  # a tail a writer before this layout left in the shapes
        kept = f"; its rows are kept in {where}" if where is not None else ""
        self.notices.append(f"{self.path}: discarded the unfinished save of {description}{kept}")

    def _truncate_to_commit(self, *, keep_copy: bool) -> Path | None:
        """Cut every array back to the committed ends; with ``keep_copy``, copy the rows cut aside first."""
        arrays = self._zarrays()
        committed = self._ends()
        rows = {k: on_disk_rows(a) for k, a in arrays.items()}
        tail = {s.key: committed[SPACE_INDEX[s.space]] for s in ARRAYS
                if s.key in arrays and arrays[s.key].shape[0] > committed[SPACE_INDEX[s.space]]}
        where = None
        if tail and keep_copy:
            where = self._cut(arrays, tail, rows, "an unfinished save was discarded")
        elif tail:
            zsync(resize(arrays, tail))
        self._sync_mirrors()
        return where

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
        planned: dict[str, AsyncArray] = {}
        if current != schema or not (self.path / ARRAYS[0].key / ".zarray").exists():
            # The first episode of a (possibly emptied) store fixes the array widths; its arrays appear
            # when it is published, so until then a reader sees a store without episode arrays.
            self._arrays = None
            try:
                if current != schema:
                    self._write_commit(self._next_commit(list(self._commit["episodes"]), schema=schema.to_json()))
            except OSError as exc:
                raise save_failed(self.path, exc) from None
            planned = planned_episode_arrays(self.path, schema, self.options)
        starts = self._ends()
        serial = int(self._commit["next_serial"])
        episode_id = f"ep-{serial:05d}"
        blocks = episode_blocks(ep, starts)
        record = self._record(ep, episode_id, starts, blocks)
        episodes = [*self._commit["episodes"], record]
        commit = self._next_commit(episodes, next_serial=serial + 1)
        self._check_space(starts, blocks)
        try:
            views, writes = self._write_rows(starts, blocks, planned, record["ends"])
            prepared = prepare(self.path, {**self._zarrays(), **views})
            self._write_pending(record, starts)
            if self.options.durable:
                # Rows (and the pending marker) reach the disk before the commit that points at them.
                flush_rows(self.path, views, writes)
            self._write_commit(commit, changed=len(episodes) - 1)
        except OSError as exc:
            if not self._published(commit):
                with contextlib.suppress(Exception):
                    self._truncate_to_commit(keep_copy=False)  # the episode is still in the caller's hands
                raise save_failed(self.path, exc) from None
            # The commit was replaced; only syncing its folder failed: the episode is saved.
            self._set_commit(commit, None, len(episodes) - 1)
        self._publish(views, prepared)
        return episode_id

    def saved_as(self, key: RecordingKey) -> str | None:
        """The id of the committed episode that is the recording ``key`` names (newest first), or None. A
        key without a start time (``created_unix_s`` 0: not set) names no recording and never matches."""
        if not key.created_unix_s:
            return None
        self.refresh()
        for rec, info in zip(reversed(self._commit["episodes"]), reversed(self._infos), strict=True):
            if rec.get("created_unix_s") == key.created_unix_s and RecordingKey(
                    key.created_unix_s, info.task, info.operator, info.seed, info.n_pairs, info.n_ticks,
                    info.n_packets, info.n_raw_bytes) == key:
                return info.id
        return None

    def append_once(self, episode: Episode) -> str:
        """``append_episode``, unless the store already holds this recording (``saved_as``): then its id,
        and nothing is written. Saves that may be retried after an unanswered commit go through here."""
        return self.saved_as(RecordingKey.of(episode)) or self.append_episode(episode)

    def _write_rows(self, starts: Ends, blocks: dict[str, np.ndarray], planned: dict[str, AsyncArray],
                    ends: list[int]) -> tuple[dict[str, AsyncArray], list[tuple[str, int, np.ndarray]]]:
        """Write a save beyond the arrays' shapes, where no reader looks: the episode's rows, fill rows for
        other tools' ``data/`` arrays, and its end in each ``episode_ends``. Returns the arrays grown to
        their new lengths (what ``_publish`` makes visible) and the writes."""
        arrays = {**self._zarrays(), **planned}
        writes = [(spec.key, starts[SPACE_INDEX[spec.space]], blocks[spec.key]) for spec in ARRAYS
                  if len(blocks[spec.key])]
        writes += fill_writes(arrays, other_arrays(self.path), ends[0])
        n = len(self._infos)
        writes += [(key, n, np.array([ends[SPACE_INDEX[space]]], np.int64)) for key, space in MIRRORS]
        views = zsync(write_beyond(arrays, writes))
        return {**planned, **views}, writes

    def _publish(self, views: dict[str, AsyncArray], prepared: Prepared | None) -> None:
        """Make a committed save visible to plain zarr readers: its arrays' new shapes and its
        ``episode_ends``, last and in one rename (``shapes.switch``), then drop the pending marker."""
        try:
            if prepared is not None:
                self.last_publish_s = switch(prepared)
            else:
                self.last_publish_s = publish_shapes([views[k] for k in sorted(views, key=_publish_order)])
        except OSError as exc:
            self._arrays = None
            self.notices.append(f"{self.path}: the episode is saved, but the new shapes of its arrays could not be "
                                f"written ({exc}); the next writer to open the store writes them")
            return
        self._zarrays().update(views)
        self._clear_pending()

    def _publish_now(self, views: dict[str, AsyncArray]) -> None:
        """Publish ``views`` (arrays grown by a recovery) at once; the new generation is flushed first when
        durable, since no later flush covers it."""
        prepared = prepare(self.path, {**self._zarrays(), **views})
        if prepared is None:
            self.last_publish_s = publish_shapes([views[k] for k in sorted(views, key=_publish_order)])
            return
        if self.options.durable and not fsio.sync_filesystem(self.path):
            fsio.fsync_tree(prepared.root / prepared.name)
        self.last_publish_s = switch(prepared)

    def _check_space(self, starts: Ends, blocks: dict[str, np.ndarray]) -> None:
        """Refuse a save the disk has no room for before writing anything: a save that fails half-way on a
        full disk leaves rows it may not have the room to cut back. The bound is generous: the rows
        uncompressed, plus each partial chunk the save rewrites (old and new copies live at once), plus
        the metadata files it replaces."""
        try:
            st = os.statvfs(self.path)
        except OSError:
            return
        free = st.f_bavail * st.f_frsize
        need = _METADATA_RESERVE_BYTES
        arrays = self._zarrays()
        for spec in ARRAYS:
            rows = blocks.get(spec.key)
            if rows is None or spec.key not in arrays:
                continue
            need += rows.nbytes
            start = starts[SPACE_INDEX[spec.space]]
            for _row, _name, file in chunk_files(arrays[spec.key], start, start + 1):
                with contextlib.suppress(OSError):
                    need += file.stat().st_size
        if need > free:
            raise StoreError(
                f"saving to {self.path} needs up to {_mib(need)} and the disk has {_mib(free)} free: no space left "
                "on the disk. Nothing was written and the store keeps its previous episodes: free some space and save "
                "again, or save into a store on another disk"
            )

    def _published(self, commit: dict[str, Any]) -> bool:
        """Whether the commit record on disk is ``commit`` (its atomic replace happened)."""
        with contextlib.suppress(OSError, StoreError):
            return parse_commit(fsio.read_json(self.path / "meta" / ".zattrs"), self.path)["seq"] == commit["seq"]
        return False

    def _record(self, ep: Episode, episode_id: str, starts: Ends, blocks: dict[str, np.ndarray]) -> dict[str, Any]:
        """The commit record of normalized ``ep`` saved as ``episode_id`` with its rows (``blocks``) at ``starts``."""
        quality = compute_quality(ep, self.options.quality)
        created = ep.created_unix_s or time.time()  # 0 = not set: the episode is from now
        ends: Ends = (starts[0] + ep.n_pairs, starts[1] + ep.n_ticks, starts[2] + ep.n_packets,
                      starts[3] + int(ep.raw_bytes.shape[0]))
        return {
            "id": episode_id, "task": ep.task, "operator": ep.operator, "label": ep.label, "status": ep.status,
            "success": ep.success, "source": ep.source, "created": iso_utc(created), "created_unix_s": created,
            "duration_s": ep.duration_s(), "demo_rate_hz": ep.demo_rate_hz,
            "seed": ep.seed, "quality": quality.to_json(), "ends": list(ends),
            CRC_KEY: episode_crc32(blocks, starts[3]),
        }

    def adopt_foreign(self, *, task: str | None = None, schema: Schema | None = None,
                      demo_rate_hz: float | None = None, operator: str = "") -> list[str]:
        """Commit the whole episodes another tool appended (``foreign``) as episodes of source
        ``external``, with their quality figures and checksums; returns their ids.

        ``task`` and ``demo_rate_hz`` default to the store's last episode's; ``schema`` (the state and
        action fields) is needed only when the store has no episode of its own to take it from.
        """
        self._need_writer()
        found = self.foreign
        if found is None:
            raise StoreError(f"{self.path} holds no episodes another tool appended; nothing to take in")
        last = self._infos[-1] if self._infos else None
        task = task or (last.task if last else None)
        if not task:
            raise ConfigError(f"{self.path} has no episode of its own to take the task from: name it (--task)")
        current = self.schema
        if current is not None and schema is not None and schema != current:
            raise SchemaMismatchError(f"{self.path} holds episodes with state {list(current.state_names)}; "
                                      f"{task!r} has state {list(schema.state_names)}")
        schema = current or schema
        if schema is None:
            raise ConfigError(f"{self.path} has no episode of its own to take the state and action fields from: "
                              "name the task (--task) whose fields they are")
        rate = demo_rate_hz or (last.demo_rate_hz if last else 10.0)
        arrays = self._zarrays()
        episodes, filled = read_foreign(self.path, arrays, found, schema, task=task, demo_rate_hz=rate,
                                        operator=operator, created_unix_s=time.time())
        missing = [spec.key for spec in ARRAYS if spec.key not in arrays]
        if missing:
            # A store the other tool wrote first: the arrays it did not make (trajectory, raw stream) start empty.
            create_episode_arrays(self.path, schema, self.options, keys=missing)
            self._arrays = None
            arrays = self._zarrays()
        starts = self._ends()
        serial = int(self._commit["next_serial"])
        records = []
        for ep in episodes:
            record = self._record(ep, f"ep-{serial:05d}", starts, episode_blocks(ep, starts))
            records.append(record)
            starts = tuple(record["ends"])  # type: ignore[assignment]
            serial += 1
        fields = {"data/t_s": "t_s", "data/lost": "lost"}
        writes = [(k, found.start, np.concatenate([getattr(ep, fields[k]) for ep in episodes])) for k in filled]
        try:
            zsync(append_rows(arrays, writes))
            if self.options.durable and writes:
                flush_rows(self.path, self.options, writes)
        except OSError as exc:
            raise StoreError(f"taking in the episodes another tool appended failed ({exc}); nothing was taken in, "
                             "and a later `vrimit demos adopt` finds them again") from None
        changes: dict[str, Any] = {"next_serial": serial}
        if current is None:
            changes["schema"] = schema.to_json()
        self._write_commit(self._next_commit([*self._commit["episodes"], *records], **changes))
        self.foreign = None
        self._sync_mirrors()
        ids = [str(r["id"]) for r in records]
        self.notices.append(f"{self.path}: {adoption_details(found, ids, filled)}")
        return ids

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

    def select(
        self, ids: Iterable[str] | None = None, *, task: str | None = None, status: str | None = "kept",
        label: str | None = None, success: SuccessFilter | None = None, source: str | None = None,
    ) -> list[EpisodeInfo]:
        """The episodes matching every filter: those of ``ids`` in the order given (each must match), else all
        in store order."""
        matching = self.episodes(task=task, status=status, label=label, success=success, source=source)
        if ids is None:
            return matching
        by_id = {i.id: i for i in matching}
        order = list(dict.fromkeys(ids))
        missing = [i for i in order if i not in by_id]
        if missing:
            raise UnknownEpisodeError(f"{self.path}: no episode(s) {', '.join(missing)} match the selection")
        return [by_id[i] for i in order]

    def get_episode(self, episode_id: str, *, with_traj: bool = True, with_raw: bool = True) -> Episode:
        """One episode's data and metadata, read consistently even while a writer saves or compacts."""
        for _ in range(5):
            self.refresh()
            info = self._infos[self._index_of(episode_id)]
            generation = self.generation
            reads = [(s.key, *getattr(info.spans, s.space)) for s in ARRAYS
                     if (with_traj or s.space != "traj") and (with_raw or not s.space.startswith("raw"))]
            arrays = self._zarrays()
            schema = self.schema
            assert schema is not None  # an episode exists, so the schema does (parse_commit checks it)
            check_widths(self.path, arrays, schema)
            nonempty = [r for r in reads if r[2] > r[1]]
            try:
                got = zsync(read_rows(arrays, nonempty))
            except (RowsUnreadable, KeyError):
                got = None  # a chunk that does not decode, or a compaction swapped the arrays meanwhile
            if self.writable or read_marker(self.path)["generation"] == generation:
                rec = self._commit["episodes"][info.index]
                if got is None or mismatched(rec, info, {r[0]: g for r, g in zip(nonempty, got, strict=True)}):
                    damage, _n = zsync(inspect_episode(arrays, info, rec, [r[0] for r in nonempty]))
                    if damage:
                        raise damaged_error(self.path, episode_id, damage)
                    raise StoreCorruptError(f"{self.path}: cannot read the rows of {episode_id}; the store is damaged")
                return assemble_episode(info, self._commit["episodes"][info.index], schema, self.path, reads, got)
            self._arrays = None
        raise StoreError(f"{self.path} kept being compacted while {episode_id} was read; try again")

    def verify(self, progress: Callable[[int, int], None] | None = None) -> VerifyReport:
        """Read every chunk of every episode, kept or discarded, and compare its rows with the checksums
        saved with it (episodes saved before checksums existed: decoding and chunk files only).

        ``progress(done, total)`` follows each episode. Changes nothing; a reader may run it beside a writer.
        """
        t0 = time.perf_counter()
        for _ in range(3):
            self.refresh()
            generation = self.generation
            infos, records = list(self._infos), self._commit["episodes"]
            arrays = self._zarrays()
            damaged, by_checksum, decoded = [], 0, 0
            for done, info in enumerate(infos, 1):
                rec = records[info.index]
                by_checksum += rec.get(CRC_KEY) is not None
                damage, n = zsync(inspect_episode(arrays, info, rec))
                decoded += n
                if damage:
                    damaged.append(DamagedEpisode(info.id, info.index, info.status, tuple(damage)))
                if progress is not None:
                    progress(done, len(infos))
            mirrors = self._check_mirrors(arrays, infos)
            if self.writable or read_marker(self.path)["generation"] == generation:
                return VerifyReport(len(infos), by_checksum, decoded, tuple(damaged), time.perf_counter() - t0,
                                    mirrors)
            self._arrays = None
        raise StoreError(f"{self.path} kept being compacted while it was verified; try again")

    def _check_mirrors(self, arrays: dict[str, AsyncArray], infos: list[EpisodeInfo]) -> tuple[str, ...]:
        """What is wrong with each ``episode_ends`` mirror against the commit's ends. Entries past the saved
        episodes are another tool's (``adopt``), and a mirror one save behind while a writer holds the lock is a
        save in progress: neither is damage."""
        problems = []
        for key, space in MIRRORS:
            want = [getattr(i.spans, space)[1] for i in infos]
            if key not in arrays:
                if want:
                    problems.append(f"{key} is missing")
                continue
            n = on_disk_rows(arrays[key])
            if n < arrays[key].shape[0]:
                problems.append(f"{key} claims {arrays[key].shape[0]} entries but its chunk files hold at most {n}")
                continue
            try:
                got = [int(e) for e in zsync(read_rows(arrays, [(key, 0, n)]))[0]]
            except RowsUnreadable as exc:
                problems.append(f"{key} does not decode ({exc})")
                continue
            if got[:len(want)] == want:
                continue
            saving = not self.writable and fsio.is_locked(self.path)
            if saving and got == want[:len(got)] and len(want) - len(got) == 1:
                continue
            first = next((j for j, (a, b) in enumerate(zip(got, want, strict=False)) if a != b),
                         min(len(got), len(want)))
            problems.append(f"{key} disagrees with the saved episodes from entry {first} on (it holds {len(got)} "
                            f"entries, {got[first:first + 3]}…, where the commit says {want[first:first + 3]}…)")
        return tuple(problems)

    # -- compact and export --------------------------------------------------------------------
    def compact(self) -> CompactReport:
        """Drop discarded episodes for good: build a complete new store beside this one, then swap it
        in atomically. Nothing is deleted before the new copy is complete and on disk."""
        self._need_writer()
        self._need_resolved()
        keep = [i for i in self._infos if i.status != "discarded"]
        dropped = tuple(i.id for i in self._infos if i.status == "discarded")
        before = fsio.dir_bytes(self.path)
        if not dropped:
            return CompactReport((), len(keep), self.generation, before, before, atomic_swap=True)
        tmp = sibling(self.path, COMPACT_TAG)
        fsio.remove_tree(tmp)
        generation = self.generation + 1
        try:
            build_copy(self, keep, tmp, generation=generation, next_serial=int(self._commit["next_serial"]),
                       created=str(read_marker(self.path)["created"]))
        except OSError as exc:
            fsio.remove_tree(tmp)
            raise StoreError(f"compacting {self.path} failed ({exc}); the store is unchanged") from None
        except BaseException:
            fsio.remove_tree(tmp)
            raise
        new_lock = fsio.DirLock.try_acquire(tmp, wait_s=0.0)
        if new_lock is None:
            raise StoreError(f"cannot lock the new copy {tmp}")
        atomic, trash = swap_in(tmp, self.path)
        assert self._lock is not None
        self._lock.release()
        self._lock = new_lock
        fsio.remove_tree(trash)
        self._arrays = None
        self._load()
        return CompactReport(dropped, len(keep), generation, before, fsio.dir_bytes(self.path), atomic_swap=atomic)

    def export(
        self, dest: str | os.PathLike[str], *, ids: Iterable[str] | None = None, task: str | None = None,
        status: str | None = "kept", label: str | None = None, success: SuccessFilter | None = None,
        source: str | None = None,
    ) -> list[str]:
        """Write a new store at ``dest`` holding the selected episodes (ids and metadata kept).

        ``dest`` must not exist (or be an empty directory); the copy is built aside and renamed in,
        so a killed export leaves nothing at ``dest``. Returns the exported ids, in the order of ``ids``
        when given (else store order).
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
        order = list(dict.fromkeys(ids)) if ids is not None else None
        tmp = sibling(dest, f"{NEW_TAG}-{os.getpid()}")
        for _ in range(3):
            selected = self.select(order, task=task, status=status, label=label, success=success, source=source)
            if not selected:
                raise StoreError(f"{self.path}: no episode matches the selection; nothing exported")
            generation = self.generation
            fsio.remove_tree(tmp)
            try:
                build_copy(self, selected, tmp, generation=0, next_serial=int(self._commit["next_serial"]),
                           created=iso_utc(time.time()))
            except BaseException:
                fsio.remove_tree(tmp)
                raise
            if self.writable or read_marker(self.path)["generation"] == generation:
                break
            self._arrays = None
        else:
            fsio.remove_tree(tmp)
            raise StoreError(f"{self.path} kept being compacted during the export; try again")
        try:
            os.rename(tmp, dest)
        except OSError as exc:
            fsio.remove_tree(tmp)
            raise StoreError(f"cannot export to {dest}: {exc}") from None
        fsio.fsync_path(dest.parent)
        return [i.id for i in selected]

    def disk_bytes(self) -> int:
        """Bytes the store's files take."""
        return fsio.dir_bytes(self.path)
