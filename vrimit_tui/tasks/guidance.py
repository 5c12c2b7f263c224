"""What an operator needs to read to finish a task by hand: offsets in cm, the grasp phase, success.

Everything is in the robot base frame (+X forward, +Y left, +Z up) and computed from one
``Scene`` (what the engine publishes in its telemetry, or a simulator's state), so the teleop
panel, the headset overlay and tests read the same numbers:

- reach: gripper tip (TCP) → target, per axis [cm], and whether it is within the success radius;
- pick-and-place: the grasp point (where the cube's centre sits in a good grasp, on the tool axis
  ``GRASP_TCP_ABOVE_CUBE_CENTRE_M`` beyond the TCP) → cube, per axis [cm]; the yaw the gripper
  must turn for its closing axis to face the cube's sides [deg]; the phase (``PICK_PHASES``);
  cube → place goal, per axis [cm];
- success, as the task judges it.

API (stable; other packages build on it): ``guidance_from_snapshot(telemetry, task=None)`` and
``guidance_from_sim(task, sim)`` give a ``Guidance``; ``Guidance.lines()`` is its text.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from vrimit_tui.operators.plan import GRASP_TCP_ABOVE_CUBE_CENTRE_M
from vrimit_tui.robot.model import ARM_POINTS
from vrimit_tui.robot.sim import TABLE_TOP_Z_M
from vrimit_tui.tasks.pick_place import PickPlaceConfig
from vrimit_tui.tasks.reach import ReachConfig
from vrimit_tui.transforms import quat_to_matrix

if TYPE_CHECKING:
    from vrimit_tui.engine.telemetry import Telemetry
    from vrimit_tui.robot.sim import Sim
    from vrimit_tui.tasks.base import Task

FINGER_COM_TO_PAD_M = 0.0105
"""Distance from a finger link's centre of mass to its pad's inner face along the closing axis [m]:
closed on the 4 cm cube the two centres are 6.1 cm apart (measured in PyBullet)."""
REACH_PHASES: tuple[str, ...] = ("approach", "at target")
PICK_PHASES: tuple[str, ...] = ("approach", "between the fingers", "grasped", "lifted", "released", "placed")
"""Pick-and-place phases, in the order a good demo passes them: *between the fingers* = the cube's
centre is within half a cube of the grasp point along the pads and vertically, and the cube fits
in the gap between the pads; *grasped* = both gripper sides touch it; *lifted* = grasped, and its
bottom is (or was, in this grasp or an earlier one) at least the task's ``lift_height_m`` above the
table, as the task's lift record counts it; *released* = let go after a lift,
not (yet) a success; *placed* = the task's success."""
_I = {name: i for i, name in enumerate(ARM_POINTS)}
_CM = 100.0


@dataclass(frozen=True, slots=True)
class Scene:
    """The state guidance is computed from; base frame, SI units. NaN/None fields mean "not known"."""

    task: str
    """"reach", "pick_place" or "free" (no task)."""
    tcp_pos_m: np.ndarray
    tcp_quat_xyzw: np.ndarray
    finger_gap_m: float
    """Distance between the two finger links' centres of mass [m] (how far the gripper is open)."""
    goal_pos_m: np.ndarray
    """Reach target, or the centre of a cube resting at the place position [m]."""
    object_pos_m: np.ndarray
    object_quat_xyzw: np.ndarray
    held: bool | None
    """Both gripper sides touch the object now (None without an object)."""
    lifted_once: bool | None
    """The task's lift record: lifted while held at some tick of this episode."""
    success: bool | None
    gripper_open: float = float("nan")
    """Measured gripper opening in [0, 1]."""


@dataclass(frozen=True, slots=True)
class Guidance:
    """The guidance of one ``Scene``; vectors are (x, y, z) in the base frame [cm]."""

    task: str
    phase: str
    """One of ``REACH_PHASES`` or ``PICK_PHASES`` ("" without a task)."""
    success: bool | None
    tip_to_target_cm: tuple[float, float, float] | None = None
    """Reach: target − TCP [cm]."""
    reach_radius_cm: float | None = None
    fingers_to_cube_cm: tuple[float, float, float] | None = None
    """Pick-and-place: cube centre − grasp point [cm] (all 0 in a centred grasp)."""
    yaw_error_deg: float | None = None
    """Turn of the gripper about +Z that squares its closing axis with the cube's faces, in [−45, 45) [deg]."""
    cube_to_goal_cm: tuple[float, float, float] | None = None
    """Pick-and-place: place position − cube centre [cm]."""
    place_radius_cm: float | None = None
    lifted_once: bool | None = None
    gripper_open: float = float("nan")

    @property
    def distance_cm(self) -> float | None:
        """Length of the vector the operator closes now: tip → target, fingers → cube before a grasp,
        cube → goal once it is held."""
        if self.tip_to_target_cm is not None:
            return math.hypot(*self.tip_to_target_cm)
        if self.phase in ("grasped", "lifted", "released", "placed") and self.cube_to_goal_cm is not None:
            return math.hypot(*self.cube_to_goal_cm)
        if self.fingers_to_cube_cm is not None:
            return math.hypot(*self.fingers_to_cube_cm)
        return None

    def lines(self) -> list[str]:
        """The guidance as at most 5 lines of at most 38 characters (the teleop panel's text)."""
        if self.task == "reach" and self.tip_to_target_cm is not None:
            d = math.hypot(*self.tip_to_target_cm)
            return [
                f"phase  {self.phase}" + ("  ✓ SUCCESS" if self.success else ""),
                "tip→target " + _xyz(self.tip_to_target_cm),
                f"distance {d:5.1f} cm (reach ≤ {self.reach_radius_cm:.1f})",
            ]
        if self.task == "pick_place" and self.fingers_to_cube_cm is not None:
            open_pct = "" if not math.isfinite(self.gripper_open) else f"  open {100 * self.gripper_open:3.0f}%"
            yaw = "   n/a" if self.yaw_error_deg is None else f"{self.yaw_error_deg:+5.1f}°"
            return [
                f"phase  {self.phase}" + ("  ✓ SUCCESS" if self.success else ""),
                "finger→cube" + _xyz(self.fingers_to_cube_cm),
                f"yaw {yaw}{open_pct}",
                "cube→goal  " + _xyz(self.cube_to_goal_cm or (math.nan,) * 3),
                f"lifted {_mark(self.lifted_once)}  placed {_mark(self.success)}"
                f"  (≤ {self.place_radius_cm:.1f} cm)",
            ]
        return ["no task: nothing to guide" if self.task == "free" else "waiting for the engine"]


def _xyz(v: tuple[float, float, float]) -> str:
    return "".join(f" {axis}{c:+5.1f}" for axis, c in zip("xyz", v, strict=True)) + " cm"


def _mark(flag: bool | None) -> str:
    return "✓" if flag else "·"


def _cm(v: np.ndarray) -> tuple[float, float, float]:
    return (float(v[0]) * _CM, float(v[1]) * _CM, float(v[2]) * _CM)


def _wrap_quarter_deg(angle_rad: float) -> float:
    """``angle_rad`` modulo a quarter turn (a cube looks the same every 90°), in [−45, 45) [deg]."""
    return (math.degrees(angle_rad) + 45.0) % 90.0 - 45.0


def guidance(scene: Scene, reach: ReachConfig | None = None, pick: PickPlaceConfig | None = None) -> Guidance:
    """The ``Guidance`` of ``scene``, judged with the task's thresholds (its default config unless given)."""
    tcp = np.asarray(scene.tcp_pos_m, dtype=np.float64)
    goal = np.asarray(scene.goal_pos_m, dtype=np.float64)
    if scene.task == "reach" and np.all(np.isfinite(goal)) and np.all(np.isfinite(tcp)):
        r = (reach or ReachConfig()).success_radius_m
        delta = goal - tcp
        near = float(np.linalg.norm(delta)) <= r
        return Guidance("reach", REACH_PHASES[1] if near or scene.success else REACH_PHASES[0], scene.success,
                        tip_to_target_cm=_cm(delta), reach_radius_cm=r * _CM, gripper_open=scene.gripper_open)
    cube = np.asarray(scene.object_pos_m, dtype=np.float64)
    if scene.task != "pick_place" or not (np.all(np.isfinite(cube)) and np.all(np.isfinite(tcp))):
        return Guidance(scene.task, "", scene.success)
    c = pick or PickPlaceConfig()
    R = quat_to_matrix(np.asarray(scene.tcp_quat_xyzw, dtype=np.float64))
    grasp_point = tcp + R[:, 2] * GRASP_TCP_ABOVE_CUBE_CENTRE_M
    offset = cube - grasp_point
    yaw = None
    cube_quat = np.asarray(scene.object_quat_xyzw, dtype=np.float64)
    if np.all(np.isfinite(cube_quat)):
        Rc = quat_to_matrix(cube_quat)
        closing = R[:, 1]
        if math.hypot(closing[0], closing[1]) > 0.5:  # the closing axis lies near the table's plane
            yaw = _wrap_quarter_deg(math.atan2(Rc[1, 0], Rc[0, 0]) - math.atan2(closing[1], closing[0]))
    bottom = cube[2] - c.cube_size_m / 2 - TABLE_TOP_Z_M
    if scene.success:
        phase = "placed"
    elif scene.held:
        phase = "lifted" if scene.lifted_once or bottom >= c.lift_height_m else "grasped"
    elif scene.lifted_once:
        phase = "released"
    else:
        local = R.T @ offset
        half = c.cube_size_m / 2
        gap = scene.finger_gap_m - 2 * FINGER_COM_TO_PAD_M
        between = abs(local[0]) <= half and abs(local[2]) <= half and abs(local[1]) + half <= gap / 2
        phase = "between the fingers" if between else "approach"
    return Guidance(
        "pick_place", phase, scene.success, fingers_to_cube_cm=_cm(offset), yaw_error_deg=yaw,
        cube_to_goal_cm=_cm(goal - cube) if np.all(np.isfinite(goal)) else None,
        place_radius_cm=c.place_radius_m * _CM, lifted_once=scene.lifted_once, gripper_open=scene.gripper_open,
    )


def scene_from_snapshot(t: Telemetry, task: str | None = None) -> Scene:
    """The ``Scene`` of an engine snapshot; ``task`` defaults to what the snapshot shows (an object:
    pick-and-place; a goal alone: reach; neither: free)."""
    if task is None:
        task = "pick_place" if np.all(np.isfinite(t.object_pos_m)) else \
            "reach" if np.all(np.isfinite(t.goal_pos_m)) else "free"
    pts = t.arm_points_m
    gap = float(np.linalg.norm(pts[_I["finger_left"]] - pts[_I["finger_right"]]))
    return Scene(task=task, tcp_pos_m=t.tcp_pos_m, tcp_quat_xyzw=t.tcp_quat_xyzw, finger_gap_m=gap,
                 goal_pos_m=t.goal_pos_m, object_pos_m=t.object_pos_m, object_quat_xyzw=t.object_quat_xyzw,
                 held=t.object_held, lifted_once=t.object_lifted, success=t.success_now,
                 gripper_open=t.gripper_open)


def guidance_from_snapshot(t: Telemetry, task: str | None = None) -> Guidance:
    """The guidance an operator reads for engine snapshot ``t`` (see ``scene_from_snapshot``)."""
    return guidance(scene_from_snapshot(t, task))


def scene_from_sim(task: Task, sim: Sim) -> Scene:
    """The ``Scene`` of ``task`` in ``sim`` now, read from PyBullet as the engine publishes it."""
    tcp, quat = sim.tcp_pose()
    pts = sim.arm_points_m()
    obj = task.object_pos_m(sim)
    obj_quat = task.object_quat_xyzw(sim)
    grip = task.grip(sim)
    return Scene(
        task=task.name, tcp_pos_m=tcp, tcp_quat_xyzw=quat,
        finger_gap_m=float(np.linalg.norm(pts[_I["finger_left"]] - pts[_I["finger_right"]])),
        goal_pos_m=task.goal_pos_m(sim), object_pos_m=np.full(3, np.nan) if obj is None else obj,
        object_quat_xyzw=np.full(4, np.nan) if obj_quat is None else obj_quat,
        held=None if grip is None else grip[0], lifted_once=None if grip is None else grip[1],
        success=task.success(sim), gripper_open=sim.gripper_open(),
    )


def guidance_from_sim(task: Task, sim: Sim) -> Guidance:
    """The guidance of ``task`` in ``sim`` now, with ``task``'s own thresholds."""
    config = getattr(task, "config", None)
    return guidance(scene_from_sim(task, sim), reach=config if isinstance(config, ReachConfig) else None,
                    pick=config if isinstance(config, PickPlaceConfig) else None)
