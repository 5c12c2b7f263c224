"""Scripted demos through the real pipeline: UDP on loopback → engine → recorder → zarr store."""

from __future__ import annotations

import json

import numpy as np
import pytest

from vrimit_tui.cli.main import main
from vrimit_tui.engine.engine import Engine
from vrimit_tui.hand.synthetic import DEFAULT_CENTER_M
from vrimit_tui.operators.collect import collect, engine_config_for
from vrimit_tui.operators.plan import PLACE_LOOK_INDEX
from vrimit_tui.operators.scripted import OperatorConfig, ScriptedOperator
from vrimit_tui.robot.model import HOME_TCP_POS_M
from vrimit_tui.store.store import DemoStore
from vrimit_tui.tasks import make_task
from vrimit_tui.tasks.seeds import EVAL_SEED_BASE
from vrimit_tui.transforms import R_BASE_XR

MIN_PAIRS, MAX_PAIRS = 32, 78
"""The paper's demo length at 10 Hz."""


def test_hand_waypoints_map_onto_the_tcp_plan() -> None:
    task = make_task("pick_place")
    operator = ScriptedOperator(task, OperatorConfig(scale=2.0))
    plan = operator.tcp_plan(3)
    path = operator.hand_path(plan)
    rest = np.array(DEFAULT_CENTER_M["right"])
    np.testing.assert_allclose(path.sample(0.0)[0], rest)
    for tcp_wp, hand_wp in zip(plan.waypoints, path.waypoints, strict=True):
        # What the retargeter does with the hand displacement must land the TCP on the waypoint.
        tcp = HOME_TCP_POS_M + 2.0 * R_BASE_XR @ (np.array(hand_wp.pos_m) - rest)
        np.testing.assert_allclose(tcp, tcp_wp.pos_m, atol=1e-12)
        assert hand_wp.pinch == 1.0 - tcp_wp.gripper_open
    assert path.duration_s == pytest.approx(plan.duration_s)
    assert MIN_PAIRS / 10 < plan.duration_s < MAX_PAIRS / 10


def test_the_look_moves_only_the_rest_of_the_plan() -> None:
    task = make_task("pick_place")
    plan = ScriptedOperator(task).tcp_plan(4)
    t_look = plan.start_of(PLACE_LOOK_INDEX)
    moved = plan.shifted(PLACE_LOOK_INDEX, np.array([0.01, -0.02, 0.0]))
    for t in np.linspace(0.0, t_look, 40):
        np.testing.assert_array_equal(moved.sample(t)[0], plan.sample(t)[0])
    np.testing.assert_allclose(moved.sample(plan.duration_s)[0] - plan.sample(plan.duration_s)[0], [0.01, -0.02, 0])
    assert moved.duration_s == plan.duration_s


def test_collect_command_records_a_successful_reach_demo(tmp_path, capsys: pytest.CaptureFixture[str]) -> None:
    store_path = tmp_path / "demos"
    rc = main(["collect", "--task", "reach", "--episodes", "1", "--store", str(store_path), "--seed", "3", "--json"])
    assert rc == 0
    out = json.loads(capsys.readouterr().out)
    assert out["episodes"] == 1 and out["successes"] == 1
    demo = out["demos"][0]
    assert demo["success"] and demo["seed"] == 3 and demo["info"]["min_distance_m"] < 0.02
    assert MIN_PAIRS <= demo["pairs"] <= MAX_PAIRS
    with DemoStore.open(store_path) as store:
        episode = store.get_episode(demo["episode_id"])
    assert episode.task == "reach" and episode.success is True and episode.seed == 3
    assert episode.source == "synthetic" and episode.operator == "scripted-reach"
    assert episode.state.shape == (demo["pairs"], 9) and episode.action.shape == (demo["pairs"], 7)
    task = make_task("reach")
    assert episode.state_names == task.state_names and episode.action_names == task.action_names
    # The recorded target is the seed's target; actions are the next joint targets the IK sent.
    task_target = task.sample_target(3)
    np.testing.assert_allclose(episode.state[:, 6:9], np.tile(task_target, (demo["pairs"], 1)), atol=1e-6)
    np.testing.assert_allclose(episode.action[:-1, :6], episode.state[1:, :6], atol=0.05)
    assert episode.n_packets > 0.8 * 90 * demo["duration_s"], "the raw hand stream is kept with the demo"


def test_scripted_pick_place_demo_through_the_engine(tmp_path) -> None:
    task = make_task("pick_place")
    with Engine(engine_config_for(task), task=task) as engine, DemoStore.create(tmp_path / "pp") as store:
        results = collect(engine, store, [21])
        info = store.info(results[0].episode_id)
        episode = store.get_episode(results[0].episode_id, with_raw=False)
    demo = results[0]
    assert demo.success, demo.info
    assert demo.info["lifted"] and demo.info["released"] and demo.info["place_error_m"] < 0.03
    assert MIN_PAIRS <= demo.pairs <= MAX_PAIRS
    assert info.success is True
    gripper = episode.action[:, 6]
    assert gripper.min() == 0.0 and gripper[0] == 1.0 and gripper[-1] == 1.0, "pinch to grasp, then release"
    cube_z = episode.state[:, task.state_names.index("cube_z")]
    assert cube_z.max() > 0.02 + 0.03


def test_collect_refuses_seeds_in_the_evaluation_range(tmp_path, capsys: pytest.CaptureFixture[str]) -> None:
    rc = main(["collect", "--task", "reach", "--episodes", "5", "--store", str(tmp_path / "s"),
               "--seed", str(EVAL_SEED_BASE - 2)])
    assert rc == 2
    assert "evaluation range" in capsys.readouterr().err
    assert not (tmp_path / "s").exists()
