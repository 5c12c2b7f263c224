"""Every task choice list agrees with the task registry (tasks/registry.py ``TASK_NAMES``): the scenario files'
``task`` and the job form read it; the CLI's --task options spell the names out, because building the parser
must not import the tasks (they load PyBullet: test_cli_agrees), and this test holds them to the registry."""

from __future__ import annotations

import argparse

from vrimit_tui.cli.main import build_parser
from vrimit_tui.scenario.spec import TASKS as SCENARIO_TASKS
from vrimit_tui.tasks.registry import TASK_NAMES


def _task_choices(parser: argparse.ArgumentParser) -> dict[str, tuple[str, ...]]:
    found = {}
    for action in parser._actions:
        if "--task" in action.option_strings and action.choices is not None:
            found[parser.prog] = tuple(action.choices)
        if isinstance(action, argparse._SubParsersAction):
            for sub in action.choices.values():
                found |= _task_choices(sub)
    return found


def test_every_task_choice_list_agrees_with_the_registry() -> None:
    choices = _task_choices(build_parser())
    assert len(choices) >= 9, choices  # app, collect, eval, sweep, augment, train, bench eval/fig4/backends
    assert set(choices.values()) == {TASK_NAMES}, choices
    assert SCENARIO_TASKS == TASK_NAMES
