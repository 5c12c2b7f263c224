"""The app's periodic reads run beside the session's commands, each kind coalesced (``ui/reads.py``)."""

from __future__ import annotations

import asyncio
import threading
from pathlib import Path

from ui_helpers import app_config, wait_engaged, wait_until

from vrimit_tui.ui import make_app
from vrimit_tui.ui.keys import press_keys
from vrimit_tui.ui.reads import CoalescedReads


async def test_asks_while_a_read_runs_become_one_more_read_with_the_newest_ask() -> None:
    release = threading.Event()
    calls: list[int] = []
    results: list[int] = []

    def read(n: int) -> int:
        calls.append(n)
        release.wait(10)
        return n

    async def settle(_what: str, future, done) -> None:
        done(await asyncio.wrap_future(future))

    tasks: list[asyncio.Task] = []
    reads = CoalescedReads(lambda work: tasks.append(asyncio.ensure_future(work)), settle)
    for n in range(5):
        reads.read("store", "reading the store", read, n, done=results.append)
    await asyncio.sleep(0.2)
    assert calls == [0] and reads.running("store")  # the four asks behind the first are one pending read
    release.set()
    while len(results) < 2:
        await asyncio.gather(*tasks)
    assert calls == [0, 4] and results == [0, 4] and not reads.running("store")
    reads.close()


async def test_the_clutch_answers_while_the_store_read_is_stuck(tmp_path: Path) -> None:
    """A store read that does not end (a slow disk, a huge store) must not hold the operator's commands: with one
    thread for both, the clutch key below would wait behind it."""
    app = make_app(app_config(tmp_path / "demos.zarr"))
    stuck, release = threading.Event(), threading.Event()
    async with app.run_test(size=(80, 24)) as pilot:
        await wait_engaged(pilot)
        real = app.session.store_summary

        def slow_summary():
            stuck.set()
            release.wait(60)
            return real()

        app.session.store_summary = slow_summary
        try:
            app.poll_store()
            await wait_until(pilot, stuck.is_set, 10, "the store read to start")
            await press_keys(pilot, "e")
            await wait_until(pilot, lambda: not app.telemetry.engaged, 10, "the clutch to release behind the read")
            await press_keys(pilot, "e")
            await wait_until(pilot, lambda: app.telemetry.engaged, 10, "the clutch to engage behind the read")
        finally:
            release.set()
        await wait_until(pilot, lambda: app.store_summary is not None, 10, "the store read to end")
