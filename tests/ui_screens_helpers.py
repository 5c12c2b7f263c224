"""The operator app without a live engine (a recorded telemetry snapshot stands in), for the screens beyond
teleop that need none: demos, jobs, results. Stores and runs are real, in temporary folders."""

from __future__ import annotations

import json
from pathlib import Path

from store_helpers.episodes import make_episode
from textual.pilot import Pilot
from textual.widgets import Input
from ui_helpers import composed, wait_screen, wait_until

from vrimit_tui.engine.telemetry import Telemetry
from vrimit_tui.session.config import SessionConfig
from vrimit_tui.session.session import ReplayEngine
from vrimit_tui.store.store import DemoStore
from vrimit_tui.ui import AppConfig, VrimitApp, make_app
from vrimit_tui.ui.keys import press_keys
from vrimit_tui.ui.screens.teleop import TeleopScreen

FIXTURES = Path(__file__).resolve().parent / "fixtures"
SCREEN_TIMEOUT_S = 20.0


def replay_app(store: Path, task: str = "reach", fixture: str = "telemetry-reach-recording.json") -> VrimitApp:
    telemetry = Telemetry.from_json(json.loads((FIXTURES / fixture).read_text()))
    return make_app(AppConfig(session=SessionConfig(task=task)), engine=ReplayEngine(telemetry), store=store)


def demo_store(path: Path, seeds: range = range(1, 6)) -> Path:
    """A reach store of deterministic episodes (ids ep-00001 …, one per seed)."""
    with DemoStore.create(path) as store:
        for seed in seeds:
            store.append_episode(make_episode(seed))
    return path


async def on_teleop(pilot: Pilot) -> None:
    await wait_until(pilot, lambda: composed(pilot.app, TeleopScreen) and pilot.app.store_summary,
                     SCREEN_TIMEOUT_S, "the teleop screen")


async def open_screen(pilot: Pilot, key: str, screen_type: type) -> object:
    """Press ``key`` on the teleop screen and wait for ``screen_type`` on top."""
    await on_teleop(pilot)
    await press_keys(pilot, key)
    return await wait_screen(pilot, screen_type, SCREEN_TIMEOUT_S, f"the {screen_type.__name__}")


async def type_into(pilot: Pilot, field: Input, text: str) -> None:
    """Replace a form field's text by typing, as an operator would."""
    field.focus()
    await pilot.pause()
    await press_keys(pilot, "end", "ctrl+u", *text)


def notifications(pilot: Pilot) -> list[str]:
    return [str(n.message) for n in pilot.app.notices]
