"""The jobs screen with real training processes: a tiny run started from the menu runs to completion and its
curves appear; killing the app leaves the job running, a new app reattaches, cancels it to a loadable
checkpoint and resumes it."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
from pathlib import Path

import pytest
from ui_helpers import wait_screen, wait_until
from ui_screens_helpers import demo_store, open_screen, replay_app, type_into

from vrimit_tui.jobs.board import JobBoard
from vrimit_tui.jobs.process import is_running
from vrimit_tui.jobs.record import jobs_dir, read_record
from vrimit_tui.jobs.specs import TRAIN_CHECKPOINT
from vrimit_tui.ui.keys import press_keys
from vrimit_tui.ui.modals import ChoiceDialog
from vrimit_tui.ui.screens.job_forms import TrainForm
from vrimit_tui.ui.screens.jobs import JobsScreen

TESTS = Path(__file__).resolve().parent
JOB_TIMEOUT_S = 180.0
"""A training process imports torch, trains and rolls out in PyBullet at nice 19 on a busy machine."""


@pytest.fixture(autouse=True)
def runs(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    monkeypatch.setenv("VRIMIT_RUNS", str(tmp_path / "runs"))
    return tmp_path / "runs"


async def test_a_tiny_training_started_from_the_menu_runs_to_completion_and_draws_its_curves(tmp_path: Path,
                                                                                             runs: Path) -> None:
    store = demo_store(tmp_path / "demos.zarr", seeds=range(6))
    app = replay_app(store)
    async with app.run_test(size=(120, 40)) as pilot:
        screen = await open_screen(pilot, "j", JobsScreen)
        await press_keys(pilot, "t")
        form = await wait_screen(pilot, TrainForm, 10, "the form")
        assert form.query_one("#store").value == str(store) and form.query_one("#task").value == "reach"
        await type_into(pilot, form.query_one("#epochs"), "50")
        await type_into(pilot, form.query_one("#eval_every"), "25")
        await type_into(pilot, form.query_one("#episodes"), "2")
        await type_into(pilot, form.query_one("#test_episodes"), "0")  # the form proposes 100 held-out rollouts
        await press_keys(pilot, "enter")
        job = await wait_until(pilot, lambda: screen.selected and screen.selected.record, 30, "the job")
        assert os.getsid(job.pid) == job.pid, "a session of its own: a dropped SSH link does not reach it"
        await wait_until(pilot, lambda: os.getpriority(os.PRIO_PROCESS, job.pid) == 19 or not is_running(job), 10,
                         "the job to lower its priority")
        await wait_until(pilot, lambda: screen.selected is not None and screen.selected.state == "done",
                         JOB_TIMEOUT_S, "the job to finish")
        done = screen.selected
        assert done.success is not None and done.success.x == (25, 50)
        success = screen.query_one("#success-plot")
        loss = screen.query_one("#loss-plot")
        await wait_until(pilot, lambda: "epoch" in success.text and "no evaluation" not in success.text, 5,
                         "the success curve")
        assert "epoch" in loss.text and "no loss" not in loss.text
        assert "done" in screen.query_one("#job-detail").text and "epoch 50/50" in screen.query_one("#job-detail").text
    later = JobBoard(runs).refresh()  # a new app instance finds the finished job from its folder
    assert [(s.record.id, s.state, s.epoch) for s in later] == [(done.record.id, "done", (50, 50))]


def test_a_job_outlives_its_app_and_a_new_app_reattaches_cancels_and_resumes(tmp_path: Path, runs: Path) -> None:
    import asyncio

    from vrimit_tui.learning.checkpoint import load_checkpoint

    store = demo_store(tmp_path / "demos.zarr", seeds=range(6))
    proc = subprocess.Popen([sys.executable, str(TESTS / "ui_jobs_forever.py"), str(store)], cwd=TESTS,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=os.environ.copy())
    try:
        line = proc.stdout.readline()
        assert line.startswith("STARTED"), line + proc.stderr.read()
        _, job_id, pid = line.split()
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(10)
    finally:
        if proc.poll() is None:
            proc.kill()
    record = read_record(jobs_dir(runs) / job_id)
    assert record.pid == int(pid) and is_running(record), "the job survived its app"

    async def reattach() -> None:
        app = replay_app(store)
        async with app.run_test(size=(100, 30)) as pilot:
            screen = await open_screen(pilot, "j", JobsScreen)
            await wait_until(pilot, lambda: screen.selected and screen.selected.record.id == job_id
                             and screen.selected.state == "running", 20, "the job, running")
            await press_keys(pilot, "c")
            await wait_screen(pilot, ChoiceDialog, 5, "the question")
            await press_keys(pilot, "y")
            await wait_until(pilot, lambda: screen.selected.state == "cancelled", 60, "the job to stop")
            assert screen.selected.resumable
            saved_epoch = int(load_checkpoint(record.run_dir / TRAIN_CHECKPOINT, kind="train").payload["epoch"])
            assert saved_epoch > 0
            await press_keys(pilot, "u")
            await wait_until(pilot, lambda: screen.selected.record.resumes == job_id
                             and screen.selected.state == "running", 30, "the resumed job")
            resumed = screen.selected.record
            await wait_until(pilot, lambda: screen.selected.epoch, JOB_TIMEOUT_S, "the resumed job's epochs")
            # Its first progress line (the plan, at the epoch it starts from) is the checkpoint's, not 0 ...
            assert screen.selected.epoch[0] >= saved_epoch, "it went on from the checkpoint, not from scratch"
            # ... and it trains on from there.
            await wait_until(pilot, lambda: screen.selected.epoch[0] > saved_epoch, JOB_TIMEOUT_S,
                             "the resumed job to train beyond its checkpoint")
            await press_keys(pilot, "c")
            await wait_screen(pilot, ChoiceDialog, 5, "the question")
            await press_keys(pilot, "k")
            await wait_until(pilot, lambda: not is_running(resumed), 30, "the killed job to end")

    asyncio.run(reattach())
    load_checkpoint(record.run_dir / TRAIN_CHECKPOINT, kind="train")


async def test_a_training_shows_an_eta_from_its_first_chunk_and_the_header_counts_it_finished(
        tmp_path: Path, runs: Path) -> None:
    import json
    import time

    from vrimit_tui.jobs.process import process_start_ticks
    from vrimit_tui.jobs.record import EXIT_JSON, PROGRESS_JSONL, JobRecord, write_record

    proc = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(120)"])  # the job's process
    try:
        folder = jobs_dir(runs) / "train-reach-eta"
        now = time.time()
        write_record(JobRecord(id="train-reach-eta", kind="train", task="reach", argv=("train",), folder=folder,
                               created_unix_s=now - 30, describe="5 demos", pid=proc.pid,
                               pid_start_ticks=process_start_ticks(proc.pid)))
        (folder / PROGRESS_JSONL).write_text(  # what `vrimit train --progress-file` writes: its plan, one chunk
            json.dumps({"t": now - 20, "phase": "train", "done": 0, "total": 1000, "eval_every": 500,
                        "episodes": 20, "test_episodes": 100}) + "\n"
            + json.dumps({"t": now - 10, "phase": "train", "done": 100, "total": 1000, "loss": 0.5}) + "\n")
        app = replay_app(demo_store(tmp_path / "demos.zarr"))
        async with app.run_test(size=(80, 24)) as pilot:
            screen = await open_screen(pilot, "j", JobsScreen)
            header = screen.query_one("#jobs-engine")
            await wait_until(pilot, lambda: "1 running (nice 19), 0 finished" in header.text, 10, "the header")
            detail = screen.query_one("#job-detail")
            await wait_until(pilot, lambda: "ETA ≥1:" in detail.text, 10, "the ETA after one chunk")
            assert "+ evaluations" in detail.text, "the evaluations to come are not timed yet: at least that long"
            table = screen.query_one("#jobs-table")
            assert str(table.get_row_at(0)[3]).startswith("≥1:"), "900 epochs at 10 s per 100, less 10 s"
            (folder / EXIT_JSON).write_text(json.dumps({"returncode": 0, "ended_unix_s": time.time()}))
            await wait_until(pilot, lambda: "0 running, 1 finished" in header.text, 10, "the job counted finished")
            assert str(table.get_row_at(0)[3]) == "–"
    finally:
        proc.kill()
        proc.wait()
