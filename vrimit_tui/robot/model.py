"""The robot model: the xArm6 with gripper that ``pybullet_data`` ships, plus a ``tcp`` frame.

Both placo (IK) and PyBullet (simulation) load the same derived URDF (placo without its meshes),
so they agree on every frame, the TCP included. Frames: base frame +Z up, +X forward, origin at the robot base.
"""

from __future__ import annotations

import hashlib
import math
import os
import tempfile
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

import numpy as np

from vrimit_tui.errors import RobotError

SOURCE_URDF_RELPATH = "xarm/xarm6_with_gripper.urdf"
"""The URDF inside ``pybullet_data.getDataPath()``."""

ARM_JOINTS: tuple[str, ...] = ("joint1", "joint2", "joint3", "joint4", "joint5", "joint6")
GRIPPER_DRIVE = "drive_joint"
"""The gripper's actuated joint: 0 rad = fully open, ``GRIPPER_CLOSED_RAD`` = closed."""
GRIPPER_MIMIC: tuple[str, ...] = (
    "left_finger_joint", "left_inner_knuckle_joint",
    "right_outer_knuckle_joint", "right_finger_joint", "right_inner_knuckle_joint",
)
"""Joints that mimic ``GRIPPER_DRIVE`` with multiplier 1, offset 0 (so they take the same angle)."""
GRIPPER_JOINTS: tuple[str, ...] = (GRIPPER_DRIVE, *GRIPPER_MIMIC)
GRIPPER_CLOSED_RAD = 0.85

GRIPPER_BASE_LINK = "xarm_gripper_base_link"
TCP_LINK = "tcp"
TCP_OFFSET_M = 0.155
"""TCP offset along the z axis of ``GRIPPER_BASE_LINK`` (= the flange, link6) [m].

Measured on the PyBullet collision hulls of the fingers: their inner pads (3 cm wide) span z
0.123–0.161 m fully open (8.9 cm apart) and 0.135–0.172 m when closed on a 4 cm cube (drive
≈ 0.45 rad); the fingertips are at 0.161–0.173 m. 0.155 m is the pad centre at that grasp, so a
TCP placed at an object's centre grasps it centrally; with the TCP at the centre of a 4 cm cube
resting on the table the fingertips clear the table by about 3 mm.
"""

ARM_POINTS: tuple[str, ...] = (
    "base", "shoulder", "elbow", "wrist", "flange", "gripper", "finger_left", "finger_right", "tcp",
)
"""The points ``Sim.arm_points_m`` returns, telemetry carries and the app draws, in order: the arm's chain
base → flange → gripper, the two fingers (their centres of mass, which open and close with the gripper) and
the TCP; enough to draw the arm as a stick figure. A fact of the model, so the app needs no simulator."""
ARM_POINT_LINKS: tuple[tuple[str, bool], ...] = (
    ("link_base", False), ("link1", False), ("link3", False), ("link4", False), ("link6", False),
    (GRIPPER_BASE_LINK, False), ("left_finger", True), ("right_finger", True), (TCP_LINK, False),
)
"""(link, use its centre of mass instead of its frame origin) for each of ``ARM_POINTS``."""

TOP_DOWN_QUAT_XYZW: tuple[float, float, float, float] = (1.0, 0.0, 0.0, 0.0)
"""TCP orientation with the gripper pointing down (−Z): a half turn about base X. The fingers
then close along the base Y axis."""

HOME_Q_RAD: np.ndarray = np.array([0.0, -0.63708294, -0.63845843, 0.0, 1.27554136, 0.0])
"""Ready pose: gripper pointing straight down, TCP at ``HOME_TCP_POS_M``. With joints 1, 4 and 6
at zero the gripper points down exactly when q5 = −(q2 + q3)."""
HOME_Q_RAD.setflags(write=False)
HOME_TCP_POS_M: np.ndarray = np.array([0.30, 0.0, 0.25])
"""TCP position at ``HOME_Q_RAD`` (base frame) [m]. The box x 0.2–0.5, y ±0.25, z 0.02–0.42 around it
is reachable with the gripper pointing down (z up to 0.45 except at the two far top corners)."""
HOME_TCP_POS_M.setflags(write=False)

_CACHE_ENV = "VRIMIT_CACHE_DIR"


@dataclass(frozen=True, slots=True)
class JointLimits:
    """Limits of a group of joints as the URDF states them, one entry per joint."""

    names: tuple[str, ...]
    lower_rad: np.ndarray
    upper_rad: np.ndarray
    velocity_radps: np.ndarray
    effort_nm: np.ndarray

    def contains(self, q_rad: np.ndarray, tol_rad: float = 1e-9) -> bool:
        """True when every joint of ``q_rad`` lies within its limits (up to ``tol_rad``)."""
        q = np.asarray(q_rad, dtype=np.float64)
        return bool(np.all(q >= self.lower_rad - tol_rad) and np.all(q <= self.upper_rad + tol_rad))


def source_urdf_path() -> Path:
    """The original xArm6-with-gripper URDF inside ``pybullet_data``; RobotError when missing."""
    try:
        import pybullet_data
    except ImportError as exc:
        raise RobotError("pybullet_data is not installed (it comes with the pybullet package)") from exc
    path = Path(pybullet_data.getDataPath()) / SOURCE_URDF_RELPATH
    if not path.is_file():
        raise RobotError(f"robot model not found: {path} (is pybullet installed completely?)")
    return path


@lru_cache(maxsize=4)
def _derived_urdf_text(source: Path) -> str:
    """The source URDF with absolute mesh paths and a fixed ``tcp`` link on the gripper base."""
    text = source.read_text(encoding="utf-8")
    root_dir = source.parent
    # Mesh URIs are package://<pkg>/..., and both packages sit beside the URDF; absolute paths
    # let pinocchio and PyBullet find the meshes without a ROS package path.
    for package in ("xarm_description", "xarm_gripper"):
        text = text.replace(f"package://{package}/", f"{(root_dir / package).as_posix()}/")
    # A link without <inertial> gets 1 kg in PyBullet (and a warning on stderr), so the tcp link
    # carries a negligible one and the fixed root link an explicit zero.
    text = text.replace(
        '<link name="world"/>',
        '<link name="world"><inertial><origin rpy="0 0 0" xyz="0 0 0"/><mass value="0"/>'
        '<inertia ixx="0" ixy="0" ixz="0" iyy="0" iyz="0" izz="0"/></inertial></link>',
    )
    tcp = (
        f'  <link name="{TCP_LINK}">\n'
        '    <inertial><origin rpy="0 0 0" xyz="0 0 0"/><mass value="1e-6"/>'
        '<inertia ixx="1e-12" ixy="0" ixz="0" iyy="1e-12" iyz="0" izz="1e-12"/></inertial>\n'
        "  </link>\n"
        f'  <joint name="{TCP_LINK}_joint" type="fixed">\n'
        f'    <parent link="{GRIPPER_BASE_LINK}"/>\n'
        f'    <child link="{TCP_LINK}"/>\n'
        f'    <origin rpy="0 0 0" xyz="0 0 {TCP_OFFSET_M!r}"/>\n'
        "  </joint>\n"
        "</robot>"
    )
    head, sep, _tail = text.rpartition("</robot>")
    if not sep:
        raise RobotError(f"robot model {source} is not a URDF (no </robot>)")
    return head + tcp + "\n"


@lru_cache(maxsize=4)
def _kinematic_urdf_text(source: Path) -> str:
    """The derived URDF without visual and collision geometry: the same tree, joints and inertias.

    placo's IK needs no meshes, and loading them takes pinocchio ~0.5 s against ~2 ms without.
    """
    root = ET.fromstring(_derived_urdf_text(source))
    for link in root.findall("link"):
        for geometry in link.findall("visual") + link.findall("collision"):
            link.remove(geometry)
    return ET.tostring(root, encoding="unicode") + "\n"


def cache_dir() -> Path:
    """Where derived files go: ``$VRIMIT_CACHE_DIR``, else ``$XDG_CACHE_HOME/vrimit``, else ``~/.cache/vrimit``."""
    if os.environ.get(_CACHE_ENV):
        return Path(os.environ[_CACHE_ENV])
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "vrimit"


def _write_atomic(path: Path, text: str) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=path.name, suffix=".tmp")
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as f:
            f.write(text)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def _cached_file(text: str, stem: str, directory: Path) -> Path:
    digest = hashlib.sha256(text.encode("utf-8")).hexdigest()[:16]
    candidates = [directory, Path(tempfile.gettempdir()) / f"vrimit-{os.getuid()}"]
    errors = []
    for folder in candidates:
        path = folder / f"{stem}-{digest}.urdf"
        try:
            if not (path.is_file() and path.read_text(encoding="utf-8") == text):
                _write_atomic(path, text)
            return path
        except OSError as exc:
            errors.append(f"{folder}: {exc}")
    raise RobotError("cannot write the robot model to a cache directory: " + "; ".join(errors))


def robot_urdf_path(kinematics_only: bool = False) -> Path:
    """The derived URDF (source + ``tcp`` link) that PyBullet loads, written once per content.

    ``kinematics_only`` gives the same model without meshes, which placo loads. Files are keyed
    by a hash of their content and written atomically, so concurrent processes never see a
    partial file.
    """
    source = source_urdf_path()
    if kinematics_only:
        return _cached_file(_kinematic_urdf_text(source), "xarm6_with_gripper_tcp_kinematic", cache_dir())
    return _cached_file(_derived_urdf_text(source), "xarm6_with_gripper_tcp", cache_dir())


def _limits_from_urdf(path: Path, names: tuple[str, ...]) -> JointLimits:
    try:
        root = ET.parse(path).getroot()
    except (OSError, ET.ParseError) as exc:
        raise RobotError(f"cannot read robot model {path}: {exc}") from exc
    joints = {j.get("name"): j for j in root.findall("joint")}
    rows = []
    for name in names:
        joint = joints.get(name)
        limit = joint.find("limit") if joint is not None else None
        if limit is None:
            raise RobotError(f"robot model {path} has no limits for joint {name!r}")
        rows.append([float(limit.get(k, "nan")) for k in ("lower", "upper", "velocity", "effort")])
    table = np.array(rows, dtype=np.float64)
    table.setflags(write=False)
    return JointLimits(names, table[:, 0], table[:, 1], table[:, 2], table[:, 3])


@lru_cache(maxsize=1)
def arm_joint_limits() -> JointLimits:
    """Position, velocity and effort limits of ``ARM_JOINTS``, read from the URDF."""
    return _limits_from_urdf(source_urdf_path(), ARM_JOINTS)


@lru_cache(maxsize=1)
def gripper_joint_limits() -> JointLimits:
    """Limits of ``GRIPPER_JOINTS`` (drive first), read from the URDF."""
    return _limits_from_urdf(source_urdf_path(), GRIPPER_JOINTS)


def gripper_open_to_drive_rad(open01: float) -> float:
    """Gripper opening in [0, 1] (1 = fully open) to the drive joint angle (0 rad = open); clamped."""
    value = float(open01)
    if not np.isfinite(value):
        raise RobotError(f"gripper opening must be a finite number in [0, 1], got {open01}")
    return (1.0 - min(max(value, 0.0), 1.0)) * GRIPPER_CLOSED_RAD


def drive_rad_to_gripper_open(drive_rad: float) -> float:
    """Drive joint angle to the gripper opening in [0, 1]; the inverse of ``gripper_open_to_drive_rad``."""
    return min(max(1.0 - float(drive_rad) / GRIPPER_CLOSED_RAD, 0.0), 1.0)


def quat_xyzw_to_matrix(quat_xyzw: np.ndarray) -> np.ndarray:
    """(3, 3) rotation matrix of a quaternion (x, y, z, w); normalises it first."""
    x, y, z, w = np.asarray(quat_xyzw, dtype=np.float64) / np.linalg.norm(quat_xyzw)
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ])


def matrix_to_quat_xyzw(R: np.ndarray) -> np.ndarray:
    """Quaternion (x, y, z, w) of a rotation matrix, with w >= 0 (Shepperd's method, stable near π)."""
    # Plain floats: this runs in the control loop, and numpy scalar arithmetic is ~5x slower here.
    (m00, m01, m02), (m10, m11, m12), (m20, m21, m22) = np.asarray(R, dtype=np.float64)[:3, :3].tolist()
    trace = m00 + m11 + m22
    if trace > 0:
        s = 2.0 * math.sqrt(1.0 + trace)
        q = [(m21 - m12) / s, (m02 - m20) / s, (m10 - m01) / s, 0.25 * s]
    elif m00 > m11 and m00 > m22:
        s = 2.0 * math.sqrt(1.0 + m00 - m11 - m22)
        q = [0.25 * s, (m01 + m10) / s, (m02 + m20) / s, (m21 - m12) / s]
    elif m11 > m22:
        s = 2.0 * math.sqrt(1.0 + m11 - m00 - m22)
        q = [(m01 + m10) / s, 0.25 * s, (m12 + m21) / s, (m02 - m20) / s]
    else:
        s = 2.0 * math.sqrt(1.0 + m22 - m00 - m11)
        q = [(m02 + m20) / s, (m12 + m21) / s, 0.25 * s, (m10 - m01) / s]
    norm = math.sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3])
    sign = -1.0 if q[3] < 0 else 1.0
    return np.array([sign * v / norm for v in q])


def quat_angle_rad(a_xyzw: np.ndarray, b_xyzw: np.ndarray) -> float:
    """Angle of the rotation from orientation ``a`` to ``b`` [rad], in [0, π]; accurate near zero."""
    a = np.asarray(a_xyzw, dtype=np.float64) / np.linalg.norm(a_xyzw)
    b = np.asarray(b_xyzw, dtype=np.float64) / np.linalg.norm(b_xyzw)
    w = a[3] * b[3] + np.dot(a[:3], b[:3])
    v = a[3] * b[:3] - b[3] * a[:3] - np.cross(a[:3], b[:3])
    return 2.0 * float(np.arctan2(np.linalg.norm(v), abs(w)))
