"""``vrimit bench jobs``: how long from pressing "train" in the app to the curves' first points, and what the
job costs the engine's loop.

The real app runs headless (Textual's Pilot) with a live engine fed by the synthetic hand, on a
store of demos the scripted operator records first (or ``--store``). The bench opens the jobs
screen, presses ``t``, fills the form (epochs, evaluate every, rollouts) and presses Enter, then
times what the screen shows: the job listed, the first loss point, the first success point (an
evaluation's rollouts done), the job done. The engine's on-time fraction is taken from its own
counters over a window before the job, over the job and over a window after it, in the same run
(``on_time_drop``: the mean of before and after, less during).
"""

from __future__ import annotations

import argparse
import asyncio
import os
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

from vrimit_tui.cli.args import float_in, int_in
from vrimit_tui.waiting import wait_until

NAME = "jobs"
HELP = "seconds from pressing train in the app to the first loss and success points; engine on-time meanwhile"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--store", type=Path, default=None,
                        help="reach demo store to train on (default: record --demos scripted demos first)")
    parser.add_argument("--demos", type=int_in(1, 100, "demos"), default=5, help="demos to record (5)")
    parser.add_argument("--epochs", type=int_in(1, 10_000_000, "epochs"), default=100, help="epochs (100)")
    parser.add_argument("--eval-every", type=int_in(1, 10_000_000, "eval every"), default=50,
                        help="evaluate every K epochs (50)")
    parser.add_argument("--episodes", type=int_in(1, 1000, "episodes"), default=5, help="rollouts per evaluation (5)")
    parser.add_argument("--window", type=float_in(1, 600, "window"), default=10.0,
                        help="seconds of teleop without a job, for the engine's reference on-time (10)")


def run(args: argparse.Namespace) -> dict[str, Any]:
    with tempfile.TemporaryDirectory(prefix="vrimit-bench-jobs-") as tmp:
        store = args.store or _record_demos(Path(tmp) / "demos.zarr", args.demos)
        os.environ["VRIMIT_RUNS"] = str(Path(tmp) / "runs")
        return asyncio.run(_press_train(store, args))


def _record_demos(path: Path, count: int) -> Path:
    from vrimit_tui.engine.engine import Engine
    from vrimit_tui.operators.collect import collect, engine_config_for
    from vrimit_tui.store.store import DemoStore
    from vrimit_tui.tasks.registry import make_task

    print(f"vrimit bench jobs: recording {count} scripted reach demos", file=sys.stderr, flush=True)
    task = make_task("reach")
    with Engine(engine_config_for(task), task=task) as engine, DemoStore.create(path) as demos:
        collect(engine, demos, list(range(count)))
    return path


async def _until(pilot: Any, predicate: Any, timeout_s: float, what: str) -> float:
    """Let the app run until ``predicate()``; the ``time.monotonic()`` it first held."""
    await wait_until(predicate, timeout_s, f"vrimit bench jobs: {what}", pause=pilot.pause, poll_s=0.02)
    return time.monotonic()


async def _press_train(store: Path, args: argparse.Namespace) -> dict[str, Any]:
    from vrimit_tui.engine.engine import EngineConfig
    from vrimit_tui.engine.telemetry import window_on_time
    from vrimit_tui.hand.receiver import ReceiverConfig
    from vrimit_tui.session.config import SessionConfig, SyntheticConfig
    from vrimit_tui.ui import AppConfig, make_app
    from vrimit_tui.ui.screens.job_forms import TrainForm
    from vrimit_tui.ui.screens.jobs import JobsScreen

    session = SessionConfig(engine=EngineConfig(receiver=ReceiverConfig(port=0)), task="reach", store=store,
                            synthetic=SyntheticConfig(path="circle"))
    app = make_app(AppConfig(session=session, refresh_hz=10.0))
    async with app.run_test(size=(120, 40)) as pilot:
        await _until(pilot, lambda: app.telemetry is not None and app.telemetry.engaged, 120, "engaged hand")
        await pilot.press("j")
        await _until(pilot, lambda: isinstance(app.screen, JobsScreen), 20, "jobs screen")
        screen = app.screen
        print(f"vrimit bench jobs: {args.window:g} s of teleop without a job", file=sys.stderr, flush=True)
        before = app.telemetry.counters()
        await pilot.pause(args.window)
        idle = window_on_time(before, app.telemetry.counters())
        await pilot.press("t")
        await _until(pilot, lambda: isinstance(app.screen, TrainForm), 10, "train form")
        form = app.screen
        for name, value in (("epochs", args.epochs), ("eval_every", args.eval_every), ("episodes", args.episodes)):
            form.query_one(f"#{name}").value = str(value)
        print("vrimit bench jobs: pressing Enter on the train form", file=sys.stderr, flush=True)
        start = app.telemetry.counters()
        t0 = time.monotonic()
        await pilot.press("enter")

        def selected() -> Any:
            return screen.selected if screen.selected is not None and screen.selected.record.kind == "train" else None

        listed = await _until(pilot, lambda: selected() is not None, 30, "job listed")
        loss = await _until(pilot, lambda: selected().losses, 300, "loss point")
        success = await _until(pilot, lambda: selected().success is not None and selected().success.x, 600,
                               "success point")
        done = await _until(pilot, lambda: not selected().active, 1200, "finished job")
        during = window_on_time(start, app.telemetry.counters())
        state = selected().state
        print(f"vrimit bench jobs: {args.window:g} s of teleop after the job", file=sys.stderr, flush=True)
        after_start = app.telemetry.counters()
        await pilot.pause(args.window)
        after = window_on_time(after_start, app.telemetry.counters())
    return {
        "store": str(store), "epochs": args.epochs, "eval_every": args.eval_every, "episodes": args.episodes,
        "state": state, "press_to_listed_s": round(listed - t0, 2), "press_to_first_loss_s": round(loss - t0, 2),
        "press_to_first_success_s": round(success - t0, 2), "press_to_done_s": round(done - t0, 2),
        "engine_before_job": idle, "engine_during_job": during, "engine_after_job": after,
        "on_time_drop": round((idle["on_time_fraction"] + after["on_time_fraction"]) / 2
                              - during["on_time_fraction"], 5),
    }
