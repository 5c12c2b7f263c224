"""Building and driving the real operator app in tests: a real engine process, a real synthetic sender over
UDP on loopback, a real store in a temporary folder, and Textual's Pilot pressing keys."""

from __future__ import annotations

import time
from collections.abc import Callable
from pathlib import Path

from textual.pilot import Pilot

from vrimit_tui.engine.engine import EngineConfig
from vrimit_tui.hand.receiver import ReceiverConfig
from vrimit_tui.session.config import SessionConfig, SyntheticConfig
from vrimit_tui.ui.config import AppConfig

START_TIMEOUT_S = 90.0
"""The engine loads PyBullet and placo in a fresh process; on a busy 2-core machine that takes a while."""


def app_config(store: Path | None, *, task: str = "reach", path: str | None = "circle", fmt: str = "binary",
               operator: str = "tester", first_seed: int | None = None, refresh_hz: float = 20.0) -> AppConfig:
    """An app on a free loopback port with the synthetic hand (``path`` None: no hand at all)."""
    synthetic = SyntheticConfig(path=path, fmt=fmt) if path is not None else None
    session = SessionConfig(engine=EngineConfig(receiver=ReceiverConfig(port=0)), task=task, store=store,
                            operator=operator, synthetic=synthetic, first_seed=first_seed)
    return AppConfig(session=session, refresh_hz=refresh_hz)


async def wait_until(pilot: Pilot, predicate: Callable[[], object], timeout_s: float, what: str) -> object:
    """Let the app run until ``predicate()`` is truthy; fail the test with ``what`` after ``timeout_s``."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        value = predicate()
        if value:
            return value
        await pilot.pause(0.05)
    t = getattr(pilot.app, "telemetry", None)
    seen = "no telemetry" if t is None else (f"engaged={t.engaged} tracked={t.tracked} recording={t.recording} "
                                             f"pairs={t.pair_count} received={t.received}")
    raise AssertionError(f"timed out after {timeout_s} s waiting for {what} (last seen: {seen})")


async def wait_engaged(pilot: Pilot) -> None:
    await wait_until(pilot, lambda: pilot.app.telemetry is not None and pilot.app.telemetry.engaged,
                     START_TIMEOUT_S, "the engine to start and the synthetic hand to engage")
