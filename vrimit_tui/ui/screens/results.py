"""The results screen: every training run and Figure 4 bench on disk, as a table and as curves.

A thin view over ``learning.results.scan`` of the runs root and the published ``docs/results``.
A training run shows success against epochs with its 95 % Wilson band; a Figure 4 bench, one row
per number of demos and condition, shows pure BC against BC + augmentation against epochs, or
BC + augmentation against pure BC at equal gradient steps, as the mean over seeds or every seed.
A folder still being written shows as growing; one that cannot be read is listed with its problem.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path
from typing import ClassVar

from rich.text import Text
from textual.app import ComposeResult
from textual.widgets import DataTable, Header

import vrimit_tui
from vrimit_tui.learning.results import (
    BEST_NOTE,
    FIG4_JSON,
    FIG4_LABELS,
    METRICS_JSONL,
    Curve,
    Problem,
    Result,
    ResultError,
    fig4_seed_curves,
    scan,
)
from vrimit_tui.paths import runs_root
from vrimit_tui.ui.columns import Cell, Column, fit, left_out, pick
from vrimit_tui.ui.screens.base import ROW_KEYS, Key, OperatorScreen, bindings, cut
from vrimit_tui.ui.widgets.footer import FittingFooter
from vrimit_tui.ui.widgets.plot import PlotPanel, Series, success_series
from vrimit_tui.ui.widgets.textbox import TextBox

PUBLISHED_RESULTS = Path(vrimit_tui.__file__).resolve().parent.parent / "docs" / "results"
"""The results the project publishes (present in a source checkout)."""
REFRESH_S = 5.0
GROWING_S = 120.0
"""A result folder written to this recently [s] is shown as growing."""
CONDITION_COLORS = {"bc": "yellow", "bc_aug": "cyan", "bc_equal_steps": "magenta"}
X_AXES = ("epoch", "gradient steps")
COLUMNS = (Column("result", 0, widen=4.5), Column("kind", 6), Column("task", 1), Column("demos", 2),
           Column("preset", 7), Column("held-out", 3), Column("final", 4), Column("best*", 8),
           Column("note", 5, widen=9))
"""The results table's columns in table order; at 80 columns result, task, demos, held-out and final fit."""
HELD_OUT_COLUMN = next(i for i, c in enumerate(COLUMNS) if c.label == "held-out")
NOTE_WIDTH = 24
"""A problem's reason is cut to this in the table where it does not fit (the box below has it whole)."""


@dataclass(frozen=True, slots=True)
class Row:
    """One table row: a result, one of a Figure 4 bench's mean curves, or a folder that could not be read."""

    key: str
    result: Result | None
    curve: Curve | None = None
    demos: int | None = None
    """The number of demos a Figure 4 row is about."""
    problem: Problem | None = None


def result_roots() -> list[Path]:
    """The runs root and, in a source checkout, the published results."""
    roots = [runs_root()]
    if PUBLISHED_RESULTS.is_dir() and PUBLISHED_RESULTS.resolve() != roots[0].resolve():
        roots.append(PUBLISHED_RESULTS)
    return roots


def condition_of(label: str) -> str:
    """The Figure 4 condition a curve label names (``pure BC, equal steps, 10 demos`` → ``bc_equal_steps``)."""
    by_length = sorted(FIG4_LABELS.items(), key=lambda kv: -len(kv[1]))
    return next((cond for cond, name in by_length if label.startswith(name)), "")


def demos_of(label: str) -> int | None:
    """The number of demos in a Figure 4 curve label."""
    for part in label.split(", "):
        if part.endswith(" demos") and part.split()[0].isdigit():
            return int(part.split()[0])
    return None


def _interval(curve: Curve, i: int, interval: bool = True) -> str:
    if interval and curve.low and curve.high:
        return f"{curve.success[i]:.2f} [{curve.low[i]:.2f}–{curve.high[i]:.2f}]"
    return f"{curve.success[i]:.2f}"


def best_text(curve: Curve | None, interval: bool = True) -> str:
    if curve is None or curve.best is None:
        return "–"
    x, _ = curve.best
    return f"{_interval(curve, curve.x.index(x), interval)} @{x}"


def final_text(curve: Curve | None, interval: bool = True) -> str:
    if curve is None or not curve.success:
        return "–"
    return _interval(curve, len(curve.success) - 1, interval)


def held_out_text(result: Result, curve: Curve | None, interval: bool = True) -> str:
    test = result.facts.get("held_out_test")
    if isinstance(test, dict):
        lo, hi = test["wilson_95"]
        return f"{test['success_rate']:.2f}" + (f" [{lo:.2f}–{hi:.2f}]" if interval else "")
    held = None if curve is None else curve.held_out  # Figure 4: the mean over seeds of each run's test
    return "–" if held is None else f"{held:.2f}"


def growing_note(result: Result, now_unix_s: float) -> str:
    """``growing`` while its files are being written, ``stopped …`` for a bench left unfinished."""
    name = FIG4_JSON if result.kind == "fig4" else METRICS_JSONL
    try:
        age_s = now_unix_s - (result.path / name).stat().st_mtime
    except OSError:
        return ""
    cells = result.facts.get("cells_done")
    if age_s < GROWING_S:
        return "growing" + (f" ({cells} cells)" if cells else "")
    return f"stopped at {cells} cells" if cells else ""


def build_rows(results: list[Result], problems: list[Problem]) -> list[Row]:
    rows: list[Row] = []
    for r in results:
        rows.append(Row(f"{r.path}", r, r.curves[0] if r.kind == "train" and r.curves else None))
        if r.kind == "fig4":
            for c in r.curves:
                if c.x_name == "epoch" or condition_of(c.label) == "bc_equal_steps":
                    rows.append(Row(f"{r.path}::{c.label}::{c.x_name}", r, c, demos_of(c.label)))
    rows.extend(Row(f"problem:{p.path}", None, problem=p) for p in problems)
    return rows


class ResultsScreen(OperatorScreen):
    """See the module docstring."""

    SCREEN_NAME = "results"
    KEYS: ClassVar[tuple[Key, ...]] = (
        Key("x", "x_axis", "Epochs/steps", "Figure 4: success against epochs, or against gradient steps"),
        Key("m", "seeds", "Mean/seeds", "Figure 4: the mean over seeds, or every seed's run too"),
        *ROW_KEYS,
    )
    BINDINGS: ClassVar = bindings(KEYS)

    def __init__(self, roots: list[Path] | None = None) -> None:
        super().__init__()
        self.roots = roots
        self.rows: list[Row] = []
        self.cells: list[list[Cell]] = []
        self.shown: list[tuple[int, bool]] = []
        """The columns (index, short form?) the table shows at its width."""
        self.x_axis = 0
        self.per_seed = False
        self._rows_key: tuple | None = None
        self._seed_curves: dict[Path, tuple[Curve, ...] | str] = {}

    def compose(self) -> ComposeResult:
        yield Header()
        yield DataTable(id="results-table", cursor_type="row")
        yield TextBox(id="result-facts")
        yield PlotPanel("Success", id="result-plot")
        yield FittingFooter()

    def on_mount(self) -> None:
        self.set_interval(REFRESH_S, self.refresh_results)
        self.refresh_results()

    def on_screen_resume(self) -> None:
        self.refresh_results()

    def on_resize(self) -> None:
        self._fill_table()

    def refresh_results(self) -> None:
        if not self.is_current:
            return
        roots = self.roots if self.roots is not None else result_roots()
        self.host.read_in_background("results", "reading the results", scan, roots, done=self._show)

    def _show(self, found: tuple[list[Result], list[Problem]]) -> None:
        results, problems = found
        self.rows = build_rows(results, problems)
        now = time.time()
        self.cells = [self._cells(row, now) for row in self.rows]
        self._fill_table()

    def _fill_table(self) -> None:
        """Rebuild the table when its rows or the columns that fit its width changed."""
        table = self.query_one(DataTable)
        width = table.size.width - table.styles.scrollbar_size_vertical
        self.shown = fit(COLUMNS, self.cells, width) if self.cells else [(i, False) for i in range(len(COLUMNS))]
        key = (tuple(self.shown), tuple(tuple(c.plain for c, _s in row) for row in self.cells))
        if key != self._rows_key:
            self._rows_key = key
            current = self.selected_key()
            table.clear(columns=True)
            table.add_columns(*(COLUMNS[i].label for i, _short in self.shown))
            for row, row_cells in zip(self.rows, self.cells, strict=True):
                table.add_row(*pick(row_cells, self.shown), key=row.key)
            if current is not None and any(r.key == current for r in self.rows):
                table.move_cursor(row=table.get_row_index(current))
            self._seed_curves.clear()
        self._show_selected()

    def _cells(self, row: Row, now: float) -> list[Cell]:
        if row.problem is not None:
            return [(Text(row.problem.path.name), None), (Text("problem", style="red"), None),
                    *((Text("–"), None) for _ in range(6)),
                    (Text(row.problem.reason, style="red"), Text(cut(row.problem.reason, NOTE_WIDTH), style="red"))]
        r = row.result
        assert r is not None
        c = row.curve
        rates = [(Text(held_out_text(r, c)), Text(held_out_text(r, c, interval=False))),
                 (Text(final_text(c)), Text(final_text(c, interval=False))),
                 (Text(best_text(c)), Text(best_text(c, interval=False)))]
        if r.kind == "fig4" and c is not None:
            name = FIG4_LABELS.get(condition_of(c.label), c.label)
            steps = " (steps)" if c.x_name != "epoch" else ""
            return [(Text(f" └ {name}{steps}", style="dim"), Text(f" └ {name}", style="dim")),
                    (Text(""), None), (Text(""), None), (Text(str(row.demos or "")), None), (Text(""), None),
                    *rates, (Text(f"mean of {len(r.facts.get('seeds', ()))} seed(s)", style="dim"), None)]
        demos = r.facts.get("demos", "–")
        demos_text = ",".join(str(d) for d in demos) if isinstance(demos, list) else str(demos)
        note = growing_note(r, now)
        return [(Text(r.name, style="bold"), None), (Text(r.kind), None), (Text(r.task or "–"), None),
                (Text(demos_text), None), (Text(str(r.facts.get("preset", "–"))), None), *rates,
                (Text(note, style="yellow" if note.startswith("growing") else "dim"), None)]

    def selected_key(self) -> str | None:
        table = self.query_one(DataTable)
        if table.row_count == 0:
            return None
        return table.coordinate_to_cell_key(table.cursor_coordinate).row_key.value

    def selected_row(self) -> Row | None:
        key = self.selected_key()
        return next((r for r in self.rows if r.key == key), None)

    def on_data_table_row_highlighted(self, _event: DataTable.RowHighlighted) -> None:
        self._show_selected()

    def action_x_axis(self) -> None:
        self.x_axis = (self.x_axis + 1) % len(X_AXES)
        self._show_selected()

    def action_seeds(self) -> None:
        self.per_seed = not self.per_seed
        self._show_selected()

    # -- the selected result -------------------------------------------------------------------
    def _show_selected(self) -> None:
        row = self.selected_row()
        facts = self.query_one("#result-facts", TextBox)
        plot = self.query_one("#result-plot", PlotPanel)
        if row is None:
            facts.set(Text(f"no results under {', '.join(str(r) for r in (self.roots or result_roots()))}", "dim"))
            plot.message("train a policy (j, then t) or run `vrimit bench fig4`")
            return
        if row.problem is not None:
            facts.set(Text(f"{row.problem.path}\n{row.problem.reason}", style="red"))
            plot.message("this folder could not be read")
            return
        r = row.result
        assert r is not None
        shown = {k: v for k, v in r.facts.items() if k not in ("held_out_test",)}
        text = Text()
        text.append(f"{r.title}  ", style="bold")
        text.append(str(r.path), style="dim")
        hidden = left_out(COLUMNS, self.cells[self.rows.index(row)], self.shown)
        if hidden:
            text.append(f"\n{hidden}", style="cyan")
        text.append("\n" + ", ".join(f"{k} {v}" for k, v in shown.items()))
        text.append(f"\n* {BEST_NOTE}", style="dim")
        facts.set(text)
        if r.kind == "train":
            c = row.curve
            series = [] if c is None else success_series(c.x, c.success, c.low, c.high)
            plot.border_title = "Success against epochs (95% Wilson band)"
            plot.plot(series, x_label="epoch", y_range=(0.0, 1.0), hlines=[(r.threshold, "green")],
                      empty="no evaluation yet")
            return
        self._plot_fig4(r, row.demos)

    def _plot_fig4(self, r: Result, demos: int | None) -> None:
        plot = self.query_one("#result-plot", PlotPanel)
        counts = sorted({d for d in (demos_of(c.label) for c in r.curves) if d is not None})
        n = demos if demos is not None else (counts[-1] if counts else None)
        x_name = X_AXES[self.x_axis]
        series = []
        if self.per_seed:
            seeds = self._seeds(r)
            if isinstance(seeds, str):
                plot.message(f"per-seed curves unavailable: {seeds}")
                return
            for c in seeds:
                if c.x_name == x_name and demos_of(c.label) == n:
                    color = CONDITION_COLORS.get(condition_of(c.label), "gray")
                    series.append(Series("", c.x, c.success, color, "dot"))
        for c in r.curves:
            if c.x_name == x_name and demos_of(c.label) == n:
                cond = condition_of(c.label)
                color = CONDITION_COLORS.get(cond, "white")
                series.append(Series(FIG4_LABELS.get(cond, c.label), c.x, c.success, color))
        which = "mean and every seed" if self.per_seed else "mean over seeds"
        plot.border_title = f"Figure 4, {n} demos: success against {x_name} ({which}; x, m switch)"
        plot.plot(series, x_label=x_name, y_range=(0.0, 1.0), hlines=[(r.threshold, "green")],
                  empty=f"no curve against {x_name} in this bench")

    def _seeds(self, r: Result) -> tuple[Curve, ...] | str:
        cached = self._seed_curves.get(r.path)
        if cached is None:
            try:
                cached = fig4_seed_curves(r.path)
            except ResultError as exc:
                cached = str(exc)
            self._seed_curves[r.path] = cached
        return cached
