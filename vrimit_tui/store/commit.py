"""The commit record and the root marker: reading and checking the files that say what a store holds.

The commit record (``meta/.zattrs``) is the only truth: the schema, one record per episode with
its exclusive row ends, and a generation that must match the root marker's. Everything here
reads JSON only, no zarr, so listing a store stays cheap.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from vrimit_tui.errors import StoreError
from vrimit_tui.store import fsio
from vrimit_tui.store.episode import SOURCES, STATUSES, EpisodeInfo, Quality, Spans
from vrimit_tui.store.errors import ForeignDirectoryError, StoreCorruptError
from vrimit_tui.store.layout import ARRAYS, COMMIT_KEY, FORMAT_NAME, FORMAT_VERSION, MARKER_KEY, SPACES, WRITER_KEY

Ends = tuple[int, int, int, int]
"""Exclusive row ends in the four spaces (data, traj, raw_packets, raw_bytes)."""
ZERO_ENDS: Ends = (0, 0, 0, 0)
SPACE_INDEX: dict[str, int] = {s: i for i, s in enumerate(SPACES)}
CRC_KEY = "crc32"
"""An episode record's checksums: the CRC-32 of its rows in each array of ``ARRAYS`` (see ``integrity``)."""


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


def iso_utc(unix_s: float) -> str:
    """``unix_s`` as ISO 8601 UTC with milliseconds, the ``created`` format of markers and records."""
    ms = round((unix_s % 1.0) * 1000) % 1000
    return time.strftime("%Y-%m-%dT%H:%M:%S", time.gmtime(unix_s)) + f".{ms:03d}Z"


def new_marker(generation: int, created: str) -> dict[str, Any]:
    """The root marker of a store of ``generation``."""
    return {"format": FORMAT_NAME, "version": FORMAT_VERSION, "generation": generation, "created": created}


def read_marker(path: Path) -> dict[str, Any]:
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


def read_holder(path: Path) -> fsio.Holder | None:
    """The writer named in the root attributes at ``path`` (the last one to take the lock), if any."""
    try:
        attrs = fsio.read_json(path / ".zattrs")
    except StoreError:
        return None
    return fsio.Holder.from_json(attrs.get(WRITER_KEY)) if isinstance(attrs, dict) else None


def parse_commit(meta: Any, path: Path) -> dict[str, Any]:
    """The commit record in the parsed ``meta/.zattrs`` of the store at ``path``; StoreCorruptError if malformed."""
    commit = meta.get(COMMIT_KEY) if isinstance(meta, dict) else None
    if not isinstance(commit, dict):
        raise StoreCorruptError(f"{path}/meta/.zattrs holds no commit record; the store is damaged")
    try:
        ok = (isinstance(commit["generation"], int) and isinstance(commit["seq"], int)
              and isinstance(commit["next_serial"], int) and isinstance(commit["episodes"], list))
    except KeyError:
        ok = False
    if not ok or not _valid_schema(commit.get("schema")) or (commit["episodes"] and not commit.get("schema")):
        raise StoreCorruptError(f"{path}/meta/.zattrs has a malformed commit record; the store is damaged")
    return commit


def _valid_schema(schema: Any) -> bool:
    """None or empty (no episode yet), else lists of at least 1 state and 2 action names."""
    if not schema:
        return schema is None or schema == {}
    if not isinstance(schema, dict):
        return False
    names = [schema.get("state_names"), schema.get("action_names")]
    return all(isinstance(n, list) and len(n) >= least and all(isinstance(x, str) for x in n)
               for n, least in zip(names, (1, 2), strict=True))


def parse_crc32(value: Any) -> list[int] | None:
    """The checksums of a record's ``crc32`` entry (None when it has none); ValueError if malformed."""
    if value is None:
        return None
    if not isinstance(value, list) or len(value) != len(ARRAYS) or not all(
            type(v) is int and 0 <= v < 1 << 32 for v in value):
        raise ValueError(f"crc32 must list {len(ARRAYS)} 32-bit checksums")
    return value


def info_from_record(rec: dict[str, Any], index: int, prev: Ends, path: Path) -> EpisodeInfo:
    """The metadata of episode ``index`` from its commit record; ``prev``: the previous episode's ends."""
    try:
        if not isinstance(rec, dict):
            raise TypeError("not an object")
        ends = tuple(rec["ends"])
        if len(ends) != 4 or not all(type(e) is int for e in ends) or any(
                e < p for e, p in zip(ends, prev, strict=True)):
            raise ValueError("ends must be 4 integers that never go backwards")
        if rec["status"] not in STATUSES or rec["source"] not in SOURCES or rec["success"] not in (True, False, None):
            raise ValueError("status, source or success has a value vrimit never writes")
        if rec["seed"] is not None and type(rec["seed"]) is not int:
            raise ValueError("seed must be an integer or null")
        parse_crc32(rec.get(CRC_KEY))
        return EpisodeInfo(
            id=str(rec["id"]), index=index, task=str(rec["task"]), operator=str(rec["operator"]),
            label=str(rec["label"]), status=rec["status"], success=rec["success"], source=rec["source"],
            created=str(rec["created"]), duration_s=float(rec["duration_s"]), n_pairs=ends[0] - prev[0],
            n_ticks=ends[1] - prev[1], n_packets=ends[2] - prev[2], n_raw_bytes=ends[3] - prev[3],
            demo_rate_hz=float(rec["demo_rate_hz"]), seed=rec["seed"], quality=Quality.from_json(rec["quality"]),
            spans=Spans(*((p, e) for p, e in zip(prev, ends, strict=True))),
        )
    except (KeyError, TypeError, ValueError, AttributeError, OverflowError) as exc:
        raise StoreCorruptError(f"{path}: episode record {index} is malformed ({exc}); the store is damaged") from None
