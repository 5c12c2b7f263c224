"""The jobs screen: augmentation, training and evaluation jobs, their progress, loss and success curves.

A thin view over ``jobs.JobBoard``: a job is a process of its own running the ``vrimit`` command
(at nice 19, in its own session), so it keeps running when the app exits or the SSH link drops,
and this screen finds it again from its folder under the runs root. Every board call runs on the
app's session thread; the screen re-reads the jobs once a second and the selected job's curves
from its run folder (``metrics.jsonl``: the loss, and success against epochs with its Wilson band).
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import ClassVar

from rich.text import Text
from textual.app import ComposeResult
from textual.containers import Horizontal
from textual.widgets import DataTable, Header

from vrimit_tui.engine.telemetry import Telemetry
from vrimit_tui.jobs.board import JobBoard
from vrimit_tui.jobs.record import JobRecord
from vrimit_tui.jobs.specs import AUGMENTED_STORE, Checkpoint, JobSpec, find_checkpoints
from vrimit_tui.jobs.status import JobStatus
from vrimit_tui.learning.data import DemoCounts
from vrimit_tui.paths import runs_root
from vrimit_tui.ui.columns import CELL_PADDING
from vrimit_tui.ui.format import duration
from vrimit_tui.ui.modals import ChoiceDialog
from vrimit_tui.ui.screens.base import ROW_KEYS, Key, OperatorScreen, bindings, cut
from vrimit_tui.ui.screens.job_forms import AugmentForm, EvalForm, TrainForm
from vrimit_tui.ui.widgets.footer import FittingFooter
from vrimit_tui.ui.widgets.plot import PlotPanel, Series, success_series
from vrimit_tui.ui.widgets.textbox import TextBox

REFRESH_S = 1.0
"""How often the jobs and the selected job's curves are re-read [s]."""
ENGINE_LINE_S = 1.0
STATE_STYLES = {"starting": "yellow", "running": "bold cyan", "cancelling": "yellow", "done": "green",
                "cancelled": "yellow", "failed": "bold red", "died": "red"}
BAR_CELLS = 20
COLUMNS = ("job", "state", "progress", "ETA", "what")
WHAT_WIDTH = 48
"""The table's last column is cut to this, or to the room the terminal leaves (the box below has it whole)."""
MIN_WHAT_WIDTH = 12
SUCCESS_THRESHOLD = 0.9
"""Drawn on the success plot: the success rate the Figure 4 bench counts as solving the task."""
Collected = tuple[list[JobStatus], JobStatus | None, dict[Path, str]]
"""One read of the board: every job, the selected one with its curves, and the folders that cannot be read."""


def progress_text(s: JobStatus) -> str:
    """``1250/2000 ep`` (training), ``12/20 eval`` (an evaluation's rollouts), or the state."""
    step = s.step
    if step is None:
        return "–"
    if step.phase in ("eval", "test") and s.active:
        return f"{step.done}/{step.total} {'test' if step.phase == 'test' else 'eval'}"
    if s.epoch is not None:
        return f"{s.epoch[0]}/{s.epoch[1]} ep"
    if step.phase == "augment":
        return "stage 2"
    return f"{step.done}/{step.total}"


def eta_text(s: JobStatus) -> str:
    """``4:10``, ``≥4:10`` while the evaluations to come are not timed yet, ``–`` without an estimate."""
    if s.eta_s is None:
        return "–"
    return ("≥" if s.eta_partial else "") + duration(s.eta_s)


def count_text(statuses: list[JobStatus]) -> str:
    """``1 running (nice 19), 2 finished (1 failed)``: an ended job counts as finished, whatever its end."""
    running = sum(1 for s in statuses if s.active)
    failed = sum(1 for s in statuses if s.state in ("failed", "died"))
    finished = len(statuses) - running
    text = f"{running} running" + (" (nice 19)" if running else "") + f", {finished} finished"
    return text + (f" ({failed} failed)" if failed else "")


def bar(done: int, total: int, cells: int = BAR_CELLS) -> str:
    filled = 0 if total <= 0 else min(cells, round(cells * done / total))
    return "█" * filled + "░" * (cells - filled)


def detail_text(s: JobStatus) -> Text:
    """The selected job: what it is, a progress bar (epochs, rollouts, ETA), and its outcome."""
    r = s.record
    out = Text()
    out.append(f"{r.id}", style="bold")
    out.append(f"  {s.state}", style=STATE_STYLES.get(s.state, ""))
    out.append(f"  {r.describe}", style="dim")
    line = Text("\n")
    if s.epoch is not None:
        done, total = s.epoch
        line.append(f"epoch {done}/{total} ")
        line.append(bar(done, total), style="cyan")
    step = s.step
    if step is not None and step.phase in ("eval", "test", "augment"):
        what = {"eval": "evaluating", "test": "held-out test", "augment": "stage 2: drawing pairs"}[step.phase]
        line.append(f"  {what} {step.done}/{step.total}" if step.phase != "augment" else f"  {what}")
    if s.eta_s is not None:
        line.append(f"  ETA {eta_text(s)}" + (" + evaluations" if s.eta_partial else ""))
    line.append(f"  {duration(s.elapsed_s)} {'so far' if s.active else 'in all'}", style="dim")
    out.append_text(line)
    if s.outcome:
        out.append(f"\n{s.outcome}", style="red" if s.state in ("failed", "died") else "")
    if s.problem:
        out.append(f"\n{s.problem}", style="yellow")
    return out


class JobsScreen(OperatorScreen):
    """See the module docstring."""

    SCREEN_NAME = "jobs"
    KEYS: ClassVar[tuple[Key, ...]] = (
        Key("t", "train", "Train", "train: start a training job (a form with working defaults)"),
        Key("a", "augment", "Augment", "augment: start an augmentation job (BC + IBC, then new pairs)"),
        Key("v", "evaluate", "Evaluate", "evaluate: roll out a checkpoint found on disk"),
        Key("c", "cancel", "Cancel", "cancel the selected job (asks: stop at a checkpoint, or kill now)"),
        Key("u", "resume", "Resume", "resume the selected stopped training or augmentation from its checkpoint"),
        *ROW_KEYS,
    )
    BINDINGS: ClassVar = bindings(KEYS)

    def __init__(self, root: Path | None = None) -> None:
        super().__init__()
        self.board = JobBoard(runs_root() if root is None else root)
        self.statuses: list[JobStatus] = []
        self.selected: JobStatus | None = None
        self._rows_key: tuple | None = None
        self._engine_shown = -ENGINE_LINE_S
        self._busy = False
        self._told: set[Path] = set()

    def compose(self) -> ComposeResult:
        yield Header()
        yield TextBox(id="jobs-engine")
        yield DataTable(id="jobs-table", cursor_type="row")
        yield TextBox(id="job-detail")
        with Horizontal(id="job-plots"):
            yield PlotPanel("Loss", id="loss-plot")
            yield PlotPanel("Success (95% Wilson band)", id="success-plot")
        yield FittingFooter()

    def on_mount(self) -> None:
        self.query_one(DataTable).add_columns(*COLUMNS)
        self.query_one("#jobs-engine", TextBox).set(Text(f"jobs under {self.board.root}", style="dim"))
        self.query_one("#job-detail", TextBox).set(Text("no job yet: t trains, a augments, v evaluates", style="dim"))
        self.set_interval(REFRESH_S, self.refresh_jobs)
        self.refresh_jobs()

    def on_screen_resume(self) -> None:
        self.refresh_jobs()

    def on_resize(self) -> None:
        self.refresh_jobs()

    # -- reading -------------------------------------------------------------------------------
    def refresh_jobs(self) -> None:
        """Re-read every job and the selected one's curves (on the session thread)."""
        if not self.is_current or self._busy:
            return
        self._busy = True
        selected = self.selected_id()
        self.host.read_in_background("jobs", "reading the jobs", self._collect, selected, done=self._show)

    def _collect(self, selected: str | None) -> Collected:
        try:
            statuses = self.board.refresh()
            chosen = selected if selected is not None else (statuses[0].record.id if statuses else None)
            return statuses, None if chosen is None else self.board.status(chosen, curves=True), self.board.unreadable
        finally:
            self._busy = False

    def _show(self, result: Collected) -> None:
        self.statuses, self.selected, unreadable = result
        for folder, reason in unreadable.items():
            if folder not in self._told:
                self._told.add(folder)
                self.notify(f"{folder}: {reason}", title="A job folder cannot be read", severity="warning")
        table = self.query_one(DataTable)
        rows = [(s.record.id, s.state, progress_text(s), eta_text(s))
                for s in self.statuses]
        widths = [max([len(h), *(len(r[i]) for r in rows)]) + CELL_PADDING for i, h in enumerate(COLUMNS[:-1])]
        room = table.size.width - table.styles.scrollbar_size_vertical - sum(widths) - CELL_PADDING
        what_width = max(MIN_WHAT_WIDTH, min(WHAT_WIDTH, room))
        rows = [(*row, cut(s.outcome or s.record.describe, what_width)) for s, row in zip(self.statuses, rows,
                                                                                          strict=True)]
        if rows != self._rows_key:
            self._rows_key = rows
            current = self.selected_id()
            table.clear()
            for s, row in zip(self.statuses, rows, strict=True):
                cells = [Text(c) for c in row]
                cells[1] = Text(s.state, style=STATE_STYLES.get(s.state, ""))
                table.add_row(*cells, key=s.record.id)
            if current is not None and any(s.record.id == current for s in self.statuses):
                table.move_cursor(row=table.get_row_index(current))
        self._show_selected()

    def _show_selected(self) -> None:
        s = self.selected
        detail = self.query_one("#job-detail", TextBox)
        loss = self.query_one("#loss-plot", PlotPanel)
        success = self.query_one("#success-plot", PlotPanel)
        if s is None:
            return
        detail.set(detail_text(s))
        if s.record.kind == "eval":
            loss.message("an evaluation trains nothing")
            success.message("an evaluation's result is the line above")
            return
        loss.plot([Series(label, x, y, color) for (label, x, y), color in zip(s.losses, ("cyan", "magenta"),
                                                                                strict=False)],
                  x_label="epoch", y_log=True, empty="no loss logged yet")
        if s.record.kind == "augment":
            success.message("an augmentation is not evaluated: train on its pairs to see success")
            return
        c = s.success
        series = [] if c is None else success_series(c.x, c.success, c.low, c.high)
        success.plot(series, x_label="epoch", y_range=(0.0, 1.0), hlines=[(SUCCESS_THRESHOLD, "green")],
                     empty="no evaluation yet")

    def show(self, t: Telemetry) -> None:
        """The engine's loop while jobs run (they are niced so that it stays on time)."""
        now = time.monotonic()
        if not self.is_mounted or now - self._engine_shown < ENGINE_LINE_S:
            return
        self._engine_shown = now
        line = Text(f"{self.board.root}: {count_text(self.statuses)} · engine loop ", style="dim")
        on_time = t.on_time_fraction
        line.append("–" if on_time != on_time else f"{100 * on_time:.1f}% on time",
                    style="green" if on_time >= 0.99 else "yellow")
        self.query_one("#jobs-engine", TextBox).set(line)

    def selected_id(self) -> str | None:
        table = self.query_one(DataTable)
        if table.row_count == 0:
            return None
        return table.coordinate_to_cell_key(table.cursor_coordinate).row_key.value

    def on_data_table_row_highlighted(self, event: DataTable.RowHighlighted) -> None:
        if self.selected is None or event.row_key.value != self.selected.record.id:
            self.refresh_jobs()

    # -- starting ------------------------------------------------------------------------------
    def _counts(self) -> DemoCounts | None:
        summary = self.host.store_summary
        return None if summary is None or not summary.exists else summary.counts

    def _newest_augmented(self, task: str) -> Path | None:
        for s in self.statuses:
            r = s.record
            if r.kind == "augment" and r.task == task and s.state == "done" and r.run_dir is not None:
                return r.run_dir / AUGMENTED_STORE
        return None

    def action_train(self) -> None:
        session = self.host.session
        self.app.push_screen(TrainForm(session.task, session.store_path, self._counts(),
                                       self._newest_augmented(session.task)), self._start)

    def action_augment(self) -> None:
        session = self.host.session
        self.app.push_screen(AugmentForm(session.task, session.store_path, self._counts()), self._start)

    def action_evaluate(self) -> None:
        self.host.call_session("finding checkpoints", find_checkpoints, [self.board.root], done=self._eval_form)

    def _eval_form(self, checkpoints: list[Checkpoint]) -> None:
        self.app.push_screen(EvalForm(self.host.session.task, checkpoints), self._start)

    def _start(self, spec: JobSpec | None) -> None:
        if spec is None:
            return
        self.host.call_session(f"starting the {spec.kind} job", self.board.start, spec, done=self._started)

    def _started(self, record: JobRecord) -> None:
        self.notify(f"started {record.id}", timeout=4)
        self._select_when_listed(record.id)

    def _select_when_listed(self, job_id: str) -> None:
        def pick(result: Collected) -> None:
            self._show(result)
            table = self.query_one(DataTable)
            if any(s.record.id == job_id for s in self.statuses):
                table.move_cursor(row=table.get_row_index(job_id))
                self.refresh_jobs()

        self._busy = True
        self.host.read_in_background("jobs", "reading the jobs", self._collect, job_id, done=pick)

    # -- stopping and resuming -----------------------------------------------------------------
    def _selected_status(self) -> JobStatus | None:
        job_id = self.selected_id()
        status = next((s for s in self.statuses if s.record.id == job_id), None)
        if status is None:
            self.notify("no job selected", severity="warning")
        return status

    def action_cancel(self) -> None:
        s = self._selected_status()
        if s is None:
            return
        if not s.active:
            self.notify(f"{s.record.id} is not running ({s.state})")
            return
        what = "saves its checkpoint first (resumable)" if s.record.kind != "eval" else "ends its rollouts"
        self.app.push_screen(ChoiceDialog(f"Stop {s.record.id}?", {
            "y": ("stop", f"stop at its next safe point: it {what}"),
            "k": ("kill", "kill it and its workers now (the last checkpoint on disk stays valid)"),
        }), lambda answer: self._cancel(s.record.id, answer))

    def _cancel(self, job_id: str, answer: str | None) -> None:
        if answer in ("stop", "kill"):
            self.host.call_session("cancelling", self._do_cancel, job_id, answer == "kill",
                                  done=lambda _r: self.notify(f"asked {job_id} to stop"))

    def _do_cancel(self, job_id: str, force: bool) -> None:
        self.board.cancel(job_id, force=force)

    def action_resume(self) -> None:
        s = self._selected_status()
        if s is None:
            return
        if not s.resumable:
            self.notify(f"{s.record.id} has nothing to resume ({s.state})", severity="warning")
            return
        self.host.call_session("resuming", self.board.resume, s.record.id, done=self._started)
