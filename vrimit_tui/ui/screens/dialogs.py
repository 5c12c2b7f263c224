"""Dialogs of the demos and jobs screens: one line of text (a label, a path) and the demo filter.

Like the app's own dialogs they answer through ``dismiss``; Enter accepts, Esc cancels, Tab moves
between fields, and a bad value is said in the dialog instead of closing it.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import ClassVar

from textual import on
from textual.app import ComposeResult
from textual.binding import Binding, BindingType
from textual.containers import Vertical
from textual.screen import ModalScreen
from textual.widgets import Input, Label, Static

from vrimit_tui.errors import ConfigError
from vrimit_tui.tasks.registry import TASK_NAMES


def steady_cursors(screen: ModalScreen) -> None:
    """Stop the text cursors of ``screen`` blinking: a blink repaints twice a second over an SSH link."""
    for field in screen.query(Input):
        field.cursor_blink = False


class LineDialog(ModalScreen[str | None]):
    """Asks for one line (prefilled with ``value``); Enter gives it (stripped), Esc gives None."""

    BINDINGS: ClassVar[list[BindingType]] = [Binding("escape", "cancel", "Cancel")]

    def __init__(self, title: str, value: str = "", placeholder: str = "", max_length: int = 400,
                 check: Callable[[str], str | None] | None = None) -> None:
        super().__init__()
        self.title_text = title
        self.value = value
        self.placeholder = placeholder
        self.max_length = max_length
        self.check = check
        """Says why a line is refused (None: accepted); a refused line stays in the field, uncut."""

    def compose(self) -> ComposeResult:
        with Vertical(classes="dialog"):
            yield Label(self.title_text, classes="dialog-title")
            yield Input(self.value, placeholder=self.placeholder, id="line",
                        max_length=0 if self.check is not None else self.max_length)
            yield Static("", id="line-error", classes="form-error")
            yield Static("[dim]Enter accepts · Esc cancels[/dim]")

    def on_mount(self) -> None:
        steady_cursors(self)

    @on(Input.Submitted, "#line")
    def _submit(self, event: Input.Submitted) -> None:
        line = event.value.strip()
        problem = self.check(line) if self.check is not None else None
        if problem is not None:
            self.query_one("#line-error", Static).update(problem)
            return
        self.dismiss(line)

    def action_cancel(self) -> None:
        self.dismiss(None)


SUCCESS_CHOICES: tuple[str, ...] = ("any", "yes", "no", "unknown")
STATUS_CHOICES: tuple[str, ...] = ("all", "kept", "discarded")


@dataclass(frozen=True, slots=True)
class DemoFilter:
    """Which episodes the demos table shows (None / "all" / "any": no restriction)."""

    task: str | None = None
    label: str | None = None
    success: str = "any"
    status: str = "all"

    def __post_init__(self) -> None:
        if self.success not in SUCCESS_CHOICES:
            raise ConfigError(f"success must be one of {', '.join(SUCCESS_CHOICES)}, got {self.success!r}")
        if self.status not in STATUS_CHOICES:
            raise ConfigError(f"status must be one of {', '.join(STATUS_CHOICES)}, got {self.status!r}")

    def store_filters(self) -> dict[str, str | None]:
        """The keyword filters of ``DemoStore.episodes``."""
        return {"task": self.task, "label": self.label, "success": None if self.success == "any" else self.success,
                "status": None if self.status == "all" else self.status}

    def describe(self) -> str:
        parts = [f"task {self.task}" if self.task else "", f"label “{self.label}”" if self.label is not None else "",
                 f"success {self.success}" if self.success != "any" else "",
                 self.status if self.status != "all" else ""]
        return ", ".join(p for p in parts if p) or "none"


class FilterDialog(ModalScreen[DemoFilter | None]):
    """Edit the demo filter: task, exact label, success, kept/discarded."""

    BINDINGS: ClassVar[list[BindingType]] = [Binding("escape", "cancel", "Cancel")]

    def __init__(self, current: DemoFilter) -> None:
        super().__init__()
        self.current = current

    def compose(self) -> ComposeResult:
        c = self.current
        with Vertical(classes="dialog"):
            yield Label("Show only the episodes that match (empty = any)", classes="dialog-title")
            yield Input(c.task or "", placeholder=f"task ({', '.join(TASK_NAMES)})", id="task")
            yield Input("" if c.label is None else c.label, placeholder="label, exactly", id="label")
            yield Input(c.success, placeholder="success: " + " / ".join(SUCCESS_CHOICES), id="success")
            yield Input(c.status, placeholder="status: " + " / ".join(STATUS_CHOICES), id="status")
            yield Static("", id="error", classes="form-error")
            yield Static("[dim]Tab moves · Enter applies · Esc cancels[/dim]")

    def on_mount(self) -> None:
        steady_cursors(self)

    @on(Input.Submitted)
    def _submit(self) -> None:
        value = {name: self.query_one(f"#{name}", Input).value.strip()
                 for name in ("task", "label", "success", "status")}
        try:
            chosen = DemoFilter(task=value["task"] or None, label=value["label"] or None,
                                success=value["success"] or "any", status=value["status"] or "all")
        except ConfigError as exc:
            self.query_one("#error", Static).update(exc.message)
            return
        self.dismiss(chosen)

    def action_cancel(self) -> None:
        self.dismiss(None)
