"""The viewer's 3D scene: the xArm6 + gripper from the URDF the simulator loads, its task and the hand.

``ArmScene.update(frame)`` draws one ``ViewFrame`` (from a live telemetry snapshot or a recorded
episode's sample): the arm posed by the measured joints, the commanded pose as a ghost, the cube,
the place and the reach target at their true size, the table, the workspace box, the TCP's trail,
the hand's smoothed points and wrist frame in the robot's frame coloured by the clutch, a success
highlight, and a small panel (task, seed, recording, clutch, latency). The URDF's joints are posed
by its own forward kinematics here (``UrdfPoser``), not yourdfpy's scene-graph update (5 ms a call).
"""

from __future__ import annotations

import collections
import math
import time
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np
from scipy.spatial.transform import Rotation

from vrimit_tui.robot.model import ARM_JOINTS, GRIPPER_JOINTS, gripper_open_to_drive_rad, robot_urdf_path
from vrimit_tui.robot.sim import TABLE_TOP_Z_M
from vrimit_tui.tasks.guidance import guidance_from_snapshot
from vrimit_tui.tasks.pick_place import PickPlaceConfig
from vrimit_tui.tasks.reach import ReachConfig

if TYPE_CHECKING:
    import viser

    from vrimit_tui.engine.telemetry import Telemetry

CLUTCH_COLOURS: dict[str, tuple[int, int, int]] = {
    "engaged": (40, 200, 90), "released": (240, 190, 40), "lost": (220, 50, 50),
}
"""Hand colour by clutch state."""
_NAN3 = np.full(3, np.nan)


@dataclass(frozen=True, slots=True)
class ViewFrame:
    """What one redraw shows; base frame, SI units, NaN = not known."""

    t_ns: int
    """When the engine published it (``time.time_ns`` clock), or the sample's time in a replay."""
    q_rad: np.ndarray
    q_cmd_rad: np.ndarray
    gripper_open: float
    tcp_pos_m: np.ndarray
    goal_pos_m: np.ndarray = field(default_factory=lambda: _NAN3.copy())
    object_pos_m: np.ndarray = field(default_factory=lambda: _NAN3.copy())
    object_quat_xyzw: np.ndarray = field(default_factory=lambda: np.full(4, np.nan))
    hand_points_m: np.ndarray = field(default_factory=lambda: np.full((3, 3), np.nan))
    hand_quat_xyzw: np.ndarray = field(default_factory=lambda: np.full(4, np.nan))
    clutch: str = "lost"
    """engaged | released | lost."""
    success: bool | None = None
    phase: str = ""
    task: str = ""
    seed: int | None = None
    recording: str = "idle"
    """idle | recording | stopped | replay."""
    recording_s: float = 0.0
    latency_ms: float | None = None

    @classmethod
    def from_telemetry(cls, t: Telemetry, task: str) -> ViewFrame:
        clutch = "engaged" if t.engaged else "released" if t.tracked else "lost"
        rec = "recording" if t.recording else "stopped" if t.has_episode else "idle"
        lat = float(np.median(t.latency_us[-90:])) / 1000.0 if t.latency_us.size else None
        return cls(t_ns=t.t_ns, q_rad=t.q_rad, q_cmd_rad=t.q_cmd_rad, gripper_open=t.gripper_open,
                   tcp_pos_m=t.tcp_pos_m, goal_pos_m=t.goal_pos_m, object_pos_m=t.object_pos_m,
                   object_quat_xyzw=t.object_quat_xyzw, hand_points_m=t.hand_points_m,
                   hand_quat_xyzw=t.hand_quat_xyzw, clutch=clutch, success=t.success_now,
                   phase=guidance_from_snapshot(t, task).phase, task=task, seed=t.episode_seed, recording=rec,
                   recording_s=t.recording_s, latency_ms=lat)


def _axis_angle(axis: np.ndarray, angle: float) -> np.ndarray:
    x, y, z = axis / np.linalg.norm(axis)
    c, s = math.cos(angle), math.sin(angle)
    C = 1 - c
    return np.array([[c + x * x * C, x * y * C - z * s, x * z * C + y * s],
                     [y * x * C + z * s, c + y * y * C, y * z * C - x * s],
                     [z * x * C - y * s, z * y * C + x * s, c + z * z * C]])


def _wxyz(R: np.ndarray) -> np.ndarray:
    """Unit quaternion (w, x, y, z) of a rotation matrix."""
    x, y, z, w = Rotation.from_matrix(R).as_quat()
    return np.array([w, x, y, z])


class UrdfPoser:
    """Forward kinematics of a yourdfpy URDF: each joint's parent→child transform for a configuration."""

    def __init__(self, urdf: Any) -> None:
        self.urdf = urdf
        self.joints = list(urdf.joint_map.values())
        self.base_link: str = urdf.base_link

    def transforms(self, cfg: dict[str, float]) -> list[np.ndarray]:
        """4×4 parent→child transform of every joint (in ``joint_map`` order) for joint values ``cfg``
        (a mimic joint follows its master)."""
        out = []
        for j in self.joints:
            T = np.array(j.origin, dtype=np.float64) if j.origin is not None else np.eye(4)
            if j.type in ("revolute", "continuous"):
                if j.mimic is not None:
                    q = cfg.get(j.mimic.joint, 0.0) * j.mimic.multiplier + j.mimic.offset
                else:
                    q = cfg.get(j.name, 0.0)
                M = np.eye(4)
                M[:3, :3] = _axis_angle(np.asarray(j.axis, dtype=np.float64), q)
                T = T @ M
            out.append(T)
        return out

    def link_poses(self, cfg: dict[str, float]) -> dict[str, np.ndarray]:
        """4×4 base-frame pose of every link for ``cfg``."""
        return self.compose(self.transforms(cfg))

    def compose(self, transforms: list[np.ndarray]) -> dict[str, np.ndarray]:
        """Link poses from per-joint transforms (``transforms`` or ones read back from a scene)."""
        poses = {self.base_link: np.eye(4)}
        pending = list(zip(self.joints, transforms, strict=True))
        while pending:
            rest = []
            for j, T in pending:
                if j.parent in poses:
                    poses[j.child] = poses[j.parent] @ T
                else:
                    rest.append((j, T))
            if len(rest) == len(pending):
                break
            pending = rest
        return poses


def joint_config(q_rad: np.ndarray, gripper_open: float) -> dict[str, float]:
    """Joint values by URDF name: the arm's six and the gripper's drive (the mimic joints follow)."""
    cfg = {name: float(v) for name, v in zip(ARM_JOINTS, q_rad, strict=True)}
    cfg[GRIPPER_JOINTS[0]] = gripper_open_to_drive_rad(float(gripper_open)) if math.isfinite(gripper_open) else 0.0
    return cfg


def load_urdf() -> Any:
    """The simulator's URDF (``robot_urdf_path()``) with its visual meshes (seconds: trimesh loads them)."""
    import yourdfpy

    return yourdfpy.URDF.load(str(robot_urdf_path()), build_scene_graph=True, load_meshes=True)


class ArmScene:
    """Everything the page draws, on one viser server; ``update(frame)`` redraws (call from one thread)."""

    def __init__(self, server: viser.ViserServer, urdf: Any, workspace: tuple[tuple[float, ...], tuple[float, ...]],
                 trail_s: float = 3.0) -> None:
        from viser.extras import ViserUrdf

        self.server = server
        self.poser = UrdfPoser(urdf)
        scene = server.scene
        scene.set_up_direction("+z")
        # Plain lights, no environment map: with software WebGL (and offline) the default image-based
        # lighting washed every surface out to white.
        scene.configure_environment_map(None)
        scene.add_light_ambient("/light/ambient", intensity=0.6)
        scene.add_light_directional("/light/sun", intensity=2.0, wxyz=(0.92, 0.2, 0.3, 0.1))
        # Beside and behind the operator's right shoulder, looking at the middle of the workspace.
        server.initial_camera.position = (0.95, -0.75, 0.6)
        server.initial_camera.look_at = (0.32, 0.0, 0.1)
        scene.add_grid("/grid", width=1.4, height=1.4, cell_size=0.1, position=(0.3, 0.0, TABLE_TOP_Z_M + 0.0005))
        scene.add_box("/table", color=(120, 95, 70), dimensions=(1.2, 1.4, 0.05),
                      position=(0.3, 0.0, TABLE_TOP_Z_M - 0.025))
        lo, hi = np.asarray(workspace[0]), np.asarray(workspace[1])
        scene.add_box("/workspace", color=(120, 120, 120), dimensions=tuple(hi - lo), wireframe=True,
                      position=tuple((lo + hi) / 2))
        self.robot = ViserUrdf(server, urdf, root_node_name="/robot", mesh_color_override=(0.42, 0.46, 0.55))
        self.ghost = ViserUrdf(server, urdf, root_node_name="/ghost", mesh_color_override=(0.55, 0.75, 1.0, 0.25))
        cube = PickPlaceConfig().cube_size_m
        self.cube = scene.add_box("/cube", color=(215, 50, 50), dimensions=(cube, cube, cube), visible=False)
        self.place = scene.add_box("/place", color=(40, 200, 90), dimensions=(cube, cube, cube), wireframe=True,
                                   visible=False)
        self.target = scene.add_icosphere("/target", radius=ReachConfig().sphere_radius_m, color=(40, 200, 90),
                                          opacity=0.5, visible=False)
        self.trail = scene.add_point_cloud("/trail", np.zeros((1, 3)), (255, 255, 255), point_size=0.004,
                                           precision="float32", visible=False)
        self.hand_points = scene.add_point_cloud("/hand/points", np.zeros((3, 3)), CLUTCH_COLOURS["lost"],
                                                 point_size=0.012, point_shape="circle", precision="float32",
                                                 visible=False)
        self.hand_lines = scene.add_line_segments("/hand/lines", np.zeros((2, 2, 3)), CLUTCH_COLOURS["lost"],
                                                  thickness=0.003, visible=False)
        self.wrist = scene.add_frame("/hand/wrist", axes_length=0.05, axes_radius=0.003, visible=False)
        self.success_label = scene.add_label("/success", "✓ SUCCESS", visible=False)
        gui = server.gui
        self.status = gui.add_markdown("vrimit: waiting for the engine")
        self.stamp = gui.add_text("pose stamp [ms]", initial_value="", disabled=True)
        self._trail: collections.deque[tuple[int, np.ndarray]] = collections.deque()
        self._trail_ns = int(trail_s * 1e9)
        self._ghost_every_ns = 100_000_000
        self._ghost_at_ns = 0
        self._moving = [j.type in ("revolute", "continuous") for j in self.poser.joints]
        self._sent: dict[int, dict[str, float]] = {}
        self.last_frame: ViewFrame | None = None
        self.last_transforms: list[np.ndarray] = []
        """The joint transforms last sent for the measured arm (what the page poses it with)."""

    def _pose(self, urdf_view: Any, cfg: dict[str, float]) -> list[np.ndarray]:
        """Pose ``urdf_view``'s joint frames for ``cfg``, sending only the joints that moved since the last
        call (each property set is a message every page must handle)."""
        key = id(urdf_view)
        sent = self._sent.setdefault(key, {})
        transforms = self.poser.transforms(cfg)
        for j, T, handle, moving in zip(self.poser.joints, transforms, urdf_view._joint_frames, self._moving,
                                        strict=True):
            value = cfg.get(j.mimic.joint if j.mimic is not None else j.name, 0.0) if moving else 0.0
            if j.name in sent and abs(sent[j.name] - value) < 1e-5:
                continue
            sent[j.name] = value
            handle.wxyz = _wxyz(T[:3, :3])
            handle.position = T[:3, 3]
        return transforms

    def update(self, f: ViewFrame) -> None:
        """Draw frame ``f`` (one batch of messages to every connected page)."""
        with self.server.atomic():
            self.last_transforms = self._pose(self.robot, joint_config(f.q_rad, f.gripper_open))
            now = time.monotonic_ns()
            if now - self._ghost_at_ns >= self._ghost_every_ns:  # the ghost moves with the hand: 10 Hz is plenty
                self._ghost_at_ns = now
                self._pose(self.ghost, joint_config(f.q_cmd_rad, f.gripper_open))
            self._objects(f)
            self._hand(f)
            self._tcp_trail(f)
            self._panel(f)
        self.last_frame = f

    def _objects(self, f: ViewFrame) -> None:
        has_object = bool(np.all(np.isfinite(f.object_pos_m)))
        has_goal = bool(np.all(np.isfinite(f.goal_pos_m)))
        if has_object:
            self.cube.position = f.object_pos_m
            q = f.object_quat_xyzw
            if np.all(np.isfinite(q)):
                self.cube.wxyz = (q[3], q[0], q[1], q[2])
            self.cube.color = (40, 200, 90) if f.success else (215, 50, 50)
        self.cube.visible = has_object
        self.place.visible = has_goal and has_object
        self.target.visible = has_goal and not has_object
        if has_goal:
            (self.place if has_object else self.target).position = f.goal_pos_m
        self.success_label.visible = bool(f.success)
        if f.success and has_goal:
            self.success_label.position = f.goal_pos_m + np.array([0.0, 0.0, 0.08])

    def _hand(self, f: ViewFrame) -> None:
        pts = f.hand_points_m
        shown = bool(np.all(np.isfinite(pts[0])))
        colour = CLUTCH_COLOURS.get(f.clutch, CLUTCH_COLOURS["lost"])
        for handle in (self.hand_points, self.hand_lines, self.wrist):
            handle.visible = shown
        if not shown:
            return
        fingers = pts[1:][np.all(np.isfinite(pts[1:]), axis=1)]
        self.hand_points.points = np.vstack([pts[:1], fingers]).astype(np.float32)
        self.hand_points.colors = np.tile(np.array(colour, dtype=np.uint8), (1 + len(fingers), 1))
        if len(fingers):
            self.hand_lines.points = np.stack([np.stack([pts[0], p]) for p in fingers]).astype(np.float32)
            self.hand_lines.colors = np.array(colour, dtype=np.uint8)
        else:
            self.hand_lines.visible = False
        self.wrist.position = pts[0]
        q = f.hand_quat_xyzw
        if np.all(np.isfinite(q)):
            self.wrist.wxyz = (q[3], q[0], q[1], q[2])
        else:  # the wire format carries no wrist orientation (binary, JSON): no axes to show
            self.wrist.visible = False

    def _tcp_trail(self, f: ViewFrame) -> None:
        if not np.all(np.isfinite(f.tcp_pos_m)):
            return
        trail = self._trail
        if trail and f.t_ns < trail[-1][0]:  # a replay jumped back: start the trail again
            trail.clear()
        trail.append((f.t_ns, np.asarray(f.tcp_pos_m, dtype=np.float64)))
        while trail and f.t_ns - trail[0][0] > self._trail_ns:
            trail.popleft()
        self.trail.points = np.array([p for _, p in trail], dtype=np.float32)
        self.trail.visible = True

    def _panel(self, f: ViewFrame) -> None:
        seed = "–" if f.seed is None else str(f.seed)
        rec = f.recording if f.recording == "idle" else f"{f.recording} {f.recording_s:.1f} s"
        latency = "–" if f.latency_ms is None else f"{f.latency_ms:.1f} ms"
        success = " · **✓ SUCCESS**" if f.success else ""
        self.status.content = (f"**{f.task or 'no task'}** · seed {seed} · {f.phase or '–'}{success}  \n"
                               f"{rec} · clutch {f.clutch} · recv→cmd {latency}")
        self.stamp.value = f"{f.t_ns / 1e6:.1f}"

    def link_positions_m(self) -> dict[str, np.ndarray]:
        """Base-frame position of every link as the scene's own frame handles pose the measured arm now
        (read back from the server's scene nodes, not recomputed from the joints)."""
        transforms = []
        for handle in self.robot._joint_frames:
            w, x, y, z = handle.wxyz
            T = np.eye(4)
            T[:3, :3] = Rotation.from_quat([x, y, z, w]).as_matrix()
            T[:3, 3] = handle.position
            transforms.append(T)
        return {name: pose[:3, 3].copy() for name, pose in self.poser.compose(transforms).items()}
