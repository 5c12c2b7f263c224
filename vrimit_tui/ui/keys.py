"""Presses keys into a running app the way a terminal does, for the scenario runner and the tests.

Textual's ``Pilot.press`` waits, after every key, until the whole process looks idle (its CPU time
stalls for 20 ms, for at most a second, twice). The app beside a live engine, a synthetic operator
and its telemetry reader is never idle, so each key cost about two seconds of nothing. Here each key
waits only until the screen has handled what was queued before it, which is what a test means.
"""

from __future__ import annotations

import unicodedata

from textual import events
from textual.keys import key_to_character
from textual.pilot import Pilot

from vrimit_tui.waiting import wait_until


def key_event(key: str) -> events.Key:
    """The event a terminal sends for ``key``: a Textual key name (``enter``, ``ctrl+k``) or one character."""
    if len(key) == 1:
        name = key if key.isalnum() else unicodedata.name(key).lower().replace("-", "_").replace(" ", "_")
        return events.Key(name, key)
    return events.Key(key, key_to_character(key))


SCREEN_TIMEOUT_S = 30.0
"""How long a key waits for the screen on top to compose (a pushed screen is on top before its widgets exist)."""


async def press_keys(pilot: Pilot, *keys: str) -> None:
    """Press ``keys`` in order, each once the screen on top has composed (as an operator types into what is
    drawn) and once the key before it has been handled: the app takes a key first and forwards it to the
    focused widget's queue, so one round for the app and one for the widget."""
    app = pilot.app
    for key in keys:
        if app.is_running:
            await wait_until(lambda: app.screen.is_mounted, SCREEN_TIMEOUT_S, f"{app.screen!r} to compose",
                             pause=pilot.pause, poll_s=0.01)
        app.post_message(key_event(key))
        await pilot.pause(0)
        await pilot.pause(0)
