"""The app's periodic reads (the store's summary, the demos table, the jobs, the results) off the session thread.

Operator commands (clutch, record, save, switch task) run in order on the session's one thread. A read polled
every few seconds must never sit in front of them: a scan of a large store or of many runs would delay the
clutch by as long. Reads get threads of their own, and each kind is coalesced: while one runs, further asks
for the same kind become one more read after it (its result is then at least as new as the last ask), never a
queue of them.
"""

from __future__ import annotations

import asyncio
import concurrent.futures
from collections.abc import Awaitable, Callable
from dataclasses import dataclass
from typing import Any

READ_THREADS = 2
"""Threads for reads: a slow results scan leaves one for the store's summary."""


@dataclass(frozen=True, slots=True)
class _Ask:
    what: str
    fn: Callable[..., Any]
    args: tuple[Any, ...]
    done: Callable[[Any], None]


class CoalescedReads:
    """One running and at most one pending read per kind; ``settle`` awaits a future on the app's loop
    (the app's ``_settle``: errors become a notification, ``done`` runs only while the app runs)."""

    def __init__(self, run: Callable[[Awaitable[None]], object],
                 settle: Callable[[str, concurrent.futures.Future, Callable[[Any], None]], Awaitable[None]]) -> None:
        self._run = run
        self._settle = settle
        self._pool = concurrent.futures.ThreadPoolExecutor(max_workers=READ_THREADS,
                                                           thread_name_prefix="vrimit-reads")
        self._running: set[str] = set()
        self._pending: dict[str, _Ask] = {}
        self._closed = False

    def read(self, kind: str, what: str, fn: Callable[..., Any], *args: Any, done: Callable[[Any], None]) -> None:
        """Run ``fn(*args)`` on a read thread and ``done(result)`` on the app's loop (a failure is a notice
        naming ``what``); called on the app's loop."""
        if self._closed:
            return
        ask = _Ask(what, fn, args, done)
        if kind in self._running:
            self._pending[kind] = ask  # the newest ask wins: its read starts once this one ended
            return
        self._start(kind, ask)

    def running(self, kind: str) -> bool:
        """Whether a read of ``kind`` runs now (or waits to run after the one that does)."""
        return kind in self._running

    def close(self) -> None:
        """No new reads; the running ones finish on their threads."""
        self._closed = True
        self._pending.clear()
        self._pool.shutdown(wait=False, cancel_futures=True)

    def _start(self, kind: str, ask: _Ask) -> None:
        self._running.add(kind)
        future = self._pool.submit(ask.fn, *ask.args)
        self._run(self._finish(kind, future, ask))

    async def _finish(self, kind: str, future: concurrent.futures.Future, ask: _Ask) -> None:
        try:
            await self._settle(ask.what, future, ask.done)
        except asyncio.CancelledError:
            future.cancel()
            raise
        finally:
            self._running.discard(kind)
            pending = self._pending.pop(kind, None)
            if pending is not None and not self._closed:
                self._start(kind, pending)
