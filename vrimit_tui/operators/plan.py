"""What a skilled operator does in each task, as a TCP plan: minimum-jerk moves between waypoints.

The plan lives in the robot base frame (where the task is defined). The scripted operators turn it
into a hand path in the headset frame and stream it through the real pipeline; the expert policy
follows it through IK offline. ``Style`` adds the human part: per-episode timing and aim errors.
"""

from __future__ import annotations

import bisect
import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from vrimit_tui.errors import ConfigError
from vrimit_tui.hand.synthetic import min_jerk
from vrimit_tui.robot.model import HOME_TCP_POS_M
from vrimit_tui.robot.sim import TABLE_TOP_Z_M

GRASP_TCP_ABOVE_CUBE_CENTRE_M = 0.03
"""TCP height above the cube's centre when grasping [m]. The xArm finger pads reach 3.3 cm (open)
to 4.6 cm (closed) below the ``tcp`` frame (PyBullet closest points against the table), so with
the TCP 5 cm above the table the fingertips clear it while the pads cover the whole cube."""
HOVER_Z_M = 0.13
"""TCP height above the table for moving with or without the cube [m]."""
PLACE_DROP_M = 0.004
"""Planned height of the release pose above where a cube held as grasped would rest [m]; the
operator's look at the held cube (``place_correction_m``) replaces it with the measured fit."""


@dataclass(frozen=True, slots=True)
class TcpWaypoint:
    """Move the TCP to ``pos_m`` with the gripper going to ``gripper_open`` in ``duration_s``, then hold."""

    pos_m: tuple[float, float, float]
    gripper_open: float
    duration_s: float
    hold_s: float = 0.0


class TcpPlan:
    """A piecewise minimum-jerk TCP trajectory from ``start_pos_m``; holds the last waypoint afterwards."""

    def __init__(self, start_pos_m: Sequence[float], waypoints: Sequence[TcpWaypoint],
                 start_gripper_open: float = 1.0) -> None:
        if not waypoints:
            raise ConfigError("a TCP plan needs at least one waypoint")
        self.start_pos_m = np.asarray(start_pos_m, dtype=np.float64)
        self.waypoints = tuple(waypoints)
        self._from = [(self.start_pos_m, float(start_gripper_open))]
        self._starts: list[float] = []
        t = 0.0
        for w in self.waypoints:
            if not (w.duration_s >= 0 and w.hold_s >= 0):
                raise ConfigError("TCP waypoint durations must be >= 0")
            self._starts.append(t)
            t += w.duration_s + w.hold_s
            self._from.append((np.asarray(w.pos_m, dtype=np.float64), float(w.gripper_open)))
        self.duration_s = t

    def sample(self, t_s: float) -> tuple[np.ndarray, float]:
        """(TCP position [m], gripper opening) at ``t_s`` since the start of the plan."""
        k = max(bisect.bisect_right(self._starts, t_s) - 1, 0)
        w = self.waypoints[k]
        (p0, g0), (p1, g1) = self._from[k], self._from[k + 1]
        s = 1.0 if w.duration_s == 0 else min_jerk((t_s - self._starts[k]) / w.duration_s)
        return p0 + s * (p1 - p0), g0 + s * (g1 - g0)

    def start_of(self, index: int) -> float:
        """Plan time [s] at which waypoint ``index``'s move begins."""
        return self._starts[index]

    def shifted(self, from_index: int, offset_m: np.ndarray) -> TcpPlan:
        """The same plan with waypoints ``from_index``… moved by ``offset_m``; the part before is unchanged."""
        offset = np.asarray(offset_m, dtype=np.float64)
        moved = [
            w if i < from_index else TcpWaypoint(tuple(np.add(w.pos_m, offset).tolist()), w.gripper_open,
                                                 w.duration_s, w.hold_s)
            for i, w in enumerate(self.waypoints)
        ]
        return TcpPlan(self.start_pos_m, moved, self._from[0][1])


@dataclass(frozen=True, slots=True)
class Style:
    """How one operator differs from the nominal plan in an episode."""

    tempo: float = 1.0
    """Durations are divided by this (1.2 = 20 % faster)."""
    aim_error_m: float = 0.0
    """Std of the per-waypoint aiming error, horizontal [m]."""
    start_hold_s: float = 0.4
    """Hand held still at rest before moving [s] (the engine engages during it)."""

    def __post_init__(self) -> None:
        if not (math.isfinite(self.tempo) and 0.5 <= self.tempo <= 2.0):
            raise ConfigError(f"operator tempo must be in [0.5, 2], got {self.tempo}")
        if not (math.isfinite(self.aim_error_m) and 0 <= self.aim_error_m <= 0.01):
            raise ConfigError(f"operator aim_error_m must be in [0, 0.01] m, got {self.aim_error_m}")
        if not (math.isfinite(self.start_hold_s) and 0 <= self.start_hold_s <= 2):
            raise ConfigError(f"operator start_hold_s must be in [0, 2] s, got {self.start_hold_s}")

    @staticmethod
    def sample(rng: np.random.Generator) -> Style:
        """A human's variation: tempo −8 … +12 %, 2 mm aim error, a short pause before starting."""
        return Style(tempo=float(rng.uniform(0.92, 1.12)), aim_error_m=0.002,
                     start_hold_s=float(rng.uniform(0.3, 0.5)))


NOMINAL = Style()


def _aim(pos: np.ndarray, style: Style, rng: np.random.Generator | None) -> tuple[float, float, float]:
    if rng is None or style.aim_error_m == 0:
        return tuple(float(v) for v in pos)
    err = np.array([*rng.normal(0.0, style.aim_error_m, size=2), 0.0])
    return tuple(float(v) for v in pos + err)


REACH_MIN_DEMO_S = 3.7
"""A reach demo lasts at least this long [s] (the final hold fills it up), so that even a quick
reach gives the paper's 32–78 pairs (3.2–7.8 s at 10 Hz)."""


def reach_plan(target_m: np.ndarray, style: Style = NOMINAL, rng: np.random.Generator | None = None,
               start_m: np.ndarray = HOME_TCP_POS_M) -> TcpPlan:
    """Rest, one minimum-jerk reach to the target (longer for farther targets), hold there."""
    target = np.asarray(target_m, dtype=np.float64)
    dist = float(np.linalg.norm(target - start_m))
    move_s = (1.5 + 3.0 * dist) / style.tempo
    hold_s = max(1.0, REACH_MIN_DEMO_S - style.start_hold_s - move_s)
    return TcpPlan(start_m, [
        TcpWaypoint(tuple(start_m), 1.0, 0.0, style.start_hold_s),
        TcpWaypoint(_aim(target, style, rng), 1.0, move_s, hold_s),
    ])


PLACE_LOOK_INDEX = 6
"""Pick-and-place waypoint (the descent onto the place) at whose start the operator looks at the
held cube and shifts the rest of the plan so that the cube, not the TCP, lands on the place."""


PLACE_CLEARANCE_M = -0.003
"""Where the operator aims the held cube's bottom relative to the table when setting it down [m]:
3 mm into it, so the cube is set down firmly (it slides up in the grip a little) and rests on the
table when the fingers open, instead of being let go above it while the hand still jitters."""


def place_correction_m(cube_m: np.ndarray, tcp_m: np.ndarray, place_m: np.ndarray,
                       release_tcp_m: Sequence[float]) -> np.ndarray:
    """The shift of the rest of the plan that sets the held cube down on the place [m].

    The cube hangs from the TCP as it does now (``cube_m − tcp_m``, off-centre and lower or higher
    in the grip than planned); moved by the shift, the release pose ``release_tcp_m`` puts the
    cube's centre at ``place_m`` + ``PLACE_CLEARANCE_M``.
    """
    hang = np.asarray(cube_m, dtype=np.float64) - np.asarray(tcp_m, dtype=np.float64)
    goal = np.asarray(place_m, dtype=np.float64) + np.array([0.0, 0.0, PLACE_CLEARANCE_M])
    return goal - (np.asarray(release_tcp_m, dtype=np.float64) + hang)


def pick_place_plan(cube_m: np.ndarray, place_m: np.ndarray, style: Style = NOMINAL,
                    rng: np.random.Generator | None = None, start_m: np.ndarray = HOME_TCP_POS_M) -> TcpPlan:
    """Above the cube, down, close, lift, carry above the place (pause to look), down, open, retreat."""
    cube, place = np.asarray(cube_m, dtype=np.float64), np.asarray(place_m, dtype=np.float64)
    grasp = np.array([cube[0], cube[1], cube[2] + GRASP_TCP_ABOVE_CUBE_CENTRE_M])
    drop = np.array([place[0], place[1], place[2] + GRASP_TCP_ABOVE_CUBE_CENTRE_M + PLACE_DROP_M])
    hover_z = TABLE_TOP_Z_M + HOVER_Z_M
    above_cube = _aim(np.array([cube[0], cube[1], hover_z]), style, rng)
    grasp_aim = _aim(grasp, style, rng)
    above_place = (drop[0], drop[1], hover_z)
    k = 1.0 / style.tempo
    return TcpPlan(start_m, [
        TcpWaypoint(tuple(start_m), 1.0, 0.0, style.start_hold_s),
        TcpWaypoint(above_cube, 1.0, 1.1 * k),
        TcpWaypoint(grasp_aim, 1.0, 0.7 * k, 0.1 * k),
        TcpWaypoint(grasp_aim, 0.0, 0.35 * k, 0.25 * k),
        TcpWaypoint((grasp_aim[0], grasp_aim[1], hover_z), 0.0, 0.7 * k),
        TcpWaypoint(above_place, 0.0, 1.1 * k, 0.15 * k),
        TcpWaypoint(tuple(drop), 0.0, 0.7 * k, 0.1 * k),
        TcpWaypoint(tuple(drop), 1.0, 0.3 * k, 0.2 * k),
        TcpWaypoint((drop[0], drop[1], drop[2] + 0.06), 1.0, 0.5 * k, 0.1 * k),
    ])
