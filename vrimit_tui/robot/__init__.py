"""The robot layer: the xArm6 + gripper model, placo differential IK and the PyBullet simulator.

Importing it is cheap: placo and pybullet load when an ``IKSolver`` or a ``Sim`` is created.
"""

from vrimit_tui.robot.ik import IKConfig, IKSolver
from vrimit_tui.robot.model import (
    ARM_JOINTS,
    GRIPPER_DRIVE,
    GRIPPER_JOINTS,
    GRIPPER_MIMIC,
    HOME_Q_RAD,
    HOME_TCP_POS_M,
    TCP_OFFSET_M,
    TOP_DOWN_QUAT_XYZW,
    arm_joint_limits,
    drive_rad_to_gripper_open,
    gripper_open_to_drive_rad,
    robot_urdf_path,
)
from vrimit_tui.robot.sim import Sim, SimConfig

__all__ = [
    "ARM_JOINTS",
    "GRIPPER_DRIVE",
    "GRIPPER_JOINTS",
    "GRIPPER_MIMIC",
    "HOME_Q_RAD",
    "HOME_TCP_POS_M",
    "TCP_OFFSET_M",
    "TOP_DOWN_QUAT_XYZW",
    "IKConfig",
    "IKSolver",
    "Sim",
    "SimConfig",
    "arm_joint_limits",
    "drive_rad_to_gripper_open",
    "gripper_open_to_drive_rad",
    "robot_urdf_path",
]
