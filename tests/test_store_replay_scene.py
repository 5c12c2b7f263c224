"""Replaying a demo rebuilds its scene from its seed: the arm meets the cube the operator saw, and the task
judges the replay. A pick-and-place demo recorded through the real engine carries the cube to the place
again; the same commands in another seed's scene grasp nothing."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest

from vrimit_tui.cli.main import main
from vrimit_tui.engine.engine import Engine
from vrimit_tui.operators.collect import collect, engine_config_for
from vrimit_tui.robot.model import ARM_POINTS
from vrimit_tui.store.replay import replay_episode, replay_frames
from vrimit_tui.store.store import DemoStore
from vrimit_tui.tasks import make_task

SEED = 21


@pytest.fixture(scope="module")
def pick_demo(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, str]:
    path = tmp_path_factory.mktemp("replay") / "pick.zarr"
    task = make_task("pick_place")
    with Engine(engine_config_for(task), task=task) as engine, DemoStore.create(path) as store:
        [demo] = collect(engine, store, [SEED])
    assert demo.success, demo.info
    return path, demo.episode_id


def test_the_replayed_demo_carries_the_cube_of_its_seed_to_the_place(pick_demo: tuple[Path, str]) -> None:
    path, episode_id = pick_demo
    with DemoStore.open(path) as store:
        episode = store.get_episode(episode_id, with_raw=False)
    result, frames = replay_frames(episode, frame_hz=10.0)
    task = make_task("pick_place")
    start, _yaw = task.sample_start(SEED)
    assert (result.scene, result.seed, result.success) == ("pick_place", SEED, True)
    np.testing.assert_allclose(frames.object_pos_m[0], start, atol=1e-3)
    assert np.linalg.norm(frames.object_pos_m[-1] - task.place_pos_m) < 0.03
    np.testing.assert_allclose(frames.goal_pos_m, np.tile(task.place_pos_m, (len(frames), 1)))
    assert frames.arm_points_m.shape == (len(frames), len(ARM_POINTS), 3)
    np.testing.assert_allclose(np.diff(frames.t_s), 0.1, atol=1e-9)
    assert frames.t_s[-1] == pytest.approx(result.duration_s, abs=0.1)
    assert frames.success[-1] and not frames.success[0]


def test_in_another_seed_s_scene_the_same_commands_miss_the_cube(pick_demo: tuple[Path, str]) -> None:
    path, episode_id = pick_demo
    with DemoStore.open(path) as store:
        episode = store.get_episode(episode_id, with_raw=False)
    elsewhere = replay_episode(dataclasses.replace(episode, seed=SEED + 1))
    assert elsewhere.scene == "pick_place" and elsewhere.success is False
    robot_only = replay_episode(episode, scene=False)
    assert robot_only.scene is None and robot_only.success is None


def test_demos_replay_says_what_the_task_made_of_it(pick_demo: tuple[Path, str],
                                                     capsys: pytest.CaptureFixture[str]) -> None:
    path, episode_id = pick_demo
    assert main(["demos", "replay", "--store", str(path), episode_id, "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert (out["scene"], out["seed"], out["success"]) == ("pick_place", SEED, True)
    assert main(["demos", "replay", "--store", str(path), episode_id]) == 0
    assert f"in the pick_place scene of seed {SEED}: success yes" in capsys.readouterr().out
