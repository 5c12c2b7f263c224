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
from textual.containers import Vertical
from textual.events import Key
from textual.screen import ModalScreen
from textual.widgets import Input, Label, OptionList, Static
from textual.widgets.option_list import Option


class SaveDialog(ModalScreen[str | None]):
    """Asks for the episode's label; Enter saves (the label may stay empty), Esc cancels."""

    BINDINGS: ClassVar[list[BindingType]] = [Binding("escape", "cancel", "Cancel")]

    def __init__(self, summary: str) -> None:
        super().__init__()
        self.summary = summary

    def compose(self) -> ComposeResult:
        with Vertical(classes="dialog"):
            yield Label(f"Save {self.summary}", classes="dialog-title")
            yield Input(placeholder="label (optional), Enter saves, Esc cancels", id="label", max_length=200)

    @on(Input.Submitted, "#label")
    def _submit(self, event: Input.Submitted) -> None:
        self.dismiss(event.value.strip())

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


class HelpDialog(ModalScreen[None]):
    """Every key of the screen below with what it does; any key closes it."""

    def __init__(self, keys: list[tuple[str, str]]) -> None:
        super().__init__()
        self.keys = keys

    def compose(self) -> ComposeResult:
        with Vertical(classes="dialog"):
            yield Label("Keys", classes="dialog-title")
            yield Static("\n".join(f"[b]{key:>6}[/b]  {text}" for key, text in self.keys))
            yield Static("[dim]any key closes this[/dim]")

    def on_key(self, event: Key) -> None:
        event.stop()
        self.dismiss(None)
