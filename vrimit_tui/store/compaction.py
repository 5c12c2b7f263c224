"""Whole-store copies: compact and export build a complete new store beside the old one.

A copy's commit is written last (``building`` stays True until then), so a half copy is never
taken for a store. Compact swaps its copy in with one ``renameat2(RENAME_EXCHANGE)``, or two
renames where the system has none; a writer that finds those two renames interrupted finishes
or undoes them (``finish_interrupted_swap``).
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from vrimit_tui.errors import StoreError
from vrimit_tui.store import fsio
from vrimit_tui.store.arrays import (
    RowsUnreadable,
    append_rows,
    check_widths,
    column_count,
    create_episode_arrays,
    init_layout,
    open_arrays,
    read_rows,
    zsync,
)
from vrimit_tui.store.commit import SPACE_INDEX, ZERO_ENDS, Schema, read_holder, read_marker
from vrimit_tui.store.episode import EpisodeInfo
from vrimit_tui.store.errors import StoreCorruptError
from vrimit_tui.store.integrity import damaged_error, inspect_episode, mismatched
from vrimit_tui.store.layout import ARRAYS, COMMIT_KEY, MIRRORS, SPACES, ArraySpec

if TYPE_CHECKING:
    from vrimit_tui.store.store import DemoStore

COMPACT_TAG = "vrimit-compact"
COMPACT_OLD_TAG = "vrimit-compact-old"
NEW_TAG = "vrimit-new"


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


def sibling(path: Path, tag: str) -> Path:
    """The hidden directory ``.<name>.<tag>`` beside ``path``, where a copy is built before it is renamed in."""
    return path.parent / f".{path.name}.{tag}"


def _is_complete_copy(path: Path) -> bool:
    """True for a store directory whose commit is final (a compact/export copy that was finished)."""
    try:
        read_marker(path)
        meta = fsio.read_json(path / "meta" / ".zattrs")
    except StoreError:
        return False
    commit = meta.get(COMMIT_KEY) if isinstance(meta, dict) else None
    return isinstance(commit, dict) and commit.get("building") is False


def swap_in(new: Path, path: Path) -> tuple[bool, Path]:
    """Put the complete copy ``new`` at ``path``. Returns whether one atomic exchange did it, and
    where the old store now lies (for the caller to remove)."""
    atomic = fsio.exchange_dirs(new, path)
    old = new
    if not atomic:
        # No atomic exchange here: two renames, undone or finished by the next writer if killed between.
        old = sibling(path, COMPACT_OLD_TAG)
        os.rename(path, old)
        fsio.fsync_path(path.parent)
        os.rename(new, path)
    fsio.fsync_path(path.parent)
    return atomic, old


def finish_interrupted_swap(path: Path) -> str | None:
    """Put a store back at ``path`` after a kill between the two renames of a non-atomic swap."""
    new, old = sibling(path, COMPACT_TAG), sibling(path, COMPACT_OLD_TAG)
    if not old.is_dir():
        return None
    lock = fsio.DirLock.try_acquire(old)
    if lock is None:
        raise fsio.locked_error(path, read_holder(old))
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


def _row_bytes(spec: ArraySpec, schema: Schema) -> int:
    return np.dtype(spec.dtype).itemsize * (column_count(spec, schema) or 1)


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


def _check_batch(src: DemoStore, batch: Sequence[EpisodeInfo], lo: Sequence[int],
                 got: dict[str, np.ndarray] | None) -> None:
    """EpisodeDamagedError for the first episode of ``batch`` whose rows (``got``, read from ``lo``) did not
    decode or differ from their checksums: a copy never carries damage on silently."""
    records = src._commit["episodes"]
    for info in batch:
        rec = records[info.index]
        if got is not None:
            part = {}
            for spec in ARRAYS:
                a, b = getattr(info.spans, spec.space)
                if b > a and spec.key in got:
                    offset = lo[SPACE_INDEX[spec.space]]
                    part[spec.key] = got[spec.key][a - offset: b - offset]
            if not mismatched(rec, info, part):
                continue
        damage, _n = zsync(inspect_episode(src._zarrays(), info, rec))
        if damage:
            raise damaged_error(src.path, info.id, damage)
    if got is None:
        raise StoreCorruptError(f"{src.path}: cannot read the rows of {batch[0].id} … {batch[-1].id}; "
                                "the store is damaged")


def build_copy(src: DemoStore, infos: Sequence[EpisodeInfo], dest: Path, *, generation: int, next_serial: int,
               created: str) -> None:
    """Write a complete store at ``dest`` holding ``infos`` of ``src``; its commit is written last."""
    schema = src.schema
    assert schema is not None  # callers pass at least one episode, so the source has a schema
    opts = src.options
    commit = {"generation": generation, "seq": 0, "next_serial": next_serial, "building": True,
              "schema": schema.to_json(), "episodes": []}
    src_arrays = src._zarrays()
    check_widths(src.path, src_arrays, schema)
    init_layout(dest, generation=generation, commit=commit, created=created, durable=False, options=opts)
    create_episode_arrays(dest, schema, opts)
    keys = [k for k, _s in MIRRORS] + [s.key for s in ARRAYS]
    dst_arrays = zsync(open_arrays(dest, keys, read_only=False))
    records = []
    offset = list(ZERO_ENDS)
    for batch in _batches(infos, schema, opts.copy_batch_bytes):
        first, last = batch[0].spans, batch[-1].spans
        lo = [first.data[0], first.traj[0], first.raw_packets[0], first.raw_bytes[0]]
        hi = [last.data[1], last.traj[1], last.raw_packets[1], last.raw_bytes[1]]
        reads = [(s.key, lo[SPACE_INDEX[s.space]], hi[SPACE_INDEX[s.space]]) for s in ARRAYS]
        nonempty = [r for r in reads if r[2] > r[1]]
        try:
            got = dict(zip([r[0] for r in nonempty], zsync(read_rows(src_arrays, nonempty)), strict=True))
        except RowsUnreadable:
            got = None
        _check_batch(src, batch, lo, got)
        assert got is not None  # _check_batch raised otherwise
        if "raw/packet_ends" in got:
            got["raw/packet_ends"] = got["raw/packet_ends"] - lo[3] + offset[3]
        writes = [(s.key, offset[SPACE_INDEX[s.space]], got[s.key]) for s in ARRAYS if s.key in got]
        zsync(append_rows(dst_arrays, writes))
        for info in batch:
            rec = dict(src._commit["episodes"][info.index])
            spans = (info.spans.data, info.spans.traj, info.spans.raw_packets, info.spans.raw_bytes)
            rec["ends"] = [offset[i] + (spans[i][1] - lo[i]) for i in range(4)]
            records.append(rec)
        offset = [offset[i] + hi[i] - lo[i] for i in range(4)]
    ends = np.array([r["ends"][:3] for r in records], dtype=np.int64).reshape(-1, 3)
    if len(ends):
        zsync(append_rows(dst_arrays, [(k, 0, ends[:, i].copy()) for i, (k, _s) in enumerate(MIRRORS)]))
    commit = dict(commit, building=False, episodes=records)
    fsio.write_json(dest / "meta" / ".zattrs", {COMMIT_KEY: commit}, durable=False)
    if opts.durable:
        fsio.fsync_tree(dest)
