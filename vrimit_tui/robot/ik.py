"""Differential inverse kinematics with placo: one QP step per control tick, warm-started.

Each ``solve`` moves the arm's own model one step toward the TCP target (a soft frame task),
within joint position and velocity limits, so an unreachable target ends at the nearest reachable
pose instead of failing. The gripper DOFs are masked: the gripper opening is not an IK output.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import numpy as np

from vrimit_tui.errors import ConfigError, RobotError
from vrimit_tui.robot.model import (
    ARM_JOINTS,
    GRIPPER_JOINTS,
    HOME_Q_RAD,
    TCP_LINK,
    arm_joint_limits,
    matrix_to_quat_xyzw,
    quat_xyzw_to_matrix,
    robot_urdf_path,
)

OrientationMode = Literal["fixed", "free"]

# placo always adds a floating base: q = [xyz, quat xyzw, joints...], the arm joints follow it.
_FBASE_NQ = 7
_RESET_TOL_RAD = 0.01


@dataclass(frozen=True, slots=True)
class IKConfig:
    """Settings of the differential IK."""

    dt_s: float = 1.0 / 500.0
    """Control period [s]: the velocity limits bound each step to ``dt_s * v_max``."""
    position_weight: float = 1.0
    """Weight of the TCP position error [cost] / [m²] (placo minimises Σ weight · ‖error‖²)."""
    orientation_weight: float = 0.5
    """Weight of the TCP orientation error [cost] / [rad²]: at the defaults 1 rad weighs as much as 0.71 m."""
    regularization: float = 1e-4
    """Weight of the squared joint step [cost] / [rad²]; damps the step near singularities."""
    joint_limits: bool = True
    """Keep every arm joint within its URDF position limits."""
    velocity_limits: bool = True
    """Bound each joint's step by its velocity limit times ``dt_s``."""
    max_joint_speed_radps: float | None = None
    """Velocity limit for every arm joint [rad/s]; None keeps the URDF's (3.14 rad/s)."""
    orientation_mode: OrientationMode = "fixed"
    """"fixed": follow the target orientation; "free": position only, orientation ignored."""
    def __post_init__(self) -> None:
        if not (np.isfinite(self.dt_s) and 0 < self.dt_s <= 0.1):
            raise ConfigError(f"IK dt_s must be in (0, 0.1] s, got {self.dt_s}")
        for name in ("position_weight", "orientation_weight", "regularization"):
            value = getattr(self, name)
            if not (np.isfinite(value) and value >= 0):
                raise ConfigError(f"IK {name} must be a finite number >= 0, got {value}")
        if self.position_weight == 0:
            raise ConfigError("IK position_weight must be > 0")
        if self.max_joint_speed_radps is not None and not (
            np.isfinite(self.max_joint_speed_radps) and self.max_joint_speed_radps > 0
        ):
            raise ConfigError(f"IK max_joint_speed_radps must be > 0 or None, got {self.max_joint_speed_radps}")
        if self.orientation_mode not in ("fixed", "free"):
            raise ConfigError(f"IK orientation_mode must be 'fixed' or 'free', got {self.orientation_mode!r}")


def _as_vector(value: np.ndarray, size: int, what: str) -> np.ndarray:
    arr = np.asarray(value, dtype=np.float64).reshape(-1)
    if arr.shape != (size,) or not np.all(np.isfinite(arr)):
        raise RobotError(f"{what} must be {size} finite numbers, got {value!r}")
    return arr


def _floats(values: object) -> list:
    """``values`` as a list of Python numbers; ``tolist`` is ~10x faster than iterating an array."""
    return values.tolist() if isinstance(values, np.ndarray) else list(values)


class IKSolver:
    """placo differential IK of the TCP frame for the six arm joints.

    ``solve`` is called once per control tick; it continues from its own previous solution, so a
    moving target is followed with one cheap QP per tick (a few µs).
    """

    def __init__(self, config: IKConfig | None = None, urdf_path: Path | None = None) -> None:
        import placo

        self.config = config if config is not None else IKConfig()
        path = urdf_path if urdf_path is not None else robot_urdf_path(kinematics_only=True)
        try:
            self.robot = placo.RobotWrapper(str(path), placo.Flags.ignore_collisions)
        except Exception as exc:  # placo raises bare RuntimeErrors from C++
            raise RobotError(f"placo cannot load the robot model {path}: {exc}") from exc
        self.limits = arm_joint_limits()
        self._q_slice = slice(_FBASE_NQ, _FBASE_NQ + len(ARM_JOINTS))
        offsets = [self.robot.get_joint_offset(name) for name in ARM_JOINTS]
        if offsets != list(range(self._q_slice.start, self._q_slice.stop)):
            raise RobotError(f"unexpected joint layout in placo's model: arm joint offsets {offsets}")
        if self.config.max_joint_speed_radps is not None:
            for name in ARM_JOINTS:
                self.robot.set_velocity_limit(name, self.config.max_joint_speed_radps)

        solver = placo.KinematicsSolver(self.robot)
        solver.mask_fbase(True)
        for name in GRIPPER_JOINTS:
            solver.mask_dof(name)
        solver.enable_joint_limits(self.config.joint_limits)
        solver.enable_velocity_limits(self.config.velocity_limits)
        solver.dt = self.config.dt_s
        self._T_world_target = np.eye(4)
        self._last_quat: tuple[float, ...] | None = None
        if self.config.orientation_mode == "fixed":
            self.tcp_task = solver.add_frame_task(TCP_LINK, self._T_world_target)
            self.tcp_task.configure(TCP_LINK, "soft", self.config.position_weight, self.config.orientation_weight)
        else:
            self.tcp_task = solver.add_position_task(TCP_LINK, self._T_world_target[:3, 3])
            self.tcp_task.configure(TCP_LINK, "soft", self.config.position_weight)
        if self.config.regularization > 0:
            solver.add_regularization_task(self.config.regularization)
        # robot, solver and tcp_task are the placo objects, public for inspection and benchmarks.
        self.solver = solver
        self._dt_s = self.config.dt_s
        # Ticks whose QP failed; the previous command was held on each.
        self.failures = 0
        self.reset(HOME_Q_RAD)

    def reset(self, q_rad: np.ndarray) -> None:
        """Restart from joint angles ``q_rad`` (6,) [rad], e.g. the measured robot state.

        Angles up to ``_RESET_TOL_RAD`` beyond a limit (a simulated joint pressed against its stop)
        are clipped onto it, which keeps the joint-limit constraints of the next QP feasible.
        """
        q = _as_vector(q_rad, len(ARM_JOINTS), "IK reset q_rad")
        if not self.limits.contains(q, tol_rad=_RESET_TOL_RAD):
            raise RobotError(
                f"IK reset q_rad {np.round(q, 4).tolist()} is outside the joint limits "
                f"[{np.round(self.limits.lower_rad, 4).tolist()}, {np.round(self.limits.upper_rad, 4).tolist()}]"
            )
        q = np.clip(q, self.limits.lower_rad, self.limits.upper_rad)
        self.robot.state.q[self._q_slice] = q
        self.robot.state.qd[:] = 0.0
        self.robot.update_kinematics()
        self._set_target(self.robot.get_T_world_frame(TCP_LINK))

    @property
    def q_rad(self) -> np.ndarray:
        """The current solution (6,) [rad] (a copy)."""
        return self.robot.state.q[self._q_slice].copy()

    def _set_target(self, T_world_tcp: np.ndarray) -> None:
        self._T_world_target[:] = T_world_tcp
        self._last_quat = None
        if self.config.orientation_mode == "fixed":
            self.tcp_task.T_world_frame = self._T_world_target
        else:
            self.tcp_task.target_world = self._T_world_target[:3, 3]

    def solve(self, pos_m: np.ndarray, quat_xyzw: np.ndarray | None, dt_s: float | None = None) -> np.ndarray:
        """One IK tick toward the TCP target (base frame); returns the joint command (6,) [rad].

        ``quat_xyzw`` is ignored (may be None) in "free" orientation mode. ``dt_s`` sets the control
        period from this tick on (it scales the velocity limits). The target need not be reachable:
        the step goes as far toward it as the limits allow.
        """
        # Plain floats, not numpy calls: this runs at the control rate and the QP itself takes ~5 µs.
        try:
            x, y, z = (float(v) for v in _floats(pos_m))
        except (TypeError, ValueError):
            raise RobotError(f"IK target pos_m must be 3 numbers, got {pos_m!r}") from None
        if not math.isfinite(x + y + z):
            raise RobotError(f"IK target pos_m must be finite, got {pos_m!r}")
        T = self._T_world_target
        T[0, 3] = x
        T[1, 3] = y
        T[2, 3] = z
        if self.config.orientation_mode == "fixed":
            self._set_orientation(quat_xyzw)
            self.tcp_task.T_world_frame = T
        else:
            self.tcp_task.target_world = T[:3, 3]
        if dt_s is not None and dt_s != self._dt_s:
            if not (math.isfinite(dt_s) and dt_s > 0):
                raise RobotError(f"IK dt_s must be > 0, got {dt_s}")
            self.solver.dt = self._dt_s = float(dt_s)
        try:
            self.solver.solve(True)
        except RuntimeError:
            # A failed QP (numerically degenerate step) must not stop the control loop: hold the
            # last command, which is always within the limits, and count it.
            self.failures += 1
            return self.q_rad
        self.robot.update_kinematics()
        return self.robot.state.q[self._q_slice].copy()

    def _set_orientation(self, quat_xyzw: np.ndarray | None) -> None:
        try:
            quat = tuple(float(v) for v in _floats(quat_xyzw))
        except (TypeError, ValueError):
            raise RobotError(f"IK target quat_xyzw must be 4 numbers, got {quat_xyzw!r}") from None
        if quat == self._last_quat:
            return
        if len(quat) != 4:
            raise RobotError(f"IK target quat_xyzw must be 4 numbers, got {quat_xyzw!r}")
        norm = math.sqrt(sum(v * v for v in quat))
        if not (math.isfinite(norm) and norm > 1e-9):
            raise RobotError(f"IK target quat_xyzw must be a finite non-zero quaternion, got {quat_xyzw!r}")
        self._T_world_target[:3, :3] = quat_xyzw_to_matrix(np.array(quat) / norm)
        self._last_quat = quat

    def tcp_pose(self) -> tuple[np.ndarray, np.ndarray]:
        """TCP (position [m], quaternion xyzw) of the current solution, base frame."""
        T = self.robot.get_T_world_frame(TCP_LINK)
        return T[:3, 3].copy(), matrix_to_quat_xyzw(T[:3, :3])

    def fk(self, q_rad: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """TCP (position [m], quaternion xyzw) at joint angles ``q_rad``; leaves the solver state as it was."""
        q = _as_vector(q_rad, len(ARM_JOINTS), "FK q_rad")
        saved = self.robot.state.q[self._q_slice].copy()
        self.robot.state.q[self._q_slice] = q
        self.robot.update_kinematics()
        T = self.robot.get_T_world_frame(TCP_LINK)
        self.robot.state.q[self._q_slice] = saved
        self.robot.update_kinematics()
        return T[:3, 3].copy(), matrix_to_quat_xyzw(T[:3, :3])
