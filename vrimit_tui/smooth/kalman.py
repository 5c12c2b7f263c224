"""Kalman smoothing of the tracked hand points: constant-velocity filters with innovation gating.

Model, per tracked point (wrist, thumb tip, index tip), state ``[p_xyz, v_xyz]`` [m, m/s]:
``p' = v``, ``v' = w`` with ``w`` white acceleration noise of power spectral density
``accel_noise`` [m²/s³] (= [(m/s²)²/Hz]) per axis, discretised exactly for any step ``dt``::

    F = [[I, dt·I], [0, I]]      Q = q·[[dt³/3·I, dt²/2·I], [dt²/2·I, dt·I]]

That discretisation composes (predicting over dt₁ then dt₂ equals predicting over dt₁+dt₂), so the
filters are only advanced when a measurement arrives; a tick without one extrapolates the
output ``p + v·h`` from the last fused state, which is exactly what per-tick prediction would
output (for up to ``max_extrapolation_s``, then it holds), at a fraction of its cost.

Time alignment: a frame is fused at the tick it is handed to ``step`` (``t_ns`` of that tick, on a
monotonic clock: the engine passes ``CLOCK_MONOTONIC``, so a step of the wall clock never makes a
prediction step negative or huge), not at its receive or sender time stamp. The sample's age at
that tick (up to one control period, plus the sender's own latency) is not compensated: sender
clocks are not ours. ``vrimit bench filter`` measures the lag this leaves. ``HandState.t_last_sample_ns``
is the frame's ``t_recv_ns`` as the caller gave it (the engine brings it onto the monotonic base).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from vrimit_tui.errors import ConfigError
from vrimit_tui.hand.layout import INDEX_TIP, JOINT_COUNT, THUMB_TIP, WRIST
from vrimit_tui.types import HandFrame, HandState

if TYPE_CHECKING:
    from filterpy.kalman import KalmanFilter

POINT_NAMES: tuple[str, ...] = ("wrist", "thumb_tip", "index_tip")
"""The points the smoother tracks, in the order of its internal arrays."""

_POINT_INDEX: dict[str, tuple[int, int, int]] = {
    layout: (WRIST[layout], THUMB_TIP[layout], INDEX_TIP[layout]) for layout in JOINT_COUNT
}

_DT_QUANTUM_NS = 10_000
"""Prediction steps are rounded to 10 µs so that F and Q come from a small cache; the filter's
clock keeps the rounded time, so the error is a ≤ 5 µs shift of one measurement, not a drift."""

_MODEL_CACHE_MAX = 256


def _inv_3x3(S: np.ndarray) -> np.ndarray:
    """Inverse of the 3×3 innovation covariance by cofactors: half the cost of ``np.linalg.inv``
    at this size. S = H P Hᵀ + R is positive definite because R is."""
    (a, b, c), (d, e, f), (g, h, i) = S.tolist()
    A, B, C = e * i - f * h, f * g - d * i, d * h - e * g
    r = 1.0 / (a * A + b * B + c * C)
    return np.array([
        [A * r, (c * h - b * i) * r, (b * f - c * e) * r],
        [B * r, (a * i - c * g) * r, (c * d - a * f) * r],
        [C * r, (b * g - a * h) * r, (a * e - b * d) * r],
    ])


@dataclass(frozen=True, slots=True)
class SmootherConfig:
    """Tuning of ``HandSmoother``; the defaults are tuned by ``vrimit bench filter`` (see its JSON)."""

    accel_noise: float = 0.15
    """White-acceleration power spectral density q of the constant-velocity model [m²/s³] per axis.
    Higher follows fast reaches with less lag; lower smooths more, but below ~0.05 the lag in
    reaches grows past the gate and the filter keeps re-initialising (see the bench's sweep)."""
    meas_std_m: float = 0.003
    """Std of the tracker's position noise per axis [m] (R = meas_std_m² · I)."""
    gate_chi2: float = 16.0
    """Innovation gate on the squared Mahalanobis distance (3 DoF; 16.3 is the 99.9 % quantile).
    ``inf`` disables gating."""
    max_gated_in_a_row: int = 3
    """At most this many consecutive samples of a point are rejected as outliers; the next one
    out of the gate is a real jump and re-initialises that point's filter on it."""
    lost_timeout_s: float = 0.2
    """A point with no fused sample for this long is lost; the hand is tracked while its wrist is,
    its fingers while both tips are. A lost point re-initialises (zero velocity) on its next sample."""
    init_vel_std_mps: float = 0.5
    """Std of the velocity a (re-)initialised filter starts from (at zero) [m/s]."""
    max_extrapolation_s: float = 0.05
    """Between samples the output is extrapolated along the velocity for at most this long, then
    held: a stalled stream must not make the target drift away [s]."""

    def __post_init__(self) -> None:
        positive = ("accel_noise", "meas_std_m", "lost_timeout_s", "init_vel_std_mps")
        for name in positive:
            value = getattr(self, name)
            if not isinstance(value, int | float) or not math.isfinite(value) or value <= 0:
                raise ConfigError(f"smoother {name} must be a finite number > 0, got {value!r}")
        if not isinstance(self.gate_chi2, int | float) or math.isnan(self.gate_chi2) or self.gate_chi2 <= 0:
            raise ConfigError(f"smoother gate_chi2 must be > 0 (inf disables gating), got {self.gate_chi2!r}")
        if isinstance(self.max_gated_in_a_row, bool) or not isinstance(self.max_gated_in_a_row, int) \
                or self.max_gated_in_a_row < 0:
            raise ConfigError(f"smoother max_gated_in_a_row must be an integer >= 0, got {self.max_gated_in_a_row!r}")
        value = self.max_extrapolation_s
        if not isinstance(value, int | float) or not math.isfinite(value) or value < 0:
            raise ConfigError(f"smoother max_extrapolation_s must be a finite number >= 0, got {value!r}")


@dataclass(slots=True)
class SmootherStats:
    """Counters since the last ``reset()``, per point sample (for telemetry and tests)."""

    fused: int = 0
    """Samples accepted by the gate and fused."""
    gated: int = 0
    """Samples rejected as outliers."""
    reinit_jump: int = 0
    """Re-initialisations after ``max_gated_in_a_row`` rejections (a real jump)."""
    reinit_lost: int = 0
    """Re-initialisations of a point that had been lost (or never seen)."""


class _Point:
    """One tracked point: its filterpy filter and the bookkeeping around it."""

    __slots__ = ("kf", "n_gated", "t_filter_ns", "t_fused_ns")

    def __init__(self, kf: KalmanFilter) -> None:
        self.kf = kf
        self.t_filter_ns = 0  # the time kf.x and kf.P refer to
        self.t_fused_ns: int | None = None  # tick of the last fused sample; None before the first
        self.n_gated = 0  # consecutive samples rejected by the gate


class HandSmoother:
    """Smooths wrist, thumb tip and index tip at the control rate; call ``step`` every tick."""

    def __init__(self, config: SmootherConfig | None = None) -> None:
        # filterpy pulls in scipy.stats (~0.6 s): import it only when a smoother is built.
        from filterpy.kalman import KalmanFilter

        self.config = config or SmootherConfig()
        c = self.config
        self._lost_ns = round(c.lost_timeout_s * 1e9)
        self._max_ext_ns = round(c.max_extrapolation_s * 1e9)
        self._gate = float(c.gate_chi2)
        r2 = c.meas_std_m**2
        self._P0 = np.diag([r2] * 3 + [c.init_vel_std_mps**2] * 3)
        self._F_base = np.eye(6)
        self._Q_pp = np.kron(np.array([[1.0, 0.0], [0.0, 0.0]]), np.eye(3))
        self._Q_pv = np.kron(np.array([[0.0, 1.0], [1.0, 0.0]]), np.eye(3))
        self._Q_vv = np.kron(np.array([[0.0, 0.0], [0.0, 1.0]]), np.eye(3))
        self._models: dict[int, tuple[np.ndarray, np.ndarray]] = {}
        self._points: list[_Point] = []
        for _ in POINT_NAMES:
            kf = KalmanFilter(dim_x=6, dim_z=3)
            kf.H = np.hstack([np.eye(3), np.zeros((3, 3))])
            kf.R = np.eye(3) * r2
            kf.inv = _inv_3x3
            self._points.append(_Point(kf))
        self.stats = SmootherStats()
        self.reset()

    def reset(self) -> None:
        """Forget the hand: the next sample of each point initialises it afresh."""
        for p in self._points:
            p.kf.x = np.zeros((6, 1))
            p.kf.P = self._P0.copy()
            p.t_filter_ns = 0
            p.t_fused_ns = None
            p.n_gated = 0
        # Row i mirrors point i's kf.x, so a tick's output is one vectorised extrapolation.
        self._x = np.zeros((len(self._points), 6))
        self._quat: np.ndarray | None = None
        self._t_last_sample_ns = 0
        self._last_frame: HandFrame | None = None
        self.stats = SmootherStats()

    def _model(self, dt_ns: int) -> tuple[np.ndarray, np.ndarray]:
        model = self._models.get(dt_ns)
        if model is None:
            if len(self._models) >= _MODEL_CACHE_MAX:
                self._models.clear()
            dt = dt_ns * 1e-9
            F = self._F_base.copy()
            F[0, 3] = F[1, 4] = F[2, 5] = dt
            q = self.config.accel_noise
            Q = q * (dt**3 / 3.0) * self._Q_pp + q * (dt**2 / 2.0) * self._Q_pv + q * dt * self._Q_vv
            model = self._models[dt_ns] = (F, Q)
        return model

    def _init_point(self, i: int, z_m: np.ndarray, t_ns: int) -> None:
        p = self._points[i]
        x = np.zeros((6, 1))
        x[:3, 0] = z_m
        p.kf.x = x
        p.kf.P = self._P0.copy()
        p.t_filter_ns = t_ns
        p.t_fused_ns = t_ns
        p.n_gated = 0
        self._x[i] = x[:, 0]

    def _fuse(self, i: int, z_m: np.ndarray, t_ns: int) -> bool:
        """Predict point ``i`` to ``t_ns`` and update it with ``z_m``; False if the gate rejected it."""
        p = self._points[i]
        if p.t_fused_ns is None or t_ns - p.t_fused_ns > self._lost_ns:
            self._init_point(i, z_m, t_ns)
            self.stats.reinit_lost += 1
            return True
        kf = p.kf
        dt_ns = round((t_ns - p.t_filter_ns) / _DT_QUANTUM_NS) * _DT_QUANTUM_NS
        if dt_ns > 0:
            F, Q = self._model(dt_ns)
            kf.predict(F=F, Q=Q)
            p.t_filter_ns += dt_ns
        x_prior, P_prior = kf.x, kf.P
        # Passing H (and z as a column) skips filterpy's per-call reshaping of z.
        kf.update(z_m.reshape(3, 1), H=kf.H)
        if kf.mahalanobis**2 > self._gate:
            # filterpy rebinds x and P on update (never writes into them), so the prior is intact.
            kf.x, kf.P = x_prior, P_prior
            self._x[i] = x_prior[:, 0]
            p.n_gated += 1
            if p.n_gated <= self.config.max_gated_in_a_row:
                self.stats.gated += 1
                return False
            self._init_point(i, z_m, t_ns)
            self.stats.reinit_jump += 1
            return True
        p.n_gated = 0
        p.t_fused_ns = t_ns
        self._x[i] = kf.x[:, 0]
        self.stats.fused += 1
        return True

    def step(self, t_ns: int, frame: HandFrame | None) -> HandState:
        """Advance to tick ``t_ns`` [ns, the caller's monotonic clock], fusing ``frame`` if it is new.

        Passing the same frame object again is treated as no frame. A clock that steps back
        never predicts backwards: the state is held until time passes it again.
        """
        new_sample = False
        if frame is not None and frame is not self._last_frame:
            self._last_frame = frame
            idx = _POINT_INDEX[frame.layout]
            valid = frame.valid
            joints = frame.joints_m
            for i in range(3):
                j = idx[i]
                if valid[j] and self._fuse(i, joints[j], t_ns):
                    new_sample = True
                    if i == 0:
                        self._quat = frame.wrist_quat_xyzw
            if new_sample:
                self._t_last_sample_ns = frame.t_recv_ns

        pts = self._points
        # The wrist alone drives the arm (HTS sends wrist-only samples when finger tracking fails);
        # the fingertips only drive the gripper, which holds while they are lost.
        fresh = [p.t_fused_ns is not None and t_ns - p.t_fused_ns <= self._lost_ns for p in pts]
        t0, t1, t2 = pts[0].t_filter_ns, pts[1].t_filter_ns, pts[2].t_filter_ns
        x = self._x
        if t0 == t1 == t2:
            h = min(max(t_ns - t0, 0), self._max_ext_ns) * 1e-9
            pos = x[:, :3] + h * x[:, 3:]
        else:
            ext = self._max_ext_ns
            h_col = np.array([[min(max(t_ns - t0, 0), ext)], [min(max(t_ns - t1, 0), ext)],
                              [min(max(t_ns - t2, 0), ext)]]) * 1e-9
            pos = x[:, :3] + h_col * x[:, 3:]
        return HandState(
            tracked=fresh[0],
            fingers_tracked=fresh[1] and fresh[2],
            wrist_m=pos[0],
            thumb_tip_m=pos[1],
            index_tip_m=pos[2],
            wrist_vel_mps=x[0, 3:].copy(),
            wrist_quat_xyzw=self._quat,
            t_last_sample_ns=self._t_last_sample_ns,
            new_sample=new_sample,
        )
