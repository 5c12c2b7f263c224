"""Dialogs of the operator app: the save label, confirmations, the task picker and the key help.

Each returns its answer through ``dismiss`` (the caller's callback gets it) and answers to letter
keys, so an operator over a laggy SSH link never needs arrows or a mouse.
"""

from __future__ import annotations

from collections.abc import Iterable
from typing import ClassVar

from textual import on
from textual.app import ComposeResult
from textual.binding import Binding, BindingType
from textual.containers import Vertical, VerticalScroll
from textual.events import Key
from textual.screen import ModalScreen
from textual.widgets import Input, Label, OptionList, Static
from textual.widgets.option_list import Option

from vrimit_tui.store.episode import MAX_TEXT


def label_problem(label: str) -> str | None:
    """Why the store would refuse ``label`` (too long, not one printable line), said before anything is cut."""
    if len(label) > MAX_TEXT:
        return f"a label holds at most {MAX_TEXT} characters; this one has {len(label)}"
    if not label.isprintable():
        return "a label is one line of printable characters"
    return None


class SaveDialog(ModalScreen[str | None]):
    """Asks for the episode's label; Enter saves (the label may stay empty), Esc cancels."""

    BINDINGS: ClassVar[list[BindingType]] = [Binding("escape", "cancel", "Cancel")]

    def __init__(self, summary: str) -> None:
        super().__init__()
        self.summary = summary

    def compose(self) -> ComposeResult:
        with Vertical(classes="dialog"):
            yield Label(f"Save {self.summary}", classes="dialog-title")
            yield Input(placeholder="label (optional), Enter saves, Esc cancels", id="label")
            yield Static("", id="label-error", classes="form-error")

    @on(Input.Submitted, "#label")
    def _submit(self, event: Input.Submitted) -> None:
        label = event.value.strip()
        problem = label_problem(label)
        if problem is not None:
            self.query_one("#label-error", Static).update(problem)
            return
        self.dismiss(label)

    def action_cancel(self) -> None:
        self.dismiss(None)


class ChoiceDialog(ModalScreen[str | None]):
    """A question with lettered answers: ``choices`` maps a key to (answer, description); Esc gives None."""

    BINDINGS: ClassVar[list[BindingType]] = [Binding("escape", "cancel", "Cancel")]

    def __init__(self, question: str, choices: dict[str, tuple[str, str]]) -> None:
        super().__init__()
        self.question = question
        self.choices = choices

    def compose(self) -> ComposeResult:
        with Vertical(classes="dialog"):
            yield Label(self.question, classes="dialog-title")
            for key, (_answer, text) in self.choices.items():
                yield Static(f"[b]{key}[/b]  {text}")
            yield Static("[dim]Esc: stay[/dim]")

    def on_key(self, event: Key) -> None:
        choice = self.choices.get(event.key)
        if choice is not None:
            event.stop()
            self.dismiss(choice[0])

    def action_cancel(self) -> None:
        self.dismiss(None)


class TaskDialog(ModalScreen[str | None]):
    """Pick the task to switch to (its number or Enter on it); Esc cancels."""

    BINDINGS: ClassVar[list[BindingType]] = [Binding("escape", "cancel", "Cancel")]

    def __init__(self, tasks: Iterable[str], current: str) -> None:
        super().__init__()
        self.tasks = list(tasks)
        self.current = current

    def compose(self) -> ComposeResult:
        with Vertical(classes="dialog"):
            yield Label("Switch task (the engine restarts; the arm starts at home)", classes="dialog-title")
            options = [Option(f"{k + 1}  {name}{'  (current)' if name == self.current else ''}", id=name)
                       for k, name in enumerate(self.tasks)]
            yield OptionList(*options, id="tasks")

    @on(OptionList.OptionSelected, "#tasks")
    def _picked(self, event: OptionList.OptionSelected) -> None:
        self.dismiss(event.option.id)

    def on_key(self, event: Key) -> None:
        if event.key.isdigit() and 1 <= int(event.key) <= len(self.tasks):
            event.stop()
            self.dismiss(self.tasks[int(event.key) - 1])

    def action_cancel(self) -> None:
        self.dismiss(None)


APP_KEYS: tuple[tuple[str, str], ...] = (
    ("?", "this help (Esc, ? or q closes it)"),
    ("q", "quit (asks first when a demo is in memory); ctrl+q too"),
    ("ctrl+p", "the command palette: every action by name"),
)
"""Keys of the app that work on every screen (the screen-switching keys come with each screen's list)."""


class HelpDialog(ModalScreen[None]):
    """Every key of the screen below, then the app's, with what each does. It scrolls with letter keys
    (j/k or n/p a line, space/b a page, g/G the ends) and closes only on Esc, ``?`` or ``q``, so a key
    pressed to scroll never lands on the screen below."""

    SCROLL_KEYS: ClassVar[dict[str, str]] = {
        "j": "scroll_down", "n": "scroll_down", "down": "scroll_down", "k": "scroll_up", "p": "scroll_up",
        "up": "scroll_up", "space": "scroll_page_down", "b": "scroll_page_up", "g": "scroll_home",
        "G": "scroll_end",
    }
    CLOSE_KEYS: ClassVar[frozenset[str]] = frozenset({"escape", "question_mark", "q"})

    def __init__(self, keys: list[tuple[str, str]], title: str = "Keys of this screen") -> None:
        super().__init__()
        self.keys = keys
        self.title_text = title

    def compose(self) -> ComposeResult:
        lines = [f"[b]{self.title_text}[/b]", *(f"[b]{key:>6}[/b]  {text}" for key, text in self.keys),
                 "", "[b]Everywhere[/b]", *(f"[b]{key:>6}[/b]  {text}" for key, text in APP_KEYS)]
        with Vertical(classes="dialog help-dialog"):
            with VerticalScroll(id="help-keys"):
                yield Static("\n".join(lines), id="help-text")
            yield Static("[dim]j/k, space/b scroll · Esc, ? or q closes[/dim]")

    def on_key(self, event: Key) -> None:
        event.stop()
        event.prevent_default()
        if event.key in self.CLOSE_KEYS:
            self.dismiss(None)
            return
        action = self.SCROLL_KEYS.get(event.character if event.character in ("G",) else event.key)
        if action is not None:
            getattr(self.query_one("#help-keys", VerticalScroll), f"action_{action}")()
