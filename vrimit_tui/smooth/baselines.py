"""Baseline smoothers the Kalman filter is benchmarked against: One-Euro and an exponential average.

Both take and return 3-D points with the same call shape, ``step(t_s, pos_m | None) -> pos_m``:
``None`` (no new sample this tick) returns the last output unchanged, so they can be ticked at
the control rate like ``HandSmoother``. Before the first sample they return None.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from vrimit_tui.errors import ConfigError


def _positive(what: str, value: float) -> None:
    if not isinstance(value, int | float) or not math.isfinite(value) or value <= 0:
        raise ConfigError(f"{what} must be a finite number > 0, got {value!r}")


@dataclass(frozen=True, slots=True)
class OneEuroConfig:
    """Parameters of the One-Euro filter (Casiez, Roussel, Vogel, CHI 2012)."""

    min_cutoff_hz: float = 1.0
    """Cutoff frequency at rest [Hz]: lower removes more jitter when the hand is still."""
    beta_per_m: float = 0.0
    """Speed coefficient: cutoff = min_cutoff_hz + beta_per_m · |v| with |v| in m/s, so [Hz/(m/s)] = [1/m].
    Higher cuts lag during fast motion."""
    d_cutoff_hz: float = 1.0
    """Cutoff of the low-pass on the speed estimate [Hz]."""

    def __post_init__(self) -> None:
        _positive("one-euro min_cutoff_hz", self.min_cutoff_hz)
        _positive("one-euro d_cutoff_hz", self.d_cutoff_hz)
        if not isinstance(self.beta_per_m, int | float) or not math.isfinite(self.beta_per_m) or self.beta_per_m < 0:
            raise ConfigError(f"one-euro beta_per_m must be a finite number >= 0, got {self.beta_per_m!r}")


def _alpha(cutoff_hz: float, dt_s: float) -> float:
    """Smoothing factor of a first-order low-pass with cutoff ``cutoff_hz`` sampled every ``dt_s``."""
    tau_s = 1.0 / (2.0 * math.pi * cutoff_hz)
    return 1.0 / (1.0 + tau_s / dt_s)


class OneEuroFilter:
    """One-Euro filter on a 3-D point; the adaptive cutoff follows the speed's magnitude (not
    per axis), so the filter does not depend on how the frame is rotated."""

    def __init__(self, config: OneEuroConfig | None = None) -> None:
        self.config = config or OneEuroConfig()
        self.reset()

    def reset(self) -> None:
        """Forget the signal; the next sample is passed through."""
        self._x: np.ndarray | None = None
        self._dx = np.zeros(3)
        self._t_s = 0.0

    def step(self, t_s: float, pos_m: np.ndarray | None) -> np.ndarray | None:
        """Filter the sample ``pos_m`` taken at ``t_s`` [s]; None holds the last output."""
        if pos_m is None:
            return None if self._x is None else self._x.copy()
        z = np.asarray(pos_m, dtype=np.float64)
        if self._x is None:
            self._x = z.copy()
            self._t_s = t_s
            return self._x.copy()
        dt_s = t_s - self._t_s
        if dt_s <= 0:
            # A sample at or before the last one carries no rate information: hold.
            return self._x.copy()
        c = self.config
        self._t_s = t_s
        a_d = _alpha(c.d_cutoff_hz, dt_s)
        self._dx = self._dx + a_d * ((z - self._x) / dt_s - self._dx)
        cutoff_hz = c.min_cutoff_hz + c.beta_per_m * math.sqrt(float(self._dx @ self._dx))
        a = _alpha(cutoff_hz, dt_s)
        self._x = self._x + a * (z - self._x)
        return self._x.copy()


@dataclass(frozen=True, slots=True)
class EmaConfig:
    """Exponential moving average with a fixed per-sample weight."""

    alpha: float = 0.5
    """Weight of the new sample in (0, 1]; 1 passes the input through. Per sample, so its time
    constant depends on the sample rate (at 90 Hz, tau ≈ (1/alpha − 1) · 11 ms)."""

    def __post_init__(self) -> None:
        if not isinstance(self.alpha, int | float) or not 0.0 < self.alpha <= 1.0:
            raise ConfigError(f"EMA alpha must be in (0, 1], got {self.alpha!r}")


class EmaFilter:
    """Exponential moving average of a 3-D point: ``s ← s + alpha · (z − s)`` per sample."""

    def __init__(self, config: EmaConfig | None = None) -> None:
        self.config = config or EmaConfig()
        self.reset()

    def reset(self) -> None:
        """Forget the signal; the next sample is passed through."""
        self._s: np.ndarray | None = None

    def step(self, t_s: float, pos_m: np.ndarray | None) -> np.ndarray | None:
        """Average in the sample ``pos_m`` (``t_s`` [s] is unused: the weight is per sample)."""
        if pos_m is None:
            return None if self._s is None else self._s.copy()
        z = np.asarray(pos_m, dtype=np.float64)
        self._s = z.copy() if self._s is None else self._s + self.config.alpha * (z - self._s)
        return self._s.copy()
