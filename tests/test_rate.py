"""The fixed-rate schedule skips missed periods after a stall instead of bursting to catch up."""

from __future__ import annotations

import time

import pytest

from vrimit_tui.engine.rate import RateSchedule
from vrimit_tui.errors import ConfigError


def test_stall_skips_slots_and_resumes_on_schedule() -> None:
    s = RateSchedule(1000.0)
    s.wait()
    time.sleep(0.030)  # a 30 ms stall: ~29 slots are gone
    late = s.wait()
    assert late.skipped >= 20
    nxt = s.wait()
    # The slot after the late one is the very next one, due one period later: no burst of catch-up ticks.
    assert nxt.index == late.index + 1
    assert nxt.due_ns - late.due_ns == s.period_ns
    assert nxt.start_ns >= nxt.due_ns


def test_ticks_never_start_before_they_are_due() -> None:
    s = RateSchedule(500.0)
    ticks = [s.wait() for _ in range(50)]
    assert all(t.start_ns >= t.due_ns for t in ticks)
    assert [t.index for t in ticks] == sorted({t.index for t in ticks})
    assert s.slots_total == ticks[-1].index + 1


@pytest.mark.parametrize("rate", [0.0, -5.0, 1e6])
def test_bad_rate(rate: float) -> None:
    with pytest.raises(ConfigError):
        RateSchedule(rate)


@pytest.mark.parametrize("spin_ns", [-1, 1_000_001])
def test_spin_is_bounded_by_one_period(spin_ns: int) -> None:
    with pytest.raises(ConfigError):
        RateSchedule(1000.0, spin_ns=spin_ns)
