"""The arm view: a top (x–y) and a side (x–z) projection of the arm, drawn in braille at one scale.

The simulator is headless and the operator remote, so this is how they see what the arm does:
its links as a stick figure, the fingers' opening, the TCP, the workspace box the target is
clamped into, and the task's goal and object. Both views share the x axis and its ruler in cm.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass

import numpy as np
from rich.text import Text

from vrimit_tui.engine.telemetry import Telemetry
from vrimit_tui.robot.model import ARM_POINTS
from vrimit_tui.ui.canvas import BrailleCanvas
from vrimit_tui.ui.widgets.panel import Panel

_P = {name: i for i, name in enumerate(ARM_POINTS)}
_CHAIN = ("base", "shoulder", "elbow", "wrist", "flange", "gripper")
X_RANGE_M = (-0.20, 0.65)
"""Drawn x extent [m]: the elbow swings behind the base, the workspace reaches 0.6 m."""
Y_RANGE_M = (-0.35, 0.35)
Z_RANGE_M = (-0.02, 0.62)

WORKSPACE, TABLE, ARM, FINGERS, TCP, GOAL, OBJECT = range(7)
"""Drawing layers, lowest first: a higher layer's style wins in a shared cell."""


@dataclass(frozen=True, slots=True)
class Box:
    """The workspace box the TCP target is clamped into, base frame [m]."""

    lo: tuple[float, float, float]
    hi: tuple[float, float, float]


class ArmView(Panel):
    """Draws a snapshot's arm; ``show(t)`` repaints only when the picture changed at dot resolution."""

    def __init__(self, workspace: Box, *, id: str | None = None) -> None:
        super().__init__("Arm", id=id)
        self.workspace = workspace
        self._t: Telemetry | None = None

    def _layout(self) -> tuple[int, int, float]:
        """(columns per view, canvas rows, metres per dot) for the current size: one scale for both views."""
        width, height = self.body.content_size.width, self.body.content_size.height
        view_cols, rows = max(1, (width - 1) // 2), max(1, height - 2)
        scale = max((X_RANGE_M[1] - X_RANGE_M[0]) / (2 * view_cols),
                    (Y_RANGE_M[1] - Y_RANGE_M[0]) / (4 * rows), (Z_RANGE_M[1] - Z_RANGE_M[0]) / (4 * rows))
        return view_cols, rows, scale

    def on_resize(self) -> None:
        self.border_title = f"Arm · 1 dot ≈ {100 * self._layout()[2]:.1f} cm"
        if self._t is not None:
            self.show(self._t, force=True)

    def show(self, t: Telemetry, force: bool = False) -> None:
        self._t = t
        super().show(t, force)

    def compose_text(self, t: Telemetry) -> Text:
        width, height = self.body.content_size.width, self.body.content_size.height
        if width < 20 or height < 4:
            return Text("(too small for the arm view)", style="dim")
        view_cols, rows, scale = self._layout()
        arm_style = "bold cyan" if t.engaged else "yellow"
        styles = {WORKSPACE: "grey50", TABLE: "grey62", ARM: arm_style, FINGERS: arm_style, TCP: "bold white",
                  GOAL: "bold green", OBJECT: "bold red"}
        top = self._draw(t, view_cols, rows, scale, vertical=1)
        side = self._draw(t, view_cols, rows, scale, vertical=2)
        gap = " " * (width - 2 * view_cols)
        title = Text("top", style="bold").append(" x→ y↑", style="dim")
        title.append(" " * max(1, view_cols - len(title.plain) + len(gap)))
        title.append("side", style="bold").append(" x→ z↑", style="dim")
        lines = [title]
        for a, b in zip(top.render(styles), side.render(styles), strict=True):
            lines.append(Text.assemble(a, gap, b))
        ruler = _ruler(view_cols, scale)
        lines.append(Text.assemble((ruler, "dim"), gap, (ruler, "dim")))
        return Text("\n").join(lines)

    def _draw(self, t: Telemetry, cols: int, rows: int, scale: float, vertical: int) -> BrailleCanvas:
        """One projection: horizontal = base x, vertical = base y (top view) or z (side view)."""
        canvas = BrailleCanvas(cols, rows)
        v_range = Y_RANGE_M if vertical == 1 else Z_RANGE_M
        v_mid = (v_range[0] + v_range[1]) / 2

        def to_dots(p: np.ndarray | tuple[float, ...]) -> tuple[float, float]:
            return (p[0] - X_RANGE_M[0]) / scale, canvas.height / 2 - (p[vertical] - v_mid) / scale

        lo, hi = self.workspace.lo, self.workspace.hi
        x0, y0 = to_dots((lo[0], lo[1], lo[2]))
        x1, y1 = to_dots((hi[0], hi[1], hi[2]))
        canvas.corners(x0, y0, x1, y1, 3, WORKSPACE)
        if vertical == 2:
            _, ty = to_dots((0.0, 0.0, 0.0))
            canvas.line(0, ty, canvas.width - 1, ty, TABLE)
        pts = t.arm_points_m
        bx, by = to_dots(pts[_P["base"]])
        canvas.rect(bx - 1, by - 1, bx + 1, by + 1, ARM)
        for a, b in itertools.pairwise(_CHAIN):
            canvas.line(*to_dots(pts[_P[a]]), *to_dots(pts[_P[b]]), ARM)
        grip = to_dots(pts[_P["gripper"]])
        tcp = pts[_P["tcp"]]
        for finger in ("finger_left", "finger_right"):
            f = pts[_P[finger]]
            tip = f + (tcp - pts[_P["gripper"]]) * 0.25
            canvas.line(*grip, *to_dots(f), FINGERS)
            canvas.line(*to_dots(f), *to_dots(tip), FINGERS)
        canvas.disc(*to_dots(tcp), 1.0, TCP)
        if np.all(np.isfinite(t.goal_pos_m)):
            canvas.disc(*to_dots(t.goal_pos_m), max(1.5, 0.02 / scale), GOAL)
        if np.all(np.isfinite(t.object_pos_m)):
            canvas.disc(*to_dots(t.object_pos_m), max(1.5, 0.02 / scale), OBJECT)
        return canvas


def _ruler(cols: int, scale: float) -> str:
    """A row of x labels in cm under a view, each centred on its tick, every 20 cm (10 cm when wide)."""
    step_cm = 10 if cols * 2 * scale < 0.5 else 20
    cells = [" "] * cols
    first = math.ceil(X_RANGE_M[0] * 100 / step_cm) * step_cm
    v = first
    while v <= X_RANGE_M[1] * 100:
        label = f"{v:d}"
        col = min(max(0, round((v / 100 - X_RANGE_M[0]) / scale / 2) - len(label) // 2), cols - len(label))
        if col >= 0 and all(c == " " for c in cells[max(0, col - 1): col + len(label) + 1]):
            cells[col: col + len(label)] = label
        v += step_cm
    return "".join(cells)
