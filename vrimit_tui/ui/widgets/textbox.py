"""A bordered box of text set by its screen (not drawn from telemetry), repainting only its changed lines."""

from __future__ import annotations

from rich.text import Text
from textual.app import ComposeResult
from textual.containers import Vertical

from vrimit_tui.ui.widgets.panel import Body


class TextBox(Vertical):
    """``set(text)`` shows ``text``; the same text again costs nothing."""

    def __init__(self, title: str = "", *, id: str | None = None) -> None:
        super().__init__(id=id)
        if title:
            self.border_title = title
        self.body = Body()
        self._last: str | None = None

    def compose(self) -> ComposeResult:
        yield self.body

    @property
    def text(self) -> str:
        """The plain text in the box now."""
        return self.body.content.plain

    def set(self, text: Text | str) -> None:
        content = text if isinstance(text, Text) else Text(text)
        key = content.markup
        if key != self._last:
            self._last = key
            self.body.set(content)
