"""Guidance panel: the phase of the task and the offsets the operator closes, in cm in the robot's frame.

It draws ``Guidance.lines()`` (``tasks/guidance.py``, the numbers the headset overlay shows too), with
the phase line as a banner: green and reversed on success, so a success reads at a glance.
"""

from __future__ import annotations

from rich.text import Text

from vrimit_tui.engine.telemetry import Telemetry
from vrimit_tui.tasks.guidance import Guidance, guidance_from_snapshot
from vrimit_tui.ui.widgets.panel import Panel

_PHASE_STYLES = {
    "approach": "bold", "between the fingers": "bold cyan", "at target": "bold cyan", "grasped": "bold yellow",
    "lifted": "bold magenta", "released": "bold yellow", "placed": "bold green",
}


class GuidancePanel(Panel):
    """``task_name`` is set by the screen (it follows a task switch); the rest comes from the snapshot."""

    min_interval_s = 0.1

    def __init__(self, task: str, *, id: str | None = None) -> None:
        super().__init__("Guide · cm, robot frame", id=id)
        self.task_name = task
        self.guidance: Guidance | None = None
        """The guidance drawn last (what tests and the screen read)."""
        self.phases_seen: list[str] = []
        """The phases this panel showed in the current scene, in order, each change once."""
        self._seed: int | None = None

    def compose_text(self, t: Telemetry) -> Text:
        g = guidance_from_snapshot(t, self.task_name)
        self.guidance = g
        if t.episode_seed != self._seed:
            self._seed, self.phases_seen = t.episode_seed, []
        if g.phase and (not self.phases_seen or self.phases_seen[-1] != g.phase):
            self.phases_seen.append(g.phase)
        self.set_class(bool(g.success), "success")
        lines = g.lines()
        width = max(self.body.content_size.width, len(lines[0]))
        if g.success:
            out = Text(lines[0].ljust(width), style="bold black on green")
        else:
            out = Text(lines[0], style=_PHASE_STYLES.get(g.phase, "bold"))
        for line in lines[1:]:
            out.append("\n")
            out.append(Text(line))
        out.highlight_words(["✓"], "bold green")
        return out
