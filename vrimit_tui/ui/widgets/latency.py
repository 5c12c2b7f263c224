"""Latency and loop panel: loop rate and on-time share, overruns, per-stage compute and receive→command.

Stage times and latency come from the engine's rings of the last few seconds; the sparkline is
the receive→command latency of the newest samples, each cell the worst of its bucket.
"""

from __future__ import annotations

import numpy as np
from rich.text import Text

from vrimit_tui.engine.telemetry import STAGES, Telemetry
from vrimit_tui.ui.format import number, pct, sparkline
from vrimit_tui.ui.widgets.panel import Panel

_SHORT = {"receive": "recv", "smooth": "kf", "retarget": "map", "ik": "ik", "sim": "sim", "record": "rec",
          "publish": "pub", "total": "all"}
LATENCY_WARN_MS = 5.0
"""A receive→command p99 above this reads as a warning (the paper's loop runs at 2 ms)."""
MISSED_HINT = "missed: ticks not run, the loop a period late"
"""What ``missed ticks`` counts (the schedule's skipped slots), where the panel has a line for it."""


class LatencyPanel(Panel):
    """Loop timing of a snapshot; ``scheduling`` is the engine's scheduling policy in words, when known."""

    min_interval_s = 0.5

    def __init__(self, scheduling: str = "", *, id: str | None = None) -> None:
        super().__init__("Latency & loop", id=id)
        self.scheduling = scheduling

    def compose_text(self, t: Telemetry) -> Text:
        width = max(30, self.body.content_size.width or 40)
        roomy = (self.body.content_size.height or 5) >= 7
        period = t.period_us[t.period_us > 0]
        rate = 1e6 / float(np.median(period)) if period.size else float("nan")
        on_time = 100 * t.on_time_fraction
        out = Text(f"loop {number(rate)}/{t.rate_hz:.0f} Hz on time ")
        out.append(f"{number(on_time, '{:.1f}')}%", style="green" if on_time >= 99.0 else "bold yellow")
        out.append(f"\noverruns {t.overruns} missed ticks {t.slots_skipped} IK {t.ik_faults}")
        if roomy:
            out.append(f"\n{MISSED_HINT}", style="dim")
        lat_ms = t.latency_us / 1000.0
        p50, p99 = pct(lat_ms, 50), pct(lat_ms, 99)
        out.append(f"\nrecv→cmd p50 {number(p50, '{:.2f}')} p99 ")
        out.append(f"{number(p99, '{:.2f}')} ms", style="bold yellow" if p99 > LATENCY_WARN_MS else "")
        stage_p50, stage_p99 = t.stage_percentiles(50), t.stage_percentiles(99)
        if roomy:
            out.append("\ncompute µs p50/p99:", style="dim")
            line = ""
            for name in (*STAGES, "total"):
                item = f" {_SHORT[name]} {number(stage_p50[name])}/{number(stage_p99[name])}"
                if len(line) + len(item) > width:
                    out.append("\n" + line.lstrip())
                    line = ""
                line += item
            out.append("\n" + line.lstrip())
        else:
            out.append(f"\ncompute p50/p99 {number(stage_p50['total'])}/{number(stage_p99['total'])} µs")
        spark = sparkline(lat_ms[-600:], width - 10)
        if spark:
            out.append("\nlatency ", style="dim")
            out.append(spark, style="cyan")
        if self.scheduling:
            out.append(f"\n{self.scheduling}", style="dim")
        return out
