"""Whole episodes another tool appended to a store: found, refused, and taken in (``vrimit demos adopt``).

Someone who uses Diffusion Policy too may open a vrimit store with its ``ReplayBuffer`` (zarr,
``mode='a'``) and call ``add_episode``: that grows the ``data/`` arrays it is given along time and
appends the new end to ``meta/episode_ends``. vrimit writes there only mirrors of its commit, never
more ends than the commit has episodes, so more ends than committed episodes can only come from
such a writer. A vrimit writer then refuses to open (nothing is changed) until they are adopted:
committed as episodes of source ``external`` with their quality figures, without a trajectory or a
raw stream, ``t_s`` and ``lost`` filled in (demo-rate times, never lost) where the tool wrote none.
"""

from __future__ import annotations

import itertools
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from vrimit_tui.store import fsio
from vrimit_tui.store.arrays import RowsUnreadable, column_count, on_disk_rows, read_rows, zsync
from vrimit_tui.store.commit import Schema
from vrimit_tui.store.episode import Episode, normalized
from vrimit_tui.store.errors import EpisodeError, ForeignEpisodesError, StoreCorruptError
from vrimit_tui.store.layout import ARRAYS

if TYPE_CHECKING:
    from zarr import AsyncArray

REQUIRED = ("data/state", "data/action")
"""What a foreign episode must hold to be taken in; ``data/t_s`` and ``data/lost`` are filled in when absent."""
OPTIONAL = ("data/t_s", "data/lost")
_DATA_KEYS = frozenset(s.key for s in ARRAYS if s.space == "data")


@dataclass(frozen=True, slots=True)
class ForeignEpisodes:
    """Episodes ``meta/episode_ends`` lists past the committed ones."""

    start: int
    """Where the first of them starts in ``data/`` (the committed end)."""
    ends: tuple[int, ...]
    """The exclusive end of each in ``data/``."""
    unadoptable: str | None
    """Why they cannot be taken in as they are; None when they can."""
    other_arrays: tuple[str, ...]
    """``data/`` arrays vrimit does not know (another tool's keys); never touched."""

    @property
    def end(self) -> int:
        return self.ends[-1] if self.ends else self.start

    def describe(self) -> str:
        n = len(self.ends)
        rows = f"rows {self.start}–{self.end - 1} of data/" if self.end > self.start else "no rows"
        return f"{n} episode{'s' if n != 1 else ''} ({rows}) that vrimit did not save"

    def refusal(self, path: Path) -> str:
        them = "it" if len(self.ends) == 1 else "them"
        found = (f"{path}: meta/episode_ends lists {self.describe()}: another tool appended {them} "
                 "(Diffusion Policy's ReplayBuffer.add_episode writes this way). Nothing was changed. ")
        if self.unadoptable is None:
            return found + f"Take {them} in as vrimit episodes with `vrimit demos adopt --store {path}`"
        return found + f"vrimit cannot take {them} in: {self.unadoptable}. " + way_out(path)

    def to_json(self) -> dict[str, object]:
        return {"episodes": len(self.ends), "start": self.start, "ends": list(self.ends),
                "unadoptable": self.unadoptable, "other_arrays": list(self.other_arrays)}


def way_out(path: Path) -> str:
    """What to do with episodes another tool appended that vrimit cannot take in."""
    return (f"Set them aside with `vrimit demos adopt --store {path} --set-aside` (their rows are copied into "
            f"{path.name}.recovered/ beside the store, then cut from it), or drop them with Diffusion Policy's "
            "ReplayBuffer.drop_episode()")


def _row_ranges(rows: np.ndarray, offset: int, most: int = 6) -> str:
    """Row numbers as ranges (``12–17, 20``), the first ``most`` of them."""
    idx = (np.flatnonzero(rows) + offset).tolist()
    spans: list[list[int]] = []
    for i in idx:
        if spans and i == spans[-1][1] + 1:
            spans[-1][1] = i
        else:
            spans.append([i, i])
    text = ", ".join(f"{a}–{b}" if b > a else f"{a}" for a, b in spans[:most])
    return text + (f" and {len(spans) - most} more ranges" if len(spans) > most else "")


def bad_rows(part: dict[str, np.ndarray], lo: int) -> str:
    """Which rows (numbered in ``data/``) of one foreign episode break which rule, as far as the rows alone tell."""
    found = []
    for key in ("data/state", "data/action", "data/t_s"):
        if key in part and part[key].size:
            rows = part[key].reshape(len(part[key]), -1)
            bad = ~np.isfinite(rows).all(axis=1)
            if bad.any():
                found.append(f"{key} rows {_row_ranges(bad, lo)} hold NaN or inf")
    action = part.get("data/action")
    if action is not None and action.ndim == 2 and action.shape[1] >= 2:
        grip = action[:, -1]
        bad = (grip < 0) | (grip > 1)
        if bad.any():
            found.append(f"data/action rows {_row_ranges(bad, lo)} have a gripper opening outside [0, 1] "
                         f"({grip[bad].min():.4g} … {grip[bad].max():.4g})")
        bad = (np.abs(action[:, :-1]) > 2 * np.pi).any(axis=1)
        if bad.any():
            found.append(f"data/action rows {_row_ranges(bad, lo)} have joint targets beyond ±2π rad")
    t_s = part.get("data/t_s")
    if t_s is not None and len(t_s) > 1:
        bad = np.concatenate([[False], np.diff(t_s) < 0])
        if bad.any():
            found.append(f"data/t_s goes back in time at rows {_row_ranges(bad, lo)}")
    return "; ".join(found)


def pending_hint(path: Path, committed: int) -> int:
    """How many ends ``meta/episode_ends`` lists past ``committed`` episodes, from its JSON metadata alone."""
    try:
        meta = fsio.read_json(path / "meta" / "episode_ends" / ".zarray")
        shape = meta.get("shape") if isinstance(meta, dict) else None
        count = shape[0] if isinstance(shape, list) and shape else 0
    except StoreCorruptError:
        return 0
    return max(0, count - committed) if type(count) is int else 0


def other_arrays(path: Path) -> tuple[str, ...]:
    """The ``data/`` arrays of the store at ``path`` that vrimit does not own (another tool's keys)."""
    try:
        names = sorted(d.name for d in (path / "data").iterdir() if (d / ".zarray").is_file())
    except OSError:
        return ()
    return tuple(f"data/{n}" for n in names if f"data/{n}" not in _DATA_KEYS)


def find_foreign(path: Path, arrays: dict[str, AsyncArray], committed_ends: list[int]) -> ForeignEpisodes | None:
    """The episodes another tool appended to the store at ``path``, judged from ``meta/episode_ends`` and
    the data arrays' lengths; None when there are none."""
    mirror = arrays.get("meta/episode_ends")
    n = len(committed_ends)
    # Entries past its last chunk file are only a number in .zarray (damage the writer's mirror check repairs).
    listed_n = on_disk_rows(mirror) if mirror is not None else 0
    if listed_n <= n:
        return None
    start = committed_ends[-1] if committed_ends else 0
    others = other_arrays(path)
    try:
        listed = [int(e) for e in zsync(read_rows(arrays, [("meta/episode_ends", 0, listed_n)]))[0]]
    except RowsUnreadable as exc:
        return ForeignEpisodes(start, (), f"meta/episode_ends does not decode ({exc})", others)
    while len(listed) > n and listed[-1] == 0:
        listed.pop()  # fill values of a chunk past the real entries: no episode ends at row 0 after others
    if len(listed) <= n:
        return None
    if listed[:n] != committed_ends:
        return ForeignEpisodes(start, tuple(listed[n:]), "its first ends disagree with the episodes vrimit "
                               "saved, so the other tool rewrote rows of saved episodes", others)
    ends = tuple(listed[n:])
    reason = None
    if any(b <= a for a, b in itertools.pairwise((start, *ends))):
        reason = f"its ends {list(ends)} do not rise from {start}"
    for key in REQUIRED:
        have = arrays[key].shape[0] if key in arrays else 0
        if reason is None and have < ends[-1]:
            reason = f"{key} holds {have} rows, short of the {ends[-1]} they end at"
    return ForeignEpisodes(start, ends, reason, others)


def fill_value(arr: AsyncArray) -> object:
    """What vrimit writes into the rows it adds to an array it does not own: the array's zarr fill value
    (what zarr reads for rows never written), 0 where it has none."""
    value = getattr(arr.metadata, "fill_value", None)
    return 0 if value is None else value


def fill_writes(arrays: dict[str, AsyncArray], keys: Iterable[str], end: int) -> list[tuple[str, int, np.ndarray]]:
    """The rows that bring each array ``keys`` (another tool's, in ``data/``) up to ``end`` rows: its fill value.

    Diffusion Policy's ReplayBuffer asserts that every ``data/`` array is as long as the episodes; an
    array vrimit did not extend would make it refuse the store after the next save."""
    writes = []
    for key in keys:
        arr = arrays[key]
        have = int(arr.shape[0])
        if have < end:
            dtype = np.dtype(arr.dtype)
            writes.append((key, have, np.full((end - have, *arr.shape[1:]), fill_value(arr), dtype=dtype)))
    return writes


def _check_layout(path: Path, arrays: dict[str, AsyncArray], schema: Schema) -> None:
    for spec in ARRAYS:
        if spec.space != "data" or spec.key not in arrays:
            continue
        arr = arrays[spec.key]
        cols = column_count(spec, schema)
        want = () if cols is None else (cols,)
        if arr.dtype != np.dtype(spec.dtype) or tuple(arr.shape[1:]) != want:
            raise ForeignEpisodesError(
                f"{path}: {spec.key} holds {arr.dtype} rows of shape {tuple(arr.shape[1:])}, where the store's "
                f"layout has {spec.dtype} of shape {want}: the episodes another tool appended cannot be taken in; "
                f"nothing was changed. {way_out(path)}")


def read_foreign(path: Path, arrays: dict[str, AsyncArray], found: ForeignEpisodes, schema: Schema, *, task: str,
                 demo_rate_hz: float, operator: str, created_unix_s: float) -> tuple[list[Episode], list[str]]:
    """The foreign episodes as normalized ``Episode``s of source ``external``, and the optional arrays
    (``t_s``, ``lost``) whose rows must be written: the other tool wrote none, or no times that advance."""
    _check_layout(path, arrays, schema)
    a, b = found.start, found.end
    present = [k for k in (*REQUIRED, *OPTIONAL) if k in arrays and arrays[k].shape[0] >= b]
    filled = [k for k in OPTIONAL if k not in present]
    try:
        rows = dict(zip(present, zsync(read_rows(arrays, [(k, a, b) for k in present])), strict=True))
    except RowsUnreadable as exc:
        raise ForeignEpisodesError(f"{path}: the rows another tool appended do not decode ({exc}); "
                                   f"nothing was changed. {way_out(path)}") from None
    episodes = []
    for lo, hi in itertools.pairwise((a, *found.ends)):
        k = hi - lo
        part = {key: block[lo - a: hi - a] for key, block in rows.items()}
        t_s = part.get("data/t_s")
        if t_s is None or (k > 1 and not np.all(np.diff(t_s) > 0)):
            # Absent, or not a time base: a key first given in a later episode grows as zeros under earlier ones.
            t_s = np.arange(k, dtype=np.float64) / demo_rate_hz
            if "data/t_s" not in filled:
                filled.append("data/t_s")
        ep = Episode(
            task=task, state_names=schema.state_names, action_names=schema.action_names,
            state=part["data/state"], action=part["data/action"], t_s=t_s,
            lost=part.get("data/lost", np.zeros(k, dtype=bool)), operator=operator, source="external",
            demo_rate_hz=demo_rate_hz, created_unix_s=created_unix_s,
        )
        try:
            episodes.append(normalized(ep))
        except EpisodeError as exc:
            rows_named = bad_rows(part, lo)
            raise EpisodeError(f"{path}: the episode another tool appended at rows {lo}–{hi - 1} of data/ cannot "
                               f"be taken in: {exc.message}{f' ({rows_named})' if rows_named else ''}; nothing was "
                               f"changed. {way_out(path)}") from None
    return episodes, filled


def adoption_details(found: ForeignEpisodes, ids: list[str], filled: list[str]) -> str:
    """The notice after an adoption: what was taken in, what was filled in, what was left alone."""
    text = f"took in {found.describe()} as {', '.join(ids)} (source external, no trajectory or raw stream)"
    if filled:
        text += (f"; wrote {' and '.join(filled)} (demo-rate times, never lost) where the other tool wrote none "
                 "or no times that advance")
    if found.other_arrays:
        text += (f"; {', '.join(found.other_arrays)} kept as the other tool wrote it (not a vrimit array: every "
                 "later save extends it with its fill value, so a ReplayBuffer reader finds it as long as the others)")
    return text

