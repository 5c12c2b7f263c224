"""The panel's repaint throttle runs on the snapshots' engine time, which is the wall clock: a step
back of that clock must not freeze the panel until the clock catches up again."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

from rich.text import Text
from textual.app import App, ComposeResult

from vrimit_tui.engine.telemetry import Telemetry
from vrimit_tui.ui.widgets.panel import Panel

FIXTURES = Path(__file__).resolve().parent / "fixtures"


class TickPanel(Panel):
    min_interval_s = 0.5

    def compose_text(self, t: Telemetry) -> Text:
        return Text(f"tick {t.tick}")


class PanelApp(App[None]):
    def compose(self) -> ComposeResult:
        yield TickPanel("ticks")


async def test_a_wall_clock_step_back_does_not_freeze_the_panel() -> None:
    base = Telemetry.from_json(json.loads((FIXTURES / "telemetry-reach-recording.json").read_text()))
    t0 = base.t_ns
    app = PanelApp()
    async with app.run_test(size=(40, 5)) as pilot:
        panel = app.query_one(TickPanel)
        panel.show(dataclasses.replace(base, tick=1, t_ns=t0))
        await pilot.pause()
        panel.show(dataclasses.replace(base, tick=2, t_ns=t0 + 100_000_000))  # within the interval
        assert panel.text == "tick 1"
        panel.show(dataclasses.replace(base, tick=3, t_ns=t0 + 600_000_000))
        assert panel.text == "tick 3"
        panel.show(dataclasses.replace(base, tick=4, t_ns=t0 - 400_000_000))  # the clock stepped back 1 s
        assert panel.text == "tick 4"
        panel.show(dataclasses.replace(base, tick=5, t_ns=t0 - 300_000_000))  # throttled again from there
        assert panel.text == "tick 4"
