"""Joints panel: the 6 arm joints and the gripper, commanded and measured, each on a bar inside its limits."""

from __future__ import annotations

import math

import numpy as np
from rich.text import Text

from vrimit_tui.engine.telemetry import Telemetry
from vrimit_tui.robot.model import arm_joint_limits
from vrimit_tui.ui.format import limit_bar
from vrimit_tui.ui.widgets.panel import Panel


class JointsPanel(Panel):
    """Degrees for the arm, percent open for the gripper (``gr``); an arm joint's bar turns yellow, then
    red, near a limit; ``●`` is the measured angle and ``│`` the command."""

    min_interval_s = 0.2

    def __init__(self, *, id: str | None = None) -> None:
        super().__init__("Joints", id=id)
        limits = arm_joint_limits()
        self._lo = np.degrees(limits.lower_rad)
        self._hi = np.degrees(limits.upper_rad)

    def compose_text(self, t: Telemetry) -> Text:
        width = max(24, self.body.content_size.width or 30)
        bar_w = max(5, width - 19)
        out = Text(f"{'':2} {'cmd°':>7} {'meas°':>7} {'in limits':^{bar_w}}", style="dim")
        q, qc = np.degrees(t.q_rad), np.degrees(t.q_cmd_rad)
        for k in range(len(q)):
            out.append(f"\nj{k + 1} {qc[k]:+7.1f} {q[k]:+7.1f} ")
            out.append_text(limit_bar(q[k], self._lo[k], self._hi[k], bar_w, command=qc[k]))
        g_cmd, g = 100 * t.gripper_cmd, 100 * t.gripper_open
        out.append("\ngr")
        out.append(f" {g_cmd:6.0f}% {g:6.0f}% " if math.isfinite(g) else f" {'–':>7} {'–':>7} ")
        out.append_text(limit_bar(g, 0.0, 100.0, bar_w, command=g_cmd, warn=False))
        return out
