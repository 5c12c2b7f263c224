"""A kinematic toy reach problem: the learning layer's fast stand-in for the simulated reach task.

An arm with the real task's state and action layout (q1..q6 + target xyz → q1_next..q6_next +
gripper) whose TCP position depends on q1 (yaw), q2 (shoulder) and q3 (elbow) analytically, and
which tracks its joint targets exactly. Demos are minimum-jerk joint paths to the analytic IK
solution, sampled at the demo rate like the scripted operator's (32–78 pairs each); rollouts of a
whole batch of episodes take milliseconds. Tests and ``vrimit bench train`` use it; it is not a
substitute for evaluating in PyBullet.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from vrimit_tui.tasks.base import ACTION_NAMES, JOINT_STATE_NAMES, TARGET_STATE_NAMES


@dataclass(frozen=True)
class ToyReach:
    """Geometry and thresholds of the toy arm (metres, radians; base frame +Z up)."""

    base_height_m: float = 0.25
    upper_arm_m: float = 0.30
    forearm_m: float = 0.30
    target_min_m: tuple[float, float, float] = (0.25, -0.20, 0.08)
    target_max_m: tuple[float, float, float] = (0.45, 0.20, 0.30)
    success_radius_m: float = 0.02
    max_steps: int = 90
    """Policy steps per rollout episode (9 s at the 10 Hz demo rate)."""
    speed_mps: float = 0.035
    """Mean TCP speed of a demo, which sets its length [m/s]."""
    rate_hz: float = 10.0

    state_names = (*JOINT_STATE_NAMES, *TARGET_STATE_NAMES)
    action_names = ACTION_NAMES

    @property
    def joint_lo_rad(self) -> np.ndarray:
        return np.array([-np.pi, -2.0, -0.2, -np.pi, -np.pi, -np.pi])

    @property
    def joint_hi_rad(self) -> np.ndarray:
        return np.array([np.pi, 2.0, 3.0, np.pi, np.pi, np.pi])

    @property
    def action_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """Joint limits for q1..q6_next and [0, 1] for the gripper."""
        return np.append(self.joint_lo_rad, 0.0), np.append(self.joint_hi_rad, 1.0)

    @property
    def state_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """Joint limits for q1..q6; the target is unbounded."""
        return np.append(self.joint_lo_rad, [-np.inf] * 3), np.append(self.joint_hi_rad, [np.inf] * 3)

    @property
    def home_q_rad(self) -> np.ndarray:
        return self.ik(np.array([[0.30, 0.0, 0.25]]))[0]

    def fk(self, q_rad: np.ndarray) -> np.ndarray:
        """TCP positions ``(N, 3)`` [m] for joint angles ``(N, 6)``."""
        q = np.atleast_2d(q_rad)
        r = self.upper_arm_m * np.cos(q[:, 1]) + self.forearm_m * np.cos(q[:, 1] - q[:, 2])
        z = self.base_height_m + self.upper_arm_m * np.sin(q[:, 1]) + self.forearm_m * np.sin(q[:, 1] - q[:, 2])
        return np.stack([r * np.cos(q[:, 0]), r * np.sin(q[:, 0]), z], axis=1)

    def ik(self, pos_m: np.ndarray) -> np.ndarray:
        """Elbow-up joint angles ``(N, 6)`` reaching ``pos_m`` ``(N, 3)`` (wrist joints at 0)."""
        p = np.atleast_2d(pos_m)
        r, z = np.hypot(p[:, 0], p[:, 1]), p[:, 2] - self.base_height_m
        a, b = self.upper_arm_m, self.forearm_m
        cos_elbow = np.clip((r**2 + z**2 - a**2 - b**2) / (2 * a * b), -1.0, 1.0)
        elbow = np.arccos(cos_elbow)
        shoulder = np.arctan2(z, r) + np.arctan2(b * np.sin(elbow), a + b * np.cos(elbow))
        q = np.zeros((p.shape[0], 6))
        q[:, 0], q[:, 1], q[:, 2] = np.arctan2(p[:, 1], p[:, 0]), shoulder, elbow
        return q

    def sample_targets(self, n: int, rng: np.random.Generator) -> np.ndarray:
        """``n`` targets uniform in the target box [m]."""
        return rng.uniform(self.target_min_m, self.target_max_m, size=(n, 3))

    def demo(self, target_m: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """One noise-free demo: states ``(T, 9)`` and actions ``(T, 7)`` (next joints, gripper open)."""
        q0, q1 = self.home_q_rad, self.ik(target_m[None, :])[0]
        distance = float(np.linalg.norm(self.fk(q1[None])[0] - self.fk(q0[None])[0]))
        steps = int(np.clip(round(distance / self.speed_mps * self.rate_hz), 30, 76))
        tau = np.linspace(0.0, 1.0, steps + 1)
        blend = 10 * tau**3 - 15 * tau**4 + 6 * tau**5
        path = q0 + blend[:, None] * (q1 - q0)
        path = np.vstack([path, path[-1:], path[-1:]])
        states = np.hstack([path[:-1], np.repeat(target_m[None, :], len(path) - 1, axis=0)])
        actions = np.hstack([path[1:], np.ones((len(path) - 1, 1))])
        return states, actions

    def demos(self, n: int, seed: int) -> list[tuple[np.ndarray, np.ndarray]]:
        """``n`` demos to targets drawn from ``seed``."""
        return [self.demo(t) for t in self.sample_targets(n, np.random.default_rng(seed))]

    def success_rate(self, predict, n_episodes: int, seed: int) -> float:
        """Fraction of ``n_episodes`` rollouts whose TCP comes within the radius; ``predict``: states → actions."""
        targets = self.sample_targets(n_episodes, np.random.default_rng(seed))
        q = np.repeat(self.home_q_rad[None, :], n_episodes, axis=0)
        reached = np.zeros(n_episodes, dtype=bool)
        lo, hi = self.joint_lo_rad, self.joint_hi_rad
        for _ in range(self.max_steps):
            q = np.clip(predict(np.hstack([q, targets]))[:, :6], lo, hi)
            reached |= np.linalg.norm(self.fk(q) - targets, axis=1) <= self.success_radius_m
        return float(reached.mean())
