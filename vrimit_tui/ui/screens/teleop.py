"""The teleop screen (home): arm view, joints, recording, hand and clutch, latency, connection.

At 80×24 the arm view, the joints and the recording state share the screen with one more panel
that ``l`` cycles (hand → latency → connection); from about 110×34 every panel is on screen.
The screen only draws snapshots and turns keys into the app's session commands.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, ClassVar

from textual.app import ComposeResult
from textual.binding import Binding, BindingType
from textual.containers import Horizontal
from textual.events import Resize
from textual.screen import Screen
from textual.widgets import ContentSwitcher, Header

from vrimit_tui.engine.telemetry import Telemetry
from vrimit_tui.session.session import StoreSummary
from vrimit_tui.ui.widgets.arm_view import ArmView, Box
from vrimit_tui.ui.widgets.connection import ConnectionPanel
from vrimit_tui.ui.widgets.footer import FittingFooter
from vrimit_tui.ui.widgets.hand import HandPanel
from vrimit_tui.ui.widgets.joints import JointsPanel
from vrimit_tui.ui.widgets.latency import LatencyPanel
from vrimit_tui.ui.widgets.recording import RecordingPanel

WIDE_MIN = (110, 34)
"""Terminal size (columns, rows) from which every panel is shown at once."""
_CYCLE = ("hand", "latency", "connection")


class TeleopScreen(Screen[None]):
    """Home screen. ``show(t)`` takes each new snapshot; ``show_store`` the store's summary."""

    BINDINGS: ClassVar[list[BindingType]] = [
        Binding("e", "app.clutch", "Clutch"),
        Binding("r", "app.record", "Rec"),
        Binding("s", "app.save", "Save"),
        Binding("x", "app.discard", "Discard"),
        Binding("n", "app.next_scene", "Next"),
        Binding("h", "app.home", "Home"),
        Binding("t", "app.task", "Task"),
        Binding("l", "cycle_panel", "Panels"),
        Binding("v", "app.headset_camera", "View", show=False),
    ]

    def __init__(self, task: str, workspace: Box, listen: tuple[str, int], transport: str = "udp",
                 scheduling: str = "", video: Callable[[], dict[str, Any] | None] | None = None) -> None:
        super().__init__()
        self.video = video
        self.task_name = task
        self.workspace = workspace
        self.listen = listen
        self.transport = transport
        self.scheduling = scheduling
        self._mounted = False
        self._store: StoreSummary | None = None

    def on_mount(self) -> None:
        q = self.query_one
        self._recording = q(RecordingPanel)
        self._always = (q(ArmView), q(JointsPanel), self._recording)
        self._wide_panels = (q("#hand", HandPanel), q("#latency-wide", LatencyPanel),
                             q("#connection-wide", ConnectionPanel))
        self._switcher = q("#side", ContentSwitcher)
        self._side = {name: q(f"#{name}") for name in _CYCLE}
        self._recording.store = self._store
        self._mounted = True

    def compose(self) -> ComposeResult:
        yield Header()
        with Horizontal(id="top"):
            yield ArmView(self.workspace, id="arm")
            yield JointsPanel(id="joints")
        with Horizontal(id="middle"):
            yield RecordingPanel(self.task_name, id="recording")
            with ContentSwitcher(initial="hand", id="side"):
                yield HandPanel(self.listen, self.transport, id="hand")
                yield LatencyPanel(self.scheduling, id="latency")
                yield ConnectionPanel(self.listen, self.transport, id="connection", video=self.video)
        with Horizontal(id="details"):
            yield LatencyPanel(self.scheduling, id="latency-wide")
            yield ConnectionPanel(self.listen, self.transport, id="connection-wide", video=self.video)
        yield FittingFooter()

    def on_resize(self, event: Resize) -> None:
        wide = event.size.width >= WIDE_MIN[0] and event.size.height >= WIDE_MIN[1]
        self.set_class(wide, "wide")
        if wide and self._mounted:
            self._switcher.current = "hand"

    @property
    def wide(self) -> bool:
        return self.has_class("wide")

    def action_cycle_panel(self) -> None:
        if self.wide:
            self.notify("every panel is on screen at this size")
            return
        switcher = self._switcher
        current = switcher.current or "hand"
        switcher.current = shown = _CYCLE[(_CYCLE.index(current) + 1) % len(_CYCLE)]
        t = getattr(self.app, "telemetry", None)
        if t is not None:  # draw it now, not at the next poll
            self._side[shown].show(t, force=True)

    def show(self, t: Telemetry) -> None:
        """Hand a snapshot to every panel on screen (hidden ones wait until they are shown)."""
        if not self._mounted:
            return
        for panel in self._always:
            panel.show(t)
        if self.wide:
            for panel in self._wide_panels:
                panel.show(t)
        else:
            self._side[self._switcher.current or "hand"].show(t)

    def show_store(self, summary: StoreSummary, t: Telemetry | None) -> None:
        """Take the store's summary (kept for the recording panel until the screen is mounted)."""
        self._store = summary
        if not self._mounted:
            return
        self._recording.store = summary
        if t is not None:
            self._recording.show(t, force=True)

    def set_task(self, task: str) -> None:
        """Show ``task``: its own store, so the last save shown (into the other task's store) goes."""
        self.task_name = task
        self._recording.task_name = task
        self._recording.last_saved = ""

    def set_last_saved(self, text: str) -> None:
        self._recording.last_saved = text
