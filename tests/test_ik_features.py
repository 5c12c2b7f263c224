"""IK features (``features = "ik"``): the TCP Jacobian, the damped least-squares step, and what they buy."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from vrimit_tui.learning.data import bounds_for
from vrimit_tui.learning.kinematics import IK_NEAR_M, TcpFeatures, robot_chain
from vrimit_tui.learning.toy import ToyReach
from vrimit_tui.learning.train import ModelTrainer, TrainConfig
from vrimit_tui.robot.model import HOME_Q_RAD

TOY = ToyReach()
CHAIN = robot_chain()


def test_the_tcp_jacobian_is_the_derivative_of_the_forward_kinematics() -> None:
    q = torch.from_numpy(np.random.default_rng(0).uniform(-1.5, 1.5, (8, 6)))
    tcp, jac = CHAIN.tcp_jacobian(q)
    np.testing.assert_allclose(tcp.numpy(), CHAIN.tcp_position(q).numpy())
    eps = 1e-6
    for k in range(6):
        dq = torch.zeros(6, dtype=q.dtype)
        dq[k] = eps
        numeric = (CHAIN.tcp_position(q + dq) - CHAIN.tcp_position(q - dq)) / (2 * eps)
        np.testing.assert_allclose(jac[..., k].numpy(), numeric.numpy(), atol=1e-8, rtol=0)


def test_ik_steps_walk_the_tcp_onto_any_point_of_the_reach_box() -> None:
    targets = torch.from_numpy(TOY.sample_targets(32, np.random.default_rng(1)))
    q = torch.from_numpy(np.tile(HOME_Q_RAD, (32, 1)))
    for _ in range(30):
        q = q + CHAIN.ik_step(q, targets[:, None, :])[:, 0]
    miss = torch.linalg.norm(CHAIN.tcp_position(q) - targets, dim=-1)
    assert float(miss.max()) < 1e-3


def test_the_near_ik_step_is_the_plain_one_close_to_a_point_and_the_step_to_its_direction_further_out() -> None:
    q = torch.from_numpy(np.tile(HOME_Q_RAD, (2, 1)))
    tcp = CHAIN.tcp_position(q)
    direction = torch.tensor([0.6, -0.8, 0.0], dtype=q.dtype)
    close, far = tcp + 0.5 * IK_NEAR_M * direction, tcp + 4 * IK_NEAR_M * direction
    points = torch.stack([close, far], dim=-2)
    plain, near = CHAIN.ik_step(q, points), CHAIN.ik_step(q, points, IK_NEAR_M)
    np.testing.assert_allclose(near[:, 0].numpy(), plain[:, 0].numpy())
    at_reach = CHAIN.ik_step(q, (tcp + IK_NEAR_M * direction)[:, None])[:, 0]
    np.testing.assert_allclose(near[:, 1].numpy(), at_reach.numpy())


def test_ik_features_add_two_joint_steps_per_point_and_an_old_checkpoints_features_have_none() -> None:
    names = (*TOY.state_names, "gripper_open", "cube_x", "cube_y", "cube_z")
    ik = TcpFeatures.for_inputs(names, CHAIN, ik_steps=True, ik_clip_m=IK_NEAR_M)
    steps = [f"{p}_ik{kind}_q{k}" for kind in ("", "_near") for p in ("target", "cube") for k in range(1, 7)]
    assert ik.names[-24:] == tuple(steps)
    x = torch.from_numpy(np.hstack([np.tile(HOME_Q_RAD, (3, 1)), [[0.3, 0.1, 0.1]] * 3, [[1.0, 0.4, -0.1, 0.02]] * 3]))
    got = ik(x)
    assert got.shape == (3, len(ik.names))
    points = torch.tensor([[0.3, 0.1, 0.1], [0.4, -0.1, 0.02]], dtype=x.dtype).expand(3, 2, 3)
    np.testing.assert_allclose(got[:, -24:-12].numpy(), CHAIN.ik_step(x[:, :6], points).flatten(-2).numpy())
    np.testing.assert_allclose(got[:, -12:].numpy(), CHAIN.ik_step(x[:, :6], points, IK_NEAR_M).flatten(-2).numpy())
    assert TcpFeatures.from_dict(ik.to_dict()) == ik

    old = ik.to_dict()
    del old["ik_steps"], old["ik_clip_m"]  # a checkpoint written before IK features existed
    tcp = TcpFeatures.from_dict(old)
    assert tcp.names == TcpFeatures.for_inputs(names, CHAIN).names
    np.testing.assert_allclose(tcp(x).numpy(), got[:, :-24].numpy())
    # The IBC model's inputs are actions, without a point: no steps to take, and no error.
    actions = TcpFeatures.for_inputs(TOY.action_names, CHAIN, ik_steps=True, ik_clip_m=IK_NEAR_M)
    assert actions.names == ("tcp_x", "tcp_y", "tcp_z")


def _joint_space_demo(target: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """A minimum-jerk joint path from HOME to the IK solution of ``target`` (not the IK step's path), then a hold."""
    q = torch.from_numpy(np.array(HOME_Q_RAD))[None]
    point = torch.from_numpy(target)[None, None]
    for _ in range(40):
        q = q + CHAIN.ik_step(q, point)[:, 0]
    q0, q1 = np.array(HOME_Q_RAD), q[0].numpy()
    tau = np.linspace(0.0, 1.0, 31)
    path = q0 + (10 * tau**3 - 15 * tau**4 + 6 * tau**5)[:, None] * (q1 - q0)
    path = np.vstack([path, np.repeat(path[-1:], 4, axis=0)])
    states = np.hstack([path[:-1], np.repeat(target[None], len(path) - 1, axis=0)])
    return states, np.hstack([path[1:], np.ones((len(path) - 1, 1))])


def _held_out_success(policy, targets: np.ndarray) -> float:
    q = np.tile(HOME_Q_RAD, (len(targets), 1))
    reached = np.zeros(len(targets), dtype=bool)
    for _ in range(60):
        q = policy.predict(np.hstack([q, targets]))[:, :6]
        tcp = CHAIN.tcp_position(torch.from_numpy(q)).numpy()
        reached |= np.linalg.norm(tcp - targets, axis=1) <= TOY.success_radius_m
    return float(reached.mean())


@pytest.mark.slow
def test_ik_features_reach_targets_between_ten_demos_that_tcp_features_miss() -> None:
    """Ten demos (joint paths, not the IK step's), 60 new targets, the arm executing its actions exactly:
    measured 0.75 with IK features against 0.33 with TCP features."""
    demos = [_joint_space_demo(t) for t in TOY.sample_targets(10, np.random.default_rng(2))]
    states, actions = np.vstack([d[0] for d in demos]), np.vstack([d[1] for d in demos])
    held_out = TOY.sample_targets(60, np.random.default_rng(3))
    success = {}
    for features in ("tcp", "ik"):
        config = TrainConfig(epochs=150, features=features, seed=0)
        trainer = ModelTrainer.create("bc", states, actions, TOY.state_names, TOY.action_names, config,
                                      *bounds_for(TOY.action_names), chain=CHAIN)
        trainer.train(config.epochs)
        success[features] = _held_out_success(trainer.model, held_out)
    assert success["ik"] >= success["tcp"] + 0.2, success
