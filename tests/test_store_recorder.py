"""The episode recorder: the paper's state-action pairs at the demo rate, the full-rate trajectory,
the raw stream and the lost-hand flags, and the quality figures computed from them."""

from __future__ import annotations

import numpy as np
import pytest

from vrimit_tui.errors import ConfigError, StoreError
from vrimit_tui.store.episode import Episode
from vrimit_tui.store.errors import RecorderError
from vrimit_tui.store.quality import QualityConfig, compute_quality
from vrimit_tui.store.recorder import EpisodeRecorder, RecorderConfig
from vrimit_tui.store.store import DemoStore

STATE = ("q1", "q2", "q3", "q4", "q5", "q6", "target_x", "target_y", "target_z")
ACTION = ("q1_next", "q2_next", "q3_next", "q4_next", "q5_next", "q6_next", "gripper")
T0_NS = 1_700_000_000_000_000_000


def drive(rec: EpisodeRecorder, ticks: int, dt_ns: int = 2_000_000, lost: set[int] | None = None,
          start_tick: int = 0) -> None:
    """Tick the recorder like the engine: q_cmd(i) = i/1000 on every joint, q lags by one tick."""
    lost = lost or set()
    for i in range(start_tick, start_tick + ticks):
        q_cmd = np.full(6, i / 1000.0)
        q = np.full(6, (i - 1) / 1000.0)
        state = np.concatenate([q, [0.3, 0.0, 0.2]])
        rec.on_tick(T0_NS + i * dt_ns, q, q_cmd, (i % 100) / 100.0, state, i in lost)


def test_pairs_follow_the_paper_definition() -> None:
    """s_k is the state at sample k; a_k the joint targets + gripper at sample k+1; the last state is dropped."""
    rec = EpisodeRecorder(RecorderConfig(demo_rate_hz=10.0))
    rec.start("reach", STATE, ACTION, operator="ana", seed=7)
    drive(rec, 1001)  # 2.0 s at 500 Hz: samples at ticks 0, 50, ..., 1000 → 21 samples, 20 pairs
    assert rec.pair_count == 20
    ep = rec.episode(success=True, label="fine")
    sample_ticks = np.arange(0, 1001, 50)
    assert ep.n_pairs == 20
    np.testing.assert_allclose(ep.t_s, sample_ticks[:-1] * 0.002)
    np.testing.assert_allclose(ep.state[:, 0], (sample_ticks[:-1] - 1) / 1000.0, rtol=1e-6)
    np.testing.assert_allclose(ep.state[:, 6:], np.tile([0.3, 0.0, 0.2], (20, 1)), rtol=1e-6)
    np.testing.assert_allclose(ep.action[:, :6], np.tile(sample_ticks[1:, None] / 1000.0, (1, 6)), rtol=1e-6)
    np.testing.assert_allclose(ep.action[:, 6], (sample_ticks[1:] % 100) / 100.0, atol=1e-7)
    assert ep.state.dtype == np.float32 and ep.action.dtype == np.float32
    assert (ep.task, ep.operator, ep.seed, ep.success, ep.label, ep.source) == ("reach", "ana", 7, True, "fine",
                                                                               "operator")
    # The full-rate trajectory keeps every tick.
    assert ep.n_ticks == 1001
    np.testing.assert_array_equal(ep.traj_t_ns, T0_NS + np.arange(1001) * 2_000_000)
    np.testing.assert_allclose(ep.traj_q_cmd_rad[:, 3], np.arange(1001) / 1000.0, rtol=1e-6)
    np.testing.assert_allclose(ep.traj_q_rad[:, 3], (np.arange(1001) - 1) / 1000.0, rtol=1e-6, atol=1e-7)


def test_samples_stay_on_the_demo_grid_through_jitter_and_stalls() -> None:
    rec = EpisodeRecorder(RecorderConfig(demo_rate_hz=10.0))
    rec.start("reach", STATE, ACTION)
    t_ms = [0, 40, 99, 101, 150, 199.9, 200.1, 560, 561, 700]  # a 360 ms stall after 200 ms
    for i, t in enumerate(t_ms):
        q = np.full(6, float(i))
        rec.on_tick(T0_NS + int(t * 1e6), q, q, 0.5, np.concatenate([q, [0, 0, 0]]), False)
    ep = rec.episode()
    # Samples at the first tick at/after 0, 100, 200 ms; after the stall one at 560 (the 500 ms slot), then 700.
    np.testing.assert_allclose(ep.t_s, [0.0, 0.101, 0.2001, 0.560])
    np.testing.assert_allclose(ep.action[:, 0], [3, 6, 7, 9])


def test_lost_hand_flags_the_pairs_it_spans_and_invents_nothing() -> None:
    rec = EpisodeRecorder()
    rec.start("reach", STATE, ACTION)
    drive(rec, 501, lost=set(range(120, 180)))  # lost from tick 120 to 179: inside pairs 2 and 3
    ep = rec.episode()
    assert ep.lost.tolist() == [False, False, True, True, False, False, False, False, False, False]
    assert int(ep.traj_lost.sum()) == 60
    # The recorded commands are what the loop commanded, lost or not: no interpolation.
    np.testing.assert_allclose(ep.traj_q_cmd_rad[150], np.full(6, 0.150), rtol=1e-6)
    quality = compute_quality(ep)
    assert quality.lost_pairs == 2
    assert quality.lost_s == pytest.approx(60 * 0.002)
    # A lost flag on the very tick of a sample belongs to both pairs that share it.
    rec.discard()
    rec.start("reach", STATE, ACTION)
    drive(rec, 201, lost={100})
    assert rec.episode().lost.tolist() == [False, True, True, False]


def test_raw_stream_is_kept_as_received() -> None:
    rec = EpisodeRecorder()
    packets = [(T0_NS + k * 11_000_000, f"Right wrist:, {k}, 0.1, 0.2".encode()) for k in range(40)]
    rec.on_packets(packets[:3])  # before start: not recorded
    rec.start("reach", STATE, ACTION)
    for k in range(10):
        rec.on_packets(packets[4 * k: 4 * k + 4])
        drive(rec, 10, start_tick=10 * k)
    rec.stop()
    rec.on_packets(packets)  # after stop: not recorded
    assert rec.episode().packets() == packets


def test_buffers_grow_past_their_preallocation() -> None:
    rec = EpisodeRecorder(RecorderConfig(initial_ticks=16))
    rec.start("reach", STATE, ACTION)
    drive(rec, 5000, dt_ns=1_000_000)
    ep = rec.episode()
    assert ep.n_ticks == 5000 and ep.n_pairs == 49
    np.testing.assert_allclose(ep.traj_q_cmd_rad[4999, 0], 4.999, rtol=1e-6)


def test_a_forgotten_recording_stops_itself() -> None:
    rec = EpisodeRecorder(RecorderConfig(max_duration_s=1.0))
    rec.start("reach", STATE, ACTION)
    drive(rec, 1000)  # 2 s of ticks
    assert not rec.is_recording and "max_duration_s" in rec.stopped_reason
    assert rec.episode().t_s[-1] <= 1.0


def test_recorder_commands_in_the_wrong_state_are_refused(tmp_path) -> None:
    rec = EpisodeRecorder()
    with pytest.raises(RecorderError, match="nothing recorded"):
        rec.episode()
    rec.start("reach", STATE, ACTION)
    with pytest.raises(RecorderError, match="already running"):
        rec.start("reach", STATE, ACTION)
    drive(rec, 10)
    with pytest.raises(RecorderError, match="needs two"):
        rec.episode()
    rec.stop()
    with pytest.raises(RecorderError, match="unsaved episode"):
        rec.start("reach", STATE, ACTION)
    rec.discard()
    for bad in ({"task": ""}, {"state_names": ["q1", "q1"]}, {"action_names": ["gripper"]}, {"source": "robot"}):
        kwargs = {"task": "reach", "state_names": STATE, "action_names": ACTION, **bad}
        with pytest.raises(RecorderError):
            rec.start(**kwargs)
    with pytest.raises(ConfigError):
        RecorderConfig(demo_rate_hz=0.0)


def test_save_writes_the_episode_and_keeps_it_when_saving_fails(tmp_path) -> None:
    rec = EpisodeRecorder()
    rec.start("reach", STATE, ACTION)
    drive(rec, 300)
    DemoStore.create(tmp_path / "s.zarr").close()
    with DemoStore.open(tmp_path / "s.zarr") as read_only, pytest.raises(StoreError, match="read-only"):
        rec.save(read_only)
    assert rec.has_episode and rec.pair_count == 5
    with DemoStore.open(tmp_path / "s.zarr", writable=True) as store:
        episode_id = rec.save(store, success=False)
        assert not rec.has_episode and rec.pair_count == 0
        assert store.info(episode_id).success is False
    # The recorder is reusable, and its buffers do not leak into the next episode.
    rec.start("reach", STATE, ACTION)
    drive(rec, 101)
    assert rec.episode().n_ticks == 101


def _episode(t_s: np.ndarray, q: np.ndarray) -> Episode:
    t_ns = T0_NS + np.round(t_s * 1e9).astype(np.int64)
    k = 3
    return Episode(
        task="reach", state_names=STATE, action_names=ACTION, state=np.zeros((k, 9)), action=np.zeros((k, 7)),
        t_s=np.arange(k) * 0.1, lost=np.zeros(k, bool), traj_t_ns=t_ns, traj_q_rad=q, traj_q_cmd_rad=q,
        traj_gripper_cmd=np.zeros(len(t_s)), traj_lost=np.zeros(len(t_s), bool),
    )


def test_quality_figures_on_known_motions() -> None:
    t = np.arange(0, 2.0005, 0.001)
    # Joint 1 moves at 0.5 rad/s for the first second, then rests: 0.5 rad path, half the time idle.
    q = np.zeros((len(t), 6))
    q[:, 0] = np.minimum(t, 1.0) * 0.5
    quality = compute_quality(_episode(t, q))
    assert quality.path_length_rad == pytest.approx(0.5, rel=1e-6)
    assert quality.idle_fraction == pytest.approx(0.5, abs=0.01)
    # q = t³ on every joint: d³q/dt³ = 6 on each, so ‖jerk‖ = 6·√6 everywhere.
    q3 = np.tile((t**3)[:, None], (1, 6))
    assert compute_quality(_episode(t, q3)).jerk_rms_rad_s3 == pytest.approx(6 * np.sqrt(6), rel=1e-3)
    # Tick jitter does not turn into jerk: the figures use a uniform resampling.
    rng = np.random.default_rng(0)
    jittered = np.sort(t + rng.uniform(-2e-4, 2e-4, len(t)))
    smooth = compute_quality(_episode(jittered, np.tile((0.3 * jittered)[:, None], (1, 6))))
    assert smooth.jerk_rms_rad_s3 < 1e-2
    assert compute_quality(_episode(t, q), QualityConfig(idle_speed_rad_s=1.0)).idle_fraction == 1.0
