"""A ground-truth, human-like hand trajectory and a noisy tracker's view of it, for benchmarks and tests.

The wrist follows straight minimum-jerk reaches (Flash & Hogan 1985) of 3–30 cm, peaking at up to
1 m/s, between random targets in a box in front of the headset, with pauses between them; the rest of the hand is a
rigid open hand carried along. The observed trace is that path sampled at 90 Hz with the
tracking error of ``vrimit_tui.hand.noise.NoiseModel``. Everything is deterministic in the seed.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from vrimit_tui.errors import ConfigError
from vrimit_tui.hand.layout import JOINT_COUNT, MEDIAPIPE21_TO_OPENXR26, OPENXR26_JOINTS, Layout
from vrimit_tui.hand.noise import NoiseConfig, NoiseModel

TREMOR_AMP_M = 0.0005
"""Default tremor amplitude [m] per axis (times the model's 0.5–1 direction factor). Physiological
tremor (8–12 Hz) of an arm held up without support, the teleoperation posture, moves the hand by a
fraction of a millimetre (order 0.1–1 mm); we take 0.5 mm."""

DEFAULT_NOISE = NoiseConfig(
    white_std_m=0.003, tremor_amp_m=TREMOR_AMP_M, tremor_hz=9.0, outlier_prob=0.02, outlier_m=0.04,
)
"""A consumer hand tracker: 3 mm white noise, 9 Hz tremor, 2 % whole-hand outliers of 4 cm (the
middle of the 3–5 cm seen in practice; ``NoiseModel`` has one outlier magnitude)."""


@dataclass(frozen=True, slots=True)
class TraceConfig:
    """Shape and sampling of the synthetic hand trajectory."""

    seconds: float = 60.0
    """Length of the trace [s]."""
    rate_hz: float = 90.0
    """Tracker sample rate [Hz] (Quest hand tracking runs at 60–90 Hz)."""
    reach_min_m: float = 0.03
    reach_max_m: float = 0.30
    """Range of reach distances, drawn uniformly [m]."""
    peak_speed_min_mps: float = 0.6
    peak_speed_max_mps: float = 1.0
    """Range of the peak speed of a reach of ``reach_max_m``, drawn uniformly [m/s]. Shorter reaches
    peak lower, by sqrt(distance / reach_max_m): people scale speed with distance, so a reach's
    duration grows only slowly with its length (so peak accelerations stay at 2–6 m/s²)."""
    min_reach_s: float = 0.25
    """No reach is quicker than this [s]."""
    pause_min_s: float = 0.1
    pause_max_s: float = 0.8
    """Range of the pause after each reach, drawn uniformly [s]."""
    center_m: tuple[float, float, float] = (0.0, -0.30, -0.40)
    """Centre of the workspace box in the headset frame (+Y up, −Z forward) [m]."""
    half_extent_m: tuple[float, float, float] = (0.25, 0.15, 0.15)
    """Half sizes of the workspace box along x, y, z [m]."""

    def __post_init__(self) -> None:
        for name in ("seconds", "rate_hz", "reach_min_m", "peak_speed_min_mps", "min_reach_s"):
            value = getattr(self, name)
            if not math.isfinite(value) or value <= 0:
                raise ConfigError(f"trace {name} must be a finite number > 0, got {value!r}")
        pairs = (("reach_min_m", "reach_max_m"), ("peak_speed_min_mps", "peak_speed_max_mps"),
                 ("pause_min_s", "pause_max_s"))
        for lo, hi in pairs:
            if not math.isfinite(getattr(self, hi)) or getattr(self, hi) < getattr(self, lo):
                raise ConfigError(f"trace {hi} must be finite and >= {lo}")
        if self.pause_min_s < 0:
            raise ConfigError(f"trace pause_min_s must be >= 0, got {self.pause_min_s}")
        if len(self.center_m) != 3 or len(self.half_extent_m) != 3 or min(self.half_extent_m) <= 0:
            raise ConfigError("trace center_m and half_extent_m must be 3 numbers, the extents > 0")


def _min_jerk(tau: np.ndarray) -> np.ndarray:
    return tau**3 * (10.0 + tau * (-15.0 + 6.0 * tau))


def _min_jerk_rate(tau: np.ndarray) -> np.ndarray:
    return 30.0 * tau**2 * (1.0 - tau) ** 2


class MinJerkPath:
    """A piecewise path of minimum-jerk segments (a pause is a segment that does not move)."""

    def __init__(self, t_start_s: np.ndarray, duration_s: np.ndarray, start_m: np.ndarray, end_m: np.ndarray) -> None:
        self.t_start_s = np.asarray(t_start_s, dtype=np.float64)
        self.duration_s = np.asarray(duration_s, dtype=np.float64)
        self.start_m = np.asarray(start_m, dtype=np.float64)
        self.end_m = np.asarray(end_m, dtype=np.float64)
        if self.t_start_s.ndim != 1 or len(self.t_start_s) == 0 or np.any(self.duration_s <= 0):
            raise ConfigError("a min-jerk path needs at least one segment, each of positive duration")

    @property
    def end_s(self) -> float:
        return float(self.t_start_s[-1] + self.duration_s[-1])

    def _locate(self, t_s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        t = np.asarray(t_s, dtype=np.float64)
        seg = np.clip(np.searchsorted(self.t_start_s, t, side="right") - 1, 0, len(self.t_start_s) - 1)
        tau = np.clip((t - self.t_start_s[seg]) / self.duration_s[seg], 0.0, 1.0)
        return seg, tau

    def pos_m(self, t_s: np.ndarray | float) -> np.ndarray:
        """Position at the times ``t_s`` [s], shape ``(*t.shape, 3)``; held before the start and after the end."""
        seg, tau = self._locate(t_s)
        s = _min_jerk(tau)[..., None]
        return self.start_m[seg] + s * (self.end_m[seg] - self.start_m[seg])

    def vel_mps(self, t_s: np.ndarray | float) -> np.ndarray:
        """Velocity at the times ``t_s`` [m/s], shape ``(*t.shape, 3)``."""
        t = np.asarray(t_s, dtype=np.float64)
        seg, tau = self._locate(t)
        inside = (t >= self.t_start_s[seg]) & (t <= self.t_start_s[seg] + self.duration_s[seg])
        rate = np.where(inside, _min_jerk_rate(tau) / self.duration_s[seg], 0.0)[..., None]
        return rate * (self.end_m[seg] - self.start_m[seg])


def make_path(config: TraceConfig, rng: np.random.Generator) -> MinJerkPath:
    """Draw reaches and pauses until the path covers ``config.seconds``."""
    c = config
    center = np.asarray(c.center_m, dtype=np.float64)
    half = np.asarray(c.half_extent_m, dtype=np.float64)
    here = center.copy()
    t = 0.0
    starts, durations, p0, p1 = [], [], [], []

    def add(duration_s: float, a: np.ndarray, b: np.ndarray) -> None:
        nonlocal t
        starts.append(t)
        durations.append(duration_s)
        p0.append(a)
        p1.append(b)
        t += duration_s

    add(max(c.pause_max_s, 0.2), here, here)
    while t < c.seconds:
        distance = rng.uniform(c.reach_min_m, c.reach_max_m)
        for _ in range(100):
            direction = rng.normal(size=3)
            target = here + distance * direction / np.linalg.norm(direction)
            if np.all(np.abs(target - center) <= half):
                break
        else:
            # Cornered (a long reach from near a face of the box): go toward a random point of the
            # box instead, as far as the drawn distance allows; the box is convex, so it stays inside.
            step = center + rng.uniform(-half, half) - here
            target = here + step * min(1.0, distance / max(float(np.linalg.norm(step)), 1e-9))
        distance = float(np.linalg.norm(target - here))
        if distance < 1e-6:
            continue
        peak_speed = rng.uniform(c.peak_speed_min_mps, c.peak_speed_max_mps) * math.sqrt(distance / c.reach_max_m)
        # A minimum-jerk reach of length D and duration T peaks at 1.875 D / T.
        duration = max(1.875 * distance / peak_speed, c.min_reach_s)
        add(duration, here, target)
        here = target
        pause = rng.uniform(c.pause_min_s, c.pause_max_s)
        if pause > 0:
            add(pause, here, here)
    return MinJerkPath(np.array(starts), np.array(durations), np.array(p0), np.array(p1))


def rest_hand_offsets_m(layout: Layout) -> np.ndarray:
    """Joint positions of an open right hand, palm down, fingers forward, relative to the wrist [m], (N, 3)."""
    xr = np.zeros((len(OPENXR26_JOINTS), 3))
    xr[OPENXR26_JOINTS.index("palm")] = (0.0, 0.005, -0.05)
    thumb = ((-0.02, -0.005, -0.02), (-0.035, -0.01, -0.04), (-0.045, -0.012, -0.065), (-0.05, -0.013, -0.09))
    for name, pos in zip(("metacarpal", "proximal", "distal", "tip"), thumb, strict=True):
        xr[OPENXR26_JOINTS.index(f"thumb_{name}")] = pos
    fingers = {"index": (-0.022, 1.0), "middle": (0.0, 1.07), "ring": (0.02, 1.0), "little": (0.038, 0.82)}
    depths = {"metacarpal": 0.03, "proximal": 0.085, "intermediate": 0.125, "distal": 0.15, "tip": 0.17}
    for finger, (x, scale) in fingers.items():
        for name, depth in depths.items():
            z = -depth if name == "metacarpal" else -(0.085 + (depth - 0.085) * scale)
            xr[OPENXR26_JOINTS.index(f"{finger}_{name}")] = (x, 0.0, z)
    if layout == "openxr26":
        return xr
    return xr[list(MEDIAPIPE21_TO_OPENXR26)]


@dataclass(frozen=True)
class HandTrace:
    """A sampled hand trace: truth and observation of every joint at the tracker's sample times."""

    path: MinJerkPath
    """The wrist's ground truth, defined at any time."""
    layout: Layout
    offsets_m: np.ndarray
    """(J, 3) rigid joint offsets from the wrist [m]."""
    t_s: np.ndarray
    """(N,) sample times [s], ``i / rate_hz``."""
    truth_m: np.ndarray
    """(N, J, 3) true joint positions at ``t_s`` [m]."""
    observed_m: np.ndarray
    """(N, J, 3) what the tracker reports at ``t_s`` [m]."""
    noise: NoiseConfig = field(default_factory=NoiseConfig)

    def truth_joint_m(self, t_s: np.ndarray | float, joint: int) -> np.ndarray:
        """True position of joint index ``joint`` at arbitrary times [m], shape ``(*t.shape, 3)``."""
        return self.path.pos_m(t_s) + self.offsets_m[joint]


def make_trace(
    config: TraceConfig | None = None, noise: NoiseConfig = DEFAULT_NOISE, seed: int = 0,
    layout: Layout = "openxr26",
) -> HandTrace:
    """Draw a path and observe it through ``noise``; the same seed gives the same trace."""
    if layout not in JOINT_COUNT:
        raise ConfigError(f"unknown layout {layout!r}; expected one of {sorted(JOINT_COUNT)}")
    c = config or TraceConfig()
    path_seq, noise_seq = np.random.SeedSequence(seed).spawn(2)
    path = make_path(c, np.random.default_rng(path_seq))
    n_samples = int(c.seconds * c.rate_hz)
    if n_samples < 2:
        raise ConfigError(f"a trace of {c.seconds} s at {c.rate_hz} Hz has fewer than 2 samples")
    t_s = np.arange(n_samples) / c.rate_hz
    offsets = rest_hand_offsets_m(layout)
    truth = path.pos_m(t_s)[:, None, :] + offsets[None, :, :]
    model = NoiseModel(noise, seed=int(noise_seq.generate_state(1)[0]))
    observed = np.stack([model.apply(float(t), joints) for t, joints in zip(t_s, truth, strict=True)])
    return HandTrace(path=path, layout=layout, offsets_m=offsets, t_s=t_s, truth_m=truth, observed_m=observed,
                     noise=noise)
