"""The headset view's frame-rate governor over the engine's cumulative counters, and the panel line that shows its cut
(pure logic, fast tier)."""

from __future__ import annotations

from vrimit_tui.headset.governor import FrameRateGovernor


class Engine:
    """Cumulative counters as the telemetry carries them, advanced window by window."""

    def __init__(self) -> None:
        self.slots = self.late = 0

    def run(self, slots: int, on_time: float) -> dict[str, int]:
        self.slots += slots
        self.late += round(slots * (1.0 - on_time))
        return {"slots_total": self.slots, "late_ticks": self.late, "slots_skipped": 0}


def test_the_rate_halves_while_the_engine_is_late_and_climbs_back_while_it_is_on_time() -> None:
    g, engine, now = FrameRateGovernor(15.0), Engine(), 0.0
    assert g.observe(engine.run(0, 1.0), now) == 15.0
    rates = []
    for on_time in (0.95, 0.95, 0.95, 0.95, 1.0, 1.0, 1.0):
        now += g.window_s
        rates.append(g.observe(engine.run(1000, on_time), now))
    assert rates == [7.5, 3.75, 3.0, 3.0, 5.0, 7.0, 9.0]  # never below min_fps
    for _ in range(10):
        now += g.window_s
        g.observe(engine.run(1000, 0.999), now)
    assert g.fps == 15.0  # never above what was asked


def test_a_window_is_judged_only_once_it_is_long_enough_and_a_new_engine_starts_a_new_one() -> None:
    g, engine = FrameRateGovernor(10.0, min_fps=2.0), Engine()
    g.observe(engine.run(0, 1.0), 0.0)
    assert g.observe(engine.run(100, 0.0), 0.5) == 10.0  # half a window: not judged yet
    assert g.observe(engine.run(100, 0.0), 2.0) == 5.0
    fresh = Engine()  # a task switch: a new engine's counters start from zero
    assert g.observe(fresh.run(10, 0.0), 2.5) == 5.0
    assert g.observe(fresh.run(1000, 1.0), 4.5) == 7.0


def test_a_headset_after_a_long_pause_starts_a_new_window() -> None:
    g, engine = FrameRateGovernor(12.0), Engine()
    g.observe(engine.run(0, 1.0), 0.0)
    # No frames for a minute (no headset) while the engine was late for reasons of its own: not the view's doing.
    assert g.observe(engine.run(30000, 0.5), 60.0) == 12.0
    assert g.observe(engine.run(1000, 1.0), 62.0) == 12.0


def test_the_connection_panel_says_when_the_loop_cut_the_view() -> None:
    from vrimit_tui.ui.widgets.connection import video_line

    stats = {"client": "192.168.1.57:40211", "state": "playing", "fps": 4.6, "age_ms_p50": 90.0, "camera": "head"}
    full = video_line({**stats, "fps_cap": 15.0, "fps_max": 15.0}).plain
    cut = video_line({**stats, "fps_cap": 3.75, "fps_max": 15.0}).plain
    assert full == "headset 192.168.1.57:40211 playing 5 fps age 90 ms [head]"
    assert cut == "headset 192.168.1.57:40211 playing 5 fps (loop late: cap 4) age 90 ms [head]"
