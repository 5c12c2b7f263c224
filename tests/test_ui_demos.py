"""The demos screen against a real store: what an operator does there, and exactly what the store then says."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from store_helpers.episodes import make_episode, same_data
from store_helpers.writer import hold_lock
from textual.content import Content
from textual.widgets import DataTable
from ui_helpers import wait_screen, wait_until
from ui_screens_helpers import demo_store, notifications, open_screen, replay_app, type_into

from vrimit_tui.store.store import DemoStore
from vrimit_tui.tasks.reach import ReachTask
from vrimit_tui.ui.keys import press_keys
from vrimit_tui.ui.modals import ChoiceDialog
from vrimit_tui.ui.screens.demo_details import DemoDetailsScreen
from vrimit_tui.ui.screens.demos import DemosScreen
from vrimit_tui.ui.screens.dialogs import FilterDialog, LineDialog
from vrimit_tui.ui.widgets.arm_view import ArmView
from vrimit_tui.ui.widgets.plot import PlotPanel

WAIT_S = 30.0
"""How long a store change may take to show (a busy machine; the waits end as soon as it shows)."""
REPLAY_TIMEOUT_S = 60.0
"""The replay's worker process imports PyBullet and the store on a busy machine."""


def records(path: Path) -> dict[str, dict]:
    with DemoStore.open(path) as store:
        return {i.id: i.to_json() for i in store.episodes()}


def rows(screen: DemosScreen) -> list[str]:
    table = screen.query_one(DataTable)
    return [table.coordinate_to_cell_key((r, 0)).row_key.value for r in range(table.row_count)]


async def demos_screen(pilot, count: int) -> DemosScreen:
    screen = await open_screen(pilot, "d", DemosScreen)
    await wait_until(pilot, lambda: len(rows(screen)) == count, 20, f"{count} rows")
    return screen


@pytest.fixture(autouse=True)
def runs(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    monkeypatch.setenv("VRIMIT_RUNS", str(tmp_path / "runs"))
    return tmp_path / "runs"


async def test_label_discard_and_restore_change_exactly_that_in_the_store(tmp_path: Path) -> None:
    store = demo_store(tmp_path / "demos.zarr")
    before = records(store)
    app = replay_app(store)
    async with app.run_test(size=(120, 40)) as pilot:
        screen = await demos_screen(pilot, 5)
        await press_keys(pilot, "n")
        await press_keys(pilot, "l")
        dialog = await wait_screen(pilot, LineDialog, 5, "the label")
        await type_into(pilot, dialog.query_one("Input"), "fine grasp")
        await press_keys(pilot, "enter")
        await wait_until(pilot, lambda: records(store)["ep-00002"]["label"] == "fine grasp", WAIT_S, "the label saved")
        await press_keys(pilot, "n", "x")
        await wait_until(pilot, lambda: records(store)["ep-00003"]["status"] == "discarded", WAIT_S, "the discard")
        after_discard = records(store)
        await wait_until(pilot, lambda: "discarded" in screen.query_one("#demos-summary").text
                         and screen.view.every == screen.view.shown and
                         any(i.status == "discarded" for i in screen.view.shown), WAIT_S, "the table to show it")
        await press_keys(pilot, "u")
        await wait_until(pilot, lambda: records(store)["ep-00003"]["status"] == "kept", WAIT_S, "the restore")
    assert after_discard["ep-00003"] == {**before["ep-00003"], "status": "discarded"}
    after = records(store)
    assert after["ep-00002"] == {**before["ep-00002"], "label": "fine grasp"}
    assert {k: v for k, v in after.items() if k != "ep-00002"} == {k: v for k, v in before.items() if k != "ep-00002"}


async def test_compact_says_what_goes_then_drops_exactly_the_discarded(tmp_path: Path) -> None:
    store = demo_store(tmp_path / "demos.zarr")
    app = replay_app(store)
    async with app.run_test(size=(120, 40)) as pilot:
        screen = await demos_screen(pilot, 5)
        for _ in range(2):
            await press_keys(pilot, "n", "x")
            target = screen.selected_id()
            await wait_until(pilot, lambda t=target: records(store)[t]["status"] == "discarded", WAIT_S, "a discard")
            await press_keys(pilot, "n")
        await press_keys(pilot, "c")
        dialog = await wait_screen(pilot, ChoiceDialog, WAIT_S, "the ask")
        assert "2 discarded episode(s) (ep-00002, ep-00004)" in dialog.question and "kB go for good" in dialog.question
        assert "3 kept stay" in dialog.question
        await press_keys(pilot, "y")
        await wait_until(pilot, lambda: sorted(records(store)) == ["ep-00001", "ep-00003", "ep-00005"], 20,
                         "the compaction")
        await wait_until(pilot, lambda: rows(screen) == ["ep-00001", "ep-00003", "ep-00005"], WAIT_S, "the table")
    with DemoStore.open(store) as s:
        for episode_id, seed in (("ep-00001", 1), ("ep-00003", 3), ("ep-00005", 5)):
            assert same_data(s.get_episode(episode_id), make_episode(seed)) == []


async def test_a_write_waits_while_the_engine_holds_the_lock_for_a_save(tmp_path: Path) -> None:
    store = demo_store(tmp_path / "demos.zarr")
    app = replay_app(store)
    async with app.run_test(size=(80, 24)) as pilot:
        await demos_screen(pilot, 5)
        holder = hold_lock(store, 1.0)
        await press_keys(pilot, "x")
        await wait_until(pilot, lambda: records(store)["ep-00001"]["status"] == "discarded", 15, "the discard")
        holder.wait(10)
        assert not [n for n in app.notices if n.severity == "error"], notifications(pilot)


async def test_filter_sort_and_export_of_the_kept_episodes(tmp_path: Path, runs: Path) -> None:
    store = demo_store(tmp_path / "demos.zarr")
    with DemoStore.open(store, writable=True) as s:
        s.discard("ep-00004")
    app = replay_app(store)
    async with app.run_test(size=(120, 40)) as pilot:
        screen = await demos_screen(pilot, 5)
        await press_keys(pilot, "f")
        dialog = await wait_screen(pilot, FilterDialog, 5, "filter")
        await type_into(pilot, dialog.query_one("#status"), "discarded")
        await press_keys(pilot, "enter")
        await wait_until(pilot, lambda: rows(screen) == ["ep-00004"], WAIT_S, "only the discarded one")
        await press_keys(pilot, "f")
        dialog = await wait_screen(pilot, FilterDialog, 5, "filter")
        await type_into(pilot, dialog.query_one("#status"), "kept")
        await press_keys(pilot, "enter")
        await wait_until(pilot, lambda: len(rows(screen)) == 4, WAIT_S, "the kept ones")
        await press_keys(pilot, "s", "s", "r")  # status, then success; reversed
        await wait_until(pilot, lambda: "sort: ok ▼" in screen.query_one("#demos-summary").text, 5, "the sort")
        assert [r for r in rows(screen)] == ["ep-00001", "ep-00002", "ep-00005", "ep-00003"], "yes before no"
        await press_keys(pilot, "w")
        dialog = await wait_screen(pilot, LineDialog, 5, "export")
        dest = tmp_path / "export.zarr"
        await type_into(pilot, dialog.query_one("Input"), str(dest))
        await press_keys(pilot, "enter")
        await wait_until(pilot, lambda: any("exported 4 episode(s)" in n for n in notifications(pilot)), 20,
                         "the export")
    assert sorted(records(dest)) == ["ep-00001", "ep-00002", "ep-00003", "ep-00005"]


async def test_details_plot_the_joints_and_replay_the_scene_at_real_speed(tmp_path: Path) -> None:
    store = demo_store(tmp_path / "demos.zarr", seeds=range(7, 9))
    app = replay_app(store)
    async with app.run_test(size=(100, 30)) as pilot:
        await demos_screen(pilot, 2)
        await press_keys(pilot, "i")
        details = await wait_screen(pilot, DemoDetailsScreen, 10, "the details")
        assert "seed 7" in details.query_one("#episode-meta").text
        plot = details.query_one("#joint-plot", PlotPanel)
        await wait_until(pilot, lambda: "t [s]" in plot.text, WAIT_S, "the joint plot")
        assert any(ord(ch) > 0x2800 for ch in plot.text), "braille curves: " + plot.text
        await wait_until(pilot, lambda: details.frames is not None or details.replay_error, REPLAY_TIMEOUT_S,
                         "the replay")
        assert details.replay_error is None and details.result.scene == "reach"
        np.testing.assert_allclose(details.frames.goal_pos_m[0], ReachTask().sample_target(7))
        arm = details.query_one(ArmView)
        first = arm.text
        await press_keys(pilot, "p")
        await wait_until(pilot, lambda: details.frame >= 3 and arm.text != first, 5, "the arm to move")
        assert details.playing
        await wait_until(pilot, lambda: not details.playing, WAIT_S, "the replay to end")
        assert details.frame == len(details.frames) - 1
        verdict = f"reach {'succeeded' if details.info.success else 'failed'}"
        assert Content.from_markup(arm.border_subtitle).plain.endswith(f" · {verdict}"), arm.border_subtitle
        await press_keys(pilot, "b")
        await wait_screen(pilot, DemosScreen, 5, "the demos again")
