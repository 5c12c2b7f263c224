"""The engine's clocks: the wall clock the kernel stamps datagrams with, and a monotonic time base.

The control loop smooths, measures latency and samples demos on the monotonic clock, which never
steps; the wall clock (``CLOCK_REALTIME``, which NTP or an operator can step by seconds) is read only
to bring the kernel's receive stamps onto that base. Injectable so that a test can step the wall
clock under a running engine.
"""

from __future__ import annotations

import time
from typing import Protocol


class Clock(Protocol):
    """Where the engine reads the time; both in nanoseconds."""

    def wall_ns(self) -> int:
        """Wall-clock time since the epoch, the clock of the kernel's receive stamps (``SO_TIMESTAMPNS``)."""
        ...

    def mono_ns(self) -> int:
        """Monotonic time (arbitrary origin, never steps): the engine's time base."""
        ...


class SystemClock:
    """The system's ``CLOCK_REALTIME`` and ``CLOCK_MONOTONIC``."""

    def wall_ns(self) -> int:
        return time.time_ns()

    def mono_ns(self) -> int:
        return time.monotonic_ns()


SYSTEM_CLOCK = SystemClock()


class StampConverter:
    """Brings wall-clock receive stamps onto the monotonic base, one ``sync`` per drain.

    ``sync`` reads the offset mono − wall (bracketed by two monotonic reads, so a preemption between
    the reads does not skew it). While the offset holds, ``to_mono`` is exact. When it changed since
    the last sync (the wall clock stepped, or this is the first sync), a stamp of this drain may have
    been made on either side of the step: it is clamped into the interval since the previous sync,
    so it is off by at most one tick, never by the step.
    """

    STEP_TOLERANCE_NS = 1_000_000
    """A change of the offset beyond this between two syncs is a step, not slewing or read jitter [ns]."""

    def __init__(self, clock: Clock) -> None:
        self.clock = clock
        self.offset_ns = 0
        """mono − wall at the last ``sync`` [ns]."""
        self.now_mono_ns = 0
        """Monotonic time of the last ``sync`` [ns]."""
        self.steps = 0
        """Wall-clock steps seen since start."""
        self._prev_mono_ns: int | None = None
        self._clamp = True

    def sync(self) -> int:
        """Read both clocks; returns the monotonic time now [ns]."""
        clock = self.clock
        m0 = clock.mono_ns()
        wall = clock.wall_ns()
        m1 = clock.mono_ns()
        now = (m0 + m1) // 2
        offset = now - wall
        prev = self._prev_mono_ns
        self._clamp = prev is None or abs(offset - self.offset_ns) > self.STEP_TOLERANCE_NS
        if prev is not None and self._clamp:
            self.steps += 1
        self._lower_ns = self.now_mono_ns if prev is not None else now - 1_000_000_000
        self.offset_ns = offset
        self.now_mono_ns = self._prev_mono_ns = m1
        return m1

    def to_mono(self, t_wall_ns: int) -> int:
        """A receive stamp made since the previous ``sync`` (wall clock) on the monotonic base [ns]."""
        t = t_wall_ns + self.offset_ns
        if t > self.now_mono_ns:  # a datagram is never received in the future
            return self.now_mono_ns
        if self._clamp and t < self._lower_ns:
            return self._lower_ns
        return t

    def to_wall(self, t_mono_ns: int) -> int:
        """A monotonic time as the wall clock reads now [ns] (for telemetry read against wall time)."""
        return t_mono_ns - self.offset_ns


__all__ = ["SYSTEM_CLOCK", "Clock", "StampConverter", "SystemClock"]
