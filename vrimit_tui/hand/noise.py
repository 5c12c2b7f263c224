"""Tracking-error model of a hand tracker: white noise, physiological tremor and outliers.

Used by the synthetic hand (``vrimit send``) and by ``vrimit bench filter`` so that both see
the same kind of error. Timing faults (dropouts, latency) belong to the sender, not here.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from vrimit_tui.errors import ConfigError


@dataclass(frozen=True, slots=True)
class NoiseConfig:
    """Per-sample position error added to every joint."""

    white_std_m: float = 0.0
    """Std of independent Gaussian noise per axis per sample [m]."""
    tremor_amp_m: float = 0.0
    """Amplitude of a sinusoidal tremor shared by the whole hand [m] (per axis)."""
    tremor_hz: float = 9.0
    """Tremor frequency [Hz]; physiological tremor sits at 8–12 Hz."""
    outlier_prob: float = 0.0
    """Probability that a sample is an outlier (the whole hand jumps) [0, 1]."""
    outlier_m: float = 0.05
    """Magnitude of an outlier jump [m]."""

    def __post_init__(self) -> None:
        for name in ("white_std_m", "tremor_amp_m", "tremor_hz", "outlier_m"):
            value = getattr(self, name)
            if not np.isfinite(value) or value < 0:
                raise ConfigError(f"noise {name} must be a finite number >= 0, got {value}")
        if not 0.0 <= self.outlier_prob <= 1.0:
            raise ConfigError(f"noise outlier_prob must be in [0, 1], got {self.outlier_prob}")

    @property
    def is_zero(self) -> bool:
        return self.white_std_m == 0 and self.tremor_amp_m == 0 and self.outlier_prob == 0


class NoiseModel:
    """Applies a ``NoiseConfig`` to joint positions; seeded, so a trace is reproducible."""

    def __init__(self, config: NoiseConfig, seed: int | None = 0) -> None:
        self.config = config
        self._rng = np.random.default_rng(seed)
        self._tremor_phase = self._rng.uniform(0.0, 2.0 * np.pi, size=3)
        self._tremor_dir = self._rng.uniform(0.5, 1.0, size=3)

    def apply(self, t_s: float, joints_m: np.ndarray) -> np.ndarray:
        """Return ``joints_m`` (N, 3) plus the error of one sample taken at time ``t_s``."""
        c = self.config
        out = np.array(joints_m, dtype=np.float64, copy=True)
        if c.tremor_amp_m > 0:
            out += c.tremor_amp_m * self._tremor_dir * np.sin(2.0 * np.pi * c.tremor_hz * t_s + self._tremor_phase)
        if c.white_std_m > 0:
            out += self._rng.normal(0.0, c.white_std_m, size=out.shape)
        if c.outlier_prob > 0 and self._rng.random() < c.outlier_prob:
            direction = self._rng.normal(size=3)
            out += c.outlier_m * direction / np.linalg.norm(direction)
        return out
