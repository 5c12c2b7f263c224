"""A braille dot canvas: 2×4 dots per terminal cell, drawn in layers, rendered as Rich text.

A braille cell is square-ish dots at the terminal's 1:2 cell aspect, so a projection drawn at
one scale on both axes keeps the arm's true proportions. Each cell takes the style of the
highest layer that set one of its dots, so a target stays visible where the arm crosses it.
"""

from __future__ import annotations

import math

from rich.style import Style
from rich.text import Text

_BRAILLE_BASE = 0x2800
# Bit of each dot (column, row) in a braille cell, per the Unicode braille pattern block.
_DOT_BITS = ((0x01, 0x02, 0x04, 0x40), (0x08, 0x10, 0x20, 0x80))


class BrailleCanvas:
    """``cols × rows`` cells, ``2·cols × 4·rows`` dots; (0, 0) is the top-left dot."""

    def __init__(self, cols: int, rows: int) -> None:
        self.cols = max(1, cols)
        self.rows = max(1, rows)
        self.width = 2 * self.cols
        self.height = 4 * self.rows
        self._bits = [0] * (self.cols * self.rows)
        self._layer = [-1] * (self.cols * self.rows)
        self._text: dict[int, tuple[str, int]] = {}

    def dot(self, x: float, y: float, layer: int = 0) -> None:
        """Set the dot nearest (x, y) in dot coordinates; off-canvas dots are ignored."""
        xi, yi = round(x), round(y)
        if not (0 <= xi < self.width and 0 <= yi < self.height):
            return
        cell = (yi // 4) * self.cols + xi // 2
        self._bits[cell] |= _DOT_BITS[xi % 2][yi % 4]
        if layer > self._layer[cell]:
            self._layer[cell] = layer

    def line(self, x0: float, y0: float, x1: float, y1: float, layer: int = 0, dash: int = 0) -> None:
        """Dots along the segment (x0, y0)–(x1, y1); ``dash`` > 0 leaves every other run of that many dots."""
        n = max(1, round(max(abs(x1 - x0), abs(y1 - y0))))
        for k in range(n + 1):
            if dash and (k // dash) % 2:
                continue
            f = k / n
            self.dot(x0 + (x1 - x0) * f, y0 + (y1 - y0) * f, layer)

    def rect(self, x0: float, y0: float, x1: float, y1: float, layer: int = 0, dash: int = 0) -> None:
        """The outline of the box with corners (x0, y0) and (x1, y1)."""
        self.line(x0, y0, x1, y0, layer, dash)
        self.line(x1, y0, x1, y1, layer, dash)
        self.line(x1, y1, x0, y1, layer, dash)
        self.line(x0, y1, x0, y0, layer, dash)

    def corners(self, x0: float, y0: float, x1: float, y1: float, arm: float, layer: int = 0) -> None:
        """The four corners of a box as brackets ``arm`` dots long: a frame that does not clutter."""
        for cx, sx in ((x0, 1), (x1, -1)):
            for cy, sy in ((y0, 1 if y1 >= y0 else -1), (y1, -1 if y1 >= y0 else 1)):
                self.line(cx, cy, cx + sx * arm, cy, layer)
                self.line(cx, cy, cx, cy + sy * arm, layer)

    def polygon(self, points: list[tuple[float, float]], layer: int = 0, dash: int = 0) -> None:
        """The closed outline through ``points`` (dot coordinates)."""
        for (x0, y0), (x1, y1) in zip(points, [*points[1:], points[0]], strict=True):
            self.line(x0, y0, x1, y1, layer, dash)

    def circle(self, x: float, y: float, r: float, layer: int = 0) -> None:
        """The outline of a circle of radius ``r`` dots (its centre dot when smaller than one dot)."""
        n = max(8, round(6 * r))
        self.polygon([(x + r * math.cos(2 * math.pi * k / n), y + r * math.sin(2 * math.pi * k / n))
                      for k in range(n)], layer)

    def disc(self, x: float, y: float, r: float, layer: int = 0) -> None:
        """A filled disc of radius ``r`` dots (at least its centre dot)."""
        ri = max(0, round(r))
        for dy in range(-ri, ri + 1):
            for dx in range(-ri, ri + 1):
                if dx * dx + dy * dy <= r * r + 0.25:
                    self.dot(x + dx, y + dy, layer)
        self.dot(x, y, layer)

    def text(self, col: int, row: int, label: str, layer: int = 0) -> None:
        """Write ``label`` into whole cells from (col, row); text wins over dots in those cells."""
        for k, ch in enumerate(label):
            c = col + k
            if 0 <= c < self.cols and 0 <= row < self.rows:
                self._text[row * self.cols + c] = (ch, layer)

    def render(self, styles: dict[int, Style | str]) -> list[Text]:
        """One Rich ``Text`` per cell row; ``styles`` maps a layer to its style (missing: no style).

        Blank cells take the style of the run they sit in, so a row costs one style change per
        change of layer, not per gap: that is most of the bytes a terminal link carries.
        """
        lines = []
        for row in range(self.rows):
            line = Text(no_wrap=True, overflow="crop")
            run, run_layer = [], None
            for c in range(self.cols):
                cell = row * self.cols + c
                if cell in self._text:
                    ch, layer = self._text[cell]
                else:
                    bits = self._bits[cell]
                    if not bits:  # a blank looks the same in any style: it joins the run it is in
                        run.append(" ")
                        continue
                    ch, layer = chr(_BRAILLE_BASE + bits), self._layer[cell]
                if layer != run_layer and run:
                    line.append("".join(run), styles.get(run_layer, "") if run_layer is not None else "")
                    run = []
                run_layer = layer
                run.append(ch)
            if run:
                line.append("".join(run), styles.get(run_layer, "") if run_layer is not None else "")
            lines.append(line)
        return lines
