"""A whole-run record of per-tick timings, for the headless summary and the loop benchmark."""

from __future__ import annotations

import numpy as np

from vrimit_tui.engine.telemetry import STAGES


class RunLog:
    """Preallocated per-tick arrays (grown by doubling), so logging costs a few stores per tick."""

    def __init__(self, capacity: int = 16384) -> None:
        self.n = 0
        self.n_latency = 0
        self.stage_ns = np.zeros((capacity, len(STAGES)), dtype=np.int64)
        self.total_ns = np.zeros(capacity, dtype=np.int64)
        self.late_ns = np.zeros(capacity, dtype=np.int64)
        self.due_ns = np.zeros(capacity, dtype=np.int64)
        self.skipped = np.zeros(capacity, dtype=np.int64)
        self.latency_ns = np.zeros(capacity, dtype=np.int64)

    def _grow(self) -> None:
        for name in ("stage_ns", "total_ns", "late_ns", "due_ns", "skipped"):
            old = getattr(self, name)
            new = np.zeros((old.shape[0] * 2, *old.shape[1:]), dtype=old.dtype)
            new[: self.n] = old[: self.n]
            setattr(self, name, new)

    def add_tick(self, stage_ns: list[int], total_ns: int, due_ns: int, late_ns: int, skipped: int) -> None:
        if self.n == self.total_ns.shape[0]:
            self._grow()
        i = self.n
        self.stage_ns[i] = stage_ns
        self.total_ns[i] = total_ns
        self.due_ns[i] = due_ns
        self.late_ns[i] = late_ns
        self.skipped[i] = skipped
        self.n = i + 1

    def add_latency(self, latency_ns: int) -> None:
        if self.n_latency == self.latency_ns.shape[0]:
            grown = np.zeros(self.latency_ns.shape[0] * 2, dtype=np.int64)
            grown[: self.n_latency] = self.latency_ns
            self.latency_ns = grown
        self.latency_ns[self.n_latency] = latency_ns
        self.n_latency += 1

    def summary(self, period_ns: int, first: int = 0) -> dict[str, object]:
        """Rates, on-time fraction, periods, per-stage compute and latency percentiles, from tick ``first``."""
        n = self.n
        if n - first < 2:
            return {"ticks": n - first}
        due = self.due_ns[first:n]
        late = self.late_ns[first:n]
        skipped = int(self.skipped[first + 1 : n].sum())
        slots = int(n - first + skipped)
        start = due + late
        periods_ms = np.diff(start) / 1e6
        total = self.total_ns[first:n]
        span_s = (start[-1] - start[0]) / 1e9
        out: dict[str, object] = {
            "ticks": int(n - first),
            "slots": slots,
            "skipped_slots": skipped,
            "achieved_rate_hz": round((n - first - 1) / span_s, 2) if span_s > 0 else None,
            "on_time_fraction": round(float(np.sum(late < 500_000)) / slots, 5),
            "overrun_fraction": round(float(np.mean(total > period_ns)), 6),
            "period_ms": percentiles(periods_ms, (50, 99), with_max=True),
            "late_ms": percentiles(late / 1e6, (50, 99), with_max=True),
            "compute_us": {"total": percentiles(total / 1e3, (50, 99))}
            | {name: percentiles(self.stage_ns[first:n, k] / 1e3, (50, 99)) for k, name in enumerate(STAGES)},
        }
        if self.n_latency:
            out["latency_ms"] = percentiles(self.latency_ns[: self.n_latency] / 1e6, (50, 90, 99), with_max=True)
            out["latency_samples"] = self.n_latency
        return out


def percentiles(
    values: np.ndarray, qs: tuple[int, ...], scale: float = 1.0, with_max: bool = False,
) -> dict[str, float]:
    """``{"p50": …, …}`` of ``values / scale`` rounded for reports (``max`` too if asked); {} when empty."""
    if values.size == 0:
        return {}
    out = {f"p{q}": round(float(np.percentile(values, q)) / scale, 4) for q in qs}
    if with_max:
        out["max"] = round(float(values.max()) / scale, 4)
    return out
