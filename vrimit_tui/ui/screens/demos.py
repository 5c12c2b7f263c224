"""The demos screen: the store's episodes with their quality figures; label, discard, restore, compact, export.

A thin view over ``DemoStore``: the table is read without the lock (every couple of seconds, and
after each change), and every change goes through the store's own API with its writer lock,
waiting briefly when the engine holds the lock for a save (``store.maintenance.writing``). Store
work runs on the app's session thread, in order, never on the event loop.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, ClassVar

from rich.text import Text
from textual.app import ComposeResult
from textual.widgets import DataTable, Header

from vrimit_tui.errors import StoreError
from vrimit_tui.paths import runs_root
from vrimit_tui.store.episode import EpisodeInfo
from vrimit_tui.store.maintenance import reclaimable_bytes, writing
from vrimit_tui.store.quality import jerk_ratio, median_jerk
from vrimit_tui.store.store import DemoStore
from vrimit_tui.ui.columns import Column as FitColumn
from vrimit_tui.ui.columns import fit, pick
from vrimit_tui.ui.modals import ChoiceDialog, label_problem
from vrimit_tui.ui.screens.base import ROW_KEYS, Key, OperatorScreen, bindings, cut
from vrimit_tui.ui.screens.dialogs import DemoFilter, FilterDialog, LineDialog
from vrimit_tui.ui.widgets.footer import FittingFooter
from vrimit_tui.ui.widgets.textbox import TextBox

REFRESH_S = 2.0
"""How often the table re-reads the store [s] (the engine saves into it meanwhile)."""


@dataclass(frozen=True, slots=True)
class Column:
    """A table column: its header, how a cell reads, and the key it sorts by."""

    name: str
    priority: int
    """Kept at a narrow width before the higher numbers (the column sorted by is always kept)."""
    cell: Callable[[EpisodeInfo, Mapping[str, float | None]], str]
    sort: Callable[[EpisodeInfo], Any]


def _num(value: float | None, fmt: str) -> str:
    return "–" if value is None else fmt.format(value)


COLUMNS: tuple[Column, ...] = (
    Column("id", 0, lambda i, _m: i.id, lambda i: i.id),
    Column("status", 1, lambda i, _m: i.status, lambda i: i.status),
    Column("ok", 2, lambda i, _m: {True: "yes", False: "no", None: "–"}[i.success],
           lambda i: (i.success is None, i.success)),
    Column("task", 5, lambda i, _m: i.task, lambda i: i.task),
    Column("pairs", 4, lambda i, _m: str(i.n_pairs), lambda i: i.n_pairs),
    Column("dur s", 3, lambda i, _m: f"{i.duration_s:.1f}", lambda i: i.duration_s),
    Column("label", 6, lambda i, _m: cut(i.label, 16) or "–", lambda i: i.label),
    Column("operator", 10, lambda i, _m: cut(i.operator, 10) or "–", lambda i: i.operator),
    Column("path rad", 9, lambda i, _m: f"{i.quality.path_length_rad:.2f}", lambda i: i.quality.path_length_rad),
    Column("jerk", 7, lambda i, m: _num(jerk_ratio(i.quality.jerk_rms_rad_s3, m.get(i.task)), "{:.1f}×"),
           lambda i: (i.quality.jerk_rms_rad_s3 is None, i.quality.jerk_rms_rad_s3 or 0.0)),
    Column("idle", 8, lambda i, _m: f"{100 * i.quality.idle_fraction:.0f}%", lambda i: i.quality.idle_fraction),
    Column("lost s", 11, lambda i, _m: f"{i.quality.lost_s:.2f}", lambda i: i.quality.lost_s),
)
"""The table's columns (quality figures: joint path length, RMS jerk as a multiple of the median of the store's
kept demos of its task, idle share, time the hand was lost). A cell reads the episode and those medians."""
STATUS_COLUMN = 1


@dataclass(frozen=True, slots=True)
class StoreView:
    """One read of the store: every episode, the ones the filter shows, and who writes to it now."""

    path: Path
    every: tuple[EpisodeInfo, ...]
    shown: tuple[EpisodeInfo, ...]
    writer: str | None
    error: str | None = None
    median_jerk: Mapping[str, float | None] = field(default_factory=dict)
    """Each task's median RMS jerk over the store's kept demos (what the jerk column is a multiple of)."""


def read_store(path: Path, flt: DemoFilter) -> StoreView:
    """Read the store's episodes without its lock (a missing or damaged store reads as its problem)."""
    if not path.exists():
        return StoreView(path, (), (), None, "no episodes yet (the store is created on the first save)")
    try:
        with DemoStore.open(path) as store:
            every = tuple(store.episodes())
            shown = tuple(store.episodes(**flt.store_filters()))
            writer = store.writer()
    except StoreError as exc:
        return StoreView(path, (), (), None, exc.message)
    medians = {task: median_jerk(every, task) for task in {i.task for i in every}}
    return StoreView(path, every, shown, writer.describe() if writer is not None else None, median_jerk=medians)


class DemosScreen(OperatorScreen):
    """See the module docstring."""

    SCREEN_NAME = "demos"
    KEYS: ClassVar[tuple[Key, ...]] = (
        Key("l", "label", "Label", "label the selected episode"),
        Key("x", "discard", "Discard", "discard the selected episode (kept on disk until compact)"),
        Key("u", "restore", "Restore", "restore the selected discarded episode"),
        Key("c", "compact", "Compact", "compact: drop the discarded episodes for good (asks, saying what goes)"),
        Key("w", "export", "Export", "export the kept episodes (matching the filter) to a new store"),
        Key("i", "details", "Details", "details of the selected episode: metadata, joint plot, replay (or Enter)"),
        Key("f", "filter", "Filter", "filter by task, label, success, kept/discarded"),
        Key("s", "sort", "Sort", "sort by the next column"),
        Key("r", "reverse", "Reverse", "reverse the sort order", show=False),
        *ROW_KEYS,
    )
    BINDINGS: ClassVar = bindings(KEYS)

    def __init__(self) -> None:
        super().__init__()
        self.filter = DemoFilter()
        self.sort_column = 0
        self.descending = False
        self.view: StoreView | None = None
        self._shown_key: tuple | None = None
        self.shown_columns: list[str] = []
        """The columns the table has room for (by priority; ``?``'s details has every figure)."""

    def compose(self) -> ComposeResult:
        yield Header()
        yield TextBox(id="demos-summary")
        table: DataTable = DataTable(id="demos-table", cursor_type="row", zebra_stripes=False)
        yield table
        yield FittingFooter()

    def on_mount(self) -> None:
        self.set_interval(REFRESH_S, self.refresh_store)
        self.refresh_store()

    def on_screen_resume(self) -> None:
        self.refresh_store()

    def on_resize(self) -> None:
        if self.view is not None:
            self._shown_key = None
            self._show(self.view)

    # -- reading -------------------------------------------------------------------------------
    @property
    def store_path(self) -> Path:
        return self.host.session.store_path

    def refresh_store(self) -> None:
        """Re-read the store (on the session thread) and redraw what changed."""
        if not self.is_current:
            return
        self.host.read_in_background("demos", "reading the store", read_store, self.store_path, self.filter,
                                     done=self._show)

    def _show(self, view: StoreView) -> None:
        self.view = view
        kept = sum(1 for i in view.every if i.status == "kept")
        summary = Text()
        summary.append(f"{view.path}", style="bold")
        if view.error:
            summary.append(f"  {view.error}", style="yellow")
        else:
            summary.append(f"  {kept} kept · {len(view.every) - kept} discarded · {len(view.shown)} shown")
        arrow = "▼" if self.descending else "▲"
        summary.append(f"\nfilter: {self.filter.describe()} · sort: {COLUMNS[self.sort_column].name} {arrow}",
                       style="dim")
        if view.writer:
            summary.append(f" · being written by {view.writer}", style="yellow")
        self.query_one("#demos-summary", TextBox).set(summary)
        rows = sorted(view.shown, key=COLUMNS[self.sort_column].sort, reverse=self.descending)
        key = (tuple(rows), self.sort_column, self.descending)
        if key == self._shown_key:
            return
        self._shown_key = key
        table = self.query_one(DataTable)
        selected = self.selected_id()
        cells = []
        for info in rows:
            style = "dim strike" if info.status == "discarded" else ""
            row = [Text(c.cell(info, view.median_jerk), style=style) for c in COLUMNS]
            row[STATUS_COLUMN] = Text(info.status, style="red" if info.status == "discarded" else "green")
            cells.append([(c, None) for c in row])
        fitted = [FitColumn(c.name, -1 if k == self.sort_column else c.priority) for k, c in enumerate(COLUMNS)]
        width = table.size.width - table.styles.scrollbar_size_vertical
        shown = fit(fitted, cells, width) if width > 0 else [(k, False) for k in range(len(COLUMNS))]
        table.clear(columns=True)
        table.add_columns(*(COLUMNS[k].name for k, _short in shown))
        for info, row_cells in zip(rows, cells, strict=True):
            table.add_row(*pick(row_cells, shown), key=info.id)
        self.shown_columns = [COLUMNS[k].name for k, _short in shown]
        if selected is not None and any(i.id == selected for i in rows):
            table.move_cursor(row=table.get_row_index(selected))

    def selected(self) -> EpisodeInfo | None:
        """The episode under the cursor."""
        episode_id = self.selected_id()
        if episode_id is None or self.view is None:
            return None
        return next((i for i in self.view.shown if i.id == episode_id), None)

    def selected_id(self) -> str | None:
        table = self.query_one(DataTable)
        if table.row_count == 0:
            return None
        return table.coordinate_to_cell_key(table.cursor_coordinate).row_key.value

    def _need_selected(self) -> EpisodeInfo | None:
        info = self.selected()
        if info is None:
            self.notify("no episode selected", severity="warning")
        return info

    # -- writing -------------------------------------------------------------------------------
    def _write(self, what: str, change: Callable[[DemoStore], object], done: str) -> None:
        """``change`` on the store opened for writing (waiting out an engine save), then a re-read."""
        path = self.store_path

        def run() -> object:
            with writing(path) as store:
                return change(store)

        def after(_result: object) -> None:
            self.notify(done, timeout=3)
            self.refresh_store()

        self.host.call_session(what, run, done=after)

    def action_label(self) -> None:
        info = self._need_selected()
        if info is None:
            return
        self.app.push_screen(LineDialog(f"Label of {info.id} (empty clears it)", info.label, check=label_problem),
                             lambda text: self._label(info.id, text))

    def _label(self, episode_id: str, text: str | None) -> None:
        if text is None:
            return
        self._write("labelling", lambda s: s.label(episode_id, text), f"{episode_id} labelled “{text}”")

    def action_discard(self) -> None:
        info = self._need_selected()
        if info is None:
            return
        if info.status == "discarded":
            self.notify(f"{info.id} is already discarded (u restores it)")
            return
        self._write("discarding", lambda s: s.discard(info.id), f"{info.id} discarded (c compacts it away)")

    def action_restore(self) -> None:
        info = self._need_selected()
        if info is None:
            return
        if info.status != "discarded":
            self.notify(f"{info.id} is kept: nothing to restore")
            return
        self._write("restoring", lambda s: s.restore(info.id), f"{info.id} restored")

    def action_compact(self) -> None:
        path = self.store_path
        if not path.exists():
            self.notify("no store yet: nothing to compact", severity="warning")
            return

        def measure() -> tuple[list[str], int, int]:
            with DemoStore.open(path) as store:
                dropped = [i.id for i in store.episodes(status="discarded")]
                return dropped, reclaimable_bytes(store), len(store.episodes(status="kept"))

        self.host.call_session("measuring the store", measure, done=self._ask_compact)

    def _ask_compact(self, measured: tuple[list[str], int, int]) -> None:
        dropped, freed, kept = measured
        if not dropped:
            self.notify("no discarded episode: nothing to compact")
            return
        ids = ", ".join(dropped[:4]) + (" …" if len(dropped) > 4 else "")
        question = (f"Compact {self.store_path}: {len(dropped)} discarded episode(s) ({ids}) and about "
                    f"{_size(freed)} go for good; {kept} kept stay.")
        self.app.push_screen(ChoiceDialog(question, {"y": ("yes", "compact now")}), self._compact)

    def _compact(self, answer: str | None) -> None:
        if answer != "yes":
            return
        path = self.store_path

        def run() -> str:
            with writing(path) as store:
                report = store.compact()
            return (f"dropped {len(report.dropped_ids)} episode(s): {_size(report.bytes_before)} → "
                    f"{_size(report.bytes_after)}")

        self.host.call_session("compacting", run, done=lambda text: (self.notify(text, timeout=5),
                                                                      self.refresh_store()))

    def action_export(self) -> None:
        path = self.store_path
        dest = runs_root() / f"{path.stem}-export-{time.strftime('%Y%m%d-%H%M%S')}.zarr"
        flt = replace(self.filter, status="kept")
        self.app.push_screen(LineDialog(f"Export the kept episodes ({flt.describe()}) to a new store at",
                                        str(dest)), lambda text: self._export(flt, text))

    def _export(self, flt: DemoFilter, dest: str | None) -> None:
        if not dest:
            return
        path = self.store_path

        def run() -> list[str]:
            with DemoStore.open(path) as store:
                return store.export(Path(dest), **flt.store_filters())

        self.host.call_session("exporting", run,
                              done=lambda ids: self.notify(f"exported {len(ids)} episode(s) to {dest}", timeout=5))

    # -- looking -------------------------------------------------------------------------------
    def on_data_table_row_selected(self, event: DataTable.RowSelected) -> None:
        self.action_details()

    def action_details(self) -> None:
        from vrimit_tui.ui.screens.demo_details import DemoDetailsScreen

        info = self._need_selected()
        if info is not None:
            medians = {} if self.view is None else self.view.median_jerk
            self.app.push_screen(DemoDetailsScreen(self.store_path, info, medians.get(info.task)))

    def action_filter(self) -> None:
        self.app.push_screen(FilterDialog(self.filter), self._filtered)

    def _filtered(self, chosen: DemoFilter | None) -> None:
        if chosen is not None:
            self.filter = chosen
            self.refresh_store()

    def action_sort(self) -> None:
        self.sort_column = (self.sort_column + 1) % len(COLUMNS)
        self._redraw()

    def action_reverse(self) -> None:
        self.descending = not self.descending
        self._redraw()

    def _redraw(self) -> None:
        if self.view is not None:
            self._show(self.view)


def _size(n_bytes: int) -> str:
    if n_bytes >= 1e6:
        return f"{n_bytes / 1e6:.1f} MB"
    return f"{n_bytes / 1e3:.0f} kB"
