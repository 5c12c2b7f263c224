"""The operator app driven by Textual's Pilot against the real engine process, a real synthetic sender over
UDP and a real store in a temporary folder: what an operator does, and what must then be true."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
from ui_helpers import START_TIMEOUT_S, app_config, wait_engaged, wait_screen, wait_until

from vrimit_tui.engine.process import INTERRUPTED_LABEL
from vrimit_tui.store.store import DemoStore
from vrimit_tui.ui import make_app
from vrimit_tui.ui.keys import press_keys
from vrimit_tui.ui.modals import ChoiceDialog, SaveDialog
from vrimit_tui.ui.screens.teleop import TeleopScreen
from vrimit_tui.ui.widgets.arm_view import ArmView
from vrimit_tui.ui.widgets.joints import JointsPanel
from vrimit_tui.ui.widgets.recording import RecordingPanel

TESTS = Path(__file__).resolve().parent


def episodes(path: Path) -> list:
    if not path.exists():
        return []
    with DemoStore.open(path) as store:
        return store.episodes()


async def test_the_arm_view_and_the_joints_follow_the_moving_hand(tmp_path: Path) -> None:
    app = make_app(app_config(tmp_path / "s.zarr"))
    async with app.run_test(size=(80, 24)) as pilot:
        await wait_engaged(pilot)
        screen = app.screen
        assert isinstance(screen, TeleopScreen)
        q0 = app.telemetry.q_rad.copy()
        arm0, joints0 = screen.query_one(ArmView).text, screen.query_one(JointsPanel).text
        await wait_until(pilot, lambda: np.abs(app.telemetry.q_rad - q0).max() > 0.05, 20, "the joints to move")
        await pilot.pause(0.3)
        assert screen.query_one(ArmView).text != arm0
        assert screen.query_one(JointsPanel).text != joints0


async def test_record_then_save_puts_the_episode_with_its_label_in_the_store(tmp_path: Path) -> None:
    store = tmp_path / "demos.zarr"
    app = make_app(app_config(store, first_seed=40))
    async with app.run_test(size=(80, 24)) as pilot:
        await wait_engaged(pilot)
        await press_keys(pilot, "r")
        await wait_until(pilot, lambda: app.telemetry.pair_count >= 8, 20, "eight pairs recorded")
        await press_keys(pilot, "s")
        await wait_screen(pilot, SaveDialog, 5, "the label prompt")
        await wait_until(pilot, lambda: not app.telemetry.recording, 5, "the recording to stop for the prompt")
        await press_keys(pilot, *"good reach")
        await press_keys(pilot, "enter")
        await wait_until(pilot, lambda: episodes(store), 20, "the saved episode")
        await wait_until(pilot, lambda: app.telemetry.episode_seed == 41, 10, "the next scene")
        panel = app.screen.query_one(RecordingPanel)
        await wait_until(pilot, lambda: "ep-00001" in panel.text, 10, "the recording panel to name the save")
    [info] = episodes(store)
    assert (info.label, info.seed, info.source, info.operator, info.task) == (
        "good reach", 40, "synthetic", "tester", "reach")
    assert info.n_pairs >= 8 and info.status == "kept"


async def test_the_save_prompt_the_panel_and_the_store_agree_on_the_pair_count(tmp_path: Path) -> None:
    import re

    store = tmp_path / "demos.zarr"
    app = make_app(app_config(store))
    async with app.run_test(size=(80, 24)) as pilot:
        await wait_engaged(pilot)
        await press_keys(pilot, "r")
        await wait_until(pilot, lambda: app.telemetry.pair_count >= 8, 20, "eight pairs recorded")
        await press_keys(pilot, "s")  # while recording: the prompt waits for the stop and states the stopped count
        dialog = await wait_screen(pilot, SaveDialog, 10, "the label prompt")
        prompt = int(re.search(r"(\d+) pairs", dialog.summary).group(1))
        panel = app.screen_stack[-2].query_one(RecordingPanel)
        assert "■ stopped" in panel.text and f"{prompt} pairs" in panel.text, (dialog.summary, panel.text)
        assert app.telemetry.pair_count == prompt and not app.telemetry.recording
        await press_keys(pilot, "enter")
        await wait_until(pilot, lambda: episodes(store), 20, "the saved episode")
    [info] = episodes(store)
    assert info.n_pairs == prompt, "the pairs the prompt stated are the pairs saved"


async def test_discard_leaves_the_store_unchanged_and_keeps_the_scene(tmp_path: Path) -> None:
    store = tmp_path / "demos.zarr"
    with DemoStore.open(store, writable=True, create=True):
        pass
    before = sorted(p.relative_to(store) for p in store.rglob("*"))
    app = make_app(app_config(store, first_seed=5))
    async with app.run_test(size=(80, 24)) as pilot:
        await wait_engaged(pilot)
        await press_keys(pilot, "r")
        await wait_until(pilot, lambda: app.telemetry.pair_count >= 3, 20, "three pairs")
        await press_keys(pilot, "x")
        await wait_screen(pilot, ChoiceDialog, 5, "the discard question")
        await press_keys(pilot, "y")
        await wait_until(pilot, lambda: not app.telemetry.has_episode, 10, "the episode to be dropped")
        assert app.telemetry.episode_seed == 5  # the same scene, to try again
    assert episodes(store) == []
    assert sorted(p.relative_to(store) for p in store.rglob("*")) == before


async def test_quitting_while_recording_asks_and_save_stores_the_episode(tmp_path: Path) -> None:
    store = tmp_path / "demos.zarr"
    app = make_app(app_config(store))
    async with app.run_test(size=(80, 24)) as pilot:
        await wait_engaged(pilot)
        await press_keys(pilot, "r")
        await wait_until(pilot, lambda: app.telemetry.pair_count >= 3, 20, "three pairs")
        await press_keys(pilot, "q")
        await wait_screen(pilot, ChoiceDialog, 5, "the quit question")
        await press_keys(pilot, "escape")  # stay
        await wait_screen(pilot, TeleopScreen, 5, "the teleop screen again")
        assert app.telemetry.recording and app.is_running
        await press_keys(pilot, "ctrl+q")  # Textual's own quit key asks too
        await wait_screen(pilot, ChoiceDialog, 5, "the quit question")
        await press_keys(pilot, "s")
        await wait_until(pilot, lambda: not app.is_running, 30, "the app to exit")
    [info] = episodes(store)
    assert info.label == "" and info.n_pairs >= 3


async def test_a_store_of_another_task_is_refused_before_anything_is_recorded(tmp_path: Path) -> None:
    store = tmp_path / "reach.zarr"
    app = make_app(app_config(store))
    async with app.run_test(size=(80, 24)) as pilot:
        await wait_engaged(pilot)
        await press_keys(pilot, "r")
        await wait_until(pilot, lambda: app.telemetry.pair_count >= 3, 20, "three pairs")
        await press_keys(pilot, "s")
        await wait_screen(pilot, SaveDialog, 5, "the label prompt")
        await press_keys(pilot, "enter")
        await wait_until(pilot, lambda: episodes(store), 20, "the reach episode")
        # Switching to pick-and-place with this explicit store is refused, and the engine keeps running.
        await press_keys(pilot, "t")
        await press_keys(pilot, "2")
        await wait_until(pilot, lambda: any("holds reach demos" in str(n.message) for n in app.notices),
                         20, "the refusal")
        assert app.session.task == "reach" and app.session.engine.alive
    pick = make_app(app_config(store, task="pick_place", path=None))
    async with pick.run_test(size=(80, 24)) as pilot:
        await wait_until(pilot, lambda: not pick.is_running, START_TIMEOUT_S, "the app to refuse the store")
    assert pick.return_code == 1
    assert pick.start_error.message == f"{store} holds reach demos; use another --store for pick_place"
    assert len(episodes(store)) == 1


async def test_switching_task_restarts_the_engine_on_the_same_port_into_the_task_s_own_store(
        tmp_path: Path, monkeypatch) -> None:
    monkeypatch.setenv("VRIMIT_RUNS", str(tmp_path))
    app = make_app(app_config(None))
    async with app.run_test(size=(80, 24)) as pilot:
        await wait_engaged(pilot)
        port = app.session.listen[1]
        assert app.session.store_path == tmp_path / "demos-reach.zarr"
        await press_keys(pilot, "r")
        await wait_until(pilot, lambda: app.telemetry.pair_count >= 4, 20, "four pairs recorded")
        await press_keys(pilot, "s")
        await wait_screen(pilot, SaveDialog, 5, "the label prompt")
        await press_keys(pilot, "enter")
        panel = app.screen.query_one(RecordingPanel)
        await wait_until(pilot, lambda: "last saved ep-00001" in panel.text, 20, "the save in the recording panel")
        await press_keys(pilot, "t")
        await press_keys(pilot, "2")
        await wait_until(pilot, lambda: app.session.task == "pick_place" and app.telemetry is not None
                         and np.all(np.isfinite(app.telemetry.object_pos_m)), START_TIMEOUT_S, "the pick scene")
        assert app.session.listen[1] == port
        assert app.session.store_path == tmp_path / "demos-pick_place.zarr"
        await wait_until(pilot, lambda: app.telemetry.engaged, 20, "the hand to engage the new engine")
        assert "last saved" not in panel.text  # that save went into the reach store, not this task's
        # The engine the switch stopped is not an engine that died: no alarm while the app polled through it.
        assert app.sub_title != "ENGINE STOPPED" and not app.session.engine_died

        # One that really dies is said at once.
        os.kill(app.session.engine.pid, signal.SIGKILL)
        await wait_until(pilot, lambda: app.sub_title == "ENGINE STOPPED", 10, "the dead engine to be said")
        assert app.session.engine_died


def test_a_killed_app_leaves_the_episode_in_progress_saved_as_interrupted(tmp_path: Path) -> None:
    store = tmp_path / "demos.zarr"
    proc = subprocess.Popen([sys.executable, str(TESTS / "ui_record_forever.py"), str(store)], cwd=TESTS,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        line = proc.stdout.readline()
        assert line.startswith("RECORDING"), line + proc.stderr.read()
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait()
        deadline = time.monotonic() + 30
        while time.monotonic() < deadline and not episodes(store):
            time.sleep(0.1)
    finally:
        if proc.poll() is None:
            proc.kill()
    [info] = episodes(store)
    assert info.label == INTERRUPTED_LABEL and info.n_pairs >= 3
