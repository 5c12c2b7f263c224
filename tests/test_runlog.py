"""The headless run log: percentiles from bounded histograms that agree with numpy's, in memory that stays flat."""

from __future__ import annotations

import numpy as np
import pytest

from vrimit_tui.engine.runlog import BLOCK_TICKS, LogHistogram, RunLog, percentiles
from vrimit_tui.engine.telemetry import STAGES

PERIOD_NS = 1_000_000


def _held_bytes(log: RunLog) -> int:
    """Bytes of every array the log holds (its histograms included)."""
    hists = [*log.stage, log.total, log.late, log.period, log.latency]
    arrays = [v for v in vars(log).values() if isinstance(v, np.ndarray)] + [h.counts for h in hists]
    return sum(a.nbytes for a in arrays)


def _ticks(n: int, seed: int) -> dict[str, np.ndarray]:
    """A 1 kHz run's per-tick figures: heavy-tailed compute and lateness, a few skipped slots."""
    rng = np.random.default_rng(seed)
    skipped = (rng.random(n) < 0.002).astype(np.int64)
    slot = np.cumsum(1 + skipped)
    late = rng.lognormal(np.log(40_000), 1.0, n).astype(np.int64)
    return {"stage": rng.lognormal(np.log(20_000), 0.6, (n, len(STAGES))).astype(np.int64),
            "total": rng.lognormal(np.log(250_000), 0.7, n).astype(np.int64), "due": slot * PERIOD_NS,
            "late": late, "skipped": skipped, "latency": rng.lognormal(np.log(600_000), 0.4, n // 11).astype(np.int64)}


def _log(t: dict[str, np.ndarray], n: int) -> RunLog:
    log = RunLog()
    for i in range(n):
        log.add_tick(t["stage"][i].tolist(), int(t["total"][i]), int(t["due"][i]), int(t["late"][i]),
                     int(t["skipped"][i]))
        if i % 11 == 0 and i // 11 < t["latency"].size:
            log.add_latency(int(t["latency"][i // 11]))
    return log


def test_a_long_run_takes_no_more_memory_than_a_short_one() -> None:
    t = _ticks(60 * BLOCK_TICKS, seed=1)
    short, long = _log(t, BLOCK_TICKS + 5), _log(t, 60 * BLOCK_TICKS)
    assert _held_bytes(long) == _held_bytes(short)
    assert long.summary(PERIOD_NS)["ticks"] == 60 * BLOCK_TICKS


def test_summary_percentiles_and_counts_agree_with_numpy_on_the_raw_ticks() -> None:
    n = 20 * BLOCK_TICKS + 17  # a part block is folded in too
    t = _ticks(n, seed=2)
    got = _log(t, n).summary(PERIOD_NS)
    start = t["due"] + t["late"]
    want_periods = np.diff(start)
    assert got["ticks"] == n and got["skipped_slots"] == int(t["skipped"][1:].sum())
    assert got["slots"] == n + got["skipped_slots"]
    assert got["on_time_fraction"] == round(float(np.sum(t["late"] < 500_000)) / got["slots"], 5)
    assert got["achieved_rate_hz"] == round((n - 1) / ((start[-1] - start[0]) / 1e9), 2)
    assert got["overrun_fraction"] == pytest.approx(float(np.mean(t["total"] > PERIOD_NS)), abs=2e-3)
    assert got["latency_samples"] == t["latency"].size

    def close(got_pcts: dict, values: np.ndarray, qs: tuple[int, ...], scale: float, with_max: bool) -> None:
        want = percentiles(values, qs, scale, with_max)
        assert got_pcts.keys() == want.keys()
        for key, value in want.items():
            assert got_pcts[key] == pytest.approx(value, rel=3e-3, abs=1e-4), (key, got_pcts, want)
        if with_max:
            assert got_pcts["max"] == want["max"]  # kept exactly

    close(got["period_ms"], want_periods, (50, 99), 1e6, True)
    close(got["late_ms"], t["late"], (50, 99), 1e6, True)
    close(got["compute_us"]["total"], t["total"], (50, 99), 1e3, False)
    for k, name in enumerate(STAGES):
        close(got["compute_us"][name], t["stage"][:, k], (50, 99), 1e3, False)
    close(got["latency_ms"], t["latency"], (50, 90, 99), 1e6, True)


def test_merged_logs_are_the_windows_together_with_no_period_across_them() -> None:
    t = _ticks(3000, seed=3)
    first, second = _log(t, 3000), _log({k: v[::-1].copy() if k != "due" else v for k, v in t.items()}, 1000)
    merged = RunLog()
    merged.merge(first)
    merged.merge(second)
    s = merged.summary(PERIOD_NS)
    assert s["ticks"] == 4000 and merged.period.n == 2999 + 999
    assert s["skipped_slots"] == first.skipped + second.skipped


def test_histogram_handles_zero_huge_and_single_values() -> None:
    h = LogHistogram()
    h.add(np.array([0, 0, 3], dtype=np.int64))
    assert h.percentiles((50,), with_max=True) == {"p50": 0.0, "max": 3.0}
    h.add(np.array([10**13], dtype=np.int64))  # beyond the last bucket: counted, its maximum exact
    assert h.n == 4 and h.max == 1e13 and h.percentile(100) == 1e13
    assert LogHistogram().percentiles((50, 99)) == {}
    one = LogHistogram()
    one.add(np.array([123_456]))
    assert one.percentile(50) == one.percentile(99) == 123_456
