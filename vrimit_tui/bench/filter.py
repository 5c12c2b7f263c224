"""``vrimit bench filter``: the shipped Kalman smoother against One-Euro and EMA on a noisy hand trace.

A synthetic wrist path (``vrimit_tui.smooth.trace``) is sampled at 90 Hz with tracker noise; each
frame reaches the filters at the first control tick after its sample instant (1 kHz by default).
Every method is scored against the truth at that tick: RMSE at the frame ticks (``rmse_mm``) and at
every tick (``rmse_1khz_mm``, baselines hold between frames), and the lag, the shift of the truth
that minimises the RMSE at the frame ticks (1 ms resolution). One-Euro and EMA get their best
parameters by grid search on each trace; the Kalman filter runs with ``SmootherConfig()``.
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Callable
from dataclasses import asdict, replace

import numpy as np

from vrimit_tui.cli.args import float_in, int_in

NAME = "filter"
HELP = "Kalman smoother vs One-Euro and EMA on a synthetic noisy hand trace: RMSE, lag, step cost (JSON)"

ONE_EURO_MIN_CUTOFF_HZ = (0.25, 0.5, 1.0, 2.0, 3.0, 5.0, 8.0, 12.0, 20.0)
ONE_EURO_BETA_PER_M = (0.0, 1.0, 2.0, 5.0, 10.0, 20.0, 50.0, 100.0)
EMA_ALPHA = (0.05, 0.1, 0.15, 0.2, 0.25, 0.3, 0.4, 0.5, 0.6, 0.8, 1.0)
ACCEL_NOISE_SCALES = (0.25, 0.5, 1.0, 2.0, 4.0)
LAG_RANGE_MS = (-50, 150)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--seconds", type=float_in(2.0, 3600.0, "seconds"), default=60.0,
                        help="length of the trace [s] (default 60)")
    parser.add_argument("--seed", type=int_in(0, 2**31 - 1, "seed"), default=0, help="trace seed (default 0)")
    parser.add_argument("--noise-mm", type=float_in(0.0, 50.0, "noise-mm"), default=3.0,
                        help="white tracking noise std per axis [mm] (default 3)")
    parser.add_argument("--tremor-mm", type=float_in(0.0, 20.0, "tremor-mm"), default=0.5,
                        help="9 Hz tremor amplitude per axis [mm] (default 0.5)")
    parser.add_argument("--outlier-prob", type=float_in(0.0, 0.5, "outlier-prob"), default=0.02,
                        help="probability that a sample is an outlier (default 0.02)")
    parser.add_argument("--outlier-mm", type=float_in(0.0, 500.0, "outlier-mm"), default=40.0,
                        help="size of an outlier jump [mm] (default 40)")
    parser.add_argument("--tick-hz", type=float_in(100.0, 5000.0, "tick-hz"), default=1000.0,
                        help="control tick rate the smoother is stepped at [Hz] (default 1000)")
    parser.add_argument("--other-seeds", type=int_in(0, 10, "other-seeds"), default=3,
                        help="how many further seeds to check the shipped defaults on (default 3)")


class _Scenario:
    """One trace and the tick schedule it is delivered on."""

    def __init__(self, trace, tick_hz: float) -> None:
        self.trace = trace
        self.tick_s = 1.0 / tick_hz
        self.frame_tick = np.ceil(trace.t_s / self.tick_s - 1e-9).astype(np.int64)
        self.ticks = np.arange(self.frame_tick[0], self.frame_tick[-1] + 1)
        self.t_tick_s = self.ticks * self.tick_s
        self.t_frame_s = self.frame_tick * self.tick_s
        self.frame_pos_in_ticks = self.frame_tick - self.ticks[0]
        self.wrist = _joint(trace.layout, "wrist")

    def truth(self, joint: int) -> Callable[[np.ndarray], np.ndarray]:
        return lambda t_s: self.trace.truth_joint_m(t_s, joint)

    def held(self, out_frames: np.ndarray) -> np.ndarray:
        """Zero-order hold of per-frame outputs onto every tick."""
        last = np.searchsorted(self.frame_pos_in_ticks, np.arange(len(self.ticks)), side="right") - 1
        return out_frames[last]


def _joint(layout: str, name: str) -> int:
    from vrimit_tui.hand.layout import joint_index

    return joint_index(layout, name)


def _rmse_mm(out_m: np.ndarray, truth_m: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.sum((out_m - truth_m) ** 2, axis=-1))) * 1e3)


def _lag_ms(out_m: np.ndarray, t_s: np.ndarray, truth: Callable[[np.ndarray], np.ndarray]) -> float:
    """The shift τ of the truth minimising RMSE(out(t), truth(t − τ)): 5 ms steps, then 1 ms around the best."""
    def cost(lag_ms: int) -> float:
        return _rmse_mm(out_m, truth(t_s - lag_ms * 1e-3))

    lo, hi = LAG_RANGE_MS
    coarse = min(range(lo, hi + 1, 5), key=cost)
    return float(min(range(max(lo, coarse - 4), min(hi, coarse + 4) + 1), key=cost))


def _score(sc: _Scenario, out_frames: np.ndarray, out_ticks: np.ndarray, joint: int, lag: bool = True) -> dict:
    truth = sc.truth(joint)
    result = {
        "rmse_mm": round(_rmse_mm(out_frames, truth(sc.t_frame_s)), 3),
        "rmse_1khz_mm": round(_rmse_mm(out_ticks, truth(sc.t_tick_s)), 3),
    }
    if lag:
        result["lag_ms"] = _lag_ms(out_frames, sc.t_frame_s, truth)
    return result


def _frames(sc: _Scenario) -> list:
    from vrimit_tui.types import HandFrame

    n_joints = sc.trace.observed_m.shape[1]
    valid = np.ones(n_joints, dtype=bool)
    return [
        HandFrame(hand="right", layout=sc.trace.layout, joints_m=joints, valid=valid,
                  t_recv_ns=round(t * 1e9), seq=i, t_sample_s=float(ts))
        for i, (joints, t, ts) in enumerate(zip(sc.trace.observed_m, sc.t_frame_s, sc.trace.t_s, strict=True))
    ]


def _run_kalman(sc: _Scenario, config, frames: list, timed: bool = False) -> dict:
    """Step the smoother at every tick; outputs of all three points and, if timed, per-step cost."""
    from vrimit_tui.smooth.kalman import HandSmoother

    smoother = HandSmoother(config)
    n = len(sc.ticks)
    out = np.empty((n, 3, 3))
    by_tick: list = [None] * n
    for k, frame in zip(sc.frame_pos_in_ticks, frames, strict=True):
        by_tick[k] = frame
    cost_ns = np.empty(n, dtype=np.int64)
    perf = time.perf_counter_ns
    t_ns = (sc.ticks * round(sc.tick_s * 1e9)).tolist()
    for k in range(n):
        t0 = perf()
        state = smoother.step(t_ns[k], by_tick[k])
        cost_ns[k] = perf() - t0
        out[k, 0] = state.wrist_m
        out[k, 1] = state.thumb_tip_m
        out[k, 2] = state.index_tip_m
    result = {"out": out, "stats": asdict(smoother.stats)}
    if timed:
        has_frame = np.zeros(n, dtype=bool)
        has_frame[sc.frame_pos_in_ticks] = True
        result["cost_ns"] = cost_ns
        result["has_frame"] = has_frame
    return result


def _run_baseline(sc: _Scenario, make: Callable[[], object]) -> np.ndarray:
    """Feed a baseline the observed wrist at the frame ticks (a ``None`` tick only holds its output)."""
    f = make()
    obs = sc.trace.observed_m[:, sc.wrist]
    return np.array([f.step(t, z) for t, z in zip(sc.t_frame_s, obs, strict=True)])


def _kalman_scores(sc: _Scenario, run: dict) -> dict:
    out = run["out"]
    scores = _score(sc, out[sc.frame_pos_in_ticks, 0], out[:, 0], sc.wrist)
    points = {}
    for p, name in enumerate(("wrist", "thumb_tip", "index_tip")):
        j = _joint(sc.trace.layout, name)
        points[name] = round(_rmse_mm(out[sc.frame_pos_in_ticks, p], sc.truth(j)(sc.t_frame_s)), 3)
    scores["rmse_mm_per_point"] = points
    return scores


def _search_one_euro(sc: _Scenario) -> tuple[dict, list]:
    from vrimit_tui.smooth.baselines import OneEuroConfig, OneEuroFilter

    truth = sc.truth(sc.wrist)(sc.t_frame_s)
    grid = []
    for mc in ONE_EURO_MIN_CUTOFF_HZ:
        for beta in ONE_EURO_BETA_PER_M:
            cfg = OneEuroConfig(min_cutoff_hz=mc, beta_per_m=beta)
            out = _run_baseline(sc, lambda cfg=cfg: OneEuroFilter(cfg))
            grid.append((_rmse_mm(out, truth), cfg, out))
    _, cfg, out = min(grid, key=lambda g: g[0])
    best = {"min_cutoff_hz": cfg.min_cutoff_hz, "beta_per_m": cfg.beta_per_m, "d_cutoff_hz": cfg.d_cutoff_hz,
            **_score(sc, out, sc.held(out), sc.wrist)}
    return best, grid


def _search_ema(sc: _Scenario) -> dict:
    from vrimit_tui.smooth.baselines import EmaConfig, EmaFilter

    truth = sc.truth(sc.wrist)(sc.t_frame_s)
    grid = []
    for alpha in EMA_ALPHA:
        cfg = EmaConfig(alpha=alpha)
        out = _run_baseline(sc, lambda cfg=cfg: EmaFilter(cfg))
        grid.append((_rmse_mm(out, truth), alpha, out))
    _, alpha, out = min(grid, key=lambda g: g[0])
    return {"alpha": alpha, **_score(sc, out, sc.held(out), sc.wrist)}


def _targets(kalman: dict, one_euro: dict, raw: dict) -> dict:
    return {
        "kalman_rmse_le_half_best_one_euro": kalman["rmse_mm"] <= 0.5 * one_euro["rmse_mm"],
        "kalman_lag_le_best_one_euro_lag": kalman["lag_ms"] <= one_euro["lag_ms"],
        "kalman_cuts_raw_rmse_70pct": kalman["rmse_mm"] <= 0.3 * raw["rmse_mm"],
    }


def _compare(sc: _Scenario, config, frames: list, timed: bool = False) -> dict:
    obs = sc.trace.observed_m[:, sc.wrist]
    raw = _score(sc, obs, sc.held(obs), sc.wrist)
    run = _run_kalman(sc, config, frames, timed=timed)
    kalman = {**_kalman_scores(sc, run), "stats": run["stats"]}
    one_euro, grid = _search_one_euro(sc)
    ema = _search_ema(sc)
    targets = _targets(kalman, one_euro, raw)
    targets["all"] = all(targets.values())
    result = {
        "raw": raw, "kalman": kalman, "one_euro_best": one_euro, "ema_best": ema,
        "kalman_over_one_euro_rmse": round(kalman["rmse_mm"] / one_euro["rmse_mm"], 3),
        "kalman_raw_reduction": round(1.0 - kalman["rmse_mm"] / raw["rmse_mm"], 3),
        "targets": targets,
    }
    return {"result": result, "run": run, "one_euro_grid": grid}


def _percentiles_us(cost_ns: np.ndarray) -> dict:
    return {"p50_us": round(float(np.percentile(cost_ns, 50)) / 1e3, 2),
            "p99_us": round(float(np.percentile(cost_ns, 99)) / 1e3, 2),
            "mean_us": round(float(np.mean(cost_ns)) / 1e3, 2), "n": len(cost_ns)}


def _filterpy_reference_us(n: int = 5000) -> dict:
    """Cost of one plain filterpy 6-state predict + update, for scale (about 18 µs on a 2-core machine of ours)."""
    from filterpy.kalman import KalmanFilter

    kf = KalmanFilter(dim_x=6, dim_z=3)
    kf.H = np.hstack([np.eye(3), np.zeros((3, 3))])
    F = np.eye(6)
    F[0, 3] = F[1, 4] = F[2, 5] = 1.0 / 90.0
    Q = np.eye(6) * 1e-6
    z = np.array([0.01, 0.02, 0.03])
    cost = np.empty(n, dtype=np.int64)
    perf = time.perf_counter_ns
    for i in range(n):
        t0 = perf()
        kf.predict(F=F, Q=Q)
        kf.update(z)
        cost[i] = perf() - t0
    return _percentiles_us(cost)


def run(args: argparse.Namespace) -> dict:
    from vrimit_tui.hand.noise import NoiseConfig
    from vrimit_tui.smooth.kalman import SmootherConfig
    from vrimit_tui.smooth.trace import TraceConfig, make_trace

    started = time.perf_counter()
    noise = NoiseConfig(white_std_m=args.noise_mm * 1e-3, tremor_amp_m=args.tremor_mm * 1e-3, tremor_hz=9.0,
                        outlier_prob=args.outlier_prob, outlier_m=args.outlier_mm * 1e-3)
    trace_cfg = TraceConfig(seconds=args.seconds)
    shipped = SmootherConfig()

    sc = _Scenario(make_trace(trace_cfg, noise, seed=args.seed), args.tick_hz)
    frames = _frames(sc)
    main = _compare(sc, shipped, frames, timed=True)
    run_main = main["run"]
    cost = run_main["cost_ns"]
    has_frame = run_main["has_frame"]
    step_cost = {
        "predict_only_tick": _percentiles_us(cost[~has_frame]),
        "update_tick": _percentiles_us(cost[has_frame]),
        "filterpy_one_filter_predict_update": _filterpy_reference_us(),
    }

    # Honesty checks on the shipped setting: the neighbourhood of accel_noise on this trace, and the
    # One-Euro setting that comes closest at the Kalman filter's lag or less.
    sweep = []
    for scale in ACCEL_NOISE_SCALES:
        cfg = replace(shipped, accel_noise=shipped.accel_noise * scale)
        run_s = _run_kalman(sc, cfg, frames)
        out = run_s["out"][:, 0]
        sweep.append({"accel_noise": cfg.accel_noise,
                      **_score(sc, out[sc.frame_pos_in_ticks], out, sc.wrist)})
    kalman_lag = main["result"]["kalman"]["lag_ms"]
    truth = sc.truth(sc.wrist)
    one_euro_lags = [
        {"min_cutoff_hz": cfg.min_cutoff_hz, "beta_per_m": cfg.beta_per_m, "rmse_mm": round(rmse, 3),
         "lag_ms": _lag_ms(out, sc.t_frame_s, truth)}
        for rmse, cfg, out in main["one_euro_grid"]
    ]
    at_kalman_lag = [g for g in one_euro_lags if g["lag_ms"] <= kalman_lag]

    others = {}
    for seed in range(args.seed + 1, args.seed + 1 + args.other_seeds):
        sc_o = _Scenario(make_trace(trace_cfg, noise, seed=seed), args.tick_hz)
        res = _compare(sc_o, shipped, _frames(sc_o))["result"]
        others[str(seed)] = {
            "raw_rmse_mm": res["raw"]["rmse_mm"],
            "kalman_rmse_mm": res["kalman"]["rmse_mm"], "kalman_lag_ms": res["kalman"]["lag_ms"],
            "one_euro_best_rmse_mm": res["one_euro_best"]["rmse_mm"],
            "one_euro_best_lag_ms": res["one_euro_best"]["lag_ms"],
            "ema_best_rmse_mm": res["ema_best"]["rmse_mm"],
            "kalman_over_one_euro_rmse": res["kalman_over_one_euro_rmse"],
            "kalman_raw_reduction": res["kalman_raw_reduction"],
            "targets": res["targets"],
        }

    return {
        "bench": NAME,
        "trace": {"seconds": args.seconds, "seed": args.seed, "sample_hz": trace_cfg.rate_hz, "tick_hz": args.tick_hz,
                  "frames": len(frames), "reaches_m": [trace_cfg.reach_min_m, trace_cfg.reach_max_m],
                  "peak_speed_mps": round(float(np.max(np.linalg.norm(sc.trace.path.vel_mps(sc.t_tick_s), axis=1))), 3),
                  "noise": {"white_std_mm": args.noise_mm, "tremor_amp_mm": args.tremor_mm, "tremor_hz": 9.0,
                            "outlier_prob": args.outlier_prob, "outlier_mm": args.outlier_mm}},
        "notes": [
            "rmse_mm: 3-D Euclidean RMSE of the wrist at the ticks that fuse a frame, against the truth at that tick",
            "lag_ms: the shift of the truth that minimises that RMSE (positive: output behind the hand)",
            "outlier_mm: length of a whole-hand jump in a random direction (NoiseModel.outlier_m)",
            "step_cost: HandSmoother.step wall time per tick on this machine, all three points",
        ],
        "shipped_config": asdict(shipped),
        **main["result"],
        "one_euro_lowest_lag": min(one_euro_lags, key=lambda g: (g["lag_ms"], g["rmse_mm"])),
        "one_euro_best_at_kalman_lag_or_less": (
            min(at_kalman_lag, key=lambda g: g["rmse_mm"]) if at_kalman_lag else None),
        "accel_noise_sweep": sweep,
        "other_seeds": others,
        "all_targets_all_seeds": main["result"]["targets"]["all"] and all(o["targets"]["all"] for o in others.values()),
        "step_cost": step_cost,
        "grid": {"one_euro_min_cutoff_hz": list(ONE_EURO_MIN_CUTOFF_HZ),
                 "one_euro_beta_per_m": list(ONE_EURO_BETA_PER_M), "ema_alpha": list(EMA_ALPHA)},
        "bench_wall_s": round(time.perf_counter() - started, 1),
    }
