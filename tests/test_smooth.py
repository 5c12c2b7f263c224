"""The smoothing stage: Kalman smoother behaviour, the baselines, the synthetic trace, the bench."""

from __future__ import annotations

import io
import json
import subprocess
import sys
from contextlib import redirect_stdout
from dataclasses import asdict
from pathlib import Path

import numpy as np
import pytest

from vrimit_tui.cli.main import main
from vrimit_tui.errors import ConfigError
from vrimit_tui.hand.layout import INDEX_TIP, JOINT_COUNT, THUMB_TIP, WRIST, joint_index
from vrimit_tui.hand.noise import NoiseConfig
from vrimit_tui.smooth import HandSmoother, SmootherConfig
from vrimit_tui.smooth.baselines import EmaConfig, EmaFilter, OneEuroConfig, OneEuroFilter
from vrimit_tui.smooth.trace import DEFAULT_NOISE, MinJerkPath, TraceConfig, make_trace, rest_hand_offsets_m
from vrimit_tui.types import HandFrame

ROOT = Path(__file__).resolve().parents[1]
MS = 1_000_000
FRAME_NS = round(1e9 / 90)


def hand_frame(t_ns: int, wrist_m, layout: str = "openxr26", valid=None, quat=None, jitter=None) -> HandFrame:
    """A rigid open hand with its wrist at ``wrist_m`` (plus ``jitter`` (N, 3) if given)."""
    joints = rest_hand_offsets_m(layout) + np.asarray(wrist_m, dtype=np.float64)
    if jitter is not None:
        joints = joints + jitter
    n = JOINT_COUNT[layout]
    return HandFrame(hand="right", layout=layout, joints_m=joints,
                     valid=np.ones(n, dtype=bool) if valid is None else valid, t_recv_ns=t_ns,
                     wrist_quat_xyzw=quat)


def run_still(smoother: HandSmoother, pos_m, t0_ns: int, seconds: float, tick_ns: int = MS) -> int:
    """Feed a motionless hand at 90 Hz for ``seconds``, ticking at ``tick_ns``; returns the end time."""
    t_ns, next_frame = t0_ns, t0_ns
    while t_ns < t0_ns + seconds * 1e9:
        frame = None
        if t_ns >= next_frame:
            frame = hand_frame(t_ns, pos_m)
            next_frame += FRAME_NS
        smoother.step(t_ns, frame)
        t_ns += tick_ns
    return t_ns


# -- config --------------------------------------------------------------------------------------

@pytest.mark.parametrize("field,value", [
    ("accel_noise", 0.0), ("accel_noise", float("nan")), ("meas_std_m", -0.001), ("gate_chi2", 0.0),
    ("gate_chi2", float("nan")), ("max_gated_in_a_row", -1), ("max_gated_in_a_row", 1.5),
    ("lost_timeout_s", 0.0), ("init_vel_std_mps", float("inf")), ("max_extrapolation_s", -0.01),
])
def test_config_rejects_bad_values(field: str, value: float) -> None:
    with pytest.raises(ConfigError, match=field):
        SmootherConfig(**{field: value})


def test_a_disabled_gate_fuses_the_jump_the_default_gate_rejects() -> None:
    still, jump = np.array([0.05, -0.3, -0.4]), np.array([0.05, 0.0, 0.0])
    moved = {}
    for name, config in (("gated", SmootherConfig()), ("ungated", SmootherConfig(gate_chi2=float("inf")))):
        sm = HandSmoother(config)
        t_ns = run_still(sm, still, 0, 1.0)
        before = sm.step(t_ns, None).wrist_m
        state = sm.step(t_ns, hand_frame(t_ns, still + jump))
        moved[name] = (state.new_sample, float(np.linalg.norm(state.wrist_m - before)), sm.stats.gated)
    assert moved["gated"][0] is False and moved["gated"][1] < 0.005 and moved["gated"][2] > 0
    assert moved["ungated"][0] is True and moved["ungated"][1] > 0.015 and moved["ungated"][2] == 0  # part-way to it


# -- the Kalman smoother ----------------------------------------------------------------------------

@pytest.mark.slow
def test_tracks_a_constant_velocity_line_without_lag_at_every_tick() -> None:
    """Frames at 90 Hz, ticks at 1 kHz with stalls: after settling, every tick (between frames too)
    is on the line at that tick's time, so the lag is ~0."""
    rng = np.random.default_rng(1)
    v = np.array([0.3, -0.1, 0.2])
    p0 = np.array([0.0, -0.3, -0.4])
    sm = HandSmoother()
    t_ns, next_frame, errors = 0, 0, []
    while t_ns < 2_000 * MS:
        frame = None
        if t_ns >= next_frame:
            frame = hand_frame(t_ns, p0 + v * t_ns * 1e-9)
            next_frame += FRAME_NS
        state = sm.step(t_ns, frame)
        if t_ns > 1_000 * MS:
            errors.append(np.linalg.norm(state.wrist_m - (p0 + v * t_ns * 1e-9)))
            np.testing.assert_allclose(state.wrist_vel_mps, v, atol=2e-3)
        t_ns += MS * (int(rng.integers(1, 4)) if rng.random() < 0.1 else 1)  # occasional skipped ticks
    assert state.tracked
    assert max(errors) < 2e-4  # 0.2 mm at 0.37 m/s: under 1 ms of lag


def test_noisy_line_has_no_along_track_bias() -> None:
    rng = np.random.default_rng(2)
    v = np.array([0.25, 0.0, 0.0])
    sm = HandSmoother()
    along = []
    for i in range(270):  # 3 s at 90 Hz, a frame per tick
        t_ns = i * FRAME_NS
        truth = v * t_ns * 1e-9
        state = sm.step(t_ns, hand_frame(t_ns, truth, jitter=rng.normal(0.0, 0.003, size=(26, 3))))
        if i > 45:
            along.append(state.wrist_m[0] - truth[0])
    assert abs(np.mean(along)) < 5e-4  # a 2 ms lag would show as a 0.5 mm mean offset


def test_gating_rejects_a_single_outlier() -> None:
    sm = HandSmoother()
    still = np.array([0.05, -0.3, -0.4])
    t_ns = run_still(sm, still, 0, 1.0)
    before = sm.step(t_ns, None).wrist_m
    jump = np.array([0.05, 0.0, 0.0])
    state = sm.step(t_ns, hand_frame(t_ns, still + jump))
    assert np.linalg.norm(state.wrist_m - before) < 0.005
    assert np.linalg.norm(state.index_tip_m - (before + rest_hand_offsets_m("openxr26")[INDEX_TIP["openxr26"]])) < 0.005
    assert not state.new_sample
    assert sm.stats.gated == 3
    state = sm.step(t_ns + FRAME_NS, hand_frame(t_ns + FRAME_NS, still))
    assert state.new_sample
    assert np.linalg.norm(state.wrist_m - still) < 0.001


def test_a_persistent_jump_is_followed_after_max_gated_in_a_row() -> None:
    cfg = SmootherConfig(max_gated_in_a_row=3)
    sm = HandSmoother(cfg)
    still = np.array([0.0, -0.3, -0.4])
    t_ns = run_still(sm, still, 0, 1.0, tick_ns=FRAME_NS)
    moved = still + np.array([0.0, 0.05, 0.0])
    for _ in range(cfg.max_gated_in_a_row):
        state = sm.step(t_ns, hand_frame(t_ns, moved))
        assert not state.new_sample
        assert np.linalg.norm(state.wrist_m - still) < 0.005
        t_ns += FRAME_NS
    state = sm.step(t_ns, hand_frame(t_ns, moved))
    assert state.new_sample and state.tracked
    np.testing.assert_allclose(state.wrist_m, moved, atol=1e-9)
    np.testing.assert_allclose(state.wrist_vel_mps, 0.0)
    assert sm.stats.reinit_jump == 3


def test_lost_after_timeout_then_reinitialised_without_old_velocity() -> None:
    cfg = SmootherConfig()
    sm = HandSmoother(cfg)
    v = np.array([0.0, 0.0, -0.4])
    t_ns = 0
    while t_ns <= 500 * MS:
        sm.step(t_ns, hand_frame(t_ns, v * t_ns * 1e-9))
        t_ns += FRAME_NS
    t_last = t_ns - FRAME_NS
    held = []
    for t in range(t_last + MS, t_last + 400 * MS, MS):
        state = sm.step(t, None)
        assert state.tracked == (t - t_last <= cfg.lost_timeout_s * 1e9)
        assert not state.new_sample
        if t - t_last > cfg.max_extrapolation_s * 1e9:
            held.append(state.wrist_m)
    np.testing.assert_allclose(np.array(held), held[0][None, :].repeat(len(held), axis=0))  # no drift
    back = np.array([0.1, -0.2, -0.3])
    state = sm.step(t_last + 400 * MS, hand_frame(t_last + 400 * MS, back))
    assert state.tracked and state.new_sample
    np.testing.assert_allclose(state.wrist_m, back)
    np.testing.assert_allclose(state.wrist_vel_mps, 0.0)
    later = sm.step(t_last + 410 * MS, None)
    np.testing.assert_allclose(later.wrist_m, back)  # nothing of the old 0.4 m/s carried over
    assert sm.stats.reinit_lost == 6  # three points at the start, three on return


@pytest.mark.parametrize("layout", ["openxr26", "mediapipe21"])
def test_invalid_joints_are_skipped(layout: str) -> None:
    sm = HandSmoother()
    still = np.array([0.0, -0.3, -0.4])
    offsets = rest_hand_offsets_m(layout)
    t_ns = 0
    for _ in range(45):
        state = sm.step(t_ns, hand_frame(t_ns, still, layout=layout))
        t_ns += FRAME_NS
    thumb = THUMB_TIP[layout]
    valid = np.ones(JOINT_COUNT[layout], dtype=bool)
    valid[thumb] = False
    garbage = np.zeros((JOINT_COUNT[layout], 3))
    garbage[thumb] = (2.0, 2.0, 2.0)  # an untracked joint's coordinates are meaningless
    moved = still + np.array([0.002, 0.0, 0.0])
    for _ in range(9):
        state = sm.step(t_ns, hand_frame(t_ns, moved, layout=layout, valid=valid, jitter=garbage))
        assert state.new_sample
        t_ns += FRAME_NS
    np.testing.assert_allclose(state.thumb_tip_m, still + offsets[thumb], atol=1e-9)
    np.testing.assert_allclose(state.wrist_m, moved + offsets[WRIST[layout]], atol=5e-4)
    np.testing.assert_allclose(state.index_tip_m, moved + offsets[INDEX_TIP[layout]], atol=5e-4)
    assert state.tracked and state.fingers_tracked
    for _ in range(20):  # the thumb stays invalid past the lost timeout: the wrist still drives, the fingers not
        state = sm.step(t_ns, hand_frame(t_ns, moved, layout=layout, valid=valid, jitter=garbage))
        t_ns += FRAME_NS
    assert state.tracked and not state.fingers_tracked


def test_sample_bookkeeping_and_passthrough() -> None:
    sm = HandSmoother()
    assert not sm.step(0, None).tracked
    quat = np.array([0.0, 0.0, 0.0, 1.0])
    frame = hand_frame(5 * MS, [0.0, -0.3, -0.4], quat=quat)
    frame.t_recv_ns = 123_456_789
    state = sm.step(5 * MS, frame)
    assert state.new_sample and state.tracked
    assert state.t_last_sample_ns == 123_456_789
    assert state.wrist_quat_xyzw is quat
    again = sm.step(6 * MS, frame)  # the same frame handed in twice is fused once
    assert not again.new_sample and again.t_last_sample_ns == 123_456_789
    assert sm.stats.reinit_lost == 3 and sm.stats.fused == 0
    back = sm.step(4 * MS, hand_frame(4 * MS, [0.0, -0.3, -0.4]))  # a clock stepping back is survived
    assert back.tracked and np.all(np.isfinite(back.wrist_m))
    sm.reset()
    assert not sm.step(7 * MS, None).tracked


def test_smoother_cuts_error_on_a_short_trace() -> None:
    trace = make_trace(TraceConfig(seconds=5.0), DEFAULT_NOISE, seed=0)
    wrist = joint_index("openxr26", "wrist")
    sm = HandSmoother()
    one_euro = OneEuroFilter(OneEuroConfig(min_cutoff_hz=5.0, beta_per_m=20.0))
    out, oe = [], []
    for t, joints in zip(trace.t_s, trace.observed_m, strict=True):
        t_ns = round(t * 1e9)
        frame = HandFrame(hand="right", layout="openxr26", joints_m=joints, valid=np.ones(26, dtype=bool),
                          t_recv_ns=t_ns)
        out.append(sm.step(t_ns, frame).wrist_m)
        oe.append(one_euro.step(t, joints[wrist]))
        sm.step(t_ns + MS, None)
    truth = trace.truth_m[:, wrist]

    def rmse(x: list) -> float:
        return float(np.sqrt(np.mean(np.sum((np.array(x) - truth) ** 2, axis=1))))

    raw = rmse(list(trace.observed_m[:, wrist]))
    assert rmse(out) < 0.6 * raw
    assert rmse(out) < 0.8 * rmse(oe)
    assert sm.stats.gated > 0


def test_closed_form_inverse_matches_numpy() -> None:
    from vrimit_tui.smooth.kalman import _inv_3x3

    rng = np.random.default_rng(5)
    for _ in range(20):
        a = rng.normal(size=(3, 3)) * 1e-3
        S = a @ a.T + np.eye(3) * 9e-6
        np.testing.assert_allclose(_inv_3x3(S), np.linalg.inv(S), rtol=1e-9)


# -- baselines ------------------------------------------------------------------------------------

def test_one_euro_holds_and_smooths() -> None:
    f = OneEuroFilter(OneEuroConfig(min_cutoff_hz=1.0, beta_per_m=0.0))
    assert f.step(0.0, None) is None
    p = np.array([0.1, 0.2, 0.3])
    np.testing.assert_allclose(f.step(0.0, p), p)
    rng = np.random.default_rng(0)
    out = np.array([f.step(i / 90, p + rng.normal(0, 0.003, 3)) for i in range(1, 900)])
    assert np.std(out[200:] - p) < 0.3 * 0.003
    np.testing.assert_allclose(f.step(10.0, None), out[-1])
    np.testing.assert_allclose(f.step(899 / 90, np.zeros(3)), out[-1])  # no time has passed: held


def test_one_euro_beta_cuts_lag_in_motion() -> None:
    def lag_error(beta: float) -> float:
        f = OneEuroFilter(OneEuroConfig(min_cutoff_hz=1.0, beta_per_m=beta))
        v = np.array([0.5, 0.0, 0.0])
        return float(np.linalg.norm([f.step(i / 90, v * i / 90) for i in range(90)][-1] - v * 89 / 90))

    assert lag_error(50.0) < 0.2 * lag_error(0.0)


def test_ema() -> None:
    f = EmaFilter(EmaConfig(alpha=0.5))
    assert f.step(0.0, None) is None
    np.testing.assert_allclose(f.step(0.0, np.zeros(3)), 0.0)
    np.testing.assert_allclose(f.step(0.1, np.ones(3)), 0.5)
    np.testing.assert_allclose(f.step(0.2, None), 0.5)
    np.testing.assert_allclose(EmaFilter(EmaConfig(alpha=1.0)).step(0.0, np.ones(3)), 1.0)


@pytest.mark.parametrize("make", [
    lambda: OneEuroConfig(min_cutoff_hz=0.0), lambda: OneEuroConfig(beta_per_m=-1.0),
    lambda: OneEuroConfig(d_cutoff_hz=float("nan")), lambda: EmaConfig(alpha=0.0), lambda: EmaConfig(alpha=1.5),
])
def test_baseline_configs_reject_bad_values(make) -> None:
    with pytest.raises(ConfigError):
        make()


# -- trace ----------------------------------------------------------------------------------------

def test_trace_is_deterministic_and_human_like() -> None:
    cfg = TraceConfig(seconds=30.0)
    a, b = make_trace(cfg, seed=3), make_trace(cfg, seed=3)
    np.testing.assert_array_equal(a.observed_m, b.observed_m)
    assert not np.array_equal(a.observed_m, make_trace(cfg, seed=4).observed_m)
    assert a.t_s.shape == (2700,) and a.observed_m.shape == (2700, 26, 3)
    t = np.arange(0.0, 30.0, 1e-3)
    speed = np.linalg.norm(a.path.vel_mps(t), axis=1)
    assert 0.5 < speed.max() <= 1.0
    reach = np.linalg.norm(a.path.end_m - a.path.start_m, axis=1)
    assert reach[reach > 0].min() >= 0.03 - 1e-9 and reach.max() <= 0.30 + 1e-9
    np.testing.assert_allclose(np.gradient(a.path.pos_m(t), 1e-3, axis=0)[1:-1], a.path.vel_mps(t)[1:-1], atol=1e-3)


def test_trace_noise_follows_the_noise_model() -> None:
    trace = make_trace(TraceConfig(seconds=60.0), NoiseConfig(white_std_m=0.003, outlier_prob=0.02), seed=0)
    err = (trace.observed_m - trace.truth_m)[:, 1]
    outlier = np.linalg.norm(err, axis=1) > 0.025
    assert 0.01 < outlier.mean() < 0.03
    assert np.std(err[~outlier]) == pytest.approx(0.003, rel=0.1)


def test_min_jerk_path_holds_outside_its_span() -> None:
    path = MinJerkPath(np.array([0.0]), np.array([1.0]), np.zeros((1, 3)), np.ones((1, 3)))
    np.testing.assert_allclose(path.pos_m(np.array([-1.0, 0.5, 2.0])), [[0, 0, 0], [0.5] * 3, [1, 1, 1]])
    np.testing.assert_allclose(path.vel_mps(np.array([-1.0, 2.0])), 0.0)
    with pytest.raises(ConfigError):
        make_trace(TraceConfig(seconds=0.01))


# -- bench ----------------------------------------------------------------------------------------

@pytest.mark.slow
def test_bench_filter_prints_the_comparison() -> None:
    buf = io.StringIO()
    with redirect_stdout(buf):
        assert main(["bench", "filter", "--seconds", "3", "--other-seeds", "1"]) == 0
    result = json.loads(buf.getvalue())
    assert result["kalman"]["rmse_mm"] < result["raw"]["rmse_mm"]
    assert set(result["targets"]) >= {"kalman_rmse_le_half_best_one_euro", "kalman_cuts_raw_rmse_70pct", "all"}
    assert set(result["other_seeds"]) == {"1"}
    assert result["step_cost"]["update_tick"]["n"] == 270
    assert result["shipped_config"] == asdict(SmootherConfig())


def test_bench_filter_rejects_bad_arguments() -> None:
    with pytest.raises(SystemExit) as exc:
        main(["bench", "filter", "--outlier-prob", "2"])
    assert exc.value.code == 2


@pytest.mark.subprocess
def test_importing_the_stage_does_not_load_filterpy() -> None:
    """``vrimit --help`` imports every bench module; filterpy (~0.6 s) loads only when a smoother is built."""
    code = ("import sys, vrimit_tui.smooth, vrimit_tui.bench.filter\n"
            "sys.exit(1 if 'filterpy' in sys.modules else 0)\n")
    assert subprocess.run([sys.executable, "-c", code], cwd=ROOT).returncode == 0
