"""The results screen over real result folders: the published ones, a run still being written, a broken one."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

from textual.widgets import DataTable
from ui_helpers import wait_until
from ui_screens_helpers import demo_store, open_screen, replay_app

from vrimit_tui.ui.keys import press_keys
from vrimit_tui.ui.screens.results import PUBLISHED_RESULTS, ResultsScreen


def table_rows(screen: ResultsScreen) -> list[list[str]]:
    table = screen.query_one(DataTable)
    return [[str(c) for c in table.get_row_at(r)] for r in range(table.row_count)]


async def test_growing_broken_and_published_results_side_by_side(tmp_path: Path, monkeypatch) -> None:
    runs = tmp_path / "runs"
    shutil.copytree(PUBLISHED_RESULTS / "fig4-reach-sweep", runs / "fig4-reach-sweep")
    growing = runs / "train-reach-growing"
    growing.mkdir()
    (growing / "run.json").write_text(json.dumps({"task": "reach", "demos": 5, "epochs": 2000, "preset": "paper"}))
    (growing / "metrics.jsonl").write_text(
        json.dumps({"event": "train", "epoch": 250, "loss": 0.1}) + "\n"
        + json.dumps({"event": "eval", "epoch": 250, "success_rate": 0.4, "successes": 8, "episodes": 20,
                      "wilson_95": [0.22, 0.61]}) + "\n" + '{"event": "train", "ep')
    broken = runs / "fig4-broken"
    broken.mkdir()
    (broken / "fig4.json").write_text("{not json")
    monkeypatch.setenv("VRIMIT_RUNS", str(runs))
    app = replay_app(demo_store(tmp_path / "demos.zarr"))
    async with app.run_test(size=(200, 40)) as pilot:  # wide enough for every column
        screen = await open_screen(pilot, "g", ResultsScreen)
        await wait_until(pilot, lambda: any(r[0] == "train-reach-growing" for r in table_rows(screen)), 10, "rows")
        rows = {r[0]: r for r in table_rows(screen)}
        run = rows["train-reach-growing"]
        assert run[1:8] == ["train", "reach", "5", "paper", "–", "0.40 [0.22–0.61]", "0.40 [0.22–0.61] @250"]
        assert run[8] == "growing"
        assert rows["fig4-broken"][1] == "problem" and "fig4.json" in rows["fig4-broken"][8]
        assert rows["fig4-reach-sweep"][3] == "10,25,50"
        published = [r for r in rows if r.startswith(("train-strong", "fig4-pick"))]
        assert published, "the published results are listed beside the runs"
        assert rows["train-strong-reach25"][5] == "1.00 [0.96–1.00]", "its held-out test, with its interval"
        # The Figure 4 bench: means against epochs, then every seed, then against gradient steps.
        table = screen.query_one(DataTable)
        table.move_cursor(row=table.get_row_index(str(runs / "fig4-reach-sweep")))
        plot = screen.query_one("#result-plot")
        await wait_until(pilot, lambda: "50 demos: success against epoch (mean over seeds" in plot.border_title,
                         5, "the bench's curves")
        await press_keys(pilot, "m")
        await wait_until(pilot, lambda: "mean and every seed" in plot.border_title, 5, "every seed")
        assert "unavailable" not in plot.text
        await press_keys(pilot, "x")
        await wait_until(pilot, lambda: "against gradient steps" in plot.border_title, 5, "steps")
        assert "gradient steps" in plot.text and "unavailable" not in plot.text
        table.move_cursor(row=table.get_row_index("problem:" + str(broken)))
        await wait_until(pilot, lambda: "could not be read" in plot.text, 5, "the problem")


def headers(screen: ResultsScreen) -> list[str]:
    return [str(c.label) for c in screen.query_one(DataTable).columns.values()]


async def test_the_table_keeps_whole_columns_by_priority_at_80x24_and_shows_more_when_wider(
        tmp_path: Path, monkeypatch) -> None:
    runs = tmp_path / "runs"
    shutil.copytree(PUBLISHED_RESULTS / "train-strong-reach25", runs / "train-reach-20260101-120000")
    shutil.copytree(PUBLISHED_RESULTS / "fig4-reach-sweep", runs / "fig4-reach-sweep")
    monkeypatch.setenv("VRIMIT_RUNS", str(runs))
    app = replay_app(demo_store(tmp_path / "demos.zarr"))
    async with app.run_test(size=(80, 24)) as pilot:
        screen = await open_screen(pilot, "g", ResultsScreen)
        name = "train-reach-20260101-120000"
        await wait_until(pilot, lambda: any(r[0] == name for r in table_rows(screen)), 10, "rows")
        await pilot.pause(0.3)
        assert headers(screen) == ["result", "task", "demos", "held-out", "final"]
        run = {r[0]: r for r in table_rows(screen)}[name]
        assert run[1:] == ["reach", "25", "1.00 [0.96–1.00]", "0.93"], "the held-out test with its interval, whole"
        table = screen.query_one(DataTable)
        assert sum(c.get_render_width(table) for c in table.columns.values()) <= table.size.width
        assert table.max_scroll_x == 0, "nothing to scroll sideways: the columns that do not fit are left out"
        table.move_cursor(row=table.get_row_index(str(runs / name)))
        facts = screen.query_one("#result-facts")
        await wait_until(pilot, lambda: "kind train · final 0.93 [0.86–0.97] · best* 1.00 [0.96–1.00] @500"
                         in facts.text, 5, "the columns left out, and the interval of the shortened final")
        await pilot.resize_terminal(160, 40)
        await wait_until(pilot, lambda: len(headers(screen)) == 9, 5, "every column at 160 wide")
        assert headers(screen) == ["result", "kind", "task", "demos", "preset", "held-out", "final", "best*", "note"]
        await wait_until(pilot, lambda: "kind train" not in facts.text, 5, "nothing left out")


async def test_the_scenario_reads_the_held_out_success_whatever_columns_fit(tmp_path: Path, monkeypatch) -> None:
    from vrimit_tui.ui.scenario import _results_facts

    runs = tmp_path / "runs"
    shutil.copytree(PUBLISHED_RESULTS / "train-strong-reach25", runs / "train-reach-20260101-120000")
    monkeypatch.setenv("VRIMIT_RUNS", str(runs))
    app = replay_app(demo_store(tmp_path / "demos.zarr"))
    async with app.run_test(size=(80, 24)) as pilot:
        screen = await open_screen(pilot, "g", ResultsScreen)
        await wait_until(pilot, lambda: any(r[0] == "train-reach-20260101-120000" for r in table_rows(screen)), 10,
                         "rows")
        facts = _results_facts(app)
        assert facts["held_out_success"] == 1.0, facts
        assert "train-reach-20260101-120000  reach  25  1.00 [0.96–1.00]  0.93" in facts["results_rows"]
