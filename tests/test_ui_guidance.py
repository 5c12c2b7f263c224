"""The guidance panel and the arm view's zoom on the teleop screen, drawn from telemetry recorded from the
scripted operator's pick-and-place through a real engine (tests/record_telemetry.py)."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest

from vrimit_tui.engine.telemetry import Telemetry
from vrimit_tui.operators.plan import GRASP_TCP_ABOVE_CUBE_CENTRE_M
from vrimit_tui.session.config import SessionConfig
from vrimit_tui.session.session import ReplayEngine
from vrimit_tui.tasks.guidance import LINE_WIDTH
from vrimit_tui.tasks.pick_place import PickPlaceTask
from vrimit_tui.transforms import quat_to_matrix
from vrimit_tui.ui import AppConfig, make_app
from vrimit_tui.ui.keys import press_keys
from vrimit_tui.ui.screens.teleop import TeleopScreen
from vrimit_tui.ui.widgets.arm_view import ArmView
from vrimit_tui.ui.widgets.guidance import GuidancePanel

FIXTURES = Path(__file__).resolve().parent / "fixtures"
STORE = Path("snapshot-store-that-does-not-exist.zarr")


def _telemetry(name: str) -> Telemetry:
    return Telemetry.from_json(json.loads((FIXTURES / name).read_text()))


async def _teleop(pilot) -> TeleopScreen:
    while not isinstance(pilot.app.screen, TeleopScreen) or pilot.app.telemetry is None:
        await pilot.pause(0.05)
    await pilot.pause(0.3)
    return pilot.app.screen


def _app(t: Telemetry, task: str = "pick_place"):
    return make_app(AppConfig(session=SessionConfig(task=task)), engine=ReplayEngine(t), store=STORE)


@pytest.mark.parametrize("size", [(80, 24), (120, 40)], ids=["80x24", "120x40"])
async def test_the_panel_reads_the_task_geometry_between_the_fingers(size: tuple[int, int]) -> None:
    t = _telemetry("telemetry-pick-between.json")
    async with _app(t).run_test(size=size) as pilot:
        screen = await _teleop(pilot)
        panel = screen.guidance_panel
        assert isinstance(panel, GuidancePanel) and panel.guidance is not None
        g = panel.guidance
        task = PickPlaceTask()
        np.testing.assert_allclose(t.goal_pos_m, task.place_pos_m)
        grasp_point = t.tcp_pos_m + quat_to_matrix(t.tcp_quat_xyzw)[:, 2] * GRASP_TCP_ABOVE_CUBE_CENTRE_M
        np.testing.assert_allclose(g.fingers_to_cube_cm, 100 * (t.object_pos_m - grasp_point), atol=1e-9)
        np.testing.assert_allclose(g.cube_to_goal_cm, 100 * (task.place_pos_m - t.object_pos_m), atol=1e-9)
        assert g.phase == "between the fingers" and np.linalg.norm(g.fingers_to_cube_cm) < 2.5
        # The seed-3 cube starts turned by 6.9°, the gripper square with the base: that is the turn to go.
        assert g.yaw_error_deg == pytest.approx(np.degrees(task.sample_start(3)[1]) - np.degrees(
            np.arctan2(quat_to_matrix(t.tcp_quat_xyzw)[1, 1], quat_to_matrix(t.tcp_quat_xyzw)[0, 1])) - 90, abs=0.05)
        assert panel.text.splitlines() == g.lines()
        assert all(len(line) <= LINE_WIDTH for line in panel.text.splitlines())
        x, y, z = g.fingers_to_cube_cm
        assert f"x{x:+5.1f} y{y:+5.1f} z{z:+5.1f}" in panel.text


async def test_lifted_shows_the_lift_and_success_is_a_banner() -> None:
    t = _telemetry("telemetry-pick-lifted.json")
    assert t.object_held and t.object_lifted
    engine = ReplayEngine(t)
    app = make_app(AppConfig(session=SessionConfig(task="pick_place")), engine=engine, store=STORE)
    async with app.run_test(size=(80, 24)) as pilot:
        screen = await _teleop(pilot)
        panel = screen.guidance_panel
        assert panel.guidance.phase == "lifted" and panel.text.startswith("▶ lifted")
        assert "lifted ✓" in panel.text and not panel.has_class("success")
        engine._telemetry = dataclasses.replace(t, object_held=False, success_now=True, t_ns=t.t_ns + 10**9)
        await pilot.pause(0.5)
        assert panel.text.startswith("✓ SUCCESS · placed") and panel.has_class("success")
        assert "placed ✓" in panel.text


async def test_z_zooms_the_arm_view_onto_the_gripper_and_the_legend_names_what_is_drawn() -> None:
    t = _telemetry("telemetry-pick-between.json")
    async with _app(t).run_test(size=(80, 24)) as pilot:
        screen = await _teleop(pilot)
        arm = screen.query_one(ArmView)
        whole = arm.text
        assert "2.1 cm" in str(arm.border_title) and "cube" in str(arm.border_subtitle)
        assert "goal" in str(arm.border_subtitle) and "engaged" in str(arm.border_subtitle)
        await press_keys(pilot, "z")
        await pilot.pause(0.2)
        assert arm.zoom and "zoom on TCP · 1 dot ≈ 0.5 cm" in str(arm.border_title)
        assert arm.text != whole
        # The ruler is centred on the TCP, in cm.
        ruler = arm.text.splitlines()[-1]
        assert str(round(t.tcp_pos_m[0] * 100 / 5) * 5) in ruler
        await press_keys(pilot, "z")
        await pilot.pause(0.2)
        assert not arm.zoom and arm.text == whole


async def test_the_side_panel_cycles_from_the_guidance_at_80x24() -> None:
    async with _app(_telemetry("telemetry-pick-between.json")).run_test(size=(80, 24)) as pilot:
        screen = await _teleop(pilot)
        assert screen.guidance_panel is not None
        await press_keys(pilot, "l")
        await pilot.pause(0.1)
        assert screen.guidance_panel is None and screen.query_one("#side").current == "hand"
