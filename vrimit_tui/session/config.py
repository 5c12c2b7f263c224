"""What an operator session is made of: the engine's settings, the task, the store, the hand source."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

from vrimit_tui.engine.engine import EngineConfig
from vrimit_tui.errors import ConfigError
from vrimit_tui.hand.protocol import FORMAT_NAMES
from vrimit_tui.hand.synthetic import PATH_NAMES
from vrimit_tui.headset.config import HeadsetVideoConfig
from vrimit_tui.paths import default_store_path
from vrimit_tui.tasks.registry import TASK_NAMES
from vrimit_tui.tasks.seeds import EVAL_SEED_BASE

TASK_OPERATOR = "task"
"""The synthetic hand that does the current task (``operators.synthetic.TaskOperator``), the default."""
SYNTHETIC_PATHS: tuple[str, ...] = (TASK_OPERATOR, *PATH_NAMES)
"""What ``--synthetic`` takes: the task operator, or one of the fixed wrist paths of ``vrimit send``."""


@dataclass(frozen=True, slots=True)
class SyntheticConfig:
    """The built-in synthetic hand: the task operator (in the app's process, watching the telemetry), or a
    ``vrimit send`` child along a fixed path, aimed at the engine's port."""

    path: str = TASK_OPERATOR
    """``task`` (a synthetic person doing the task), or a wrist path of ``hand.synthetic.PATH_NAMES``."""
    fmt: str = "binary"
    """Wire format the sender uses: one of ``hand.protocol.FORMAT_NAMES`` (over TCP one that TCP frames,
    else ``TCP_DEFAULT_FORMAT``)."""
    rate_hz: float = 90.0
    """Samples per second [Hz]."""
    noise_mm: float = 1.0
    """Tracking noise per axis, std [mm] (a Quest on a steady hand: about 1)."""
    extra_args: tuple[str, ...] = ()
    """More ``vrimit send`` options (faults, dropouts) for scenarios and benches."""

    def __post_init__(self) -> None:
        if self.path not in SYNTHETIC_PATHS:
            raise ConfigError(f"synthetic path must be one of {', '.join(SYNTHETIC_PATHS)}, got {self.path!r}")
        if self.path == TASK_OPERATOR and self.extra_args:
            raise ConfigError("the task operator takes no vrimit send options; use a fixed path for faults")
        if self.fmt not in FORMAT_NAMES:
            raise ConfigError(f"synthetic format must be one of {', '.join(FORMAT_NAMES)}, got {self.fmt!r}")
        if not (math.isfinite(self.rate_hz) and 30.0 <= self.rate_hz <= 120.0):
            raise ConfigError(f"synthetic rate must be in [30, 120] Hz, got {self.rate_hz}")
        if not (math.isfinite(self.noise_mm) and 0.0 <= self.noise_mm <= 50.0):
            raise ConfigError(f"synthetic noise must be in [0, 50] mm, got {self.noise_mm}")

    def sender_args(self, hand: str) -> list[str]:
        """The ``vrimit send`` arguments (everything but ``--to``)."""
        return ["--path", self.path, "--format", self.fmt, "--rate", f"{self.rate_hz:g}", "--hand", hand,
                "--noise-mm", f"{self.noise_mm:g}", *self.extra_args]


@dataclass(frozen=True, slots=True)
class SessionConfig:
    """One operator session: an engine with a task, where demos go, and what feeds the hand."""

    engine: EngineConfig = field(default_factory=EngineConfig)
    """Engine settings (listen address, rate, clutch, filters)."""
    task: str = "reach"
    """The task whose scene the engine builds and whose demos are recorded."""
    store: Path | None = None
    """Demo store; None = the per-task default, ``RUNS/demos-TASK.zarr`` (it follows a task switch)."""
    operator: str = ""
    """Who records (kept with every demo)."""
    synthetic: SyntheticConfig | None = None
    """Feed the engine with the built-in synthetic hand instead of waiting for a headset."""
    first_seed: int | None = None
    """Scene seed of the first episode; None = one past the highest seed already in the store."""
    headset_video: HeadsetVideoConfig | None = None
    """Serve the rendered scene to Hand Tracking Streamer's video client (None: no headset view)."""
    source: str = ""
    """What the demos' source says; "" = ``synthetic`` with the built-in hand, else ``operator``
    (a scripted operator driving the app from outside says ``synthetic``)."""

    def __post_init__(self) -> None:
        if self.task not in TASK_NAMES:
            raise ConfigError(f"unknown task {self.task!r}; choose one of {', '.join(TASK_NAMES)}")
        if self.source not in ("", "operator", "synthetic"):
            raise ConfigError(f"session source must be operator or synthetic, got {self.source!r}")
        if self.first_seed is not None and not 0 <= self.first_seed < EVAL_SEED_BASE:
            raise ConfigError(f"the first episode seed must be in [0, {EVAL_SEED_BASE}): higher seeds are "
                              f"evaluation and held-out scenes, got {self.first_seed}")

    def store_for(self, task: str) -> Path:
        """The store demos of ``task`` go to in this session."""
        return self.store if self.store is not None else default_store_path(task)
