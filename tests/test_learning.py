"""Learning core on synthetic data: gradients, BC and IBC fits, augmentation, checkpoints, resuming."""

from __future__ import annotations

import os
import signal

import numpy as np
import pytest
import torch

from vrimit_tui.errors import ConfigError
from vrimit_tui.learning.augment import AugmentConfig, augment_pairs, train_stage1
from vrimit_tui.learning.checkpoint import load_checkpoint, load_policy, save_checkpoint
from vrimit_tui.learning.errors import CheckpointError
from vrimit_tui.learning.models import (
    MLPConfig,
    StackedMLP,
    gaussian_nll,
    gaussian_nll_grad_,
    mse_grad_,
    mse_loss,
)
from vrimit_tui.learning.policy import BCPolicy, load_checkpoint_policy, residual_pairs
from vrimit_tui.learning.toy import ToyReach
from vrimit_tui.learning.train import FlatAdam, ModelTrainer, TrainConfig, deferred_interrupt, fit_bc, fit_ibc

TOY = ToyReach()


def _toy_pairs(n_demos: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    demos = TOY.demos(n_demos, seed)
    return np.vstack([d[0] for d in demos]), np.vstack([d[1] for d in demos])


@pytest.mark.parametrize("members", [1, 3])
@pytest.mark.parametrize("loss", ["mse", "nll"])
@pytest.mark.slow
def test_hand_written_backward_matches_autograd(members: int, loss: str) -> None:
    net = StackedMLP(5, 4, MLPConfig((16, 8), members), torch.Generator().manual_seed(1))
    x = torch.randn(members, 7, 5, generator=torch.Generator().manual_seed(2))
    target = torch.randn(members, 7, 4 if loss == "mse" else 2, generator=torch.Generator().manual_seed(3))
    grad_fn, loss_fn = (mse_grad_, mse_loss) if loss == "mse" else (gaussian_nll_grad_, gaussian_nll)

    y, acts = net.forward_train(x)
    net.backward(acts, grad_fn(y, target))

    flat = net.flat.detach().clone().requires_grad_(True)
    views = StackedMLP._views(flat, [tuple(p.shape) for p in net._params])
    h = x
    for layer in range(len(views) // 2):
        h = torch.baddbmm(views[2 * layer + 1], h, views[2 * layer])
        if layer < len(views) // 2 - 1:
            h = h.relu()
    loss_fn(h, target).sum().backward()
    torch.testing.assert_close(net.flat.grad, flat.grad, rtol=1e-5, atol=1e-6)


@pytest.mark.parametrize("unfused", [False, True])
@pytest.mark.slow
def test_flat_adam_matches_torch_adam(unfused: bool) -> None:
    gen = torch.Generator().manual_seed(0)
    start = torch.randn(50, generator=gen)
    grads = [torch.randn(50, generator=gen) for _ in range(20)]
    ours = start.clone()
    grad_buf = torch.zeros(50)
    opt = FlatAdam(ours, grad_buf, lr=1e-2)
    ref = torch.nn.Parameter(start.clone())
    ref_opt = torch.optim.Adam([ref], lr=1e-2)
    for g in grads:
        grad_buf.copy_(g)
        if unfused:
            opt.step_count += 1.0
            opt.step_unfused()
        else:
            opt.step()
        ref.grad = g.clone()
        ref_opt.step()
    torch.testing.assert_close(ours, ref.detach(), rtol=1e-5, atol=1e-6)


@pytest.mark.slow
def test_bc_fits_a_known_smooth_mapping() -> None:
    rng = np.random.default_rng(0)
    w = rng.normal(size=(9, 7))
    x_train, x_test = rng.uniform(-1, 1, (550, 9)), rng.uniform(-1, 1, (300, 9))
    y_train, y_test = np.sin(x_train @ w / 2), np.sin(x_test @ w / 2)
    names_in, names_out = tuple(f"x{i}" for i in range(9)), tuple(f"y{i}" for i in range(7))
    config = TrainConfig(epochs=150, parametrisation="absolute", seed=1)
    trainer = fit_bc(x_train, y_train, names_in, names_out, config, np.full(7, -np.inf), np.full(7, np.inf))
    rmse = float(np.sqrt(np.mean((trainer.model.predict(x_test) - y_test) ** 2)))
    assert rmse < 0.1 * float(y_test.std()) + 0.02, rmse
    assert trainer.epoch == 150


@pytest.mark.slow
def test_ibc_mean_restores_held_out_states_with_a_positive_finite_std() -> None:
    demos = TOY.demos(8, seed=11)
    states, actions = np.vstack([d[0] for d in demos]), np.vstack([d[1] for d in demos])
    step = np.concatenate([np.arange(len(d[0])) for d in demos])
    length = np.concatenate([np.full(len(d[0]), len(d[0])) for d in demos])
    held_out = step % 5 == 2
    config = TrainConfig(epochs=150, seed=2)
    trainer = fit_ibc(states[~held_out], actions[~held_out], TOY.state_names, TOY.action_names, config,
                      *TOY.state_bounds)
    mean, std = trainer.model.mean_std(actions[held_out])
    s_test = states[held_out]
    joints_rmse = np.sqrt(np.mean((mean[:, :6] - s_test[:, :6]) ** 2))
    assert joints_rmse < 0.01, joints_rmse  # [rad], over joint ranges of ~1 rad
    # The target is not in the action; once the arm is on its way, the next joints tell it.
    late = step[held_out] >= length[held_out] // 2
    target_err = np.linalg.norm(mean[late, 6:] - s_test[late, 6:], axis=1)
    assert np.median(target_err) < 0.02, np.median(target_err)  # [m]
    assert np.all(np.isfinite(std)) and np.all(std > 0)
    # At HOME the next joints barely tell the target: there the model is far less sure.
    assert std[~late, 6:].mean() > 3 * std[late, 6:].mean()


def test_delta_parametrisation_pairs_joints_with_their_next_values() -> None:
    assert residual_pairs(TOY.state_names, TOY.action_names) == (0, 1, 2, 3, 4, 5, -1)
    assert residual_pairs(TOY.action_names, TOY.state_names) == (0, 1, 2, 3, 4, 5, -1, -1, -1)


def test_augmented_pairs_differ_from_the_demos_and_stay_within_limits() -> None:
    states, actions = _toy_pairs(4, seed=21)
    # Tight limits just around the demos' joint range, so IBC samples do hit them.
    state_lo, state_hi = TOY.state_bounds
    state_lo, state_hi = state_lo.copy(), state_hi.copy()
    state_lo[:6] = states[:, :6].min(axis=0) - 1e-3
    state_hi[:6] = states[:, :6].max(axis=0) + 1e-3
    bc, ibc = train_stage1(states, actions, TOY.state_names, TOY.action_names, TrainConfig(epochs=0, seed=3),
                           (state_lo, state_hi), TOY.action_bounds)
    bc.train(60)
    ibc.train(60)
    result = augment_pairs(bc.model, ibc.model, states, actions, AugmentConfig(per_state=3, std_scale=2.0, seed=4))
    assert result.states.shape == (3 * len(states), 9) and result.actions.shape == (3 * len(states), 7)
    np.testing.assert_array_equal(result.source_row, np.repeat(np.arange(len(states)), 3))
    moved = np.linalg.norm(result.states - states[result.source_row], axis=1)
    assert np.median(moved) > 1e-4
    assert np.all(result.states >= state_lo) and np.all(result.states <= state_hi)
    a_lo, a_hi = TOY.action_bounds
    assert np.all(result.actions >= a_lo) and np.all(result.actions <= a_hi)
    assert result.report["within_bounds"] is True
    assert result.report["fraction_of_state_fields_at_a_bound"] > 0
    assert set(result.report["state_mean_abs_deviation"]) == set(TOY.state_names)


def _bc_payload(trainer: ModelTrainer) -> dict:
    return {"kind": "train", "task": "toy", "epoch": trainer.epoch, "models": {"bc": trainer.to_record()}}


def test_checkpoint_reloads_and_predicts_the_same_actions(tmp_path) -> None:
    states, actions = _toy_pairs(3, seed=31)
    trainer = fit_bc(states, actions, TOY.state_names, TOY.action_names, TrainConfig(epochs=20, members=2),
                     *TOY.action_bounds)
    path = save_checkpoint(tmp_path / "ckpt" / "bc.pt", _bc_payload(trainer))
    assert not [p for p in path.parent.iterdir() if p.name.endswith(".tmp")]
    loaded = load_checkpoint_policy(path, TOY)
    np.testing.assert_array_equal(loaded.predict(states), trainer.model.predict(states))
    assert isinstance(load_policy(path), BCPolicy)
    action = loaded.act(states[5])
    assert action.shape == (7,)
    loaded.reset(seed=3)
    np.testing.assert_array_equal(loaded.act(states[5]), action)


def test_resuming_from_a_checkpoint_continues_the_same_run(tmp_path) -> None:
    states, actions = _toy_pairs(3, seed=41)
    config = TrainConfig(epochs=6, seed=5, state_noise_rad=0.01)
    straight = fit_bc(states, actions, TOY.state_names, TOY.action_names, config, *TOY.action_bounds)

    first = ModelTrainer.create("bc", states, actions, TOY.state_names, TOY.action_names, config, *TOY.action_bounds)
    first.train(3)
    path = save_checkpoint(tmp_path / "mid.pt", _bc_payload(first))
    resumed = ModelTrainer.from_record(load_checkpoint(path, kind="train").model("bc"), states, actions)
    assert resumed.epoch == 3
    resumed.train(3)
    torch.testing.assert_close(resumed.net.flat, straight.net.flat, rtol=0, atol=0)


def test_training_is_seeded() -> None:
    states, actions = _toy_pairs(2, seed=51)

    def weights(seed: int) -> torch.Tensor:
        config = TrainConfig(epochs=3, seed=seed)
        return fit_bc(states, actions, TOY.state_names, TOY.action_names, config, *TOY.action_bounds).net.flat

    torch.testing.assert_close(weights(7), weights(7), rtol=0, atol=0)
    assert not torch.equal(weights(7), weights(8))


def test_bad_checkpoints_are_clear_errors(tmp_path) -> None:
    with pytest.raises(CheckpointError, match="no checkpoint"):
        load_checkpoint(tmp_path / "absent.pt")
    junk = tmp_path / "junk.pt"
    junk.write_bytes(b"not a checkpoint")
    with pytest.raises(CheckpointError, match=r"junk\.pt is damaged or truncated"):
        load_checkpoint(junk)
    foreign = tmp_path / "foreign.pt"
    torch.save({"weights": torch.zeros(3)}, foreign)
    with pytest.raises(CheckpointError, match="not a vrimit checkpoint"):
        load_checkpoint(foreign)
    aug = save_checkpoint(tmp_path / "aug.pt", {"kind": "augment", "epoch": 0, "models": {}})
    with pytest.raises(CheckpointError, match="expected 'train'"):
        load_checkpoint(aug, kind="train")
    with pytest.raises(CheckpointError, match="no 'bc' model"):
        load_checkpoint_policy(aug)


def test_a_policy_refuses_a_task_with_another_state_layout(tmp_path) -> None:
    states, actions = _toy_pairs(2, seed=61)
    trainer = fit_bc(states, actions, TOY.state_names, TOY.action_names, TrainConfig(epochs=1), *TOY.action_bounds)
    path = save_checkpoint(tmp_path / "bc.pt", _bc_payload(trainer))

    class OtherTask:
        name = "other"
        state_names = (*TOY.state_names, "extra")
        action_names = TOY.action_names

    with pytest.raises(CheckpointError, match="trained on task 'toy'"):
        load_checkpoint_policy(path, OtherTask())


@pytest.mark.slow
def test_toy_reach_policy_beats_a_random_one() -> None:
    states, actions = _toy_pairs(10, seed=71)
    config = TrainConfig(epochs=120, seed=0, state_noise_rad=0.02)
    policy = fit_bc(states, actions, TOY.state_names, TOY.action_names, config, *TOY.action_bounds).model
    rng = np.random.default_rng(0)

    def random_policy(s: np.ndarray) -> np.ndarray:
        return np.hstack([s[:, :6] + rng.uniform(-0.3, 0.3, (len(s), 6)), rng.uniform(0, 1, (len(s), 1))])

    learned = TOY.success_rate(policy.predict, 100, seed=5)
    floor = TOY.success_rate(random_policy, 100, seed=5)
    assert learned >= floor + 0.1, (learned, floor)


def test_first_ctrl_c_requests_a_stop_and_the_second_interrupts() -> None:
    before = signal.getsignal(signal.SIGINT)  # ignored when the suite runs as a background job
    with deferred_interrupt() as stop:
        os.kill(os.getpid(), signal.SIGINT)
        assert stop.requested
        with pytest.raises(KeyboardInterrupt):
            os.kill(os.getpid(), signal.SIGINT)
    assert signal.getsignal(signal.SIGINT) is before


@pytest.mark.parametrize("bad", [
    {"epochs": -1}, {"batch_size": 0}, {"lr": 0.0}, {"lr": float("nan")}, {"parametrisation": "polar"},
    {"state_noise_rad": -0.1}, {"hidden": (0,)}, {"members": 0}, {"threads": 0},
])
def test_bad_training_settings_are_config_errors(bad: dict) -> None:
    with pytest.raises(ConfigError):
        TrainConfig(**bad)


def test_bad_augment_settings_are_config_errors() -> None:
    with pytest.raises(ConfigError):
        AugmentConfig(per_state=0)
    with pytest.raises(ConfigError):
        AugmentConfig(std_scale=-1.0)


def test_tcp_features_follow_the_simulated_robot() -> None:
    from vrimit_tui.learning.kinematics import TcpFeatures, robot_chain
    from vrimit_tui.robot.ik import IKSolver

    chain = robot_chain()
    q = np.random.default_rng(0).uniform(-1.5, 1.5, (6, 6))
    solver = IKSolver()
    expected = np.array([solver.fk(row)[0] for row in q])
    np.testing.assert_allclose(chain.tcp_position(torch.from_numpy(q)).numpy(), expected, atol=1e-9)

    features = TcpFeatures.for_inputs(TOY.state_names, chain)
    assert features.names == ("tcp_x", "tcp_y", "tcp_z", "target_minus_tcp_x", "target_minus_tcp_y",
                              "target_minus_tcp_z")
    states = np.hstack([q, np.tile([0.3, 0.1, 0.2], (6, 1))])
    got = features(torch.from_numpy(states)).numpy()
    np.testing.assert_allclose(got[:, :3], expected, atol=1e-9)
    np.testing.assert_allclose(got[:, 3:], [0.3, 0.1, 0.2] - expected, atol=1e-9)


def test_action_chunks_repeat_the_last_action_past_an_episode_end() -> None:
    from vrimit_tui.learning.train import chunk_targets

    actions = np.arange(10.0).reshape(5, 2)
    chunks = chunk_targets(actions, np.array([0, 0, 0, 1, 1]), 3).reshape(5, 3, 2)
    np.testing.assert_array_equal(chunks[0], actions[[0, 1, 2]])
    np.testing.assert_array_equal(chunks[1], actions[[1, 2, 2]])
    np.testing.assert_array_equal(chunks[3], actions[[3, 4, 4]])
    with pytest.raises(ConfigError):
        chunk_targets(actions, np.array([1, 0, 0, 0, 0]), 3)


def test_a_chunked_policy_executes_part_of_a_chunk_before_predicting_again(tmp_path) -> None:
    demos = TOY.demos(3, seed=81)
    states, actions = np.vstack([d[0] for d in demos]), np.vstack([d[1] for d in demos])
    episode = np.concatenate([np.full(len(d[0]), k) for k, d in enumerate(demos)])
    config = TrainConfig(epochs=20, chunk=4, chunk_exec=3, features="none")
    trainer = ModelTrainer.create("bc", states, actions, TOY.state_names, TOY.action_names, config,
                                  *TOY.action_bounds, episode_index=episode)
    trainer.train(20)
    policy = trainer.model
    assert policy.chunk == 4 and policy.action_names == TOY.action_names
    chunk = policy.predict_chunk(states[:1])[0]
    policy.reset(seed=0)
    taken = [policy.act(states[i]) for i in (0, 10, 20, 30)]
    np.testing.assert_allclose(taken[:3], chunk[:3])
    np.testing.assert_allclose(taken[3], policy.predict_chunk(states[30:31])[0, 0])

    path = save_checkpoint(tmp_path / "chunk.pt", _bc_payload(trainer))
    reloaded = load_checkpoint_policy(path)
    assert reloaded.chunk_exec == 3
    np.testing.assert_array_equal(reloaded.predict_chunk(states), policy.predict_chunk(states))


@pytest.mark.slow
def test_a_sampled_gripper_opens_as_often_as_the_demos_did_in_an_undecided_state() -> None:
    rng = np.random.default_rng(0)
    states = np.zeros((400, 9))
    states[:, 6] = rng.uniform(-1, 1, 400)
    actions = np.zeros((400, 7))
    undecided = states[:, 6] > 0
    actions[:, 6] = np.where(undecided, rng.random(400) < 0.3, 1.0)
    config = TrainConfig(epochs=60, gripper="sample")
    policy = fit_bc(states, actions, TOY.state_names, TOY.action_names, config, *TOY.action_bounds).model
    probe_undecided, probe_open = np.array([0.0] * 6 + [0.5, 0, 0]), np.array([0.0] * 6 + [-0.5, 0, 0])
    draws = []
    for seed in range(200):
        policy.reset(seed)
        draws.append(policy.act(probe_undecided)[6])
        assert policy.act(probe_open)[6] == 1.0
    assert set(draws) <= {0.0, 1.0}
    assert 0.15 < np.mean(draws) < 0.45
    mean_policy = BCPolicy(policy.net, policy.mapping, gripper="mean")
    assert 0.15 < mean_policy.act(probe_undecided)[6] < 0.45
