"""A bordered terminal plot (plotext braille lines) that repaints only its changed lines, and never crashes.

The plot is drawn by textual-plotext's ``Plot`` figure into text, which goes through the same
line-diffing ``Body`` as every panel, so a redraw costs only the rows that changed on an SSH link.
Work per draw is bounded: each series is cut to about two points per column, keeping each bucket's
minimum and maximum (a spike survives), and nothing is drawn again unless the data or the size
changed. A plot that cannot be drawn says "plot unavailable" and why, in its own box.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from rich.text import Text
from textual.app import ComposeResult
from textual.containers import Vertical

from vrimit_tui.ui.widgets.panel import Body

POINTS_PER_COLUMN = 2


@dataclass(frozen=True)
class Series:
    """One line of a plot: ``y`` against ``x``, in a terminal colour name (``cyan``, ``yellow``, ``gray``…)."""

    label: str
    x: Sequence[float]
    y: Sequence[float]
    color: str = "cyan"
    marker: str = "braille"
    high: Sequence[float] | None = None
    """A band: the area from ``y`` up to ``high`` is shaded with ``marker`` (a lone point is a short bar)."""


BAND_MARKER = "░"
"""Shading, not a line: a band drawn as two dotted bounds read as grid lines."""
BAND_LABEL = "95% Wilson"


def success_series(x: Sequence[float], success: Sequence[float], low: Sequence[float], high: Sequence[float],
                   color: str = "cyan") -> list[Series]:
    """A success curve over its 95 % Wilson band, shaded (grey ``░``, in the legend) under the line."""
    band = [Series(BAND_LABEL, x, low, "gray", BAND_MARKER, high)] if len(low) and len(high) else []
    return [*band, Series("success", x, success, color)]


def band_points(x: Sequence[float], low: Sequence[float], high: Sequence[float], width: int, height: int,
                y_span: float) -> tuple[np.ndarray, np.ndarray]:
    """Points that fill the band between ``low`` and ``high`` at the plot's resolution: about one per
    column along x (linearly between the given points) and one per row up each column."""
    xa, lo, hi = (np.asarray(v, dtype=np.float64) for v in (x, low, high))
    keep = np.isfinite(xa) & np.isfinite(lo) & np.isfinite(hi)
    xa, lo, hi = xa[keep], lo[keep], hi[keep]
    if not xa.size:
        return xa, xa
    order = np.argsort(xa)
    xa, lo, hi = xa[order], lo[order], hi[order]
    cols = xa if xa.size == 1 else np.linspace(xa[0], xa[-1], max(2, width))
    lows, highs = np.interp(cols, xa, lo), np.interp(cols, xa, hi)
    step = max(y_span, 1e-9) / max(1, height)
    out_x, out_y = [], []
    for c, a, b in zip(cols, lows, highs, strict=True):
        ys = np.arange(min(a, b), max(a, b) + step / 2, step)
        out_x.append(np.full(ys.size, c))
        out_y.append(ys)
    return np.concatenate(out_x), np.concatenate(out_y)


def downsample(x: Sequence[float], y: Sequence[float], buckets: int) -> tuple[np.ndarray, np.ndarray]:
    """``x``, ``y`` cut into ``buckets`` runs of consecutive points, each kept as its minimum and its maximum
    (in x order), so a series of any length costs at most ``2 × buckets`` points and keeps its extremes.
    Non-finite points are dropped."""
    xa, ya = np.asarray(x, dtype=np.float64), np.asarray(y, dtype=np.float64)
    keep = np.isfinite(xa) & np.isfinite(ya)
    xa, ya = xa[keep], ya[keep]
    if buckets < 1 or xa.size <= 2 * buckets:
        return xa, ya
    out_x, out_y = [], []
    for idx in np.array_split(np.arange(xa.size), buckets):
        lo, hi = idx[np.argmin(ya[idx])], idx[np.argmax(ya[idx])]
        for i in sorted({int(lo), int(hi)}):
            out_x.append(xa[i])
            out_y.append(ya[i])
    return np.array(out_x), np.array(out_y)


class PlotPanel(Vertical):
    """``plot(series, …)`` draws; the same data at the same size is not drawn again."""

    def __init__(self, title: str, *, id: str | None = None) -> None:
        super().__init__(id=id)
        self.border_title = title
        self.body = Body()
        self._args: tuple | None = None
        self._key: object = None

    def compose(self) -> ComposeResult:
        yield self.body

    @property
    def text(self) -> str:
        """The plain text on the plot now."""
        return self.body.content.plain

    def plot(self, series: Sequence[Series], *, x_label: str = "", y_range: tuple[float, float] | None = None,
             y_log: bool = False, hlines: Sequence[tuple[float, str]] = (), empty: str = "no data yet") -> None:
        """Draw ``series`` (``hlines``: (y, colour) reference lines such as a success threshold; ``y_log``: a
        logarithmic y axis, for a loss); with no point to draw, show ``empty`` instead."""
        self._args = (tuple(series), x_label, y_range, y_log, tuple(hlines), empty)
        self._draw()

    def message(self, text: str) -> None:
        """Show ``text`` instead of a plot."""
        self._args = None
        self._key = ("message", text)
        self.body.set(Text(text, style="dim"))

    def on_resize(self) -> None:
        if self._args is not None:
            self._draw()

    def _draw(self) -> None:
        assert self._args is not None
        series, x_label, y_range, y_log, hlines, empty = self._args
        width, height = self.body.content_size.width, self.body.content_size.height
        key = (width, height, x_label, y_range, y_log, hlines, empty,
               tuple((s.label, s.color, s.marker, tuple(s.x), tuple(s.y)) for s in series))
        if key == self._key or width <= 0 or height <= 0:
            return
        self._key = key
        try:
            text = _render(series, width, height, x_label, y_range, y_log, hlines, empty)
        except Exception as exc:  # a plot is never worth the app: plotext raises on odd data and sizes
            text = Text(f"plot unavailable ({type(exc).__name__}: {exc})", style="dim")
        self.body.set(text)


def _render(series: Sequence[Series], width: int, height: int, x_label: str, y_range: tuple[float, float] | None,
            y_log: bool, hlines: Sequence[tuple[float, str]], empty: str) -> Text:
    from textual_plotext.plot import Plot

    if width < 20 or height < 5:
        return Text("(too small for a plot)", style="dim")
    span = (y_range[1] - y_range[0]) if y_range is not None else 1.0
    cut = [(s, *(band_points(s.x, s.y, s.high, width, height, span) if s.high is not None
                 else downsample(s.x, s.y, max(1, width * POINTS_PER_COLUMN // 2)))) for s in series]
    if y_log:  # a log axis has no room for zero or below
        cut = [(s, x[y > 0], y[y > 0]) for s, x, y in cut]
    cut = [(s, x, y) for s, x, y in cut if x.size]
    if not cut:
        return Text(empty, style="dim")
    plt = Plot()
    plt.plotsize(width, height)
    plt.theme("clear")
    for s, x, y in cut:
        draw = plt.scatter if s.high is not None else plt.plot
        draw(x.tolist(), y.tolist(), label=s.label or None, color=s.color, marker=s.marker)
    for y_value, color in hlines:
        plt.hline(y_value, color)
    if y_range is not None:
        plt.ylim(*y_range)
    if y_log:
        plt.yscale("log")
    if x_label:
        plt.xlabel(x_label)
    return Text.from_ansi(plt.build().rstrip("\n"), no_wrap=True)
