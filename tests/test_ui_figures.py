"""Figures an operator can read: the loop panel says what its skipped count is, the Wilson band is shaded with a
legend (not two dotted lines that read as grid lines), and a demo's jerk is a multiple of its store's median with
a word. The real app over recorded telemetry, real stores and run folders."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import pytest
from textual.widgets import DataTable
from ui_helpers import wait_screen, wait_until
from ui_screens_helpers import demo_store, on_teleop, open_screen, replay_app

from vrimit_tui.store.quality import jerk_text, jerk_word, median_jerk
from vrimit_tui.store.store import DemoStore
from vrimit_tui.ui.keys import press_keys
from vrimit_tui.ui.screens.demo_details import DemoDetailsScreen
from vrimit_tui.ui.screens.demos import DemosScreen
from vrimit_tui.ui.screens.results import ResultsScreen
from vrimit_tui.ui.widgets.latency import MISSED_HINT, LatencyPanel
from vrimit_tui.ui.widgets.plot import BAND_LABEL, BAND_MARKER, PlotPanel


@pytest.fixture(autouse=True)
def runs(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    monkeypatch.setenv("VRIMIT_RUNS", str(tmp_path / "runs"))
    return tmp_path / "runs"


async def test_the_loop_panel_names_missed_ticks_and_explains_them_where_it_has_a_line(tmp_path: Path) -> None:
    app = replay_app(demo_store(tmp_path / "demos.zarr"))
    async with app.run_test(size=(80, 24)) as pilot:
        await on_teleop(pilot)
        await press_keys(pilot, "l", "l")  # guidance → hand → latency
        panel = app.screen.query_one("#latency", LatencyPanel)
        await wait_until(pilot, lambda: "missed ticks" in panel.text, 10, "the latency panel")
        assert " skipped " not in panel.text
        line = next(x for x in panel.text.splitlines() if "missed ticks" in x)
        assert len(line) <= panel.body.content_size.width, (line, panel.body.content_size.width)
    async with replay_app(demo_store(tmp_path / "demos2.zarr")).run_test(size=(120, 50)) as pilot:
        await on_teleop(pilot)
        wide = pilot.app.screen.query_one("#latency-wide", LatencyPanel)
        await wait_until(pilot, lambda: MISSED_HINT in wide.text, 10, "the hint in the roomy panel")
        assert len(MISSED_HINT) <= wide.body.content_size.width


async def test_the_wilson_band_is_shaded_and_in_the_legend(tmp_path: Path, runs: Path) -> None:
    run = runs / "train-reach-20260101-120000"  # 20 rollouts per evaluation: a band that is wide
    run.mkdir(parents=True)
    (run / "run.json").write_text(json.dumps({"task": "reach", "demos": 5, "epochs": 500, "preset": "paper"}))
    evals = [(100, 8, [0.22, 0.61]), (300, 12, [0.39, 0.78]), (500, 14, [0.48, 0.85])]
    (run / "metrics.jsonl").write_text("".join(json.dumps(
        {"event": "eval", "epoch": e, "success_rate": k / 20, "successes": k, "episodes": 20, "wilson_95": w}) + "\n"
        for e, k, w in evals))
    app = replay_app(demo_store(tmp_path / "demos.zarr"))
    async with app.run_test(size=(80, 24)) as pilot:
        screen = await open_screen(pilot, "g", ResultsScreen)
        await wait_until(pilot, lambda: screen.query_one(DataTable).row_count > 0, 10, "the table")
        table = screen.query_one(DataTable)
        table.move_cursor(row=table.get_row_index(str(run)))
        plot = screen.query_one("#result-plot", PlotPanel)
        await wait_until(pilot, lambda: BAND_LABEL in plot.text, 10, "the band's legend")
        assert plot.text.count(BAND_MARKER) > 2, "the band shaded, beyond its legend: " + plot.text
        assert "•" not in plot.text, "no dotted bounds that read as grid lines"


def test_jerk_reads_as_a_multiple_of_the_store_median_with_a_word(tmp_path: Path) -> None:
    assert [jerk_word(r) for r in (0.5, 1.0, 2.0, 4.0)] == ["smooth", "typical", "jerky", "very jerky"]
    assert jerk_text(2000.0, 1000.0) == "2.0× median, jerky" and jerk_text(None, 1000.0) == "–"
    with DemoStore.open(demo_store(tmp_path / "demos.zarr", seeds=range(1, 2))) as store:
        [base] = store.episodes()

    def info(jerk: float | None, task: str = "reach", status: str = "kept"):
        return replace(base, task=task, status=status, quality=replace(base.quality, jerk_rms_rad_s3=jerk))

    infos = [info(1000.0), info(3000.0), info(2000.0), info(None), info(9e9, status="discarded"),
             info(1.0, task="pick_place")]
    assert median_jerk(infos, "reach") == 2000.0, "the kept demos of the task that have a jerk"
    assert median_jerk(infos, "pick_place") == 1.0 and median_jerk(infos, "stack") is None


async def test_the_demos_table_and_the_details_give_jerk_against_the_median(tmp_path: Path) -> None:
    store = demo_store(tmp_path / "demos.zarr", seeds=range(1, 6))
    app = replay_app(store)
    async with app.run_test(size=(80, 24)) as pilot:
        screen = await open_screen(pilot, "d", DemosScreen)
        table = screen.query_one(DataTable)
        await wait_until(pilot, lambda: table.row_count == 5, 10, "the episodes")
        await pilot.pause(0.3)
        headers = [str(c.label) for c in table.columns.values()]
        assert headers[:3] == ["id", "status", "ok"] and "jerk" in headers and "lost s" not in headers, headers
        assert table.max_scroll_x == 0, "the columns fit 80 wide: the rest are left out, not cut"
        jerk = [str(table.get_row_at(r)[headers.index("jerk")]) for r in range(5)]
        assert all(j.endswith("×") for j in jerk) and "1.0×" in jerk, jerk  # the median demo is 1.0×
        await press_keys(pilot, *"s" * 11)  # sorting by "lost s" brings that column in
        await wait_until(pilot, lambda: "lost s" in [str(c.label) for c in table.columns.values()], 5, "lost s")
        assert table.max_scroll_x == 0
        await press_keys(pilot, "i")
        details = await wait_screen(pilot, DemoDetailsScreen, 10, "the details")
        meta = details.query_one("#episode-meta").text
        assert "× median, typical" in meta and "rad/s³" not in meta, meta
