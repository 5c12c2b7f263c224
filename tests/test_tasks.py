"""Tasks in a real PyBullet world: seeded scenes, the declared state, and what counts as success."""

from __future__ import annotations

import numpy as np
import pytest

from vrimit_tui.errors import ConfigError
from vrimit_tui.robot.ik import IKSolver
from vrimit_tui.robot.model import HOME_Q_RAD, HOME_TCP_POS_M, TOP_DOWN_QUAT_XYZW
from vrimit_tui.robot.sim import Sim
from vrimit_tui.tasks import ACTION_NAMES, Task, make_task
from vrimit_tui.tasks.base import sim_config_for
from vrimit_tui.tasks.pick_place import PickPlaceConfig, PickPlaceTask
from vrimit_tui.tasks.reach import ReachConfig, ReachTask

QUAT = np.array(TOP_DOWN_QUAT_XYZW)


@pytest.fixture(scope="module")
def ik() -> IKSolver:
    return IKSolver()


def _world(task: Task) -> Sim:
    sim = Sim(sim_config_for(task))
    task.build(sim)
    return sim


def _drive(sim: Sim, task: Task, ik: IKSolver, pos_m, gripper: float, seconds: float) -> None:
    """Move the TCP to ``pos_m`` along a straight line (IK every tick), ticking the task."""
    start, _ = ik.tcp_pose()
    n = round(seconds * sim.config.rate_hz)
    for i in range(1, n + 1):
        target = start + (np.asarray(pos_m) - start) * min(1.0, 1.5 * i / n)
        sim.command(ik.solve(target, QUAT), gripper)
        sim.step()
        task.on_tick(sim)


def test_registry_and_interface() -> None:
    for name in ("reach", "pick_place"):
        task = make_task(name)
        assert isinstance(task, Task)
        assert task.name == name and task.action_names == ACTION_NAMES
        assert task.state_names[:9] == ("q1", "q2", "q3", "q4", "q5", "q6", "target_x", "target_y", "target_z")
    assert make_task("pick-place").name == "pick_place"
    with pytest.raises(ConfigError, match="unknown task"):
        make_task("stack")
    with pytest.raises(ConfigError):
        ReachConfig(success_radius_m=0.0)
    with pytest.raises(ConfigError, match="outside the start region"):
        PickPlaceConfig(place_xy_m=(0.35, 0.10))


def test_reach_scene_is_seeded_and_success_needs_the_tcp_within_2_cm(ik: IKSolver) -> None:
    task = ReachTask()
    sim = _world(task)
    try:
        targets = []
        for seed in range(20):
            task.reset(sim, seed)
            targets.append(task.target_pos_m.copy())
            c = task.config
            assert np.all(task.target_pos_m >= c.target_min_m) and np.all(task.target_pos_m <= c.target_max_m)
            assert np.linalg.norm(task.target_pos_m - HOME_TCP_POS_M) >= c.min_start_distance_m
        task.reset(sim, 7)
        np.testing.assert_array_equal(task.target_pos_m, targets[7])
        assert len({tuple(t) for t in targets}) == 20

        sim.reset(HOME_Q_RAD)
        ik.reset(HOME_Q_RAD)
        state = task.state(sim, sim.q_rad(), sim.gripper_open())
        assert state.shape == (9,)
        np.testing.assert_allclose(state[6:], task.target_pos_m)
        assert not task.success(sim)
        # 3 cm short of the target: not yet a reach.
        away = task.target_pos_m + np.array([0.0, 0.0, 0.03])
        _drive(sim, task, ik, away, 1.0, 1.5)
        assert not task.success(sim)
        assert 0.025 < task.info(sim)["min_distance_m"] < 0.035
        _drive(sim, task, ik, task.target_pos_m, 1.0, 1.0)
        assert task.success(sim)
        task.reset(sim, 8)
        assert not task.success(sim) and task.info(sim)["min_distance_m"] > 0.05
    finally:
        sim.close()


def test_pick_place_state_declares_its_fields() -> None:
    task = PickPlaceTask()
    assert task.state_names[9:] == ("gripper_open", "cube_x", "cube_y", "cube_z")
    sim = _world(task)
    try:
        task.reset(sim, 3)
        state = task.state(sim, sim.q_rad(), 0.25)
        assert state.shape == (len(task.state_names),)
        np.testing.assert_allclose(state[6:9], task.place_pos_m)
        assert state[9] == 0.25
        np.testing.assert_allclose(state[10:13], task.cube_start_m, atol=1e-6)
        start = task.cube_start_m.copy()
        task.reset(sim, 4)
        task.reset(sim, 3)
        np.testing.assert_array_equal(task.cube_start_m, start)
        assert np.linalg.norm(start[:2] - task.place_pos_m[:2]) > 0.15
    finally:
        sim.close()


def test_pushing_the_cube_onto_the_place_with_an_open_gripper_is_no_success(ik: IKSolver) -> None:
    task = PickPlaceTask()
    sim = _world(task)
    try:
        task.reset(sim, 11)
        sim.reset(HOME_Q_RAD)
        ik.reset(HOME_Q_RAD)
        place = task.place_pos_m
        cube = task.cube_start_m
        direction = (place - cube) / np.linalg.norm(place - cube)
        behind = cube - 0.07 * direction
        _drive(sim, task, ik, [behind[0], behind[1], 0.12], 1.0, 1.0)
        _drive(sim, task, ik, [behind[0], behind[1], 0.045], 1.0, 0.6)
        # Push along the table at ~6 cm/s until the cube's centre sits on the place position.
        tcp, _ = ik.tcp_pose()
        for _ in range(round(8.0 * sim.config.rate_hz)):
            if np.linalg.norm(task.cube_pos_m(sim)[:2] - place[:2]) < 0.008:
                break
            tcp = tcp + direction * 0.06 * sim.dt_s
            sim.command(ik.solve(tcp, QUAT), 1.0)
            sim.step()
            task.on_tick(sim)
        _drive(sim, task, ik, [tcp[0], tcp[1], 0.15], 1.0, 0.8)
        sim.step(250)
        info = task.info(sim)
        assert info["place_error_m"] < task.config.place_radius_m, info
        assert task.placed(sim), "the push should leave the cube resting, released, at the place"
        assert not info["lifted"] and info["max_height_m"] < 0.01
        assert not task.success(sim)
    finally:
        sim.close()


def test_pick_place_needs_the_cube_lifted_in_the_grip_and_released_at_the_place(ik: IKSolver) -> None:
    task = PickPlaceTask()
    sim = _world(task)
    try:
        task.reset(sim, 5)
        sim.reset(HOME_Q_RAD)
        ik.reset(HOME_Q_RAD)
        cube, place = task.cube_start_m, task.place_pos_m
        _drive(sim, task, ik, [cube[0], cube[1], 0.12], 1.0, 1.0)
        _drive(sim, task, ik, [cube[0], cube[1], cube[2] + 0.03], 1.0, 0.6)
        _drive(sim, task, ik, [cube[0], cube[1], cube[2] + 0.03], 0.0, 0.5)
        _drive(sim, task, ik, [cube[0], cube[1], 0.13], 0.0, 0.7)
        assert task.lifted and task.held(sim)
        _drive(sim, task, ik, [place[0], place[1], 0.13], 0.0, 1.0)
        _drive(sim, task, ik, [place[0], place[1], place[2] + 0.034], 0.0, 0.6)
        assert not task.success(sim), "still held: not released"
        _drive(sim, task, ik, [place[0], place[1], place[2] + 0.034], 1.0, 0.4)
        _drive(sim, task, ik, [place[0], place[1], 0.12], 1.0, 0.4)
        assert task.success(sim), task.info(sim)
    finally:
        sim.close()
