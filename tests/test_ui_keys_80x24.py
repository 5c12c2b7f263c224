"""Every key reachable at 80×24: each screen's footer shows whole keys only (``?`` always), ``?`` lists every
key of the screen and of the app, scrolls with letter keys and closes only on Esc, ``?`` or ``q``; the quit
dialog discards with ``x``; a label over the limit is refused with the limit; below 80×24 the app says so."""

from __future__ import annotations

from pathlib import Path

import pytest
from textual.widgets._footer import FooterKey
from ui_helpers import wait_until
from ui_screens_helpers import demo_store, notifications, on_teleop, open_screen, replay_app

from vrimit_tui.ui.keys import press_keys
from vrimit_tui.ui.modals import APP_KEYS, ChoiceDialog, HelpDialog, SaveDialog
from vrimit_tui.ui.screens.base import NAV_KEYS
from vrimit_tui.ui.screens.demos import DemosScreen
from vrimit_tui.ui.screens.jobs import JobsScreen
from vrimit_tui.ui.screens.results import ResultsScreen
from vrimit_tui.ui.widgets.footer import FittingFooter, fitting, key_width


@pytest.fixture(autouse=True)
def runs(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    monkeypatch.setenv("VRIMIT_RUNS", str(tmp_path / "runs"))
    return tmp_path / "runs"


def test_fitting_keeps_the_order_skips_what_does_not_fit_and_always_keeps_help() -> None:
    items = [("t", 8), ("a", 10), ("v", 11), ("question_mark", 7), ("q", 7)]
    assert fitting(items, 40) == {"t", "a", "v", "question_mark"}
    assert fitting(items, 20) == {"t", "question_mark"}
    assert fitting(items, 7) == {"question_mark"}


async def _footer_keys(pilot) -> list[FooterKey]:
    """The footer's keys once laid out (a resize recomposes it)."""
    def laid_out() -> list[FooterKey]:
        keys = list(pilot.app.screen.query_one(FittingFooter).query(FooterKey))
        return keys if keys and all(k.region.width > 0 for k in keys) else []

    return await wait_until(pilot, laid_out, 5, "the footer laid out")


@pytest.mark.parametrize("size", [(80, 24), (120, 40)])
@pytest.mark.parametrize(("key", "screen_type"), [(None, None), ("d", DemosScreen), ("j", JobsScreen),
                                                  ("g", ResultsScreen)])
async def test_every_footer_key_is_whole_and_help_is_there(tmp_path: Path, size, key, screen_type) -> None:
    app = replay_app(demo_store(tmp_path / "demos.zarr"))
    async with app.run_test(size=size) as pilot:
        if key is None:
            await on_teleop(pilot)
        else:
            await open_screen(pilot, key, screen_type)
        keys = await _footer_keys(pilot)
        assert any(k.key == "question_mark" for k in keys)
        palette = next(k for k in keys if "-command-palette" in k.classes)
        for k in keys:
            if k is not palette:  # whole, and clear of the palette key docked at the right
                assert k.region.right <= palette.region.x and k.region.width == key_width(
                    k.key_display, k.description) - 1, f"{k.key} cut at {k.region}"


async def test_help_lists_every_key_scrolls_with_letters_and_closes_only_on_esc_help_or_q(tmp_path: Path) -> None:
    app = replay_app(demo_store(tmp_path / "demos.zarr"))
    async with app.run_test(size=(80, 24)) as pilot:
        screen = await open_screen(pilot, "j", JobsScreen)
        await press_keys(pilot, "question_mark")
        help_dialog = await wait_until(pilot, lambda: isinstance(app.screen, HelpDialog) and app.screen, 5, "help")
        text = str(help_dialog.query_one("#help-text").render())
        for k in (*screen.KEYS, *NAV_KEYS):
            assert k.help in text
        for _key, what in APP_KEYS:
            assert what in text
        scroll = help_dialog.query_one("#help-keys")
        assert scroll.max_scroll_y > 0  # more keys than rows at 80×24
        await press_keys(pilot, "j", "j", "j")
        await pilot.pause(0.2)
        assert scroll.scroll_y > 0
        await press_keys(pilot, "t", "x", "d", "enter")  # keys of the screen below: they neither close nor leak
        await pilot.pause(0.2)
        assert isinstance(app.screen, HelpDialog) and app.screen.__class__ is not JobsScreen
        await press_keys(pilot, "q")
        await wait_until(pilot, lambda: isinstance(app.screen, JobsScreen), 5, "help closed by q")
        assert app.is_running  # q closed the help; it did not quit
        for close in ("escape", "question_mark"):
            await press_keys(pilot, "question_mark")
            await wait_until(pilot, lambda: isinstance(app.screen, HelpDialog), 5, "help")
            await press_keys(pilot, close)
            await wait_until(pilot, lambda: isinstance(app.screen, JobsScreen), 5, f"help closed by {close}")


async def test_the_quit_dialog_discards_with_x(tmp_path: Path) -> None:
    app = replay_app(demo_store(tmp_path / "demos.zarr"))  # the recorded snapshot holds a demo in memory
    async with app.run_test(size=(80, 24)) as pilot:
        await on_teleop(pilot)
        await press_keys(pilot, "q")
        dialog = await wait_until(pilot, lambda: isinstance(app.screen, ChoiceDialog) and app.screen, 5, "quit?")
        assert set(dialog.choices) == {"s", "x"} and dialog.choices["x"][0] == "discard"
        await press_keys(pilot, "escape")


async def test_a_label_over_the_limit_is_refused_with_the_limit(tmp_path: Path) -> None:
    app = replay_app(demo_store(tmp_path / "demos.zarr"))
    answers: list[str | None] = []
    async with app.run_test(size=(80, 24)) as pilot:
        await on_teleop(pilot)
        app.push_screen(SaveDialog("12 pairs"), answers.append)
        await wait_until(pilot, lambda: isinstance(app.screen, SaveDialog), 5, "the save dialog")
        await press_keys(pilot, *("a" * 205), "enter")
        await pilot.pause(0.2)
        assert isinstance(app.screen, SaveDialog) and answers == []
        assert "at most 200 characters; this one has 205" in str(app.screen.query_one("#label-error").render())
        assert len(app.screen.query_one("#label").value) == 205  # nothing was cut
        await press_keys(pilot, "backspace", "backspace", "backspace", "backspace", "backspace", "enter")
        await wait_until(pilot, lambda: answers, 5, "the label accepted")
    assert answers == ["a" * 200]


async def test_below_80x24_the_app_says_the_terminal_is_too_small(tmp_path: Path) -> None:
    app = replay_app(demo_store(tmp_path / "demos.zarr"))
    async with app.run_test(size=(70, 20)) as pilot:
        await on_teleop(pilot)
        await wait_until(pilot, lambda: any("smaller than the 80×24" in n for n in notifications(pilot)), 5,
                         "the small-terminal notice")
