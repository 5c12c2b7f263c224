"""Per-episode checksums, and finding out exactly what is wrong with an episode that does not read back.

A save writes into the episode's commit record the CRC-32 of the rows it added to each array
(``crc32``: one per array of ``layout.ARRAYS``, in that order; 0 for no rows), computed from the
rows as written. A store on a real disk goes wrong in three ways: a chunk no longer decodes (emptied,
truncated, a damaged header), a chunk file is gone (zarr reads it back as fill values without a
word), or a chunk decodes into other values (a flipped byte in the compressed stream). Decoding
catches the first; the checksum the other two. Stores saved before checksums existed are checked
by decoding and by the presence of every chunk file, which vrimit always writes.
``raw/packet_ends`` is summed episode-locally (offsets from the episode's first raw byte), so
compact and export, which move an episode's rows, keep its checksums valid.
"""

from __future__ import annotations

import asyncio
import zlib
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from vrimit_tui.store.arrays import chunk_files, torn_chunks
from vrimit_tui.store.commit import CRC_KEY
from vrimit_tui.store.episode import EpisodeInfo
from vrimit_tui.store.errors import EpisodeDamagedError
from vrimit_tui.store.layout import ARRAYS

if TYPE_CHECKING:
    from zarr import AsyncArray


def rows_crc32(key: str, rows: np.ndarray, raw_bytes_start: int) -> int:
    """CRC-32 of one episode's rows of array ``key`` (little-endian bytes, C order)."""
    if key == "raw/packet_ends":
        rows = rows - raw_bytes_start
    arr = np.ascontiguousarray(rows)
    if arr.dtype.byteorder == ">":
        arr = arr.astype(arr.dtype.newbyteorder("<"))
    return zlib.crc32(arr)


def episode_crc32(blocks: Mapping[str, np.ndarray], raw_bytes_start: int) -> list[int]:
    """The ``crc32`` entry of a record, from the rows the episode adds to each array."""
    return [rows_crc32(s.key, blocks[s.key], raw_bytes_start) if len(blocks[s.key]) else 0 for s in ARRAYS]


def record_crc32(rec: Mapping[str, Any]) -> dict[str, int]:
    """A record's checksums by array key; empty for a record saved before checksums existed."""
    crcs = rec.get(CRC_KEY)
    return {} if crcs is None else {s.key: c for s, c in zip(ARRAYS, crcs, strict=True)}


def mismatched(rec: Mapping[str, Any], info: EpisodeInfo, got: Mapping[str, np.ndarray]) -> list[str]:
    """Keys of ``got`` (one episode's rows) whose checksum differs from the record's."""
    crcs = record_crc32(rec)
    start = info.spans.raw_bytes[0]
    return [k for k, rows in got.items() if k in crcs and rows_crc32(k, rows, start) != crcs[k]]


@dataclass(frozen=True, slots=True)
class Damage:
    """One thing wrong with one array of an episode."""

    array: str
    what: str

    def describe(self) -> str:
        return f"{self.array}: {self.what}"

    def to_json(self) -> dict[str, str]:
        return {"array": self.array, "problem": self.what}


@dataclass(frozen=True, slots=True)
class DamagedEpisode:
    """An episode whose rows do not read back as saved, and why."""

    id: str
    index: int
    status: str
    damage: tuple[Damage, ...]

    def to_json(self) -> dict[str, Any]:
        return {"id": self.id, "index": self.index, "status": self.status,
                "damage": [d.to_json() for d in self.damage]}


@dataclass(frozen=True, slots=True)
class VerifyReport:
    """What ``DemoStore.verify`` read and found."""

    episodes: int
    by_checksum: int
    """Episodes whose rows were compared with the checksums saved with them (the rest: decoding only)."""
    bytes_decoded: int
    damaged: tuple[DamagedEpisode, ...]
    wall_s: float
    mirrors: tuple[str, ...] = ()
    """What is wrong with the ``episode_ends`` arrays other tools read (``MIRRORS``): each disagrees with the
    commit record, or does not decode. A writable open rebuilds them from the commit."""

    def to_json(self) -> dict[str, Any]:
        return {"episodes": self.episodes, "by_checksum": self.by_checksum,
                "by_decoding_only": self.episodes - self.by_checksum, "bytes_decoded": self.bytes_decoded,
                "damaged": [d.to_json() for d in self.damaged], "mirrors": list(self.mirrors),
                "wall_s": round(self.wall_s, 3)}


async def _inspect_rows(arr: AsyncArray, key: str, a: int, b: int, crc: int | None,
                        raw_bytes_start: int) -> tuple[list[Damage], int]:
    """What is wrong with rows ``[a, b)`` of array ``key``, and how many bytes were decoded."""
    files = chunk_files(arr, a, b)
    missing = [name for _row, name, file in files if not file.is_file()]
    torn = torn_chunks(arr, a, b)
    if torn:
        return [Damage(key, "; ".join(torn))], 0
    try:
        rows = await arr.getitem(slice(a, b))
    except Exception:  # a codec may raise anything on bytes it did not write: find the chunks at fault
        c = int(arr.chunks[0])
        bad = []
        for lo, name, _file in files:
            try:
                await arr.getitem(slice(max(a, lo), min(b, lo + c)))
            except Exception as exc:  # the same: report it, whatever it is
                bad.append(f"chunk file {name} does not decode ({type(exc).__name__}: {exc})")
        return [Damage(key, "; ".join(bad) or "the rows do not decode")], 0
    if rows.shape[0] != b - a:
        return [Damage(key, f"holds {arr.shape[0]} rows; the episode's rows end at {b}")], int(rows.nbytes)
    gone = f"chunk file {', '.join(missing)} is missing (zarr reads it back as zeros)" if missing else ""
    if crc is not None:
        if rows_crc32(key, rows, raw_bytes_start) == crc:
            return [], int(rows.nbytes)
        return [Damage(key, gone or "the rows differ from the ones saved (CRC-32 mismatch): a chunk decodes "
                                    "into other values")], int(rows.nbytes)
    return ([Damage(key, gone)] if gone else []), int(rows.nbytes)


async def inspect_episode(arrays: Mapping[str, AsyncArray], info: EpisodeInfo, rec: Mapping[str, Any],
                          keys: Sequence[str] | None = None) -> tuple[list[Damage], int]:
    """Read every chunk of one episode (the arrays ``keys``, default all); its damage and the bytes decoded."""
    crcs = record_crc32(rec)
    jobs, damage = [], []
    for spec in ARRAYS:
        a, b = getattr(info.spans, spec.space)
        if b <= a or (keys is not None and spec.key not in keys):
            continue
        if spec.key not in arrays:
            damage.append(Damage(spec.key, "the array is missing"))
            continue
        jobs.append(_inspect_rows(arrays[spec.key], spec.key, a, b, crcs.get(spec.key), info.spans.raw_bytes[0]))
    found = await asyncio.gather(*jobs)
    return damage + [d for ds, _n in found for d in ds], sum(n for _ds, n in found)


def damaged_error(path: Path, episode_id: str, damage: Sequence[Damage]) -> EpisodeDamagedError:
    """The one-line error a command that reads a damaged episode ends with."""
    more = f" (and {len(damage) - 1} more)" if len(damage) > 1 else ""
    return EpisodeDamagedError(
        f"{path}: episode {episode_id} is damaged: {damage[0].describe()}{more}; `vrimit demos verify --store {path}` "
        f"lists every damaged episode, `vrimit demos discard --store {path} {episode_id}` leaves this one out",
        episode_id=episode_id, array=damage[0].array)
