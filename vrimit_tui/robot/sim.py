"""The simulated robot: PyBullet in DIRECT mode, the xArm6 with gripper under joint position control.

Each ``Sim`` owns its own physics client (never PyBullet's global default), so several can run in
one process (a live engine, an evaluation rollout, a benchmark). Task modules add their objects
through ``client_id``. ``tcp_pose`` uses PyBullet's own forward kinematics, independent of placo.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from types import TracebackType

import numpy as np

from vrimit_tui.errors import ConfigError, RobotError
from vrimit_tui.robot.bullet import pybullet_module
from vrimit_tui.robot.model import (
    ARM_JOINTS,
    ARM_POINT_LINKS,
    GRIPPER_JOINTS,
    HOME_Q_RAD,
    TCP_LINK,
    arm_joint_limits,
    drive_rad_to_gripper_open,
    gripper_open_to_drive_rad,
    robot_urdf_path,
)

TABLE_TOP_Z_M = 0.0
"""Height of the table surface the robot stands on [m] (base frame)."""
_MIMIC_MAX_FORCE_NM = 100.0
_MIMIC_ERP = 0.8


@dataclass(frozen=True, slots=True)
class SimConfig:
    """Physics and joint-controller settings of the simulated xArm6."""

    rate_hz: float = 500.0
    """Physics rate [Hz]; one ``step`` advances 1 / rate_hz seconds."""
    gravity_mps2: float = 9.81
    """Magnitude of gravity along −Z [m/s²]."""
    arm_position_gain: float = 0.3
    """PyBullet POSITION_CONTROL position gain of the arm joints (fraction of the error corrected per step)."""
    arm_velocity_gain: float = 1.0
    """PyBullet POSITION_CONTROL velocity gain of the arm joints."""
    velocity_feedforward: bool = True
    """Feed the servo the velocity of its moving target, which removes the lag of a pure position
    servo on a moving target: the arm then reaches each target at the end of the step (exactly
    so with ``arm_velocity_gain`` 1)."""
    max_joint_speed_radps: float | None = None
    """Speed limit of the servo target [rad/s]; None uses the URDF's 3.14 rad/s."""
    max_joint_accel_radps2: float = 20.0
    """Acceleration limit of the servo target when it closes a jump in the command [rad/s²].

    A command within one step's speed limit (the IK's, which is speed-limited itself) is followed
    as is; a larger jump (a sparse 10 Hz policy action, a re-engaged clutch) is approached with
    this acceleration and stops on the command, instead of saturating the motors and overshooting.
    """
    arm_max_force_nm: tuple[float, ...] | None = None
    """Torque limit per arm joint [N·m]; None uses the URDF efforts (50, 50, 32, 32, 32, 20)."""
    gripper_position_gain: float = 0.2
    """Position gain of the gripper joints."""
    gripper_max_force_nm: float = 10.0
    """Torque limit of each gripper joint [N·m]: sets the grip force on an object."""
    finger_friction: float = 1.5
    """Lateral friction coefficient of the finger pads (PyBullet's default is 0.5)."""
    solver_iterations: int = 50
    """Constraint-solver iterations per step."""
    with_table: bool = True
    """Add a static table whose top is at ``TABLE_TOP_Z_M``, under the robot and its workspace."""
    urdf_path: Path | None = None
    """Robot model to load; None uses ``robot_urdf_path()`` (placo loads the same model, without meshes)."""

    def __post_init__(self) -> None:
        if not (np.isfinite(self.rate_hz) and 50.0 <= self.rate_hz <= 10_000.0):
            raise ConfigError(f"sim rate_hz must be in [50, 10000], got {self.rate_hz}")
        if not (np.isfinite(self.gravity_mps2) and 0.0 <= self.gravity_mps2 <= 100.0):
            raise ConfigError(f"sim gravity_mps2 must be in [0, 100], got {self.gravity_mps2}")
        for name in ("arm_position_gain", "arm_velocity_gain", "gripper_position_gain"):
            value = getattr(self, name)
            if not (np.isfinite(value) and 0.0 < value <= 2.0):
                raise ConfigError(f"sim {name} must be in (0, 2], got {value}")
        if self.arm_max_force_nm is not None:
            forces = np.asarray(self.arm_max_force_nm, dtype=np.float64)
            if forces.shape != (len(ARM_JOINTS),) or not np.all(np.isfinite(forces)) or np.any(forces <= 0):
                raise ConfigError(f"sim arm_max_force_nm must be {len(ARM_JOINTS)} numbers > 0, got {forces}")
        if self.max_joint_speed_radps is not None and not (
            np.isfinite(self.max_joint_speed_radps) and self.max_joint_speed_radps > 0
        ):
            raise ConfigError(f"sim max_joint_speed_radps must be > 0 or None, got {self.max_joint_speed_radps}")
        if not (np.isfinite(self.max_joint_accel_radps2) and self.max_joint_accel_radps2 > 0):
            raise ConfigError(f"sim max_joint_accel_radps2 must be > 0, got {self.max_joint_accel_radps2}")
        for name in ("gripper_max_force_nm", "finger_friction"):
            value = getattr(self, name)
            if not (np.isfinite(value) and value > 0):
                raise ConfigError(f"sim {name} must be a number > 0, got {value}")
        if not 1 <= self.solver_iterations <= 1000:
            raise ConfigError(f"sim solver_iterations must be in [1, 1000], got {self.solver_iterations}")

    @property
    def dt_s(self) -> float:
        """Physics step [s]."""
        return 1.0 / self.rate_hz


class Sim:
    """One PyBullet DIRECT world with the xArm6 + gripper fixed at the origin (and a table)."""

    def __init__(self, config: SimConfig | None = None) -> None:
        pybullet = pybullet_module()
        self.config = config if config is not None else SimConfig()
        self._pb = pybullet
        self.client_id: int = pybullet.connect(pybullet.DIRECT)
        if self.client_id < 0:
            raise RobotError("cannot start a PyBullet physics client")
        try:
            self._setup()
        except BaseException:
            self.close()
            raise

    def _setup(self) -> None:
        pb, cid, cfg = self._pb, self.client_id, self.config
        pb.setTimeStep(cfg.dt_s, physicsClientId=cid)
        pb.setGravity(0.0, 0.0, -cfg.gravity_mps2, physicsClientId=cid)
        pb.setPhysicsEngineParameter(numSolverIterations=cfg.solver_iterations, physicsClientId=cid)
        path = cfg.urdf_path if cfg.urdf_path is not None else robot_urdf_path()
        try:
            self.robot_id: int = pb.loadURDF(
                str(path), basePosition=[0, 0, 0], useFixedBase=True, physicsClientId=cid,
            )
        except pb.error as exc:
            raise RobotError(f"PyBullet cannot load the robot model {path}: {exc}") from exc
        index = {}
        for j in range(pb.getNumJoints(self.robot_id, physicsClientId=cid)):
            info = pb.getJointInfo(self.robot_id, j, physicsClientId=cid)
            index[info[1].decode()] = j
            index["link:" + info[12].decode()] = j
        try:
            self.arm_joint_ids: list[int] = [index[n] for n in ARM_JOINTS]
            self.gripper_joint_ids: list[int] = [index[n] for n in GRIPPER_JOINTS]
            self.tcp_link_id: int = index["link:" + TCP_LINK]
        except KeyError as exc:
            raise RobotError(f"robot model {path} lacks joint or link {exc}") from exc
        self.finger_link_ids: list[int] = [index["link:left_finger"], index["link:right_finger"]]
        try:
            self._point_links = [index["link:" + name] for name, _com in ARM_POINT_LINKS]
        except KeyError as exc:
            raise RobotError(f"robot model {path} lacks link {exc}") from exc
        self._point_com = [com for _name, com in ARM_POINT_LINKS]
        for link in self.finger_link_ids:
            pb.changeDynamics(self.robot_id, link, lateralFriction=cfg.finger_friction, physicsClientId=cid)

        self._couple_gripper()
        limits = arm_joint_limits()
        forces = limits.effort_nm if cfg.arm_max_force_nm is None else np.asarray(cfg.arm_max_force_nm)
        n_arm = len(self.arm_joint_ids)
        # Motors drive the arm joints and the gripper drive joint; the mimic joints follow through gears.
        self._joint_ids = [*self.arm_joint_ids, self.gripper_joint_ids[0]]
        self._forces = [float(f) for f in forces] + [cfg.gripper_max_force_nm]
        self._kp = [cfg.arm_position_gain] * n_arm + [cfg.gripper_position_gain]
        self._kd = [cfg.arm_velocity_gain] * n_arm + [1.0]
        # Servo targets sent to PyBullet: the arm joints (slewing toward _goal), then the drive joint.
        self._target: list[float] = [0.0] * (n_arm + 1)
        self._target_vel: list[float] = [0.0] * (n_arm + 1)
        self._goal: list[float] = [0.0] * n_arm
        speeds = limits.velocity_radps if cfg.max_joint_speed_radps is None else [cfg.max_joint_speed_radps] * n_arm
        self._vmax = [float(v) for v in speeds]
        self._max_step = [v * cfg.dt_s for v in self._vmax]
        self._slew_vel: list[float] = [0.0] * n_arm
        # With velocity gain 1, PyBullet's servo drives the joint velocity to kp * (q* - q) / dt + v*;
        # v* = (1 - kp) * the target's velocity makes a steadily moving target reached at the end of each step.
        self._ff_gain = 1.0 - cfg.arm_position_gain if cfg.velocity_feedforward else 0.0
        self._moving = False
        self._dirty = False

        self.table_id: int | None = None
        if cfg.with_table:
            half = [0.6, 0.7, 0.025]
            shape = pb.createCollisionShape(pb.GEOM_BOX, halfExtents=half, physicsClientId=cid)
            visual = pb.createVisualShape(
                pb.GEOM_BOX, halfExtents=half, rgbaColor=[0.55, 0.45, 0.35, 1.0], physicsClientId=cid,
            )
            self.table_id = pb.createMultiBody(
                baseMass=0.0, baseCollisionShapeIndex=shape, baseVisualShapeIndex=visual,
                basePosition=[0.3, 0.0, TABLE_TOP_Z_M - half[2]], physicsClientId=cid,
            )
        self.steps = 0
        self.reset(HOME_Q_RAD, 1.0)

    def _couple_gripper(self) -> None:
        """Make every mimic joint follow the drive joint through a gear constraint (ratio 1).

        PyBullet ignores <mimic>. Independent position motors on each joint let a finger rotate
        on its own when it meets an object, so the pads tilt and the measured opening lies; a gear
        couples the joints inside the physics step, as the real linkage does. ERP 0.8 pulls back
        the position drift that a purely velocity-level gear would accumulate.
        """
        pb, cid, rid = self._pb, self.client_id, self.robot_id
        drive = self.gripper_joint_ids[0]
        for joint in self.gripper_joint_ids[1:]:
            pb.setJointMotorControl2(
                rid, joint, pb.VELOCITY_CONTROL, targetVelocity=0.0, force=0.0, physicsClientId=cid,
            )
            gear = pb.createConstraint(
                rid, drive, rid, joint, jointType=pb.JOINT_GEAR, jointAxis=[1, 0, 0],
                parentFramePosition=[0, 0, 0], childFramePosition=[0, 0, 0], physicsClientId=cid,
            )
            # gearRatio −1 makes the two joints turn the same way (PyBullet: > 0 reverses).
            pb.changeConstraint(gear, gearRatio=-1.0, maxForce=_MIMIC_MAX_FORCE_NM, erp=_MIMIC_ERP, physicsClientId=cid)

    @property
    def dt_s(self) -> float:
        """Duration of one ``step`` [s]."""
        return self.config.dt_s

    @property
    def t_s(self) -> float:
        """Simulated time since the last ``reset`` [s]."""
        return self.steps * self.config.dt_s

    def _check_open(self) -> None:
        if self.client_id < 0:
            raise RobotError("the simulator is closed")

    def reset(self, q_rad: np.ndarray = HOME_Q_RAD, gripper_open: float = 1.0) -> None:
        """Teleport the arm to ``q_rad`` (6,) [rad] at rest, the gripper to ``gripper_open``, and hold there."""
        self._check_open()
        q = np.asarray(q_rad, dtype=np.float64).reshape(-1)
        if q.shape != (len(self.arm_joint_ids),) or not np.all(np.isfinite(q)):
            raise RobotError(f"sim reset q_rad must be {len(self.arm_joint_ids)} finite numbers, got {q_rad!r}")
        drive = gripper_open_to_drive_rad(gripper_open)
        pb, cid = self._pb, self.client_id
        joints = [*self.arm_joint_ids, *self.gripper_joint_ids]
        for j, value in zip(joints, [*q.tolist(), *[drive] * len(self.gripper_joint_ids)], strict=True):
            pb.resetJointState(self.robot_id, j, value, 0.0, physicsClientId=cid)
        self.steps = 0
        n_arm = len(self.arm_joint_ids)
        self._goal = q.tolist()
        self._target[:n_arm] = self._goal
        self._target[n_arm] = drive
        self._target_vel[:] = [0.0] * len(self._target_vel)
        self._slew_vel[:] = [0.0] * n_arm
        self._moving = False
        self._send()

    def command(self, q_rad: np.ndarray, gripper_open: float) -> None:
        """Command arm joint angles ``q_rad`` (6,) [rad] and a gripper opening in [0, 1].

        Takes effect at the next ``step``; the arm's servo target moves toward ``q_rad`` at most at
        ``max_joint_speed_radps``, so both per-tick IK commands and sparse jumps are safe.
        """
        q = q_rad.tolist() if isinstance(q_rad, np.ndarray) else list(q_rad)
        n_arm = len(self.arm_joint_ids)
        if len(q) != n_arm or not math.isfinite(sum(q)):
            raise RobotError(f"sim command q_rad must be {n_arm} finite numbers, got {q_rad!r}")
        drive = gripper_open_to_drive_rad(gripper_open)
        self._goal = q
        if drive != self._target[n_arm]:
            self._target[n_arm] = drive
            self._dirty = True

    def _send(self) -> None:
        self._pb.setJointMotorControlArray(
            self.robot_id, self._joint_ids, self._pb.POSITION_CONTROL,
            targetPositions=self._target, targetVelocities=self._target_vel, forces=self._forces,
            positionGains=self._kp, velocityGains=self._kd, physicsClientId=self.client_id,
        )
        self._dirty = False

    def _advance_target(self) -> None:
        """Move the arm's servo target one step toward the goal and send it if it changed.

        Within one step's speed limit the target jumps onto the goal; beyond, it accelerates at
        most at ``max_joint_accel_radps2`` up to the speed limit and brakes so as to stop on the goal.
        """
        target, vel, slew, ff = self._target, self._target_vel, self._slew_vel, self._ff_gain
        dt, accel_step = self.config.dt_s, self.config.max_joint_accel_radps2 * self.config.dt_s
        two_accel = 2.0 * self.config.max_joint_accel_radps2
        moved = False
        for i, (goal, limit, vmax) in enumerate(zip(self._goal, self._max_step, self._vmax, strict=True)):
            delta = goal - target[i]
            if -limit <= delta <= limit:
                speed = delta / dt
            else:
                brake = math.copysign(min(math.sqrt(two_accel * abs(delta)), vmax), delta)
                speed = min(max(brake, slew[i] - accel_step), slew[i] + accel_step)
                if abs(speed * dt) > abs(delta):
                    speed = delta / dt
            slew[i] = speed
            target[i] += speed * dt
            vel[i] = speed * ff
            moved = moved or speed != 0.0
        # A target coming to rest is sent once more, to zero its feed-forward velocity.
        if moved or self._moving or self._dirty:
            self._send()
        self._moving = moved

    def step(self, n: int = 1) -> None:
        """Advance the physics by ``n`` steps of ``dt_s``."""
        self._check_open()
        pb, cid = self._pb, self.client_id
        for _ in range(n):
            self._advance_target()
            pb.stepSimulation(physicsClientId=cid)
            self.steps += 1

    def q_rad(self) -> np.ndarray:
        """Measured arm joint angles (6,) [rad]."""
        self._check_open()
        states = self._pb.getJointStates(self.robot_id, self.arm_joint_ids, physicsClientId=self.client_id)
        return np.array([s[0] for s in states])

    def qd_radps(self) -> np.ndarray:
        """Measured arm joint velocities (6,) [rad/s]."""
        self._check_open()
        states = self._pb.getJointStates(self.robot_id, self.arm_joint_ids, physicsClientId=self.client_id)
        return np.array([s[1] for s in states])

    @property
    def qd(self) -> np.ndarray:
        """Measured arm joint velocities (6,) [rad/s] (``qd_radps()``)."""
        return self.qd_radps()

    def drive_rad(self) -> float:
        """Measured gripper drive joint angle [rad] (0 open, 0.85 closed)."""
        self._check_open()
        state = self._pb.getJointState(self.robot_id, self.gripper_joint_ids[0], physicsClientId=self.client_id)
        return float(state[0])

    def gripper_open(self) -> float:
        """Measured gripper opening in [0, 1] (1 = fully open), from the drive joint."""
        return drive_rad_to_gripper_open(self.drive_rad())

    def tcp_pose(self) -> tuple[np.ndarray, np.ndarray]:
        """TCP (position [m], quaternion xyzw) in the base frame, by PyBullet's forward kinematics."""
        self._check_open()
        state = self._pb.getLinkState(
            self.robot_id, self.tcp_link_id, computeForwardKinematics=True, physicsClientId=self.client_id,
        )
        return np.array(state[4]), np.array(state[5])

    def arm_points_m(self) -> np.ndarray:
        """Positions of ``ARM_POINTS`` (9, 3) in the base frame [m] (one PyBullet call, ~6 µs)."""
        return self.arm_points_and_tcp()[0]

    def arm_points_and_tcp(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``arm_points_m()`` and ``tcp_pose()`` (position, quaternion xyzw) from the one PyBullet call
        both need: the TCP is the last of ``ARM_POINTS``, at its link frame."""
        self._check_open()
        states = self._pb.getLinkStates(
            self.robot_id, self._point_links, computeForwardKinematics=True, physicsClientId=self.client_id,
        )
        tcp = states[-1]
        points = np.array([s[0] if com else s[4] for s, com in zip(states, self._point_com, strict=True)])
        return points, np.array(tcp[4]), np.array(tcp[5])

    def close(self) -> None:
        """Disconnect the physics client; further calls raise RobotError. Idempotent."""
        if self.client_id >= 0:
            try:
                self._pb.disconnect(physicsClientId=self.client_id)
            finally:
                self.client_id = -1

    def __enter__(self) -> Sim:
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None,
    ) -> None:
        self.close()
