"""The headset view's frame rate, cut while the engine is late and raised again while it is on time.

On two cores an engine without real-time scheduling loses on-time to any CPU-bound neighbour, whatever
that neighbour's priority (``vrimit bench headset-video --neighbour --no-realtime``); the renderer is
one, so it renders less while the loop suffers. It reads the engine's own counters from the telemetry
it renders anyway: no new channel, and the engine never knows.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any


@dataclass(slots=True)
class FrameRateGovernor:
    """Additive-increase/multiplicative-decrease on the render rate, judged per window of engine slots."""

    max_fps: float
    min_fps: float = 3.0
    """The view never drops below this (a frozen view is worse than a slightly late loop) [Hz]."""
    on_time_floor: float = 0.99
    """A window whose on-time fraction is below this halves the rate."""
    window_s: float = 2.0
    step_fps: float = 2.0
    """Added after each window on time [Hz]."""
    fps: float = field(init=False)
    _start: tuple[float, int, int] | None = field(init=False, default=None)

    def __post_init__(self) -> None:
        self.min_fps = min(self.min_fps, self.max_fps)
        self.fps = self.max_fps

    def observe(self, counters: dict[str, Any], now_s: float) -> float:
        """Take the engine's cumulative counters (``Telemetry.counters()``) at ``now_s``; the rate to render at."""
        slots = int(counters["slots_total"])
        late = int(counters["late_ticks"]) + int(counters["slots_skipped"])
        start = self._start
        if start is None or slots < start[1] or now_s - start[0] > 3 * self.window_s:
            # The first reading, a new engine (a task switch), or the first frame of a new headset.
            self._start = (now_s, slots, late)
            return self.fps
        if now_s - start[0] < self.window_s or slots == start[1]:
            return self.fps
        on_time = 1.0 - (late - start[2]) / (slots - start[1])
        if on_time < self.on_time_floor:
            self.fps = max(self.min_fps, self.fps / 2.0)
        else:
            self.fps = min(self.max_fps, self.fps + self.step_fps)
        self._start = (now_s, slots, late)
        return self.fps
