"""The operator app: a Textual client of the engine process, built by one factory for the CLI and the tests.

The app polls the engine's telemetry at ``refresh_hz`` (never a message per packet) and hands
each snapshot to the screen on top; every session command runs on one worker thread, in order,
so a save or a task switch never blocks drawing and two keys never race in the engine's pipe.
"""

from __future__ import annotations

import asyncio
import collections
import concurrent.futures
import contextlib
import json
import os
import threading
from collections.abc import Callable, Iterable
from dataclasses import dataclass, replace
from multiprocessing import resource_tracker
from pathlib import Path
from typing import TYPE_CHECKING, Any, ClassVar

from textual.app import App, ComposeResult, SystemCommand
from textual.binding import Binding, BindingType
from textual.events import Resize
from textual.notifications import SeverityLevel
from textual.screen import ModalScreen, Screen
from textual.widgets import Header, Static

from vrimit_tui.engine.realtime import Scheduling
from vrimit_tui.engine.telemetry import Telemetry
from vrimit_tui.engine.writer import SaveOutcome
from vrimit_tui.errors import VrimitError
from vrimit_tui.session.session import EngineLike, StoreSummary, TeleopSession
from vrimit_tui.store.fsio import atomic_write_bytes
from vrimit_tui.tasks.registry import TASK_NAMES
from vrimit_tui.ui.config import AppConfig
from vrimit_tui.ui.format import HEADER_FRAME_COLUMNS, duration, subtitle
from vrimit_tui.ui.modals import ChoiceDialog, HelpDialog, SaveDialog, TaskDialog
from vrimit_tui.ui.reads import CoalescedReads
from vrimit_tui.ui.screens.base import NAV_KEYS, OperatorScreen
from vrimit_tui.ui.screens.demos import DemosScreen
from vrimit_tui.ui.screens.jobs import JobsScreen
from vrimit_tui.ui.screens.results import ResultsScreen
from vrimit_tui.ui.screens.teleop import TeleopScreen
from vrimit_tui.ui.widgets.arm_view import Box
from vrimit_tui.ui.widgets.footer import FittingFooter

if TYPE_CHECKING:
    from vrimit_tui.viewer.live import LiveViewer

APP_NICE = 10
"""The app's drawing thread runs at this nice value once the engine is up, so it yields to the loop
where the engine could not get real-time scheduling. Only this thread: engines and senders the
session thread starts later (a task switch) keep their normal priority."""
MIN_COLUMNS, MIN_ROWS = 80, 24
"""The terminal the screens are laid out for (an SSH session's default)."""
STORE_POLL_S = 2.0
"""How often the store's episode counts are re-read [s] (other tools may write between saves)."""
NOTICES_KEPT = 200
"""How many of the app's toasts ``VrimitApp.notices`` keeps."""


@dataclass(frozen=True)
class Notice:
    """One toast the app showed: its text and its severity (information, warning, error)."""

    message: str
    severity: str

_ACTIONS: tuple[tuple[str, str, str], ...] = (
    ("e", "clutch", "clutch: engage / release (the arm follows only when engaged)"),
    ("r", "record", "start / stop recording a demo"),
    ("s", "save", "save the demo in memory with a label, then the next scene"),
    ("x", "discard", "discard the demo in memory; the same scene again"),
    ("n", "next_scene", "next scene (a new seed; the arm goes home)"),
    ("h", "home", "release the clutch and move the arm home"),
    ("t", "task", "switch task (reach, pick-and-place)"),
    ("l", "cycle_panel", "side panel: guide / hand / latency / connection (small screens)"),
    ("z", "zoom", "zoom the arm view onto the gripper (0.5 cm per dot) and back"),
    ("v", "headset_camera", "headset view: head / overview camera"),
    *((k.key, k.action.removeprefix("app."), k.help) for k in NAV_KEYS),
)


class VrimitApp(App[None]):
    """See the module docstring. Build it with ``make_app``."""

    CSS_PATH = "vrimit.tcss"
    TITLE = "vrimit"
    BINDINGS: ClassVar[list[BindingType]] = [
        Binding("q", "quit", "Quit"),
        Binding("question_mark", "help", "Help", key_display="?"),
        *(Binding(k.key, k.action.removeprefix("app."), k.label) for k in NAV_KEYS),
    ]
    SCREENS_BEYOND_TELEOP: ClassVar[dict[str, type[OperatorScreen]]] = {
        s.SCREEN_NAME: s for s in (DemosScreen, JobsScreen, ResultsScreen)}
    """The screens the letter keys switch to, by their stable name; each is built once and keeps its state."""

    def __init__(self, config: AppConfig, session: TeleopSession) -> None:
        super().__init__(ansi_color=True)
        self.config = config
        self.session = session
        self.telemetry: Telemetry | None = None
        """The newest snapshot (None until the engine runs)."""
        self.store_summary: StoreSummary | None = None
        self.start_error: VrimitError | None = None
        """Why the session could not start (the app then exits with its status; the caller reports it)."""
        self._worker = concurrent.futures.ThreadPoolExecutor(max_workers=1, thread_name_prefix="vrimit-session")
        self._reads = CoalescedReads(lambda work: self.run_worker(work, group="reads"),
                                     lambda what, future, done: self._settle(what, future, done, None))
        self._stopping = False
        self._engine_lost = False
        self._stats_failed = False
        self._drawing_nice: int | None = None
        """The drawing thread's nice value before the app lowered it (given back when the app ends)."""
        self._save_labels: dict[int, str] = {}
        """Label of each save handed to the engine whose outcome has not been shown yet, by ticket."""
        self._collecting = False
        self._told_source_finished = False
        self._told_interrupted = False
        self._told_small = False
        self.viewer: LiveViewer | None = None
        """The 3D viewer, once started (``config.viewer``)."""
        self._video_noticed = False
        self.notices: collections.deque[Notice] = collections.deque(maxlen=NOTICES_KEPT)
        """What the app told the operator in toasts, newest last (the scenario runner and the tests read it)."""

    def notify(self, message: str, *, title: str = "", severity: SeverityLevel = "information",
               timeout: float | None = None, markup: bool = True) -> None:
        """Textual's toast, and a line in ``notices``."""
        self.notices.append(Notice(str(message), severity))
        super().notify(message, title=title, severity=severity, timeout=timeout, markup=markup)

    # -- start-up and shutdown -----------------------------------------------------------------
    def compose(self) -> ComposeResult:
        """What shows while the engine starts (a few seconds), before the teleop screen is pushed."""
        yield Header()
        yield Static(f"Starting the engine for {self.session.task} (PyBullet, placo)…\n\n"
                     f"Demos go to {self.session.store_path}.", id="starting")
        yield FittingFooter()

    def on_mount(self) -> None:
        self.sub_title = f"{self.session.task} · starting the engine…"
        self.call_session("starting the engine", self._start_session, done=self._started, failed=self._start_failed)

    def _start_failed(self, exc: VrimitError) -> None:
        self.start_error = exc
        self.exit(return_code=exc.exit_status)

    def _start_session(self) -> None:
        # On the session thread: the synthetic sender is tied to the thread that starts it.
        self.session.start()

    def _started(self, _result: object) -> None:
        with contextlib.suppress(OSError):
            tid = threading.get_native_id()
            self._drawing_nice = os.getpriority(os.PRIO_PROCESS, tid)
            os.setpriority(os.PRIO_PROCESS, tid, max(APP_NICE, self._drawing_nice))
        engine = self.session.engine
        scheduling = getattr(engine, "scheduling", None)
        screen = TeleopScreen(
            self.session.task, _workspace(self.session), self.session.listen, self.session.transport,
            scheduling=scheduling.panel_line() if isinstance(scheduling, Scheduling) else "",
            video=self.session.video_stats if self.session.config.headset_video is not None else None,
        )
        self.push_screen(screen)
        self._set_subtitle()
        self.set_interval(1.0 / self.config.refresh_hz, self.poll)
        self.set_interval(STORE_POLL_S, self.poll_store)
        self.poll_store()
        if self.config.stats_file is not None:
            self.set_interval(1.0, self._write_stats)
        self._start_viewer()

    def _start_viewer(self) -> None:
        """Serve the 3D view from a thread of its own; the header shows its URL once it is up."""
        if self.config.viewer is None or self.viewer is not None:
            return
        from vrimit_tui.viewer.live import LiveViewer

        self.viewer = LiveViewer(self.config.viewer, self.session.snapshot, lambda: self.session.task,
                                 _workspace(self.session).as_tuple())
        self.viewer.start()
        self.set_interval(0.5, self._viewer_ready, repeat=60)

    def _viewer_ready(self) -> None:
        v = self.viewer
        if v is None or not v.ready.is_set() or getattr(self, "_viewer_said", False):
            return
        self._viewer_said = True
        if v.notice:
            self.notify(v.notice, severity="warning", timeout=8)
        self._set_subtitle()

    def on_resize(self, event: Resize) -> None:
        """Below 80×24 the screens do not fit: say so, once each time the terminal shrinks below it."""
        width, height = event.size
        self._set_subtitle()
        if width >= MIN_COLUMNS and height >= MIN_ROWS:
            self._told_small = False
            return
        if not self._told_small:
            self._told_small = True
            self.notify(f"the terminal is {width}×{height}, smaller than the {MIN_COLUMNS}×{MIN_ROWS} vrimit needs: "
                        "the panels are cut off at the right and the bottom, and the footer shows fewer keys "
                        "(? lists them all)", title="terminal too small", severity="warning", timeout=15)

    def _write_stats(self) -> None:
        path = self.config.stats_file
        if self.telemetry is None or path is None or self._stats_failed:
            return
        try:
            atomic_write_bytes(path, json.dumps(self.telemetry.counters()).encode(), durable=False)
        except OSError as exc:
            self._stats_failed = True
            self.notify(f"cannot write the stats file {path}: {exc.strerror or exc}", severity="warning")

    def _set_subtitle(self) -> None:
        host, port = self.session.listen
        url = self.viewer.url if self.viewer is not None and self.viewer.url else None
        room = self.size.width - HEADER_FRAME_COLUMNS - len(f"{self.title} — ")
        self.sub_title = subtitle(self.session.task, self.session.transport.upper(), host, port, url,
                                  getattr(self.session.source, "phase", None), room)

    def call_session(self, what: str, fn: Callable[..., Any], *args: Any,
                     done: Callable[[Any], None] | None = None,
                     failed: Callable[[VrimitError], None] | None = None) -> None:
        """Run ``fn(*args)`` on the session thread; ``done(result)`` then runs on the app's loop.
        A VrimitError goes to ``failed(error)``, by default an error notification naming ``what``."""
        if self._stopping and fn is not self.session.stop:
            return
        future = self._worker.submit(fn, *args)
        self.run_worker(self._settle(what, future, done, failed), group="session")

    def read_in_background(self, kind: str, what: str, fn: Callable[..., Any], *args: Any,
                           done: Callable[[Any], None]) -> None:
        """A periodic read (``fn(*args)``) off the session thread, coalesced per ``kind`` (``ui/reads.py``), so
        an operator's command never waits behind it; ``done(result)`` then runs on the app's loop."""
        if not self._stopping:
            self._reads.read(kind, what, fn, *args, done=done)

    async def _settle(self, what: str, future: concurrent.futures.Future, done: Callable[[Any], None] | None,
                      failed: Callable[[VrimitError], None] | None) -> None:
        try:
            result = await asyncio.wrap_future(future)
        except VrimitError as exc:
            if failed is not None:
                failed(exc)
            else:
                self.notify(exc.message, title=f"{exc.title} ({what})", severity="error", timeout=8)
            return
        if done is not None and self.is_running:  # not while shutting down: the screens' widgets are going
            done(result)

    def _stop_and_exit(self) -> None:
        self.call_session("stopping", self.session.stop, done=lambda _r: self.exit())
        self._stopping = True

    def on_unmount(self) -> None:
        """However the app ends, the engine and the sender end with it (an episode in memory is saved
        by the engine itself, labelled interrupted)."""
        self._stopping = True
        self._reads.close()
        if self.viewer is not None:
            self.viewer.stop()
        self._worker.submit(self.session.stop).result(timeout=30)
        self._worker.shutdown(wait=True)
        if self._drawing_nice is not None:
            # An app run inside another program (a test, a script) gives its thread's priority back where it
            # may (raising it again needs the privilege to); a real app's process ends here anyway.
            with contextlib.suppress(OSError):
                os.setpriority(os.PRIO_PROCESS, threading.get_native_id(), self._drawing_nice)

    # -- polling -------------------------------------------------------------------------------
    def poll(self) -> None:
        """Take a snapshot and hand it to the screen on top (10–20 times a second); not once the app shuts
        down, when the screen on top may have lost its widgets (a query would fail)."""
        if self._stopping or not self.is_running:
            return
        try:
            t = self.session.snapshot()
        except VrimitError:
            return  # between engines while the task switches
        self.telemetry = t
        if self.session.engine_died and not self._stopping and not self._engine_lost:
            self._engine_lost = True
            self.sub_title = "ENGINE STOPPED"
            self.notify("the engine process stopped; quit (q) and start vrimit again", severity="error",
                        timeout=30)
        if (t.save_outcomes or (self._save_labels and not t.saves_in_flight)) and not self._collecting:
            self._collecting = True
            self.call_session("saving", self.session.collect_saves, done=self._saves_ended,
                              failed=self._collect_failed)
        if not self._told_source_finished:
            finished = self.session.source_finished()
            if finished is not None:
                self._told_source_finished = True
                self.notify(finished, title="synthetic hand", severity="warning", timeout=20)
        if getattr(self.session.source, "phase", None) is not None and not self._engine_lost:
            self._set_subtitle()  # what the synthetic operator does now ("waiting for r", …)
        if not self.screen_stack:
            return
        if not self._video_noticed and self.session.config.headset_video is not None:
            self._notice_video()
        screen = self.screen
        show = getattr(screen, "show", None)
        if show is not None:
            show(t)

    def _notice_video(self) -> None:
        """Say once, in one line, why the headset view is off (its port taken, the media packages missing)."""
        stats = self.session.video_stats() or {}
        if stats.get("notice", "starting") != "starting":
            self._video_noticed = True
            self.notify(f"headset video: {stats['notice']}", severity="warning", timeout=8)
        elif stats.get("state"):
            self._video_noticed = True  # it serves: nothing to say

    def poll_store(self) -> None:
        self.read_in_background("store", "reading the store", self.session.store_summary, done=self._got_store)

    def _got_store(self, summary: StoreSummary) -> None:
        self.store_summary = summary
        if not self._told_interrupted and summary.counts is not None:
            self._told_interrupted = True
            n = summary.counts.interrupted
            if n:
                self.notify(f"{n} demo{'s' if n > 1 else ''} in {summary.path} {'were' if n > 1 else 'was'} saved by "
                            "the engine when the app stopped (labelled interrupted): review them in the demos "
                            "screen (d) and label the good ones; until then training leaves them out",
                            title="interrupted demos", severity="warning", timeout=20)
        for screen in self.screen_stack:
            if isinstance(screen, TeleopScreen):
                screen.show_store(summary, self.telemetry)

    def _teleop(self) -> TeleopScreen | None:
        return next((s for s in self.screen_stack if isinstance(s, TeleopScreen)), None)

    # -- operator actions ------------------------------------------------------------------------
    def action_clutch(self) -> None:
        self.call_session("clutch", self.session.toggle_clutch)

    def action_record(self) -> None:
        self.call_session("recording", self.session.toggle_recording)

    def action_save(self) -> None:
        t = self.telemetry
        if t is None or not t.has_episode:
            self.notify("nothing recorded to save: r starts a recording", severity="warning")
            return
        self.call_session("stopping the recording", self.session.stopped, done=self._ask_label)

    def _ask_label(self, t: Telemetry) -> None:
        """The save prompt states the stopped episode's count, the one the panel shows under it and the engine
        saves (read from the same snapshot, after the stop)."""
        self.telemetry = t
        teleop = self._teleop()
        if teleop is not None:
            teleop.show(t, force=True)
        summary = f"{t.pair_count} pairs, {duration(t.recording_s)}, seed {t.episode_seed}"
        self.push_screen(SaveDialog(summary), self._save_with_label)

    def _save_with_label(self, label: str | None) -> None:
        if label is None:
            return
        self.call_session("saving", self.session.save, label, done=lambda ticket: self._handed_over(ticket, label))

    def _handed_over(self, ticket: int, label: str) -> None:
        """The engine's writer has the episode (the panel says "saving…" until it reports)."""
        self._save_labels[ticket] = label

    def _saves_ended(self, outcomes: list[SaveOutcome]) -> None:
        self._collecting = False
        for outcome in outcomes:
            label = self._save_labels.pop(outcome.ticket, "")
            if outcome.error is not None:
                self.notify(f"{outcome.error.message}. The demo is kept in memory: s saves it again, x discards it.",
                            title=f"{outcome.error.title} (saving)", severity="error", timeout=12)
                continue
            text = f"{outcome.episode_id}" + (f" “{label}”" if label else "")
            teleop = self._teleop()
            if teleop is not None:
                teleop.set_last_saved(text)
            self.notify(f"saved {text} into {self.session.store_path}", timeout=4)
        if outcomes:
            self.poll_store()

    def _collect_failed(self, exc: VrimitError) -> None:
        self._collecting = False
        self.notify(exc.message, title=f"{exc.title} (saving)", severity="error", timeout=8)

    def action_discard(self) -> None:
        t = self.telemetry
        if t is None or not t.has_episode:
            self.notify("nothing recorded to discard", severity="warning")
            return
        question = f"Discard the demo in memory ({t.pair_count} pairs, {duration(t.recording_s)})?"
        self.push_screen(ChoiceDialog(question, {"y": ("yes", "discard it (the same scene comes back)")}),
                         self._discard_answer)

    def _discard_answer(self, answer: str | None) -> None:
        if answer == "yes":
            self.call_session("discarding", self.session.discard, done=lambda _r: self.notify("discarded"))

    def action_next_scene(self) -> None:
        self.call_session("next scene", self.session.new_episode)

    def action_home(self) -> None:
        self.call_session("homing", self.session.home)

    def action_headset_camera(self) -> None:
        self.call_session("switching the headset view", self.session.toggle_headset_camera,
                          done=lambda mode: self.notify(f"headset view: {mode} camera", timeout=3))

    def action_task(self) -> None:
        self.push_screen(TaskDialog(TASK_NAMES, self.session.task), self._switch_task)

    def _switch_task(self, task: str | None) -> None:
        if task is None or task == self.session.task:
            return
        self.notify(f"switching to {task}: the engine restarts…", timeout=4)
        self.call_session("switching task", self.session.switch_task, task, done=lambda _r: self._task_switched())

    def _task_switched(self) -> None:
        teleop = self._teleop()
        if teleop is not None:
            teleop.set_task(self.session.task)
        self._set_subtitle()
        self.poll_store()
        self.notify(f"task {self.session.task}, store {self.session.store_path}")

    def action_help(self) -> None:
        self.push_screen(HelpDialog([(key, text) for key, _action, text in _ACTIONS]))

    # -- switching screens ---------------------------------------------------------------------
    def show_screen(self, name: str) -> None:
        """Put screen ``name`` (``teleop`` or one of ``SCREENS_BEYOND_TELEOP``) on top of the teleop screen."""
        if isinstance(self.screen, ModalScreen):
            return  # a dialog answers first
        if self._teleop() is None:
            self.notify("the engine is still starting", severity="warning")
            return
        while not isinstance(self.screen, TeleopScreen):
            self.pop_screen()
        if name == "teleop":
            return
        if not self.is_screen_installed(name):
            self.install_screen(self.SCREENS_BEYOND_TELEOP[name](), name)
        self.push_screen(name)

    def action_show_demos(self) -> None:
        self.show_screen(DemosScreen.SCREEN_NAME)

    def action_show_jobs(self) -> None:
        self.show_screen(JobsScreen.SCREEN_NAME)

    def action_show_results(self) -> None:
        self.show_screen(ResultsScreen.SCREEN_NAME)

    def action_show_teleop(self) -> None:
        self.show_screen("teleop")

    async def action_quit(self) -> None:
        t = self.telemetry
        if t is not None and t.has_episode and not self._stopping:
            what = "being recorded" if t.recording else "in memory, not saved"
            self.push_screen(ChoiceDialog(
                f"A demo is {what} ({t.pair_count} pairs, {duration(t.recording_s)}).",
                {"s": ("save", "save it, then quit"), "x": ("discard", "discard it, then quit")},
            ), self._quit_answer)
            return
        self._stop_and_exit()

    def _quit_answer(self, answer: str | None) -> None:
        if answer == "save":
            # The session's stop waits for the save to end (the engine saves it by itself if it failed).
            self.call_session("saving", self.session.save, "", done=lambda _ticket: self._stop_and_exit())
        elif answer == "discard":
            self.call_session("discarding", self.session.discard, done=lambda _r: self._stop_and_exit())

    def get_system_commands(self, screen: Screen) -> Iterable[SystemCommand]:
        """The command palette lists every operator action beside Textual's own."""
        yield from super().get_system_commands(screen)
        for key, action, text in _ACTIONS:
            target = screen if action in ("cycle_panel", "zoom") else self
            yield SystemCommand(f"{text.split(' (')[0].capitalize()} [{key}]", text,
                                getattr(target, f"action_{action}", self.bell))


def _workspace(session: TeleopSession) -> Box:
    r = session.config.engine.retarget
    return Box(tuple(r.workspace_min_m), tuple(r.workspace_max_m))


def make_app(config: AppConfig, engine: EngineLike | None = None, store: Path | None = None) -> VrimitApp:
    """The one app factory: the CLI passes only ``config``; tests pass a started engine (or a replay of
    recorded telemetry) and a store of their own."""
    # The shared-memory tracker is a process multiprocessing starts on first use, handing it stderr:
    # start it now, while stderr is still the terminal's and not Textual's capture.
    resource_tracker.ensure_running()
    session_config = config.session if store is None else replace(config.session, store=Path(store))
    return VrimitApp(replace(config, session=session_config), TeleopSession(session_config, engine=engine))
