"""Hindsight and yaw episodes (``learning.relabel``): what they contain, and that they teach the toy arm to reach."""

from __future__ import annotations

import numpy as np
import pytest

from vrimit_tui.errors import ConfigError
from vrimit_tui.learning.relabel import HINDSIGHT_HOLD_PAIRS, HINDSIGHT_MIN_TRAVEL_M, Layout, expand, yaw_rotate
from vrimit_tui.learning.toy import ToyReach
from vrimit_tui.learning.train import ModelTrainer, TrainConfig, fit_bc

TOY = ToyReach()
PICK_NAMES = (*TOY.state_names, "gripper_open", "cube_x", "cube_y", "cube_z")


def _stack(demos: list[tuple[np.ndarray, np.ndarray]]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    states, actions = np.vstack([d[0] for d in demos]), np.vstack([d[1] for d in demos])
    return states, actions, np.concatenate([np.full(len(d[0]), k) for k, d in enumerate(demos)])


def _episodes(index: np.ndarray, states: np.ndarray, actions: np.ndarray) -> list[tuple[np.ndarray, np.ndarray]]:
    return [(states[index == e], actions[index == e]) for e in np.unique(index)]


def test_a_hindsight_episode_targets_the_point_its_prefix_reached_and_holds_there() -> None:
    demos = TOY.demos(3, seed=1)
    done = expand(*_stack(demos), TOY.state_names, TOY.action_names, TOY.fk, hindsight=3, seed=0)
    assert done.added == {"hindsight": 9, "yaw": 0}
    episodes = _episodes(done.episode_index, done.states, done.actions)
    for (s, a), (ds, da) in zip(episodes[:3], demos, strict=True):
        np.testing.assert_array_equal(s, ds)
        np.testing.assert_array_equal(a, da)
    for s, a in episodes[3:]:
        prefix = len(s) - HINDSIGHT_HOLD_PAIRS
        goal = s[0, 6:9]
        assert np.all(s[:, 6:9] == goal)
        source = next(d for d in demos if np.array_equal(d[0][:prefix, :6], s[:prefix, :6]))
        np.testing.assert_array_equal(a[:prefix], source[1][:prefix])
        reached = source[0][prefix, :6]
        np.testing.assert_allclose(TOY.fk(reached[None])[0], goal, atol=1e-12)
        assert np.linalg.norm(goal - TOY.fk(s[:1, :6])[0]) >= HINDSIGHT_MIN_TRAVEL_M
        np.testing.assert_array_equal(s[prefix:, :6], np.tile(reached, (HINDSIGHT_HOLD_PAIRS, 1)))
        np.testing.assert_array_equal(a[prefix:, :6], np.tile(reached, (HINDSIGHT_HOLD_PAIRS, 1)))


def test_a_yaw_copy_is_a_turned_demo_the_arm_can_execute() -> None:
    s, a = TOY.demos(1, seed=2)[0]
    layout = Layout.of(TOY.state_names, TOY.action_names)
    ts, ta = yaw_rotate(s, a, layout, 0.4)
    np.testing.assert_allclose(ts[:, 0], s[:, 0] + 0.4)
    np.testing.assert_allclose(ta[:, 0], a[:, 0] + 0.4)
    np.testing.assert_array_equal(ts[:, 1:6], s[:, 1:6])
    np.testing.assert_allclose(np.linalg.norm(ts[:, 6:8], axis=1), np.linalg.norm(s[:, 6:8], axis=1))
    # The turned TCP meets the turned target as the demo's met its own, at every step.
    np.testing.assert_allclose(TOY.fk(ts[:, :6]) - ts[:, 6:9] @ np.eye(3), TOY.fk(ts[:, :6]) - ts[:, 6:9])
    np.testing.assert_allclose(np.linalg.norm(TOY.fk(ta[:, :6]) - ts[:, 6:9], axis=1),
                               np.linalg.norm(TOY.fk(a[:, :6]) - s[:, 6:9], axis=1), atol=1e-12)

    done = expand(s, a, np.zeros(len(s), dtype=int), TOY.state_names, TOY.action_names, TOY.fk,
                  yaw_copies=5, yaw_range_rad=0.5, q1_limits=(-np.pi, 0.0), seed=3)
    kept = _episodes(done.episode_index, done.states, done.actions)[1:]
    assert done.added["yaw"] == len(kept) and 0 < len(kept) <= 5
    assert all(ka[:, 0].max() <= 0.0 and abs(ks[0, 0] - s[0, 0]) <= 0.5 for ks, ka in kept)


def test_yaw_copies_are_refused_for_an_arm_whose_first_joint_is_not_a_base_yaw() -> None:
    s, a = TOY.demos(1, seed=2)[0]

    def offset_fk(q: np.ndarray) -> np.ndarray:
        return TOY.fk(q) + np.array([0.1, 0.0, 0.0])

    with pytest.raises(ConfigError, match="base z axis"):
        expand(s, a, np.zeros(len(s), dtype=int), TOY.state_names, TOY.action_names, offset_fk, yaw_copies=1)


def test_pick_and_place_hindsight_places_where_the_cube_came_to_rest() -> None:
    n = 20
    base = np.zeros((n, len(PICK_NAMES)))
    base[:, 6:9] = [0.32, -0.12, 0.02]
    base[:, 9] = np.r_[np.ones(5), np.zeros(10), np.ones(5)]
    base[:, 10:13] = np.linspace([0.35, 0.10, 0.02], [0.30, -0.09, 0.02], n)
    held = base.copy()
    held[-5:, 9], held[-5:, 12] = 0.0, 0.08
    actions = np.zeros((2 * n, 7))
    states = np.vstack([base, held])
    done = expand(states, actions, np.repeat([0, 1], n), PICK_NAMES, TOY.action_names, TOY.fk, hindsight=1)
    assert done.added["hindsight"] == 1
    relabelled = done.states[done.episode_index == 2]
    np.testing.assert_array_equal(relabelled[:, 6:9], np.tile([0.30, -0.09, 0.02], (n, 1)))
    np.testing.assert_array_equal(np.delete(relabelled, [6, 7, 8], axis=1), np.delete(base, [6, 7, 8], axis=1))


def test_the_trainer_relabels_the_demos_it_is_given_and_needs_their_episodes() -> None:
    states, actions, index = _stack(TOY.demos(2, seed=4))
    config = TrainConfig(epochs=2, hindsight=2, yaw_copies=1, chunk=3, seed=5)
    trainer = ModelTrainer.create("bc", states, actions, TOY.state_names, TOY.action_names, config,
                                  *TOY.action_bounds, episode_index=index)
    again = ModelTrainer.create("bc", states, actions, TOY.state_names, TOY.action_names, config,
                                *TOY.action_bounds, episode_index=index)
    assert trainer.fitter.n_pairs == again.fitter.n_pairs > 2 * len(states)
    assert np.all(np.isfinite(trainer.train(2)))
    with pytest.raises(ConfigError, match="episode"):
        ModelTrainer.create("bc", states, actions, TOY.state_names, TOY.action_names, config, *TOY.action_bounds)
    with pytest.raises(ConfigError):
        TrainConfig(hindsight=-1)


def _final_tcp(predict, goals: np.ndarray) -> np.ndarray:
    q = np.repeat(TOY.home_q_rad[None, :], len(goals), axis=0)
    for _ in range(TOY.max_steps):
        q = np.clip(predict(np.hstack([q, goals]))[:, :6], TOY.joint_lo_rad, TOY.joint_hi_rad)
    return TOY.fk(q)


@pytest.mark.slow
def test_a_policy_trained_with_hindsight_stops_at_a_point_on_the_way_instead_of_going_on() -> None:
    """One demo: asked for a point its reach passed through, plain BC goes on to the demo's own target
    (the only one it saw); with the hindsight episodes the policy reaches the point and stays there."""
    states, actions, index = _stack(TOY.demos(1, seed=12))
    done = expand(states, actions, index, TOY.state_names, TOY.action_names, TOY.fk, hindsight=6, seed=0)
    goals = np.unique(done.states[len(states):, 6:9], axis=0)
    config = TrainConfig(epochs=300, seed=0, hidden=(64, 64))
    plain = fit_bc(states, actions, TOY.state_names, TOY.action_names, config, *TOY.action_bounds).model
    relabelled = fit_bc(done.states, done.actions, TOY.state_names, TOY.action_names, config,
                        *TOY.action_bounds).model
    miss_plain = np.linalg.norm(_final_tcp(plain.predict, goals) - goals, axis=1)
    miss_relabelled = np.linalg.norm(_final_tcp(relabelled.predict, goals) - goals, axis=1)
    assert np.median(miss_relabelled) <= TOY.success_radius_m < np.median(miss_plain), (miss_relabelled, miss_plain)
