"""What every screen beyond teleop shares: its keys as one table (footer, ``?`` and the command palette),
a stable name, letter keys to move through a table, and the keys that switch screens.

Letter keys only, so an operator over a laggy SSH link never needs arrows (their escape sequences
split) or a mouse; the arrows work too.
"""

from __future__ import annotations

from collections.abc import Awaitable, Callable, Iterable
from dataclasses import dataclass
from typing import TYPE_CHECKING, ClassVar, cast

from textual.binding import Binding, BindingType
from textual.command import DiscoveryHit, Hit, Hits, Provider
from textual.screen import Screen
from textual.widgets import DataTable

from vrimit_tui.ui.modals import HelpDialog

if TYPE_CHECKING:
    from vrimit_tui.ui.app import VrimitApp


@dataclass(frozen=True, slots=True)
class Key:
    """One action of a screen: its key, the action it runs, its footer label and its help line."""

    key: str
    action: str
    label: str
    help: str
    show: bool = True
    """In the footer (everything is in ``?`` and the command palette)."""


NAV_KEYS: tuple[Key, ...] = (
    Key("d", "app.show_demos", "Demos", "demos: label, discard, compact, export, replay"),
    Key("j", "app.show_jobs", "Jobs", "jobs: augment, train, evaluate, with their curves"),
    Key("g", "app.show_results", "Results", "results: training runs and Figure 4 benches"),
    Key("o", "app.show_teleop", "Teleop", "teleop: back to the arm and the recording"),
)
"""The keys that switch screens, the same on every screen (the app binds them)."""
ROW_KEYS: tuple[Key, ...] = (
    Key("n", "next_row", "Next", "next row (or the down arrow)", show=False),
    Key("p", "previous_row", "Prev", "previous row (or the up arrow)", show=False),
)


def cut(text: str, width: int) -> str:
    """``text`` shortened to ``width`` characters with an ellipsis (a table cell stays one line)."""
    return text if len(text) <= width else text[: width - 1] + "…"


def bindings(keys: Iterable[Key]) -> list[BindingType]:
    """Footer bindings for ``keys`` (``?`` for help is added)."""
    out: list[BindingType] = [Binding(k.key, k.action, k.label, show=k.show) for k in keys]
    out.append(Binding("question_mark", "help", "Help", key_display="?"))
    return out


class ScreenActions(Provider):
    """The command palette lists the screen's own actions, each with its key."""

    def _commands(self) -> list[tuple[str, str, str]]:
        screen = self.screen
        keys: tuple[Key, ...] = getattr(screen, "KEYS", ())
        return [(f"{k.help.split(':')[0].split(' (')[0].capitalize()} [{k.key}]", k.help, k.action) for k in keys]

    async def discover(self) -> Hits:
        for name, help_text, action in self._commands():
            yield DiscoveryHit(name, self._runner(action), help=help_text)

    async def search(self, query: str) -> Hits:
        matcher = self.matcher(query)
        for name, help_text, action in self._commands():
            if (score := matcher.match(name)) > 0:
                yield Hit(score, matcher.highlight(name), self._runner(action), help=help_text)

    def _runner(self, action: str) -> Callable[[], Awaitable[None]]:
        screen = self.screen

        async def run() -> None:
            await screen.run_action(action)

        return run


def vrimit_app(screen: Screen) -> VrimitApp:
    """The app a screen of ``ui/screens/`` runs in, typed: its session, telemetry and background work (every
    such screen is pushed by ``VrimitApp``)."""
    return cast("VrimitApp", screen.app)


class OperatorScreen(Screen[None]):
    """A screen of the operator app beyond teleop: ``KEYS`` drive its footer, its ``?`` and the palette."""

    SCREEN_NAME: ClassVar[str] = ""
    """Stable name scenarios and the app refer to the screen by."""
    KEYS: ClassVar[tuple[Key, ...]] = ()
    COMMANDS: ClassVar = {ScreenActions}

    @property
    def host(self) -> VrimitApp:
        """``vrimit_app(self)``: the app, typed."""
        return vrimit_app(self)

    def action_help(self) -> None:
        self.app.push_screen(HelpDialog([(k.key, k.help) for k in (*self.KEYS, *NAV_KEYS)]))

    def _table(self) -> DataTable | None:
        tables = self.query(DataTable)
        return tables.first() if tables else None

    def action_next_row(self) -> None:
        table = self._table()
        if table is not None:
            table.action_cursor_down()

    def action_previous_row(self) -> None:
        table = self._table()
        if table is not None:
            table.action_cursor_up()
