"""A fixed-rate tick schedule that skips missed periods instead of bursting to catch up.

Ticks are due at ``t0 + k·period``. The loop sleeps until ``spin_ns`` before a due time and spins the
last stretch, because ``time.sleep`` overshoots by tens of µs; so it busy-waits at most ``spin_ns`` per
tick (a tick that overran waits not at all; ``realtime``'s watchdog covers a loop that never sleeps).
After a stall longer than a period the missed slots are skipped (counted, never run late in a burst),
so the arm never lurches.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

from vrimit_tui.errors import ConfigError

ON_TIME_NS = 500_000
"""A tick is on time when it starts less than 0.5 ms after its due time."""


@dataclass(slots=True)
class Tick:
    """One scheduled tick as it actually started."""

    index: int
    """Slot number k since the schedule started (skipped slots are never returned)."""
    due_ns: int
    start_ns: int
    skipped: int
    """Slots skipped just before this one because the loop lost the CPU."""

    @property
    def late_ns(self) -> int:
        return self.start_ns - self.due_ns

    @property
    def on_time(self) -> bool:
        return self.late_ns < ON_TIME_NS


class RateSchedule:
    """Hands out tick slots at ``rate_hz`` on the ``perf_counter_ns`` clock."""

    def __init__(self, rate_hz: float, spin_ns: int = 150_000) -> None:
        if not 1.0 <= rate_hz <= 5000.0:
            raise ConfigError(f"loop rate must be in [1, 5000] Hz, got {rate_hz}")
        self.period_ns = round(1e9 / rate_hz)
        if not 0 <= spin_ns <= self.period_ns:
            raise ConfigError(f"the spin before a due time must be in [0, one period], got {spin_ns} ns")
        self.spin_ns = spin_ns
        """The most the loop busy-waits per tick (it sleeps the rest); never more than this."""
        self._t0_ns = time.perf_counter_ns()
        self._next = 0
        self.slots_total = 0
        self.slots_skipped = 0

    def restart(self) -> None:
        """Start a fresh schedule now (e.g. after a deliberate pause)."""
        self._t0_ns = time.perf_counter_ns()
        self._next = 0

    def wait(self) -> Tick:
        """Block until the next due slot, then return it; skip slots already missed."""
        period = self.period_ns
        now = time.perf_counter_ns()
        k = self._next
        due = self._t0_ns + k * period
        skipped = 0
        if now >= due + period:
            # Missed whole periods: jump to the newest slot already due, drop the ones in between.
            newest = (now - self._t0_ns) // period
            skipped = int(newest - k)
            k = int(newest)
            due = self._t0_ns + k * period
        else:
            remaining = due - now
            if remaining > self.spin_ns:
                time.sleep((remaining - self.spin_ns) / 1e9)
            while time.perf_counter_ns() < due:
                pass
        start = time.perf_counter_ns()
        self._next = k + 1
        self.slots_total += skipped + 1
        self.slots_skipped += skipped
        return Tick(index=k, due_ns=due, start_ns=start, skipped=skipped)
