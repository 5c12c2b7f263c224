"""A whole-run record of per-tick timings in bounded memory, for the headless summary and the loop benchmark.

Ticks go into a small fixed block; a full block is folded into fixed-size histograms with buckets
of constant relative width (``BUCKET_RATIO``), so an hour at 1 kHz takes the memory of a second.
Counts, sums, minima and maxima are exact; a percentile is exact to within half a bucket (±0.25 %).
"""

from __future__ import annotations

import math

import numpy as np

from vrimit_tui.engine.rate import ON_TIME_NS
from vrimit_tui.engine.telemetry import STAGES

BUCKET_RATIO = 1.005
"""Upper over lower edge of every histogram bucket above 1 ns."""
MAX_TRACKED_NS = 10**11
"""Values beyond 100 s share the last bucket (the exact maximum is kept beside it)."""
BLOCK_TICKS = 1024
"""Ticks buffered before a fold: one fold costs ~0.1 ms, once a second at 1 kHz."""
_LOG_RATIO = math.log(BUCKET_RATIO)
_BUCKETS = math.ceil(math.log(MAX_TRACKED_NS) / _LOG_RATIO) + 2


class LogHistogram:
    """Counts of values in buckets [r^(k-1), r^k) (bucket 0: below 1), with the exact count, min and max."""

    def __init__(self) -> None:
        self.counts = np.zeros(_BUCKETS, dtype=np.int64)
        self.n = 0
        self.min = math.inf
        self.max = -math.inf

    def add(self, values: np.ndarray) -> None:
        """Fold a batch of values in."""
        if values.size == 0:
            return
        v = np.asarray(values, dtype=np.float64)
        index = np.zeros(v.shape, dtype=np.int64)
        positive = v >= 1.0
        index[positive] = np.minimum(np.floor(np.log(v[positive]) / _LOG_RATIO).astype(np.int64) + 1, _BUCKETS - 1)
        self.counts += np.bincount(index, minlength=_BUCKETS)
        self.n += int(v.size)
        self.min = min(self.min, float(v.min()))
        self.max = max(self.max, float(v.max()))

    def merge(self, other: LogHistogram) -> None:
        """Add another histogram's values to this one."""
        self.counts += other.counts
        self.n += other.n
        self.min = min(self.min, other.min)
        self.max = max(self.max, other.max)

    def count_above(self, threshold: float) -> int:
        """Values above ``threshold``, counting whole buckets: its own bucket's values are taken as below it."""
        k = 0 if threshold < 1.0 else min(math.floor(math.log(threshold) / _LOG_RATIO) + 1, _BUCKETS - 1)
        return int(self.counts[k + 1:].sum())

    def _value(self, bucket: int) -> float:
        if bucket == _BUCKETS - 1:
            return self.max
        mid = 0.0 if bucket == 0 else BUCKET_RATIO ** (bucket - 0.5)
        return min(max(mid, self.min), self.max)

    def percentile(self, q: float) -> float:
        """The ``q``-th percentile as ``np.percentile`` (linear) would give it, to the bucket's resolution."""
        rank = q / 100.0 * (self.n - 1)
        if rank >= self.n - 1:
            return self.max
        cumulative = np.cumsum(self.counts)
        lo, hi = math.floor(rank), math.ceil(rank)
        v_lo = self._value(int(np.searchsorted(cumulative, lo, side="right")))
        v_hi = self._value(int(np.searchsorted(cumulative, hi, side="right")))
        return v_lo + (rank - lo) * (v_hi - v_lo)

    def percentiles(self, qs: tuple[int, ...], scale: float = 1.0, with_max: bool = False) -> dict[str, float]:
        """``{"p50": …, …}`` of the values divided by ``scale``, as ``percentiles`` reports them; {} when empty."""
        if self.n == 0:
            return {}
        out = {f"p{q}": round(self.percentile(q) / scale, 4) for q in qs}
        if with_max:
            out["max"] = round(self.max / scale, 4)
        return out


class RunLog:
    """Per-tick timings of a run, folded into histograms a block at a time, so logging costs a few stores per
    tick and the memory stays the same however long the run."""

    def __init__(self) -> None:
        self.n = 0
        """Ticks logged."""
        self.n_latency = 0
        self.skipped = 0
        """Slots skipped before every tick but the first."""
        self.on_time = 0
        self.span_ns = 0
        """Time from each stretch's first tick start to its last, summed over merged stretches."""
        self._last_start_ns: int | None = None
        self.stage = [LogHistogram() for _ in STAGES]
        self.total = LogHistogram()
        self.late = LogHistogram()
        self.period = LogHistogram()
        self.latency = LogHistogram()
        self._k = 0
        self._stage_ns = np.zeros((BLOCK_TICKS, len(STAGES)), dtype=np.int64)
        self._total_ns = np.zeros(BLOCK_TICKS, dtype=np.int64)
        self._start_ns = np.zeros(BLOCK_TICKS, dtype=np.int64)
        self._late_ns = np.zeros(BLOCK_TICKS, dtype=np.int64)
        self._skipped = np.zeros(BLOCK_TICKS, dtype=np.int64)
        self._k_latency = 0
        self._latency_ns = np.zeros(BLOCK_TICKS, dtype=np.int64)

    def add_tick(self, stage_ns: list[int], total_ns: int, due_ns: int, late_ns: int, skipped: int) -> None:
        """Log one tick: each stage's compute and the total [ns], when it was due, how late it started, and
        the slots skipped before it."""
        i = self._k
        self._stage_ns[i] = stage_ns
        self._total_ns[i] = total_ns
        self._start_ns[i] = due_ns + late_ns
        self._late_ns[i] = late_ns
        self._skipped[i] = skipped
        self._k = i + 1
        if self._k == BLOCK_TICKS:
            self._fold_ticks()

    def add_latency(self, latency_ns: int) -> None:
        """Log one receive → command latency [ns]."""
        self._latency_ns[self._k_latency] = latency_ns
        self._k_latency += 1
        if self._k_latency == BLOCK_TICKS:
            self._fold_latency()

    def _fold_ticks(self) -> None:
        k = self._k
        if k == 0:
            return
        start = self._start_ns[:k]
        late = self._late_ns[:k]
        skipped = self._skipped[:k]
        if self._last_start_ns is None:
            self.period.add(np.diff(start))
            self.skipped += int(skipped[1:].sum())
            self.span_ns += int(start[-1] - start[0])
        else:
            self.period.add(np.diff(start, prepend=self._last_start_ns))
            self.skipped += int(skipped.sum())
            self.span_ns += int(start[-1] - self._last_start_ns)
        self._last_start_ns = int(start[-1])
        self.on_time += int(np.count_nonzero(late < ON_TIME_NS))
        self.late.add(late)
        self.total.add(self._total_ns[:k])
        for j, hist in enumerate(self.stage):
            hist.add(self._stage_ns[:k, j])
        self.n += k
        self._k = 0

    def _fold_latency(self) -> None:
        self.latency.add(self._latency_ns[: self._k_latency])
        self.n_latency += self._k_latency
        self._k_latency = 0

    def flush(self) -> None:
        """Fold the ticks and latencies still buffered (``summary`` and ``merge`` do)."""
        self._fold_ticks()
        self._fold_latency()

    def merge(self, other: RunLog) -> None:
        """Add another run log's ticks (a separate stretch of running: no period spans the two)."""
        self.flush()
        other.flush()
        for mine, theirs in zip([*self.stage, self.total, self.late, self.period, self.latency],
                                [*other.stage, other.total, other.late, other.period, other.latency], strict=True):
            mine.merge(theirs)
        self.n += other.n
        self.n_latency += other.n_latency
        self.skipped += other.skipped
        self.on_time += other.on_time
        self.span_ns += other.span_ns

    def summary(self, period_ns: int) -> dict[str, object]:
        """Rates, on-time fraction, periods, per-stage compute and latency percentiles.

        ``overrun_fraction`` counts ticks whose compute exceeded ``period_ns`` to the histogram's resolution
        (a tick within 0.5 % of the period may count either way)."""
        self.flush()
        n = self.n
        if n < 2:
            return {"ticks": n}
        slots = n + self.skipped
        span_s = self.span_ns / 1e9
        out: dict[str, object] = {
            "ticks": n,
            "slots": slots,
            "skipped_slots": self.skipped,
            "achieved_rate_hz": round(self.period.n / span_s, 2) if span_s > 0 else None,
            "on_time_fraction": round(self.on_time / slots, 5),
            "overrun_fraction": round(self.total.count_above(period_ns) / n, 6),
            "period_ms": self.period.percentiles((50, 99), 1e6, with_max=True),
            "late_ms": self.late.percentiles((50, 99), 1e6, with_max=True),
            "compute_us": {"total": self.total.percentiles((50, 99), 1e3)}
            | {name: self.stage[k].percentiles((50, 99), 1e3) for k, name in enumerate(STAGES)},
        }
        if self.n_latency:
            out["latency_ms"] = self.latency.percentiles((50, 90, 99), 1e6, with_max=True)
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
