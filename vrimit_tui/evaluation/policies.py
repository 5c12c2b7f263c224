"""The policy interface evaluation drives, the built-in policies, and the one place policies are loaded.

A policy maps the task's state to the paper's action: the next 6 joint targets [rad] and the
gripper opening in [0, 1]. ``load_policy`` resolves ``vrimit eval --policy SPEC``: the built-in
names ``expert`` (the scripted expert replayed through IK offline) and ``random``, or a checkpoint
file, which is handed to the ``CheckpointLoader`` the caller injects (``learning.checkpoint.CHECKPOINTS``):
evaluation imports no trainer, and the import graph shows who brings one.
"""

from __future__ import annotations

from pathlib import Path
from typing import Protocol, runtime_checkable

import numpy as np

from vrimit_tui.errors import ConfigError
from vrimit_tui.operators.plan import (
    NOMINAL,
    PLACE_LOOK_INDEX,
    Style,
    TcpPlan,
    pick_place_plan,
    place_correction_m,
    reach_plan,
)
from vrimit_tui.robot.model import TOP_DOWN_QUAT_XYZW, arm_joint_limits
from vrimit_tui.tasks.base import Task

BUILTIN_POLICIES: tuple[str, ...] = ("expert", "random")


@runtime_checkable
class Policy(Protocol):
    """What a rollout calls: ``reset`` at the start of every episode, ``act`` once per demo interval."""

    def reset(self, seed: int | None = None) -> None:
        """Start an episode; ``seed`` is the episode's seed, for policies that sample (others ignore it)."""
        ...

    def act(self, state: np.ndarray) -> np.ndarray:
        """Action (7,) for ``state``: next joint targets q1..q6 [rad], gripper opening in [0, 1]."""
        ...


@runtime_checkable
class CheckpointLoader(Protocol):
    """How evaluation reads a trained checkpoint file; injected by whoever evaluates one (picklable, so it
    reaches worker processes and Ray tasks)."""

    def check_file(self, path: Path) -> None:
        """A VrimitError unless ``path`` is a whole checkpoint (cheap: no model is loaded)."""
        ...

    def load_policy(self, path: Path, task: Task) -> Policy:
        """The trained policy in ``path`` for ``task``."""
        ...


def _field(task: Task, name: str) -> int:
    try:
        return task.state_names.index(name)
    except ValueError:
        raise ConfigError(f"task {task.name!r} has no state field {name!r}") from None


class ExpertPolicy:
    """The scripted operator's TCP plan for the scene in the first state, followed through IK offline.

    The IK runs at the control rate on its own model (as the engine's does), never looking at the
    measured joints again: it replays what the expert would command. Like the scripted operator it
    looks once at the held cube (from the state) before setting it down, and aims the cube.
    """

    def __init__(self, task: Task, demo_rate_hz: float = 10.0, control_rate_hz: float = 500.0,
                 style: Style = NOMINAL) -> None:
        from vrimit_tui.robot.ik import IKConfig, IKSolver

        if task.name not in ("reach", "pick_place"):
            raise ConfigError(f"the expert policy knows reach and pick_place, not {task.name!r}")
        self.task_name = task.name
        self.style = style
        self._target = _field(task, "target_x")
        self._cube = _field(task, "cube_x") if task.name == "pick_place" else -1
        # The cube counts as held when it is well off the table (a state has no contact flags).
        self._held_above_z_m = 0.06
        self._substeps = max(1, round(control_rate_hz / demo_rate_hz))
        self._dt_s = 1.0 / control_rate_hz
        self.ik = IKSolver(IKConfig(dt_s=self._dt_s))
        self._quat = np.array(TOP_DOWN_QUAT_XYZW)
        self.plan: TcpPlan | None = None
        self._t_s = 0.0
        self._look_at: float | None = None

    def reset(self, seed: int | None = None) -> None:
        self.plan = None
        self._t_s = 0.0
        self._look_at = None

    def _make_plan(self, state: np.ndarray) -> TcpPlan:
        self.ik.reset(state[:6])
        start, _ = self.ik.tcp_pose()
        target = state[self._target:self._target + 3]
        if self.task_name == "reach":
            return reach_plan(target, self.style, start_m=start)
        return pick_place_plan(state[self._cube:self._cube + 3], target, self.style, start_m=start)

    def act(self, state: np.ndarray) -> np.ndarray:
        state = np.asarray(state, dtype=np.float64)
        if self.plan is None:
            self.plan = self._make_plan(state)
            self._look_at = self.plan.start_of(PLACE_LOOK_INDEX) if self._cube >= 0 else None
        if self._look_at is not None and self._t_s >= self._look_at:
            self._look_at = None
            cube, place = state[self._cube:self._cube + 3], state[self._target:self._target + 3]
            if cube[2] > self._held_above_z_m:
                release = self.plan.waypoints[PLACE_LOOK_INDEX].pos_m
                tcp, _ = self.ik.tcp_pose()
                self.plan = self.plan.shifted(PLACE_LOOK_INDEX, place_correction_m(cube, tcp, place, release))
        q = self.ik.q_rad
        for _ in range(self._substeps):
            self._t_s += self._dt_s
            pos, _ = self.plan.sample(self._t_s)
            q = self.ik.solve(pos, self._quat, self._dt_s)
        _, gripper = self.plan.sample(self._t_s)
        return np.array([*q, gripper])


class RandomPolicy:
    """A random walk in joint space (each target within ±``step_rad`` of the measured joints, inside
    the limits) with a random gripper opening: a floor any trained policy must beat."""

    def __init__(self, step_rad: float = 0.3, seed: int = 0) -> None:
        if not (np.isfinite(step_rad) and 0 < step_rad <= np.pi):
            raise ConfigError(f"random policy step_rad must be in (0, pi], got {step_rad}")
        self.step_rad = step_rad
        limits = arm_joint_limits()
        self._lo, self._hi = limits.lower_rad, limits.upper_rad
        self._rng = np.random.default_rng(seed)

    def reset(self, seed: int | None = None) -> None:
        if seed is not None:
            self._rng = np.random.default_rng(seed)

    def act(self, state: np.ndarray) -> np.ndarray:
        q = np.asarray(state[:6], dtype=np.float64) + self._rng.uniform(-self.step_rad, self.step_rad, 6)
        return np.array([*np.clip(q, self._lo, self._hi), self._rng.uniform(0.0, 1.0)])


def check_policy_spec(spec: str, checkpoints: CheckpointLoader | None = None) -> None:
    """ConfigError unless ``spec`` is a built-in policy or a checkpoint file, CheckpointError when that
    file is damaged or truncated.

    Cheap (no model is loaded), so a command can refuse a bad ``--policy`` before starting workers.
    """
    if spec in BUILTIN_POLICIES:
        return
    path = Path(spec)
    if not path.exists():
        raise ConfigError(f"--policy {path}: no such file (built-in policies: {', '.join(BUILTIN_POLICIES)})")
    if not path.is_file():
        raise ConfigError(f"--policy {path} is a directory, not a checkpoint file")
    if checkpoints is None:
        raise ConfigError(f"{path} may be a checkpoint, but nothing here loads checkpoints "
                          f"(built-in policies: {', '.join(BUILTIN_POLICIES)})")
    checkpoints.check_file(path)


def load_policy(spec: str, task: Task, seed: int = 0, checkpoints: CheckpointLoader | None = None) -> Policy:
    """The policy ``spec`` names for ``task``: ``expert``, ``random`` or a checkpoint path.

    Everything that turns a ``--policy`` argument into a policy goes through here.
    """
    check_policy_spec(spec, checkpoints)
    if spec == "expert":
        return ExpertPolicy(task)
    if spec == "random":
        return RandomPolicy(seed=seed)
    assert checkpoints is not None  # check_policy_spec refused a file without a loader
    return checkpoints.load_policy(Path(spec), task)
