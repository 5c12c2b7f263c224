"""The app's configuration: the session it drives and how often it redraws."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

from vrimit_tui.errors import ConfigError
from vrimit_tui.session.config import SessionConfig
from vrimit_tui.viewer.config import ViewerConfig


@dataclass(frozen=True, slots=True)
class AppConfig:
    """Everything ``make_app`` needs."""

    session: SessionConfig = field(default_factory=SessionConfig)
    """Engine, task, store and hand source of the session the app drives."""
    refresh_hz: float = 10.0
    """Telemetry polls (and at most redraws) per second; lower it over a slow SSH link."""
    stats_file: Path | None = None
    """Keep this file updated every second with the engine's cumulative counters (JSON), for
    monitoring and for ``vrimit bench tui``; None writes nothing."""
    viewer: ViewerConfig | None = None
    """The 3D viewer in the browser (``vrimit`` starts it on 127.0.0.1:8080); None = no viewer."""

    def __post_init__(self) -> None:
        if not (math.isfinite(self.refresh_hz) and 1.0 <= self.refresh_hz <= 30.0):
            raise ConfigError(f"refresh rate must be in [1, 30] Hz, got {self.refresh_hz}")
