"""Guidance against the tasks' own geometry in a real PyBullet world, and from the engine's telemetry."""

from __future__ import annotations

import math

import numpy as np
import pytest

from vrimit_tui.engine.telemetry import TelemetryBuffer
from vrimit_tui.hand.protocol import DROP_REASONS
from vrimit_tui.operators.plan import GRASP_TCP_ABOVE_CUBE_CENTRE_M
from vrimit_tui.robot.ik import IKSolver
from vrimit_tui.robot.model import HOME_Q_RAD, HOME_TCP_POS_M, TOP_DOWN_QUAT_XYZW
from vrimit_tui.robot.sim import Sim
from vrimit_tui.tasks.base import Task, sim_config_for
from vrimit_tui.tasks.guidance import (
    LINE_COUNT,
    LINE_WIDTH,
    PICK_PHASES,
    Scene,
    guidance,
    guidance_from_sim,
    guidance_from_snapshot,
)
from vrimit_tui.tasks.pick_place import PickPlaceTask
from vrimit_tui.tasks.reach import ReachTask
from vrimit_tui.transforms import quat_mul

QUAT = np.array(TOP_DOWN_QUAT_XYZW)


@pytest.fixture(scope="module")
def ik() -> IKSolver:
    return IKSolver()


def _world(task: Task) -> Sim:
    sim = Sim(sim_config_for(task))
    task.build(sim)
    return sim


def _drive(sim: Sim, task: Task, ik: IKSolver, pos_m, gripper: float, seconds: float, quat=QUAT) -> None:
    start, _ = ik.tcp_pose()
    n = round(seconds * sim.config.rate_hz)
    for i in range(1, n + 1):
        target = start + (np.asarray(pos_m) - start) * min(1.0, 1.5 * i / n)
        sim.command(ik.solve(target, quat), gripper)
        sim.step()
        task.on_tick(sim)


def test_reach_guidance_is_the_target_minus_the_tcp(ik: IKSolver) -> None:
    task = ReachTask()
    sim = _world(task)
    try:
        task.reset(sim, 7)
        sim.reset(HOME_Q_RAD)
        g = guidance_from_sim(task, sim)
        tcp, _ = sim.tcp_pose()
        np.testing.assert_allclose(g.tip_to_target_cm, 100 * (task.target_pos_m - tcp), atol=1e-9)
        assert g.phase == "approach" and not g.success
        assert g.reach_radius_cm == pytest.approx(100 * task.config.success_radius_m)
        ik.reset(HOME_Q_RAD)
        _drive(sim, task, ik, task.target_pos_m, 1.0, 1.5)
        g = guidance_from_sim(task, sim)
        assert g.phase == "at target" and g.success and g.distance_cm < 2.0
        assert "SUCCESS" in g.lines()[0] and len(g.lines()) <= LINE_COUNT
        assert all(len(line) <= LINE_WIDTH for line in g.lines())
    finally:
        sim.close()


def test_pick_guidance_follows_a_pick_and_place_through_every_phase(ik: IKSolver) -> None:
    task = PickPlaceTask()
    sim = _world(task)
    try:
        task.reset(sim, 5)
        sim.reset(HOME_Q_RAD)
        ik.reset(HOME_Q_RAD)
        cube, place = task.cube_start_m, task.place_pos_m
        g = guidance_from_sim(task, sim)
        # At HOME the gripper points straight down: the grasp point is the TCP 3 cm lower.
        grasp_point = HOME_TCP_POS_M - np.array([0.0, 0.0, GRASP_TCP_ABOVE_CUBE_CENTRE_M])
        np.testing.assert_allclose(g.fingers_to_cube_cm, 100 * (cube - grasp_point), atol=0.05)
        np.testing.assert_allclose(g.cube_to_goal_cm, 100 * (place - cube), atol=1e-6)
        # The closing axis is the base −Y at HOME; the cube starts turned by its seed's yaw.
        assert g.yaw_error_deg == pytest.approx(math.degrees(task.cube_start_yaw_rad), abs=0.1)
        assert g.phase == "approach" and g.place_radius_cm == pytest.approx(3.0)
        phases = [g.phase]
        steps = [([cube[0], cube[1], 0.12], 1.0, 1.0), ([cube[0], cube[1], cube[2] + 0.03], 1.0, 0.6),
                 ([cube[0], cube[1], cube[2] + 0.03], 0.0, 0.5), ([cube[0], cube[1], 0.13], 0.0, 0.7),
                 ([place[0], place[1], 0.13], 0.0, 1.0), ([place[0], place[1], place[2] + 0.034], 0.0, 0.6),
                 ([place[0], place[1], place[2] + 0.034], 1.0, 0.4), ([place[0], place[1], 0.12], 1.0, 0.4)]
        for pos, gripper, seconds in steps:
            _drive(sim, task, ik, pos, gripper, seconds)
            g = guidance_from_sim(task, sim)
            phases.append(g.phase)
            if g.phase == "between the fingers":
                assert np.linalg.norm(g.fingers_to_cube_cm) < 1.0
        assert phases == ["approach", "approach", "between the fingers", "grasped", "lifted", "lifted", "lifted",
                          "placed", "placed"]
        assert set(phases) <= set(PICK_PHASES)
        assert g.success and g.lifted_once and np.linalg.norm(g.cube_to_goal_cm) < 3.0
        assert all(len(line) <= LINE_WIDTH for line in g.lines()) and len(g.lines()) <= LINE_COUNT
    finally:
        sim.close()


def test_yaw_error_is_the_turn_that_squares_the_gripper_with_the_cube() -> None:
    def at(gripper_yaw_deg: float, cube_yaw_deg: float) -> float | None:
        def about_z(deg: float) -> np.ndarray:
            h = math.radians(deg) / 2
            return np.array([0.0, 0.0, math.sin(h), math.cos(h)])
        scene = Scene("pick_place", np.array([0.3, 0.0, 0.05]), quat_mul(about_z(gripper_yaw_deg), QUAT), 0.1,
                      np.array([0.32, -0.12, 0.02]), np.array([0.3, 0.0, 0.02]), about_z(cube_yaw_deg),
                      held=False, lifted_once=False, success=False)
        return guidance(scene).yaw_error_deg

    assert at(0.0, 0.0) == pytest.approx(0.0)
    assert at(0.0, 10.0) == pytest.approx(10.0)
    assert at(10.0, 0.0) == pytest.approx(-10.0)
    assert at(0.0, 95.0) == pytest.approx(5.0)  # a cube looks the same every quarter turn
    assert at(30.0, -30.0) == pytest.approx(30.0)


def test_a_cube_let_go_after_a_lift_but_not_placed_reads_released() -> None:
    scene = Scene("pick_place", np.array([0.3, 0.0, 0.05]), QUAT, 0.1, np.array([0.32, -0.12, 0.02]),
                  np.array([0.3, 0.0, 0.02]), np.array([0.0, 0.0, 0.0, 1.0]), held=False, lifted_once=True,
                  success=False)
    g = guidance(scene)
    assert g.phase == "released" and g.distance_cm == pytest.approx(math.hypot(2.0, 12.0))
    assert g.lines()[-1].startswith("lifted ✓  placed ·")


@pytest.mark.engine
def test_guidance_from_the_engines_telemetry_matches_the_sim(ik: IKSolver) -> None:
    """The fields the engine publishes give the guidance the simulator gives."""
    from vrimit_tui.engine.engine import Engine, EngineConfig
    from vrimit_tui.hand.receiver import ReceiverConfig

    task = PickPlaceTask()
    with Engine(EngineConfig(receiver=ReceiverConfig(port=0)), task=task) as engine:
        engine.reset_episode(3)
        for _ in range(5):
            engine.tick()
        engine._publish()
        t = engine.telemetry.snapshot()
        assert t.object_held is False and t.object_lifted is False
        from_t, from_sim = guidance_from_snapshot(t), guidance_from_sim(task, engine.sim)
        assert from_t.task == "pick_place" and from_t.phase == from_sim.phase == "approach"
        np.testing.assert_allclose(from_t.fingers_to_cube_cm, from_sim.fingers_to_cube_cm, atol=1e-6)
        np.testing.assert_allclose(from_t.cube_to_goal_cm, from_sim.cube_to_goal_cm, atol=1e-6)
        assert from_t.yaw_error_deg == pytest.approx(from_sim.yaw_error_deg, abs=1e-6)
    empty = TelemetryBuffer(DROP_REASONS).snapshot()
    assert empty.object_held is None and guidance_from_snapshot(empty).task == "free"
    assert guidance_from_snapshot(empty).lines() == ["no task: nothing to guide"]
