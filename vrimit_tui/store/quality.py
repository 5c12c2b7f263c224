"""Quality figures of a demo, computed once at save time from the full-rate joint trajectory.

All figures are in joint space: the store holds q, not the TCP. The trajectory is resampled
onto a uniform grid first, so tick jitter and the 1 kHz quantisation of finite differences do
not dominate the jerk. Episodes without a trajectory (synthetic, augmented) use their pairs.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from vrimit_tui.errors import ConfigError
from vrimit_tui.store.episode import Episode, Quality


@dataclass(frozen=True, slots=True)
class QualityConfig:
    """How the figures are computed."""

    resample_hz: float = 100.0
    """Rate of the uniform grid the derivatives are taken on [Hz] (never above the data's own)."""
    idle_speed_rad_s: float = 0.05
    """Joint speed ‖dq/dt‖ below which the arm counts as idle [rad/s] (≈ 3°/s)."""

    def __post_init__(self) -> None:
        if not (math.isfinite(self.resample_hz) and 1.0 <= self.resample_hz <= 10_000.0):
            raise ConfigError(f"quality resample_hz must be in [1, 10000], got {self.resample_hz}")
        if not (math.isfinite(self.idle_speed_rad_s) and self.idle_speed_rad_s >= 0):
            raise ConfigError(f"quality idle_speed_rad_s must be >= 0, got {self.idle_speed_rad_s}")


def _uniform(t_s: np.ndarray, q: np.ndarray, rate_hz: float) -> tuple[np.ndarray, float]:
    """``q`` linearly interpolated onto a grid of ``rate_hz`` covering ``t_s``; (grid q, dt)."""
    span = float(t_s[-1] - t_s[0])
    native_hz = (len(t_s) - 1) / span if span > 0 else rate_hz
    hz = min(rate_hz, native_hz)
    n = math.floor(span * hz) + 1
    if n < 2:
        return q[:1], 0.0
    grid = t_s[0] + np.arange(n) / hz
    out = np.empty((n, q.shape[1]))
    for j in range(q.shape[1]):
        out[:, j] = np.interp(grid, t_s, q[:, j])
    return out, 1.0 / hz


def compute_quality(ep: Episode, config: QualityConfig | None = None) -> Quality:
    """The quality figures of a normalized episode (see ``Quality`` for each definition)."""
    cfg = config or QualityConfig()
    j = ep.n_joints
    if ep.n_ticks >= 2:
        t_s = (ep.traj_t_ns - ep.traj_t_ns[0]).astype(np.float64) * 1e-9
        q = np.asarray(ep.traj_q_rad, dtype=np.float64)
        dt_ticks = np.diff(t_s)
        lost_s = float(np.sum(dt_ticks[ep.traj_lost[:-1]]))
    else:
        # No full-rate trajectory: the commanded joint targets at the demo rate stand in for q.
        t_s = np.asarray(ep.t_s, dtype=np.float64)
        q = np.asarray(ep.action[:, :j], dtype=np.float64)
        lost_s = float(np.count_nonzero(ep.lost)) / ep.demo_rate_hz
    lost_pairs = int(np.count_nonzero(ep.lost))
    if len(t_s) < 2 or t_s[-1] <= t_s[0]:
        return Quality(path_length_rad=0.0, jerk_rms_rad_s3=None, idle_fraction=1.0, lost_s=lost_s,
                       lost_pairs=lost_pairs)

    path = float(np.sum(np.linalg.norm(np.diff(q, axis=0), axis=1)))
    qu, dt = _uniform(t_s, q, cfg.resample_hz)
    if dt == 0.0:
        return Quality(path_length_rad=path, jerk_rms_rad_s3=None, idle_fraction=1.0, lost_s=lost_s,
                       lost_pairs=lost_pairs)
    speed = np.linalg.norm(np.diff(qu, axis=0), axis=1) / dt
    idle = float(np.mean(speed < cfg.idle_speed_rad_s))
    jerk = None
    if qu.shape[0] >= 4:
        d3 = np.diff(qu, n=3, axis=0) / dt**3
        jerk = float(np.sqrt(np.mean(np.sum(d3 * d3, axis=1))))
    return Quality(path_length_rad=path, jerk_rms_rad_s3=jerk, idle_fraction=idle, lost_s=lost_s,
                   lost_pairs=lost_pairs)
