"""A panel that draws text from a telemetry snapshot and repaints only when that text changed.

Repainting only on change is what keeps the app's output over SSH small: a still arm and a quiet
link cost no bytes at all.
"""

from __future__ import annotations

from rich.text import Text
from textual.widgets import Static

from vrimit_tui.engine.telemetry import Telemetry


class Panel(Static):
    """``show(t)`` updates the panel when its text differs; each subclass defines ``compose_text(t)``,
    which returns the Rich text for a snapshot."""

    def __init__(self, title: str, *, id: str | None = None) -> None:
        super().__init__(id=id)
        self.border_title = title
        self._last: str | None = None

    def show(self, t: Telemetry) -> None:
        content = self.compose_text(t)
        plain = content.markup if isinstance(content, Text) else str(content)
        if plain != self._last:
            self._last = plain
            self.update(content)
