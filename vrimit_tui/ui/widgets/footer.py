"""The footer of every screen: its keys in the order the screen lists them (most used first), as many as
fit the terminal's width, each whole — never one cut in half. ``?`` always shows: it lists them all."""

from __future__ import annotations

from textual.app import ComposeResult
from textual.events import Resize
from textual.screen import Screen
from textual.widgets import Footer
from textual.widgets._footer import FooterKey

HELP_KEY = "question_mark"
PALETTE_WIDTH = 12
"""Columns the command palette's key takes at the right ("▏^p palette")."""


def key_width(display: str, description: str) -> int:
    """Columns a compact footer key takes: its key, a space, its label and a space after."""
    return len(display) + 1 + len(description) + 1 if description else len(display) + 1


def fitting(items: list[tuple[str, int]], width: int) -> set[str]:
    """The keys of ``items`` (key, columns), in order, that fit ``width`` columns beside the help key."""
    help_width = next((w for k, w in items if k == HELP_KEY), 0)
    room = width - help_width
    shown = {HELP_KEY} if help_width else set()
    for key, w in items:
        if key != HELP_KEY and w <= room:
            shown.add(key)
            room -= w
    return shown


class FittingFooter(Footer):
    """A compact ``Footer`` that leaves out, whole, the keys that do not fit (see the module docstring)."""

    def __init__(self) -> None:
        super().__init__(compact=True)
        self._width = 0

    def compose(self) -> ComposeResult:
        widgets = list(super().compose())
        keys = [w for w in widgets if isinstance(w, FooterKey) and "-command-palette" not in w.classes]
        width = (self._width or self.app.size.width) - PALETTE_WIDTH
        shown = fitting([(k.key, key_width(k.key_display, k.description)) for k in keys], width)
        for w in widgets:
            if not isinstance(w, FooterKey) or "-command-palette" in w.classes or w.key in shown:
                yield w

    def on_resize(self, event: Resize) -> None:
        if event.size.width != self._width:
            self._width = event.size.width
            if self._bindings_ready:
                self.refresh(recompose=True)

    def bindings_changed(self, screen: Screen) -> None:
        """As ``Footer``'s, but also while the terminal has no focus (an SSH client in the background):
        a footer composed before its bindings were ready would otherwise stay empty."""
        self._bindings_ready = True
        if self.is_attached and screen is self.screen:
            self.call_after_refresh(self.recompose)
