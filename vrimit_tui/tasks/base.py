"""The task interface the engine, the scripted operators and the evaluation share.

A task adds its bodies to a ``Sim``'s PyBullet world once (``build``), samples a new episode from
a seed (``reset``), reads the paper's state (6 joint angles + target xyz, plus fields the task
declares), keeps cheap per-tick bookkeeping (``on_tick``) and judges ``success``. The arm itself
is the caller's: it puts the robot at HOME before or after ``reset``.
"""

from __future__ import annotations

from dataclasses import replace
from typing import Any, Protocol, runtime_checkable

import numpy as np

from vrimit_tui.errors import ConfigError
from vrimit_tui.robot.sim import Sim, SimConfig

JOINT_STATE_NAMES: tuple[str, ...] = ("q1", "q2", "q3", "q4", "q5", "q6")
"""The first six state fields of every task: measured arm joint angles [rad]."""
TARGET_STATE_NAMES: tuple[str, ...] = ("target_x", "target_y", "target_z")
"""State fields 7–9 of every task: the target position, base frame [m]."""
ACTION_NAMES: tuple[str, ...] = ("q1_next", "q2_next", "q3_next", "q4_next", "q5_next", "q6_next", "gripper")
"""The action of every task: next arm joint targets [rad] and the gripper opening in [0, 1]."""


@runtime_checkable
class Task(Protocol):
    """One manipulation task in the engine's PyBullet world."""

    name: str
    """Registry name: "reach" | "pick_place"."""
    state_names: tuple[str, ...]
    """Names of the state vector's fields, in order (q1..q6, target_x/y/z, then the task's own)."""
    action_names: tuple[str, ...]
    """Names of the action vector's fields (``ACTION_NAMES``)."""
    time_limit_s: float
    """Episode time limit [s] of simulated time."""
    sim_overrides: dict[str, Any]
    """``SimConfig`` fields the task needs changed from the defaults (see ``sim_config_for``)."""

    def build(self, sim: Sim) -> None:
        """Add the task's bodies to ``sim``'s world; called once per ``Sim``."""
        ...

    def reset(self, sim: Sim, seed: int) -> None:
        """Sample a new episode from ``seed`` (target, object poses) and clear the bookkeeping."""
        ...

    def state(self, sim: Sim, q_rad: np.ndarray, gripper_open: float) -> np.ndarray:
        """The state vector (``len(state_names)``,) for the measured ``q_rad`` and gripper opening."""
        ...

    def on_tick(self, sim: Sim) -> None:
        """Per-control-tick bookkeeping (cheap: a few µs), e.g. the best distance so far."""
        ...

    def success(self, sim: Sim) -> bool:
        """Whether the episode so far meets the task's success condition."""
        ...

    def info(self, sim: Sim) -> dict[str, float | bool]:
        """Per-episode figures for reports (distances, flags), JSON-ready."""
        ...

    def goal_pos_m(self, sim: Sim) -> np.ndarray:
        """Where the task wants the TCP or the object to go (3,), base frame [m]: what a view draws."""
        ...

    def object_pos_m(self, sim: Sim) -> np.ndarray | None:
        """The manipulated object's centre now (3,), base frame [m]; None when the task has none."""
        ...

    def object_quat_xyzw(self, sim: Sim) -> np.ndarray | None:
        """The manipulated object's orientation now (4,), base frame; None when the task has none."""
        ...

    def grip(self, sim: Sim) -> tuple[bool, bool] | None:
        """(the gripper holds the object now, it was lifted while held this episode); None without an object."""
        ...


def sim_config_for(task: Task, base: SimConfig | None = None) -> SimConfig:
    """``base`` (default ``SimConfig()``) with the task's ``sim_overrides`` applied.

    Every simulator a task runs in (engine, collect, evaluation) should be built from this, so
    demos and rollouts see the same physics.
    """
    base = base if base is not None else SimConfig()
    return replace(base, **task.sim_overrides) if task.sim_overrides else base


def check_box(lo: tuple[float, ...], hi: tuple[float, ...], what: str) -> None:
    """ConfigError unless ``lo``/``hi`` are the finite (x, y, z) corners of a box with lo <= hi."""
    a, b = np.asarray(lo, dtype=np.float64), np.asarray(hi, dtype=np.float64)
    if a.shape != (3,) or b.shape != (3,) or not np.all(np.isfinite(a) & np.isfinite(b)) or np.any(a > b):
        raise ConfigError(f"{what} must have min <= max on each of x, y, z, got {a.tolist()} .. {b.tolist()}")
