"""Run the app headless, start a long training job from the jobs screen, say which, then wait to be killed
(the subject of the test that a job outlives its app): ``python ui_jobs_forever.py STORE``."""

from __future__ import annotations

import asyncio
import sys
from pathlib import Path

from ui_helpers import wait_screen, wait_until
from ui_screens_helpers import open_screen, replay_app, type_into

from vrimit_tui.ui.keys import press_keys
from vrimit_tui.ui.screens.job_forms import TrainForm
from vrimit_tui.ui.screens.jobs import JobsScreen


async def main(store: Path) -> None:
    app = replay_app(store)
    async with app.run_test(size=(100, 30)) as pilot:
        screen = await open_screen(pilot, "j", JobsScreen)
        await press_keys(pilot, "t")
        form = await wait_screen(pilot, TrainForm, 10, "the form")
        await type_into(pilot, form.query_one("#epochs"), "10000000")
        await type_into(pilot, form.query_one("#eval_every"), "0")
        await press_keys(pilot, "enter")
        status = await wait_until(pilot, lambda: next((s for s in screen.statuses if s.epoch), None), 120,
                                  "the job's first epochs")
        print("STARTED", status.record.id, status.record.pid, flush=True)
        await asyncio.sleep(300)


if __name__ == "__main__":
    asyncio.run(main(Path(sys.argv[1])))
