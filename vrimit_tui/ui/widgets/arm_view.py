"""The arm view: a top (x–y) and a side (x–z) projection of the arm, drawn in braille at one scale.

The simulator is headless and the operator remote, so this is how they see what the arm does:
its links as a stick figure, the fingers' opening, the TCP, the workspace box the target is
clamped into, and the task's goal and object as outlines of their true size (the cube turned by
its yaw in the top view). Both views share the x axis and its ruler in cm. ``zoom`` centres both
views on the TCP at ``ZOOM_M_PER_DOT``, fine enough to see the fingers around the cube; the
bottom border is the legend.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass

import numpy as np
from rich.text import Text

from vrimit_tui.engine.telemetry import Telemetry
from vrimit_tui.robot.model import ARM_POINTS
from vrimit_tui.tasks.pick_place import PickPlaceConfig
from vrimit_tui.tasks.reach import ReachConfig
from vrimit_tui.transforms import quat_to_matrix
from vrimit_tui.ui.canvas import BrailleCanvas
from vrimit_tui.ui.widgets.panel import Panel

_P = {name: i for i, name in enumerate(ARM_POINTS)}
_CHAIN = ("base", "shoulder", "elbow", "wrist", "flange", "gripper")
X_RANGE_M = (-0.20, 0.65)
"""Drawn x extent [m]: the elbow swings behind the base, the workspace reaches 0.6 m."""
Y_RANGE_M = (-0.35, 0.35)
Z_RANGE_M = (-0.02, 0.62)

ZOOM_M_PER_DOT = 0.005
"""Scale of the zoomed view [m per braille dot]."""
PAD_SPAN_M = (0.035, 0.07)
"""Where a finger pad starts and ends along the tool axis from its finger's centre of mass [m]
(drawn approximately: the pads reach 3.3–4.6 cm beyond the TCP, which sits 2.5 cm beyond the centres)."""
PAD_HALF_WIDTH_M = 0.01
CUBE_SIZE_M = PickPlaceConfig().cube_size_m
TARGET_RADIUS_M = ReachConfig().sphere_radius_m

WORKSPACE, TABLE, ARM, FINGERS, TCP, GOAL, OBJECT = range(7)
"""Drawing layers, lowest first: a higher layer's style wins in a shared cell."""


@dataclass(frozen=True, slots=True)
class Box:
    """The workspace box the TCP target is clamped into, base frame [m]."""

    lo: tuple[float, float, float]
    hi: tuple[float, float, float]

    def as_tuple(self) -> tuple[tuple[float, float, float], tuple[float, float, float]]:
        return self.lo, self.hi


class ArmView(Panel):
    """Draws a snapshot's arm; ``show(t)`` repaints only when the picture changed at dot resolution."""

    def __init__(self, workspace: Box, *, id: str | None = None, legend: bool = True) -> None:
        super().__init__("Arm", id=id)
        self.workspace = workspace
        self.legend = legend
        """Draw the legend in the bottom border (a screen that writes its own there passes False)."""
        self.zoom = False
        """Both views centred on the TCP at ``ZOOM_M_PER_DOT`` (else the whole workspace)."""
        self._t: Telemetry | None = None

    def _layout(self) -> tuple[int, int, float]:
        """(columns per view, canvas rows, metres per dot) for the current size: one scale for both views."""
        width, height = self.body.content_size.width, self.body.content_size.height
        view_cols, rows = max(1, (width - 1) // 2), max(1, height - 2)
        if self.zoom:
            return view_cols, rows, ZOOM_M_PER_DOT
        scale = max((X_RANGE_M[1] - X_RANGE_M[0]) / (2 * view_cols),
                    (Y_RANGE_M[1] - Y_RANGE_M[0]) / (4 * rows), (Z_RANGE_M[1] - Z_RANGE_M[0]) / (4 * rows))
        return view_cols, rows, scale

    def _retitle(self) -> None:
        zoom = "zoom on TCP · " if self.zoom else ""
        self.border_title = f"Arm · {zoom}1 dot ≈ {100 * self._layout()[2]:.1f} cm"

    def on_resize(self) -> None:
        self._retitle()
        if self._t is not None:
            self.show(self._t, force=True)

    def toggle_zoom(self) -> None:
        """Switch between the whole workspace and the close-up around the TCP."""
        self.zoom = not self.zoom
        self._retitle()
        if self._t is not None:
            self.show(self._t, force=True)

    def _legend(self, t: Telemetry) -> str:
        things = ("[bold red]▢[/] cube [bold green]▢[/] goal" if np.all(np.isfinite(t.object_pos_m))
                  else "[bold green]○[/] target")
        arm = "[bold cyan]╱[/] engaged" if t.engaged else "[yellow]╱[/] released"
        return f"{things} [bold]•[/] tcp {arm} · z zoom"

    def show(self, t: Telemetry, force: bool = False) -> None:
        self._t = t
        if self.legend:
            legend = self._legend(t)
            if legend != self.border_subtitle:
                self.border_subtitle = legend
        super().show(t, force)

    def compose_text(self, t: Telemetry) -> Text:
        width, height = self.body.content_size.width, self.body.content_size.height
        if width < 20 or height < 4:
            return Text("(too small for the arm view)", style="dim")
        view_cols, rows, scale = self._layout()
        arm_style = "bold cyan" if t.engaged else "yellow"
        styles = {WORKSPACE: "grey50", TABLE: "grey62", ARM: arm_style, FINGERS: arm_style, TCP: "bold white",
                  GOAL: "bold green", OBJECT: "bold red"}
        if self.zoom and np.all(np.isfinite(t.tcp_pos_m)):
            tcp = t.tcp_pos_m
            x_lo = float(tcp[0]) - view_cols * scale
            centres = (float(tcp[1]), float(tcp[2]))
        else:
            x_lo = X_RANGE_M[0]
            centres = ((Y_RANGE_M[0] + Y_RANGE_M[1]) / 2, (Z_RANGE_M[0] + Z_RANGE_M[1]) / 2)
        top = self._draw(t, view_cols, rows, scale, 1, x_lo, centres[0])
        side = self._draw(t, view_cols, rows, scale, 2, x_lo, centres[1])
        gap = " " * (width - 2 * view_cols)
        title = Text("top", style="bold").append(" x→ y↑", style="dim")
        title.append(" " * max(1, view_cols - len(title.plain) + len(gap)))
        title.append("side", style="bold").append(" x→ z↑", style="dim")
        lines = [title]
        for a, b in zip(top.render(styles), side.render(styles), strict=True):
            lines.append(Text.assemble(a, gap, b))
        ruler = _ruler(view_cols, scale, x_lo)
        lines.append(Text.assemble((ruler, "dim"), gap, (ruler, "dim")))
        return Text("\n").join(lines)

    def _draw(self, t: Telemetry, cols: int, rows: int, scale: float, vertical: int, x_lo: float,
              v_mid: float) -> BrailleCanvas:
        """One projection: horizontal = base x from ``x_lo``, vertical = base y (top view) or z (side
        view) centred on ``v_mid`` [m]."""
        canvas = BrailleCanvas(cols, rows)

        def to_dots(p: np.ndarray | tuple[float, ...]) -> tuple[float, float]:
            return (p[0] - x_lo) / scale, canvas.height / 2 - (p[vertical] - v_mid) / scale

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
        quat = t.tcp_quat_xyzw
        axes = quat_to_matrix(quat) if np.all(np.isfinite(quat)) and np.any(quat) else None
        for finger in ("finger_left", "finger_right"):
            f = pts[_P[finger]]
            canvas.line(*grip, *to_dots(f), FINGERS)
            if axes is None:
                continue
            # The pad: from its finger's centre of mass down the tool axis, as wide as the pad.
            near, far = f + axes[:, 2] * PAD_SPAN_M[0], f + axes[:, 2] * PAD_SPAN_M[1]
            canvas.line(*to_dots(f), *to_dots(near), FINGERS)
            w = axes[:, 0] * PAD_HALF_WIDTH_M
            canvas.polygon([to_dots(near - w), to_dots(near + w), to_dots(far + w), to_dots(far - w)], FINGERS)
        canvas.disc(*to_dots(tcp), 1.0, TCP)
        has_object = bool(np.all(np.isfinite(t.object_pos_m)))
        if np.all(np.isfinite(t.goal_pos_m)):
            if has_object:  # the place: where the cube's outline must come to rest
                corners = _cube_outline(t.goal_pos_m, np.eye(3), vertical)
                canvas.polygon([to_dots(c) for c in corners], GOAL, dash=1)
            else:
                canvas.circle(*to_dots(t.goal_pos_m), TARGET_RADIUS_M / scale, GOAL)
        if has_object:
            q = t.object_quat_xyzw
            rot = quat_to_matrix(q) if np.all(np.isfinite(q)) else np.eye(3)
            canvas.polygon([to_dots(c) for c in _cube_outline(t.object_pos_m, rot, vertical)], OBJECT)
        return canvas


def _cube_outline(centre: np.ndarray, rot: np.ndarray, vertical: int) -> list[np.ndarray]:
    """The cube's outline in a view: its turned footprint from above (``vertical`` 1), else the box
    its corners span in x and z."""
    half = CUBE_SIZE_M / 2
    if vertical == 1:
        return [centre + rot @ np.array([sx * half, sy * half, 0.0]) for sx, sy in ((-1, -1), (1, -1), (1, 1), (-1, 1))]
    corners = np.array([rot @ np.array([sx, sy, sz]) * half for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)])
    lo, hi = centre + corners.min(axis=0), centre + corners.max(axis=0)
    return [np.array([lo[0], 0.0, lo[2]]), np.array([hi[0], 0.0, lo[2]]), np.array([hi[0], 0.0, hi[2]]),
            np.array([lo[0], 0.0, hi[2]])]


def _ruler(cols: int, scale: float, x_lo: float) -> str:
    """A row of x labels in cm under a view starting at ``x_lo`` [m], each centred on its tick: every
    20 cm (10 cm when wide, 5 cm when zoomed)."""
    span_m = cols * 2 * scale
    step_cm = 5 if span_m < 0.3 else 10 if span_m < 0.5 else 20
    cells = [" "] * cols
    v = math.ceil(x_lo * 100 / step_cm) * step_cm
    while v <= (x_lo + span_m) * 100:
        label = f"{v:d}"
        col = min(max(0, round((v / 100 - x_lo) / scale / 2) - len(label) // 2), cols - len(label))
        if col >= 0 and all(c == " " for c in cells[max(0, col - 1): col + len(label) + 1]):
            cells[col: col + len(label)] = label
        v += step_cm
    return "".join(cells)
