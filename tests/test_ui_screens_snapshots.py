"""Pictures of the demos, episode details, jobs, train form and results screens at 80×24 and 120×40, drawn
from fixed data: a store of deterministic episodes, job folders written here, and the published results.
``pytest --snapshot-update`` rewrites them after a deliberate change."""

from __future__ import annotations

import json
import os
import shutil
from pathlib import Path

import pytest
from store_helpers.episodes import make_episode
from textual.widgets import DataTable
from ui_helpers import wait_screen, wait_until
from ui_screens_helpers import open_screen, replay_app

from vrimit_tui.jobs.record import EXIT_JSON, PROGRESS_JSONL, STDERR_NAME, JobRecord, jobs_dir, write_record
from vrimit_tui.store.store import DemoStore
from vrimit_tui.ui.keys import press_keys
from vrimit_tui.ui.screens import results as results_screen
from vrimit_tui.ui.screens.demo_details import DemoDetailsScreen
from vrimit_tui.ui.screens.demos import DemosScreen
from vrimit_tui.ui.screens.job_forms import TrainForm
from vrimit_tui.ui.screens.jobs import JobsScreen
from vrimit_tui.ui.screens.results import ResultsScreen

SIZES = pytest.mark.parametrize("size", [(80, 24), (120, 40)], ids=["80x24", "120x40"])
T0 = 1_767_268_800.0
"""2026-01-01 12:00 UTC: when the fixed jobs started."""
PUBLISHED = results_screen.PUBLISHED_RESULTS


@pytest.fixture()
def here(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    """Run in a fresh folder with relative paths (the pictures must not show a temporary path), in UTC."""
    monkeypatch.chdir(tmp_path)
    monkeypatch.setenv("VRIMIT_RUNS", "runs")
    monkeypatch.setenv("TZ", "UTC")
    with DemoStore.create(Path("demos.zarr")) as store:
        for seed in range(1, 7):
            store.append_episode(make_episode(seed))
        store.label("ep-00002", "slow start")
        store.discard("ep-00005")
    return tmp_path


def fixed_jobs(runs: Path) -> None:
    """A finished training (the published strong reach run), a stopped augmentation and a failed evaluation."""
    train_dir = runs / "train-reach-20260101-120000"
    shutil.copytree(PUBLISHED / "train-strong-reach25", train_dir)
    aug_dir = runs / "augment-reach-20260101-110000"
    aug_dir.mkdir(parents=True)
    (aug_dir / "stage1.pt").write_bytes(b"")
    jobs = [
        ("train-reach-20260101-120000", "train", T0, 0, train_dir, "25 demos, strong, 2000 epochs, eval 100 every 500",
         [("train", e, 2000, {"loss": round(50 / e, 4)}) for e in range(500, 2001, 500)]),
        ("augment-reach-20260101-110000", "augment", T0 - 3600, 130, aug_dir, "all demos, 4 per state, stage 1 2000",
         [("stage1", e, 2000, {"loss": round(1 / e, 5), "ibc_loss": round(-2 - e / 500, 3)})
          for e in range(100, 801, 100)]),
        ("eval-reach-20260101-100000", "eval", T0 - 7200, 2, None, "best.pt, 100 episodes, seed 0", []),
    ]
    for job_id, kind, created, code, run_dir, describe, steps in jobs:
        folder = jobs_dir(runs) / job_id
        write_record(JobRecord(id=job_id, kind=kind, task="reach", argv=(kind,), folder=folder, created_unix_s=created,
                               store=Path("demos.zarr"), run_dir=run_dir, describe=describe, pid=None))
        (folder / EXIT_JSON).write_text(json.dumps({"returncode": code, "ended_unix_s": created + 754.0}))
        (folder / PROGRESS_JSONL).write_text("".join(
            json.dumps({"t": created + 10 * k, "phase": p, "done": d, "total": n, **f}) + "\n"
            for k, (p, d, n, f) in enumerate(steps)))
        (folder / STDERR_NAME).write_text("vrimit: error: --policy best.pt: no such file\n" if code == 2 else "")


def fixed_results(runs: Path) -> None:
    """The published results with fixed times (the table lists the newest first) and a folder that is broken."""
    for k, name in enumerate(sorted(p.name for p in PUBLISHED.iterdir() if p.is_dir())):
        shutil.copytree(PUBLISHED / name, runs / name)
        for path in (runs / name, *(runs / name).iterdir()):
            os.utime(path, (T0 - 60 * k, T0 - 60 * k))
    broken = runs / "fig4-broken"
    broken.mkdir()
    (broken / "fig4.json").write_text("{not json")
    os.utime(broken, (T0 - 3600, T0 - 3600))


async def engine_line(pilot, screen: JobsScreen) -> None:
    """Wait for the jobs screen's line about the engine (drawn once a second from telemetry)."""
    await wait_until(pilot, lambda: "on time" in screen.query_one("#jobs-engine").text, 10, "the engine line")
    await pilot.pause(0.3)


async def settle(pilot, screen_type: type, key: str) -> None:
    screen = await open_screen(pilot, key, screen_type)
    await wait_until(pilot, lambda: screen.query_one(DataTable).row_count > 0, 20, "the table")
    await pilot.pause(0.5)


@SIZES
def test_demos_screen(snap_compare, here: Path, size: tuple[int, int]) -> None:
    async def run_before(pilot) -> None:
        await settle(pilot, DemosScreen, "d")

    assert snap_compare(replay_app(Path("demos.zarr")), terminal_size=size, run_before=run_before)


@SIZES
def test_episode_details_screen(snap_compare, here: Path, size: tuple[int, int]) -> None:
    async def run_before(pilot) -> None:
        await settle(pilot, DemosScreen, "d")
        await press_keys(pilot, "n", "i")
        details = await wait_screen(pilot, DemoDetailsScreen, 10, "the details")
        await wait_until(pilot, lambda: details.frames is not None and details.episode is not None, 60, "the replay")
        await pilot.pause(0.5)

    assert snap_compare(replay_app(Path("demos.zarr")), terminal_size=size, run_before=run_before)


@SIZES
def test_jobs_screen(snap_compare, here: Path, size: tuple[int, int]) -> None:
    fixed_jobs(Path("runs"))

    async def run_before(pilot) -> None:
        await settle(pilot, JobsScreen, "j")
        await wait_until(pilot, lambda: pilot.app.screen.selected is not None, 10, "the selected job")
        await engine_line(pilot, pilot.app.screen)

    assert snap_compare(replay_app(Path("demos.zarr")), terminal_size=size, run_before=run_before)


@SIZES
def test_train_form(snap_compare, here: Path, size: tuple[int, int]) -> None:
    async def run_before(pilot) -> None:
        screen = await open_screen(pilot, "j", JobsScreen)
        await engine_line(pilot, screen)
        await press_keys(pilot, "t")
        await wait_screen(pilot, TrainForm, 10, "the form")
        await pilot.pause(0.3)

    assert snap_compare(replay_app(Path("demos.zarr")), terminal_size=size, run_before=run_before)


@SIZES
def test_results_screen(snap_compare, here: Path, monkeypatch: pytest.MonkeyPatch, size: tuple[int, int]) -> None:
    fixed_results(Path("runs"))
    monkeypatch.setattr(results_screen, "PUBLISHED_RESULTS", here / "no-published-results")

    async def run_before(pilot) -> None:
        await settle(pilot, ResultsScreen, "g")

    assert snap_compare(replay_app(Path("demos.zarr")), terminal_size=size, run_before=run_before)
