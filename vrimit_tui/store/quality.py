"""Quality figures of a demo, computed once at save time from the full-rate joint trajectory.

All figures are in joint space: the store holds q, not the TCP. The trajectory is resampled
onto a uniform grid first, so tick jitter and the 1 kHz quantisation of finite differences do
not dominate the jerk. Episodes without a trajectory (synthetic, augmented) use their pairs.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass

import numpy as np

from vrimit_tui.errors import ConfigError
from vrimit_tui.store.episode import Episode, EpisodeInfo, Quality

JERK_WORDS: tuple[tuple[float, str], ...] = ((0.7, "smooth"), (1.5, "typical"), (3.0, "jerky"))
"""A demo's RMS jerk against its store's median (same task, kept): up to each ratio, this word; above, "very jerky".
Joint-space jerk in rad/s³ is in the thousands for any hand (tremor differentiated three times), which no
one can judge; against the demos beside it, one jerkier than the rest shows."""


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


def median_jerk(infos: Iterable[EpisodeInfo], task: str) -> float | None:
    """The median RMS jerk of the kept demos of ``task`` that have one (None: none has)."""
    values = sorted(i.quality.jerk_rms_rad_s3 for i in infos
                    if i.task == task and i.status == "kept" and i.quality.jerk_rms_rad_s3 is not None)
    return float(np.median(values)) if values else None


def jerk_ratio(jerk: float | None, median: float | None) -> float | None:
    """``jerk`` as a multiple of ``median`` (None when either is missing or the median is zero)."""
    if jerk is None or median is None or median <= 0:
        return None
    return jerk / median


def jerk_word(ratio: float) -> str:
    """``smooth``, ``typical``, ``jerky`` or ``very jerky`` (see ``JERK_WORDS``)."""
    return next((word for limit, word in JERK_WORDS if ratio <= limit), "very jerky")


def jerk_text(jerk: float | None, median: float | None) -> str:
    """``1.3× median, typical`` (or ``–`` without a figure): how a person reads a demo's jerk."""
    ratio = jerk_ratio(jerk, median)
    return "–" if ratio is None else f"{ratio:.1f}× median, {jerk_word(ratio)}"
