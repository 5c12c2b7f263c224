"""A bordered panel that draws text from a telemetry snapshot and repaints only when that text changed.

What a panel costs on an SSH link is what it repaints: only its body repaints (never its border,
which sits on a container of its own), only when the text changed, at most every
``min_interval_s`` of engine time, and the body's size comes from the layout, never from its text,
so a new text never re-lays-out the screen.
"""

from __future__ import annotations

from rich.text import Text
from textual.app import ComposeResult
from textual.containers import Vertical
from textual.geometry import Region
from textual.strip import Strip
from textual.widget import Widget

from vrimit_tui.engine.telemetry import Telemetry


class Body(Widget):
    """Draws its panel's text line by line (Textual's line API) and repaints only the lines that changed."""

    DEFAULT_CSS = "Body { height: 1fr; width: 1fr; }"

    def __init__(self) -> None:
        super().__init__()
        self.content: Text = Text("")
        self._strips: list[Strip] = []

    def set(self, content: Text) -> None:
        """Show ``content``; only its rows that differ from what is on screen are repainted."""
        self.content = content
        old, self._strips = self._strips, self._render_strips()
        width = self.size.width
        for y, strip in enumerate(self._strips):
            if y >= len(old) or old[y] != strip:
                self.refresh(Region(0, y, width, 1))
        if len(old) > len(self._strips):
            self.refresh(Region(0, len(self._strips), width, len(old) - len(self._strips)))

    def _render_strips(self) -> list[Strip]:
        width, height = self.size.width, self.size.height
        if width <= 0 or height <= 0:
            return []
        console = self.app.console
        options = console.options.update(width=width, height=None, justify="left")
        lines = console.render_lines(self.content, options, pad=True)
        return [Strip(line, width) for line in lines[:height]]

    def on_resize(self) -> None:
        self._strips = self._render_strips()
        self.refresh()

    def render_line(self, y: int) -> Strip:
        if y < len(self._strips):
            return self._strips[y].apply_style(self.rich_style)
        return Strip.blank(self.size.width, self.rich_style)


class Panel(Vertical):
    """``show(t)`` repaints the body when its text differs; each subclass defines ``compose_text(t)``,
    which returns the Rich text for a snapshot (``self.body.content_size`` is the room it has)."""

    min_interval_s: float = 0.0
    """Repaint at most this often [s of the snapshots' engine time]; numbers that flicker faster
    than an operator can read are not worth the bytes."""

    def __init__(self, title: str, *, id: str | None = None) -> None:
        super().__init__(id=id)
        self.border_title = title
        self.body = Body()
        self._last: str | None = None
        self._shown_ns = 0

    def compose(self) -> ComposeResult:
        yield self.body

    @property
    def text(self) -> str:
        """The plain text on the panel now."""
        return self.body.content.plain

    def show(self, t: Telemetry, force: bool = False) -> None:
        since_ns = t.t_ns - self._shown_ns  # negative after the wall clock stepped back: repaint, never freeze
        if not force and self._last is not None and 0 <= since_ns < self.min_interval_s * 1e9:
            return
        content = self.compose_text(t)
        key = content.markup
        self._shown_ns = t.t_ns
        if key != self._last:
            self._last = key
            self.body.set(content)
