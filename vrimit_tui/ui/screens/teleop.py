"""The teleop screen (home): arm view, joints, recording, guidance, hand and clutch, latency, connection.

At 80×24 the arm view, the joints and the recording state share the screen with one more panel
that ``l`` cycles (guidance → hand → latency → connection); from about 110×34 every panel is on
screen. ``z`` zooms the arm view onto the gripper.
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
from vrimit_tui.ui.screens.base import vrimit_app
from vrimit_tui.ui.widgets.arm_view import ArmView, Box
from vrimit_tui.ui.widgets.connection import ConnectionPanel
from vrimit_tui.ui.widgets.footer import FittingFooter
from vrimit_tui.ui.widgets.guidance import GuidancePanel
from vrimit_tui.ui.widgets.hand import HandPanel
from vrimit_tui.ui.widgets.joints import JointsPanel
from vrimit_tui.ui.widgets.latency import LatencyPanel
from vrimit_tui.ui.widgets.recording import RecordingPanel

WIDE_MIN = (110, 34)
"""Terminal size (columns, rows) from which every panel is shown at once."""
_CYCLE = ("guidance", "hand", "latency", "connection")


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
        Binding("z", "zoom", "Zoom"),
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
        self._guides = (q("#guidance", GuidancePanel), q("#guidance-wide", GuidancePanel))
        self._wide_panels = (self._guides[1], q("#hand", HandPanel), q("#latency-wide", LatencyPanel),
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
            yield GuidancePanel(self.task_name, id="guidance-wide")
            with ContentSwitcher(initial="guidance", id="side"):
                yield GuidancePanel(self.task_name, id="guidance")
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

    @property
    def guidance_panel(self) -> GuidancePanel | None:
        """The guidance panel on screen now (None while the side panel shows another)."""
        if not self._mounted:
            return None
        if self.wide:
            return self._guides[1]
        return self._guides[0] if self._switcher.current == "guidance" else None

    def action_cycle_panel(self) -> None:
        if self.wide:
            self.notify("every panel is on screen at this size")
            return
        switcher = self._switcher
        current = switcher.current or _CYCLE[0]
        switcher.current = shown = _CYCLE[(_CYCLE.index(current) + 1) % len(_CYCLE)]
        t = vrimit_app(self).telemetry
        if t is not None:  # draw it now, not at the next poll
            self._side[shown].show(t, force=True)

    def action_zoom(self) -> None:
        self.query_one(ArmView).toggle_zoom()

    def show(self, t: Telemetry, force: bool = False) -> None:
        """Hand a snapshot to every panel on screen (hidden ones wait until they are shown); ``force``
        repaints now (a dialog about to state the same numbers)."""
        if not self._mounted:
            return
        for panel in self._always:
            panel.show(t, force)
        if self.wide:
            for panel in self._wide_panels:
                panel.show(t, force)
        else:
            self._side[self._switcher.current or _CYCLE[0]].show(t, force)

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
        for guide in self._guides:
            guide.task_name = task

    def set_last_saved(self, text: str) -> None:
        self._recording.last_saved = text
