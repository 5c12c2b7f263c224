"""Pictures of the teleop screen at 80×24 and 120×40, drawn from recorded telemetry (no live engine), so
they are the same on every run. ``pytest --snapshot-update`` rewrites them after a deliberate change."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from vrimit_tui.engine.telemetry import Telemetry
from vrimit_tui.session.config import SessionConfig
from vrimit_tui.session.session import ReplayEngine
from vrimit_tui.ui import AppConfig, make_app
from vrimit_tui.ui.screens.teleop import TeleopScreen

FIXTURES = Path(__file__).resolve().parent / "fixtures"
STORE = Path("snapshot-store-that-does-not-exist.zarr")


def replay_app(fixture: str, task: str):
    telemetry = Telemetry.from_json(json.loads((FIXTURES / fixture).read_text()))
    return make_app(AppConfig(session=SessionConfig(task=task)), engine=ReplayEngine(telemetry), store=STORE)


async def on_teleop(pilot) -> None:
    while not isinstance(pilot.app.screen, TeleopScreen) or pilot.app.store_summary is None:
        await pilot.pause(0.05)
    await pilot.pause(0.3)


@pytest.mark.parametrize("size", [(80, 24), (120, 40)], ids=["80x24", "120x40"])
@pytest.mark.parametrize(("fixture", "task"), [("telemetry-reach-recording.json", "reach"),
                                                ("telemetry-pick-idle.json", "pick_place"),
                                                ("telemetry-pick-between.json", "pick_place"),
                                                ("telemetry-pick-lifted.json", "pick_place")],
                         ids=["reach", "pick", "pick-between", "pick-lifted"])
def test_teleop_screen(snap_compare, fixture: str, task: str, size: tuple[int, int]) -> None:
    assert not STORE.exists()
    assert snap_compare(replay_app(fixture, task), terminal_size=size, run_before=on_teleop)


def test_zoom_on_the_gripper_between_the_fingers(snap_compare) -> None:
    assert snap_compare(replay_app("telemetry-pick-between.json", "pick_place"), terminal_size=(80, 24),
                        run_before=on_teleop, press=["z"])


@pytest.mark.parametrize("panel_presses", [["l", "l"], ["l", "l", "l"]], ids=["latency", "connection"])
def test_small_terminal_cycles_the_side_panel(snap_compare, panel_presses: list[str]) -> None:
    assert snap_compare(replay_app("telemetry-reach-recording.json", "reach"), terminal_size=(80, 24),
                        run_before=on_teleop, press=panel_presses)


def test_help_lists_every_key(snap_compare) -> None:
    assert snap_compare(replay_app("telemetry-reach-recording.json", "reach"), terminal_size=(80, 24),
                        run_before=on_teleop, press=["question_mark"])
