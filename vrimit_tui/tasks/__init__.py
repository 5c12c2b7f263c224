"""Manipulation tasks in the engine's PyBullet world: reach-target and pick-and-place."""

from vrimit_tui.tasks.base import ACTION_NAMES, Task
from vrimit_tui.tasks.registry import TASK_NAMES, TASKS, make_task

__all__ = ["ACTION_NAMES", "TASKS", "TASK_NAMES", "Task", "make_task"]
