"""Where vrimit keeps what it writes when no path is given: the runs root and the demo stores below it.

A leaf (it imports nothing of vrimit), so the store, learning, jobs and the app read one answer without
importing each other.
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from pathlib import Path

RUNS_ENV = "VRIMIT_RUNS"
"""The environment variable that moves the runs root."""
DEFAULT_STORE_PATH = Path("runs") / "demos.zarr"
"""Where ``vrimit demos`` looks without ``--store``."""


def runs_root(environ: Mapping[str, str] | None = None) -> Path:
    """Where training runs, jobs and benches write by default and where the results screen looks:
    ``$VRIMIT_RUNS``, else ``./runs``."""
    env = os.environ if environ is None else environ
    return Path(env.get(RUNS_ENV) or "runs")


def default_store_path(task: str, runs: Path | None = None) -> Path:
    """The store a task's demos go to when no ``--store`` is given: ``RUNS/demos-TASK.zarr``."""
    return (runs if runs is not None else runs_root()) / f"demos-{task}.zarr"
