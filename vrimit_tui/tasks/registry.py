"""Task names → task classes, so commands, the engine and evaluation build tasks the same way."""

from __future__ import annotations

from collections.abc import Callable

from vrimit_tui.errors import ConfigError
from vrimit_tui.tasks.base import Task
from vrimit_tui.tasks.pick_place import PickPlaceTask
from vrimit_tui.tasks.reach import ReachTask

TASKS: dict[str, Callable[[], Task]] = {"reach": ReachTask, "pick_place": PickPlaceTask}
"""Every task by its registry name, each built with its default config."""

TASK_NAMES: tuple[str, ...] = tuple(TASKS)


def make_task(name: str) -> Task:
    """A fresh task with its default configuration; ConfigError for an unknown name."""
    key = name.replace("-", "_")
    if key not in TASKS:
        raise ConfigError(f"unknown task {name!r}; choose one of {', '.join(TASK_NAMES)}")
    return TASKS[key]()
