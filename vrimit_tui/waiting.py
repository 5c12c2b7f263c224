"""Waiting until something holds, with a deadline and a message naming what never came: the one wait of the
tests, the scenario runner and the benches (each passes how to let time pass: a sleep, or a Pilot's pause)."""

from __future__ import annotations

import asyncio
import time
from collections.abc import Awaitable, Callable
from typing import TypeVar

T = TypeVar("T")

POLL_S = 0.05


class WaitTimeout(TimeoutError):
    """What a wait was for did not hold within its time; the message says what, and what was last seen."""


def _timed_out(what: str, timeout_s: float, seen: Callable[[], str] | None) -> WaitTimeout:
    last = f" (last seen: {seen()})" if seen is not None else ""
    return WaitTimeout(f"timed out after {timeout_s:g} s waiting for {what}{last}")


def wait_for(predicate: Callable[[], T], timeout_s: float, what: str, *, poll_s: float = POLL_S,
             seen: Callable[[], str] | None = None) -> T:
    """Poll ``predicate()`` until it is truthy and return its value; asked once more at the deadline, so a slow
    last poll is not a timeout. Raises `WaitTimeout` naming ``what``."""
    deadline = time.monotonic() + timeout_s
    while True:
        value = predicate()
        if value or time.monotonic() >= deadline:
            break
        time.sleep(poll_s)
    if not value:
        raise _timed_out(what, timeout_s, seen)
    return value


async def wait_until(predicate: Callable[[], T], timeout_s: float, what: str, *,
                     pause: Callable[[float], Awaitable[object]] = asyncio.sleep, poll_s: float = POLL_S,
                     seen: Callable[[], str] | None = None) -> T:
    """`wait_for` inside an event loop: ``pause(poll_s)`` between polls (a Pilot's ``pause`` lets the app run)."""
    deadline = time.monotonic() + timeout_s
    while True:
        value = predicate()
        if value or time.monotonic() >= deadline:
            break
        await pause(poll_s)
    if not value:
        raise _timed_out(what, timeout_s, seen)
    return value
