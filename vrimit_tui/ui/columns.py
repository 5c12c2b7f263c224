"""Table columns that fit the terminal: each has a priority and may have a short form (a rate without its
interval); the most important columns are kept whole and the rest are left out, never cut into fragments.

A DataTable wider than the screen scrolls sideways and shows pieces of the last columns; picking the
columns for the width instead keeps every cell shown readable, and the screen lists what it left out.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

from rich.text import Text

CELL_PADDING = 2
"""A DataTable cell's padding: one space each side."""


@dataclass(frozen=True, slots=True)
class Column:
    """A table column: its header and priority (0 first; kept while there is room)."""

    label: str
    priority: float
    widen: float | None = None
    """The priority of widening it from its short form to its full form (None: right after adding it)."""

    @property
    def widen_rank(self) -> float:
        return self.priority + 0.5 if self.widen is None else self.widen


Cell = tuple[Text, Text | None]
"""A cell's full text and its short form (None: it has none)."""


def _width(texts: Sequence[Text | None], label: str) -> int:
    return max([len(label), *(t.cell_len for t in texts if t is not None)])


def fit(columns: Sequence[Column], rows: Sequence[Sequence[Cell]], width: int) -> list[tuple[int, bool]]:
    """The columns (index, short form?) that fit ``width`` cells, in table order. In the order of their
    ranks, each column is added in its short form and widened to its full form where the room left allows
    (what does not fit is skipped, and a later narrower one may still come in)."""
    full = [_width([r[i][0] for r in rows], c.label) for i, c in enumerate(columns)]
    short = [_width([r[i][1] or r[i][0] for r in rows], c.label) for i, c in enumerate(columns)]
    wishes = sorted([(c.priority, 0, i) for i, c in enumerate(columns)]
                    + [(c.widen_rank, 1, i) for i, c in enumerate(columns) if short[i] < full[i]])
    chosen: dict[int, bool] = {}
    used = 0
    for _rank, widen, i in wishes:
        if not widen and (used + short[i] + CELL_PADDING <= width or not chosen):
            chosen[i] = short[i] < full[i]
            used += short[i] + CELL_PADDING
        elif widen and chosen.get(i) and used + full[i] - short[i] <= width:
            chosen[i] = False
            used += full[i] - short[i]
    return sorted(chosen.items())


def pick(row: Sequence[Cell], shown: Sequence[tuple[int, bool]]) -> list[Text]:
    """The cells of ``row`` for the ``shown`` columns."""
    return [row[i][1] if is_short and row[i][1] is not None else row[i][0] for i, is_short in shown]


def left_out(columns: Sequence[Column], row: Sequence[Cell], shown: Sequence[tuple[int, bool]]) -> str:
    """``best* 0.28 @764 · note growing``: the row's cells the table leaves out or shortens at this width
    (but the first, which names the row)."""
    kept = dict(shown)
    parts = [f"{c.label} {row[i][0].plain}" for i, c in enumerate(columns)
             if i > 0 and (i not in kept or kept[i]) and row[i][0].plain not in ("", "–")]
    return " · ".join(parts)
