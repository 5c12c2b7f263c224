"""Pictures of the teleop screen at 80×24 and 120×40, drawn from recorded telemetry (no live engine), so
they are the same on every run. ``pytest --snapshot-update`` rewrites them after a deliberate change."""

from __future__ import annotations

from pathlib import Path

import pytest
from ui_screens_helpers import on_teleop as teleop_ready
from ui_screens_helpers import replay_app

STORE = Path("snapshot-store-that-does-not-exist.zarr")


async def on_teleop(pilot) -> None:
    await teleop_ready(pilot)
    await pilot.pause(0.3)


@pytest.mark.parametrize("size", [(80, 24), (120, 40)], ids=["80x24", "120x40"])
@pytest.mark.parametrize(("fixture", "task"), [("telemetry-reach-recording.json", "reach"),
                                                ("telemetry-pick-idle.json", "pick_place"),
                                                ("telemetry-pick-between.json", "pick_place"),
                                                ("telemetry-pick-lifted.json", "pick_place")],
                         ids=["reach", "pick", "pick-between", "pick-lifted"])
def test_teleop_screen(snap_compare, fixture: str, task: str, size: tuple[int, int]) -> None:
    assert not STORE.exists()
    assert snap_compare(replay_app(STORE, task, fixture), terminal_size=size, run_before=on_teleop)


def test_zoom_on_the_gripper_between_the_fingers(snap_compare) -> None:
    assert snap_compare(replay_app(STORE, "pick_place", "telemetry-pick-between.json"), terminal_size=(80, 24),
                        run_before=on_teleop, press=["z"])


@pytest.mark.parametrize("panel_presses", [["l", "l"], ["l", "l", "l"]], ids=["latency", "connection"])
def test_small_terminal_cycles_the_side_panel(snap_compare, panel_presses: list[str]) -> None:
    assert snap_compare(replay_app(STORE), terminal_size=(80, 24),
                        run_before=on_teleop, press=panel_presses)


def test_help_lists_every_key(snap_compare) -> None:
    assert snap_compare(replay_app(STORE), terminal_size=(80, 24),
                        run_before=on_teleop, press=["question_mark"])
