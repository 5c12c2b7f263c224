"""A PyBullet world of its own that mirrors the engine's scene from telemetry and renders it on the CPU.

The engine's simulator is never touched: this world holds the same robot and table, a visual-only
cube, goal and IK-target marker, and teleports them to what each telemetry snapshot says before a
render (no physics step). TinyRenderer (``getCameraImage``) works headless and needs no GPU.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pybullet as pb

from vrimit_tui.engine.telemetry import Telemetry
from vrimit_tui.errors import ConfigError
from vrimit_tui.headset.meshes import render_urdf_path
from vrimit_tui.robot.sim import Sim, SimConfig
from vrimit_tui.transforms import quat_to_matrix

OVERVIEW_EYE_M = (-0.35, -0.60, 0.70)
"""The fixed overview camera: behind the robot, to its right and above, where an operator stands (base frame) [m]."""
OVERVIEW_AT_M = (0.30, 0.0, 0.12)
"""What the overview camera looks at: the middle of the workspace on the table [m]."""
_HIDDEN = [0.0, 0.0, -10.0]  # below the table, out of every view


@dataclass(frozen=True, slots=True)
class RenderConfig:
    """Image size and optics of the headset view."""

    width: int = 480
    height: int = 360
    fov_deg: float = 75.0
    """Vertical field of view [deg]."""
    near_m: float = 0.02
    far_m: float = 5.0

    def __post_init__(self) -> None:
        if not (64 <= self.width <= 1920 and 48 <= self.height <= 1080) or self.width % 2 or self.height % 2:
            raise ConfigError(f"render size must be even and within 64x48..1920x1080, got {self.width}x{self.height}")
        if not 20.0 <= self.fov_deg <= 120.0:
            raise ConfigError(f"field of view must be in [20, 120] degrees, got {self.fov_deg}")


@dataclass(frozen=True, slots=True)
class Camera:
    """Where a render looks from: eye, target and up, base frame [m]."""

    eye_m: tuple[float, float, float]
    at_m: tuple[float, float, float]
    up: tuple[float, float, float] = (0.0, 0.0, 1.0)
    source: str = "overview"
    """``head`` (the operator's head pose) or ``overview`` (the fixed camera)."""


OVERVIEW = Camera(OVERVIEW_EYE_M, OVERVIEW_AT_M)


def head_camera(t: Telemetry) -> Camera | None:
    """The camera at the operator's head (it looks along its −Z, +Y up), or None without a head pose."""
    if not np.isfinite(t.head_pos_m).all() or not np.isfinite(t.head_quat_xyzw).all():
        return None
    rot = quat_to_matrix(t.head_quat_xyzw)
    eye = np.asarray(t.head_pos_m, dtype=np.float64)
    return Camera(tuple(eye), tuple(eye + rot @ [0.0, 0.0, -1.0]), tuple(rot @ [0.0, 1.0, 0.0]), source="head")


class SceneMirror:
    """The mirrored world; ``update`` it from a snapshot, then ``render`` it from a ``Camera``."""

    def __init__(self, config: RenderConfig | None = None, cube_size_m: float = 0.04) -> None:
        self.config = c = config or RenderConfig()
        self._sim = Sim(SimConfig(with_table=True, urdf_path=render_urdf_path()))
        cid = self._cid = self._sim.client_id
        half = [cube_size_m / 2] * 3
        self._cube = self._marker(
            pb.createVisualShape(pb.GEOM_BOX, halfExtents=half, rgbaColor=[0.85, 0.2, 0.2, 1], physicsClientId=cid)
        )
        self._goal = self._marker(
            pb.createVisualShape(pb.GEOM_SPHERE, radius=0.02, rgbaColor=[0.1, 0.8, 0.2, 0.6], physicsClientId=cid)
        )
        self._target = self._marker(
            pb.createVisualShape(pb.GEOM_SPHERE, radius=0.008, rgbaColor=[1.0, 0.85, 0.1, 1], physicsClientId=cid)
        )
        self._projection = pb.computeProjectionMatrixFOV(c.fov_deg, c.width / c.height, c.near_m, c.far_m)

    def _marker(self, visual: int) -> int:
        return pb.createMultiBody(
            baseMass=0.0,
            baseCollisionShapeIndex=-1,
            baseVisualShapeIndex=visual,
            basePosition=_HIDDEN,
            physicsClientId=self._cid,
        )

    def update(self, t: Telemetry) -> None:
        """Teleport the arm, gripper, cube, goal and target to what ``t`` says (NaN hides a marker)."""
        if np.isfinite(t.q_rad).all():
            self._sim.reset(t.q_rad, gripper_open=min(1.0, max(0.0, t.gripper_open)))
        for body, pos in ((self._cube, t.object_pos_m), (self._goal, t.goal_pos_m), (self._target, t.target_pos_m)):
            where = pos.tolist() if np.isfinite(pos).all() else _HIDDEN
            pb.resetBasePositionAndOrientation(body, where, [0.0, 0.0, 0.0, 1.0], physicsClientId=self._cid)

    def render(self, camera: Camera) -> np.ndarray:
        """An (H, W, 3) uint8 RGB image from ``camera`` (TinyRenderer, CPU only)."""
        c = self.config
        view = pb.computeViewMatrix(camera.eye_m, camera.at_m, camera.up)
        _w, _h, rgba, _depth, _seg = pb.getCameraImage(
            c.width,
            c.height,
            view,
            self._projection,
            renderer=pb.ER_TINY_RENDERER,
            flags=pb.ER_NO_SEGMENTATION_MASK,
            lightDirection=[-0.4, -0.3, 1.0],
            shadow=0,
            physicsClientId=self._cid,
        )
        return np.asarray(rgba, dtype=np.uint8).reshape(c.height, c.width, 4)[:, :, :3].copy()

    def project(self, camera: Camera, point_m: np.ndarray) -> tuple[int, int] | None:
        """The pixel (column, row) where ``point_m`` appears in a render from ``camera``, None when behind it."""
        c = self.config
        view = np.array(pb.computeViewMatrix(camera.eye_m, camera.at_m, camera.up)).reshape(4, 4).T
        proj = np.array(self._projection).reshape(4, 4).T
        clip = proj @ view @ np.append(np.asarray(point_m, dtype=np.float64), 1.0)
        if clip[3] <= 0:
            return None
        x, y = clip[0] / clip[3], clip[1] / clip[3]
        col, row = (x + 1) / 2 * c.width, (1 - y) / 2 * c.height
        if not (0 <= col < c.width and 0 <= row < c.height) or math.isnan(col):
            return None
        return int(col), int(row)

    def close(self) -> None:
        self._sim.close()
