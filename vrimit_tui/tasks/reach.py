"""Reach-target: bring the gripper TCP within 2 cm of a sphere sampled in a box in front of the arm.

Thresholds (``ReachConfig`` defaults): success when the TCP (PyBullet FK of the ``tcp`` frame)
comes within ``success_radius_m`` = 0.02 m of the target centre at any control tick before
``time_limit_s`` = 6 s; targets lie in the box x 0.25–0.45, y −0.20–0.20, z 0.08–0.30 m (base
frame) and at least ``min_start_distance_m`` = 0.08 m from the TCP at HOME, so an episode never
starts solved. State: q1..q6 [rad], target_x/y/z [m]. The sphere is visual only (no collision).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from vrimit_tui.errors import ConfigError
from vrimit_tui.robot.bullet import pb
from vrimit_tui.robot.model import HOME_TCP_POS_M
from vrimit_tui.robot.sim import Sim
from vrimit_tui.tasks.base import ACTION_NAMES, JOINT_STATE_NAMES, TARGET_STATE_NAMES, check_box


@dataclass(frozen=True, slots=True)
class ReachConfig:
    """Where targets are sampled and when a reach counts."""

    target_min_m: tuple[float, float, float] = (0.25, -0.20, 0.08)
    """Lower corner of the target box, base frame [m]."""
    target_max_m: tuple[float, float, float] = (0.45, 0.20, 0.30)
    """Upper corner of the target box, base frame [m]."""
    success_radius_m: float = 0.02
    """TCP-to-target distance that counts as reached [m]."""
    min_start_distance_m: float = 0.08
    """Targets closer than this to the HOME TCP are resampled [m]."""
    time_limit_s: float = 6.0
    """Episode time limit [s]."""
    sphere_radius_m: float = 0.02
    """Radius of the drawn target sphere [m] (display only)."""

    def __post_init__(self) -> None:
        check_box(self.target_min_m, self.target_max_m, "reach target box")
        for name in ("success_radius_m", "time_limit_s", "sphere_radius_m"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ConfigError(f"reach {name} must be a number > 0, got {value}")
        if not (math.isfinite(self.min_start_distance_m) and self.min_start_distance_m >= 0):
            raise ConfigError(f"reach min_start_distance_m must be >= 0, got {self.min_start_distance_m}")
        far = np.maximum(np.abs(np.asarray(self.target_min_m) - HOME_TCP_POS_M),
                         np.abs(np.asarray(self.target_max_m) - HOME_TCP_POS_M))
        if np.linalg.norm(far) <= self.min_start_distance_m:
            raise ConfigError("reach min_start_distance_m excludes the whole target box")


class ReachTask:
    """Reach-target (see the module docstring for the thresholds)."""

    name = "reach"
    state_names = (*JOINT_STATE_NAMES, *TARGET_STATE_NAMES)
    action_names = ACTION_NAMES

    def __init__(self, config: ReachConfig | None = None) -> None:
        self.config = config or ReachConfig()
        self.time_limit_s = self.config.time_limit_s
        self.sim_overrides: dict[str, float] = {}
        self.target_pos_m = np.array(HOME_TCP_POS_M, dtype=np.float64)
        self._target_list = self.target_pos_m.tolist()
        self._r2 = self.config.success_radius_m ** 2
        self._best_d2 = math.inf
        self._reached = False
        self._body_id: int | None = None
        self._client_id = -1

    def build(self, sim: Sim) -> None:
        """Add the (visual-only) target sphere to ``sim``'s world."""
        cid = sim.client_id
        visual = pb.createVisualShape(
            pb.GEOM_SPHERE, radius=self.config.sphere_radius_m, rgbaColor=[0.1, 0.8, 0.2, 0.6], physicsClientId=cid,
        )
        self._body_id = pb.createMultiBody(
            baseMass=0.0, baseCollisionShapeIndex=-1, baseVisualShapeIndex=visual,
            basePosition=self._target_list, physicsClientId=cid,
        )
        self._client_id = cid

    def sample_target(self, seed: int) -> np.ndarray:
        """The target position [m] episode ``seed`` uses (the same numbers every time)."""
        c = self.config
        rng = np.random.default_rng(seed)
        lo, hi = np.asarray(c.target_min_m), np.asarray(c.target_max_m)
        while True:
            target = rng.uniform(lo, hi)
            if np.linalg.norm(target - HOME_TCP_POS_M) >= c.min_start_distance_m:
                return target

    def reset(self, sim: Sim, seed: int) -> None:
        """Sample the target of episode ``seed``, move the sphere there, clear the reach flag."""
        self._require_built(sim)
        self.target_pos_m = self.sample_target(seed)
        self._target_list = self.target_pos_m.tolist()
        pb.resetBasePositionAndOrientation(
            self._body_id, self._target_list, [0.0, 0.0, 0.0, 1.0], physicsClientId=sim.client_id,
        )
        self._best_d2 = math.inf
        self._reached = False

    def _require_built(self, sim: Sim) -> None:
        if self._body_id is None or self._client_id != sim.client_id:
            raise ConfigError("task.build(sim) must be called on this simulator before reset")

    def state(self, sim: Sim, q_rad: np.ndarray, gripper_open: float) -> np.ndarray:
        """q1..q6 [rad], target xyz [m]."""
        return np.concatenate([np.asarray(q_rad, dtype=np.float64), self.target_pos_m])

    def on_tick(self, sim: Sim) -> None:
        """Track the closest TCP approach so far and latch success."""
        tcp = pb.getLinkState(
            sim.robot_id, sim.tcp_link_id, computeForwardKinematics=True, physicsClientId=sim.client_id,
        )[4]
        t = self._target_list
        d2 = (tcp[0] - t[0]) ** 2 + (tcp[1] - t[1]) ** 2 + (tcp[2] - t[2]) ** 2
        if d2 < self._best_d2:
            self._best_d2 = d2
            if d2 <= self._r2:
                self._reached = True

    def success(self, sim: Sim) -> bool:
        """True once the TCP came within the success radius (checked now as well)."""
        if not self._reached:
            self.on_tick(sim)
        return self._reached

    def goal_pos_m(self, sim: Sim) -> np.ndarray:
        """The target sphere's centre [m]."""
        return self.target_pos_m

    def object_pos_m(self, sim: Sim) -> None:
        """Reach moves no object."""
        return None

    def object_quat_xyzw(self, sim: Sim) -> None:
        """Reach moves no object."""
        return None

    def grip(self, sim: Sim) -> None:
        """Reach grasps nothing."""
        return None

    def info(self, sim: Sim) -> dict[str, float | bool]:
        tcp, _ = sim.tcp_pose()
        return {
            "min_distance_m": round(math.sqrt(self._best_d2), 5) if math.isfinite(self._best_d2) else None,
            "final_distance_m": round(float(np.linalg.norm(tcp - self.target_pos_m)), 5),
            "target_m": [round(v, 5) for v in self._target_list],
        }
