"""Scripted operators: a task's TCP plan turned into a human hand's motion in the headset frame.

The engine's clutch maps hand displacement since engage (times ``scale``) onto the TCP anchored
at engage: ``tcp = tcp_engage + scale · R (hand − hand_engage)`` with ``R`` = yaw · ``R_BASE_XR``.
The operator engages with the hand at its rest pose and the TCP at HOME, so the hand waypoint
for a TCP waypoint is ``rest + Rᵀ (tcp − tcp_home) / scale``; closing the gripper is a pinch.
Before setting a cube down the operator looks once at how it sits in the grip and aims the cube,
not the gripper, at the place (``look``), as a person watching the robot does.
``OperatorStream`` is the hand path a ``HandSender`` streams: it rests between episodes and
plays each episode's path when told, so one sender (one sequence of datagrams) serves a session.
"""

from __future__ import annotations

import math
import threading
from dataclasses import dataclass, field

import numpy as np

from vrimit_tui.errors import ConfigError
from vrimit_tui.hand.noise import NoiseConfig
from vrimit_tui.hand.synthetic import DEFAULT_CENTER_M, NATURAL_WRIST_QUAT_XYZW, HandPath, Waypoint, WaypointPath
from vrimit_tui.operators.plan import (
    NOMINAL,
    PLACE_LOOK_INDEX,
    Style,
    TcpPlan,
    pick_place_plan,
    place_correction_m,
    reach_plan,
)
from vrimit_tui.robot.model import HOME_TCP_POS_M
from vrimit_tui.robot.sim import Sim
from vrimit_tui.tasks.base import Task
from vrimit_tui.transforms import R_BASE_XR, yaw_matrix
from vrimit_tui.types import Hand, WireFormat

RETURN_TO_REST_S = 0.6
"""How long the hand takes back to rest after an episode [s]."""


def _default_noise() -> NoiseConfig:
    # A Quest-class tracker on a steady hand: ~1 mm jitter per joint, 1 mm physiological tremor.
    return NoiseConfig(white_std_m=0.001, tremor_amp_m=0.001, tremor_hz=9.0)


@dataclass(frozen=True, slots=True)
class OperatorConfig:
    """Who the scripted operator is and how their hand reaches the engine."""

    hand: Hand = "right"
    """The hand that drives the arm (the engine must listen to the same one)."""
    rest_m: tuple[float, float, float] | None = None
    """Rest pose of the wrist, headset frame [m]; None = ``DEFAULT_CENTER_M[hand]``."""
    scale: float = 1.0
    """The engine's retargeting scale [robot m / hand m]: the operator moves 1/scale as far."""
    operator_yaw_deg: float = 0.0
    """The engine's ``operator_yaw_deg`` (where the operator faces)."""
    humanlike: bool = True
    """Vary tempo, aim and the pause before moving per episode (seeded); False = the nominal plan."""
    noise: NoiseConfig = field(default_factory=_default_noise)
    """Tracking error the sender adds to every joint."""
    rate_hz: float = 90.0
    """Hand samples per second (a Quest tracks hands at 60–90 Hz)."""
    fmt: WireFormat = "binary"
    """Wire format of the datagrams."""

    def __post_init__(self) -> None:
        if self.hand not in ("left", "right"):
            raise ConfigError(f"operator hand must be left or right, got {self.hand!r}")
        if not (math.isfinite(self.scale) and 0.05 <= self.scale <= 10.0):
            raise ConfigError(f"operator scale must be in [0.05, 10], got {self.scale}")
        if not math.isfinite(self.operator_yaw_deg):
            raise ConfigError("operator_yaw_deg must be finite")
        if self.rest_m is not None and (len(self.rest_m) != 3 or not all(math.isfinite(v) for v in self.rest_m)):
            raise ConfigError(f"operator rest_m must be 3 finite numbers, got {self.rest_m!r}")

    @property
    def rest_pos_m(self) -> np.ndarray:
        return np.array(DEFAULT_CENTER_M[self.hand] if self.rest_m is None else self.rest_m, dtype=np.float64)


class ScriptedOperator:
    """Plans each episode of ``task`` the way a skilled person would, as a hand path."""

    def __init__(self, task: Task, config: OperatorConfig | None = None) -> None:
        if task.name not in ("reach", "pick_place"):
            raise ConfigError(f"no scripted operator for task {task.name!r}")
        self.task = task
        self.config = config or OperatorConfig()
        c = self.config
        self._R = yaw_matrix(math.radians(c.operator_yaw_deg)) @ R_BASE_XR
        self.name = f"scripted-{task.name}"

    def tcp_plan(self, seed: int) -> TcpPlan:
        """The TCP plan for the episode the task was last reset to (``seed`` varies the style)."""
        rng = np.random.default_rng([seed, 0x0BE7])
        style = Style.sample(rng) if self.config.humanlike else NOMINAL
        aim_rng = rng if self.config.humanlike else None
        task = self.task
        if task.name == "reach":
            return reach_plan(task.target_pos_m, style, aim_rng)
        return pick_place_plan(task.cube_start_m, task.place_pos_m, style, aim_rng)

    def look_time_s(self, plan: TcpPlan) -> float | None:
        """When in the episode the operator looks at the held cube before setting it down; None for reach."""
        return plan.start_of(PLACE_LOOK_INDEX) if self.task.name == "pick_place" else None

    def look(self, plan: TcpPlan, sim: Sim) -> TcpPlan:
        """The rest of ``plan`` aimed so the cube, as it sits in the grip now, lands on the place.

        A person sees the cube off-centre in the gripper and compensates; with nothing held there
        is nothing to aim, and the plan stays as it was.
        """
        task = self.task
        if task.name != "pick_place":
            return plan
        return self.look_at(plan, task.cube_pos_m(sim), sim.tcp_pose()[0], task.held(sim))

    def look_at(self, plan: TcpPlan, cube_pos_m: np.ndarray, tcp_pos_m: np.ndarray, held: bool) -> TcpPlan:
        """``look`` from what the operator sees (the cube and the TCP, base frame [m]; whether it is held),
        for an operator outside the simulator's process who reads the engine's telemetry."""
        if self.task.name != "pick_place" or not held:
            return plan
        release = plan.waypoints[PLACE_LOOK_INDEX].pos_m
        shift = place_correction_m(np.asarray(cube_pos_m), np.asarray(tcp_pos_m), self.task.place_pos_m, release)
        return plan.shifted(PLACE_LOOK_INDEX, shift)

    def hand_of(self, tcp_pos_m: np.ndarray) -> np.ndarray:
        """Wrist position [m, headset frame] that puts the TCP at ``tcp_pos_m`` after engaging at rest/HOME."""
        return self.config.rest_pos_m + self._R.T @ (np.asarray(tcp_pos_m) - HOME_TCP_POS_M) / self.config.scale

    def hand_path(self, plan: TcpPlan) -> WaypointPath:
        """``plan`` as a wrist path from the rest pose; pinch = 1 − gripper opening."""
        waypoints = [
            Waypoint(tuple(self.hand_of(w.pos_m)), 1.0 - w.gripper_open, w.duration_s, w.hold_s)
            for w in plan.waypoints
        ]
        return WaypointPath(waypoints, self.hand_of(plan.start_pos_m), hand=self.config.hand)


class OperatorStream:
    """The hand path a ``HandSender`` streams for a whole session: rest, play an episode, return.

    ``play`` is called from the control thread and ``sample`` from the sender's; a lock keeps the
    swap consistent. A newly played path starts at the sender's next sample.
    """

    duration_s = math.inf

    def __init__(self, rest_pos_m: np.ndarray, hand: Hand = "right") -> None:
        self._rest = np.asarray(rest_pos_m, dtype=np.float64)
        self._hand: Hand = hand
        self._quat = NATURAL_WRIST_QUAT_XYZW[hand].copy()
        self._lock = threading.Lock()
        self._path: HandPath | None = None
        self._t0_s: float | None = None
        self._finished = True
        self._last = (self._rest.copy(), 0.0)
        self._last_t_s = 0.0

    def play(self, path: HandPath) -> None:
        """Follow ``path`` from the next sample on; ``finished`` turns True once it has been played out."""
        with self._lock:
            self._path, self._t0_s, self._finished = path, None, False

    def swap(self, path: HandPath) -> None:
        """Replace the path being played by one that agrees with it so far, keeping its clock."""
        with self._lock:
            self._path = path

    @property
    def elapsed_s(self) -> float:
        """Time since the path being played started [s] (0 before its first sample)."""
        with self._lock:
            return 0.0 if self._t0_s is None else self._last_t_s - self._t0_s

    def return_to_rest(self, duration_s: float = RETURN_TO_REST_S) -> None:
        """Bring the hand back to rest, relaxed, from wherever it is now."""
        with self._lock:
            pos, pinch = self._last
        self.play(WaypointPath([Waypoint(tuple(self._rest), 0.0, duration_s)], pos, start_pinch=pinch,
                               wrist_quat_xyzw=self._quat, hand=self._hand))

    @property
    def last_pos_m(self) -> np.ndarray:
        """The wrist position of the newest sample [m, headset frame] (rest before any)."""
        with self._lock:
            return self._last[0].copy()

    @property
    def finished(self) -> bool:
        """True once the last played path has been sampled to its end (and while resting)."""
        return self._finished

    def sample(self, t_s: float) -> tuple[np.ndarray, np.ndarray, float]:
        with self._lock:
            self._last_t_s = t_s
            path = self._path
            if path is None:
                pos, quat, pinch = self._last[0].copy(), self._quat.copy(), self._last[1]
            else:
                if self._t0_s is None:
                    self._t0_s = t_s
                elapsed = t_s - self._t0_s
                pos, quat, pinch = path.sample(elapsed)
                if elapsed >= path.duration_s:
                    self._finished = True
            self._last = (np.array(pos, dtype=np.float64), float(pinch))
            return pos, quat, pinch
