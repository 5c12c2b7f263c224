"""The smoothing stage: ``HandFrame`` in, ``HandState`` out (Kalman filter with outlier gating).

Baselines (One-Euro, EMA) and the synthetic trace they are benchmarked on live beside it.
"""

from vrimit_tui.smooth.kalman import HandSmoother, SmootherConfig, SmootherStats

__all__ = ["HandSmoother", "SmootherConfig", "SmootherStats"]
