"""A plain-terminal status panel of the engine telemetry (for ``vrimit engine`` without the TUI)."""

from __future__ import annotations

import numpy as np
from rich.table import Table

from vrimit_tui.engine.telemetry import Telemetry


def _vec(v: np.ndarray, fmt: str = "{:+.3f}") -> str:
    return " ".join(fmt.format(x) for x in v)


def status_table(t: Telemetry) -> Table:
    """One table: clutch/tracking, joints, TCP vs target, rates, latency, per-stage compute, drops."""
    table = Table(title="vrimit engine", show_header=False, expand=False)
    table.add_column("what", style="bold")
    table.add_column("value")
    state = ("[green]ENGAGED[/]" if t.engaged else "[yellow]released[/]") + "   " + (
        "[green]hand tracked[/]" if t.tracked else "[red]hand lost[/]"
    )
    table.add_row("clutch", state)
    table.add_row(r"q \[rad]", _vec(t.q_rad))
    table.add_row(r"q_cmd \[rad]", _vec(t.q_cmd_rad))
    table.add_row("gripper", f"cmd {t.gripper_cmd:.2f}  measured {t.gripper_open:.2f}")
    table.add_row(r"TCP \[m]", _vec(t.tcp_pos_m))
    table.add_row(r"target \[m]", _vec(t.target_pos_m))
    err_mm = 1000.0 * float(np.linalg.norm(t.tcp_pos_m - t.target_pos_m))
    table.add_row("TCP error", f"{err_mm:.1f} mm")
    period = t.period_us[t.period_us > 0]
    rate = 1e6 / float(np.median(period)) if period.size else float("nan")
    table.add_row("loop", f"{rate:.0f} Hz (set {t.rate_hz:.0f})  on time {100 * t.on_time_fraction:.1f}%  "
                  f"skipped {t.slots_skipped}  overruns {t.overruns}")
    p50, p99 = t.stage_percentiles(50), t.stage_percentiles(99)
    table.add_row(r"compute \[µs] p50/p99", "  ".join(f"{k} {p50[k]:.0f}/{p99[k]:.0f}" for k in p50))
    lat = t.latency_us
    lat_text = "–"
    if lat.size:
        lat_text = f"p50 {np.percentile(lat, 50) / 1e3:.2f} ms  p99 {np.percentile(lat, 99) / 1e3:.2f} ms"
    table.add_row("recv→cmd", lat_text)
    table.add_row("packets", f"{t.packet_rate_hz:.0f}/s  received {t.received}  accepted {t.accepted}")
    drops = ", ".join(f"{k} {v}" for k, v in t.drops.items() if v) or "none"
    table.add_row("dropped", drops)
    return table
