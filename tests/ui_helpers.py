"""Building and driving the real operator app in tests: a real engine process, a real synthetic sender over
UDP on loopback, a real store in a temporary folder, and Textual's Pilot pressing keys."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

from textual.app import App
from textual.pilot import Pilot
from textual.screen import Screen

from vrimit_tui import waiting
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
    """Let the app run until ``predicate()`` is truthy (`vrimit_tui.waiting.wait_until` over Pilot's pause);
    a timeout names ``what`` and the last telemetry seen."""
    return await waiting.wait_until(predicate, timeout_s, what, pause=pilot.pause, seen=lambda: _seen(pilot))


def _seen(pilot: Pilot) -> str:
    t = getattr(pilot.app, "telemetry", None)
    if t is None:
        return "no telemetry"
    return f"engaged={t.engaged} tracked={t.tracked} recording={t.recording} pairs={t.pair_count} received={t.received}"


def composed(app: App, screen_type: type[Screen]) -> Screen | None:
    """The screen on top if it is a ``screen_type`` with its widgets mounted, else None: a screen is on top as
    soon as it is pushed, before it has composed, and a query then finds nothing."""
    screen = app.screen
    return screen if isinstance(screen, screen_type) and screen.is_mounted else None


async def wait_screen(pilot: Pilot, screen_type: type[Screen], timeout_s: float, what: str | None = None) -> Screen:
    """Let the app run until a composed ``screen_type`` is on top; return it."""
    return await wait_until(pilot, lambda: composed(pilot.app, screen_type), timeout_s,
                            what or f"the {screen_type.__name__}")


async def wait_engaged(pilot: Pilot) -> None:
    await wait_until(pilot, lambda: pilot.app.telemetry is not None and pilot.app.telemetry.engaged,
                     START_TIMEOUT_S, "the engine to start and the synthetic hand to engage")
