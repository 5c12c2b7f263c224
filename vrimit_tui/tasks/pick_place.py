"""Pick-and-place: grasp a 4 cm cube by friction, lift it and set it down at a predetermined place.

Thresholds (``PickPlaceConfig`` defaults), all judged on PyBullet's physics state:
- *lifted*: at some control tick the cube's bottom was at least ``lift_height_m`` = 0.03 m above
  the table while both gripper sides touched it (so a push or a knock never counts);
- *placed*: the cube's centre ends within ``place_radius_m`` = 0.03 m of the place position
  (which is the centre of a cube resting on the table there), *resting* (speed below
  ``rest_speed_mps`` = 0.02 m/s) and *released* (no contact with any part of the robot);
- success = lifted and placed, before ``time_limit_s`` = 10 s.
The cube starts in x 0.30–0.42, y 0.04–0.16 m with a yaw within ±0.2 rad; the place position is
(0.32, −0.12) m, on the other side of the arm, at least 0.16 m from any start.

State: q1..q6 [rad]; target_x/y/z = the place position [m] (the goal, as in reach-target; DESIGN's
state contract); then ``gripper_open`` (measured, [0, 1]) and ``cube_x/y/z`` (cube centre [m]).
The cube is a free rigid body: it is never welded to the gripper nor moved except by contact.
``reset`` replaces it with a fresh body at the start pose, at rest (so ``cube_id`` changes).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from vrimit_tui.errors import ConfigError
from vrimit_tui.robot.bullet import pb
from vrimit_tui.robot.sim import TABLE_TOP_Z_M, Sim
from vrimit_tui.tasks.base import ACTION_NAMES, JOINT_STATE_NAMES, TARGET_STATE_NAMES, check_box

EXTRA_STATE_NAMES: tuple[str, ...] = ("gripper_open", "cube_x", "cube_y", "cube_z")
"""The fields pick-and-place appends to the common state."""

_LEFT_LINKS = ("left_finger", "left_inner_knuckle", "left_outer_knuckle")
_RIGHT_LINKS = ("right_finger", "right_inner_knuckle", "right_outer_knuckle")


@dataclass(frozen=True, slots=True)
class PickPlaceConfig:
    """The cube, where it starts, where it goes, and what counts as a pick and a place."""

    cube_size_m: float = 0.04
    """Edge length of the cube [m]."""
    cube_mass_kg: float = 0.05
    """Mass of the cube [kg] (a 4 cm wooden block)."""
    cube_friction: float = 1.0
    """Lateral friction coefficient of the cube (the finger pads have the sim's ``finger_friction``)."""
    start_min_m: tuple[float, float] = (0.30, 0.04)
    """Lower corner (x, y) of the region the cube starts in, base frame [m]."""
    start_max_m: tuple[float, float] = (0.42, 0.16)
    """Upper corner (x, y) of that region [m]."""
    start_yaw_rad: float = 0.2
    """The cube's start yaw is uniform in ±this [rad]."""
    place_xy_m: tuple[float, float] = (0.32, -0.12)
    """The predetermined place position (x, y) on the table [m]."""
    lift_height_m: float = 0.03
    """How far the cube's bottom must rise above the table, held, to count as lifted [m]."""
    place_radius_m: float = 0.03
    """Distance of the cube's centre from the place position that counts as placed [m]."""
    rest_speed_mps: float = 0.02
    """The cube is resting when its speed is below this [m/s]."""
    time_limit_s: float = 10.0
    """Episode time limit [s]."""
    grip_torque_nm: float = 2.0
    """Torque limit of the gripper drive [N·m], applied to the simulator (``sim_overrides``).
    At the sim's default 10 N·m the squeeze shifts and tilts the cube in the grip: 16 of 30
    scripted pick-and-places (IK, no hand noise) succeeded, place errors up to 16 cm; at 2 N·m,
    30 of 30, errors ≤ 6 mm. The cube weighs 0.5 N; friction 1.5 × 1.0 holds it easily."""

    def __post_init__(self) -> None:
        for name in ("cube_size_m", "cube_mass_kg", "cube_friction", "lift_height_m", "place_radius_m",
                     "rest_speed_mps", "time_limit_s", "grip_torque_nm"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ConfigError(f"pick_place {name} must be a number > 0, got {value}")
        if not (math.isfinite(self.start_yaw_rad) and 0 <= self.start_yaw_rad <= math.pi / 4):
            raise ConfigError(f"pick_place start_yaw_rad must be in [0, pi/4], got {self.start_yaw_rad}")
        check_box((*self.start_min_m, 0.0), (*self.start_max_m, 0.0), "pick_place start region")
        if len(self.place_xy_m) != 2 or not all(math.isfinite(v) for v in self.place_xy_m):
            raise ConfigError(f"pick_place place_xy_m must be 2 finite numbers, got {self.place_xy_m}")
        nearest = np.clip(self.place_xy_m, self.start_min_m, self.start_max_m)
        if np.linalg.norm(nearest - np.asarray(self.place_xy_m)) <= 2 * self.place_radius_m:
            raise ConfigError("pick_place place position must lie well outside the start region")

    @property
    def place_pos_m(self) -> np.ndarray:
        """Centre of a cube resting at the place position [m]."""
        return np.array([*self.place_xy_m, TABLE_TOP_Z_M + self.cube_size_m / 2])


class PickPlaceTask:
    """Pick-and-place of a 4 cm cube (see the module docstring for the thresholds)."""

    name = "pick_place"
    state_names = (*JOINT_STATE_NAMES, *TARGET_STATE_NAMES, *EXTRA_STATE_NAMES)
    action_names = ACTION_NAMES

    def __init__(self, config: PickPlaceConfig | None = None) -> None:
        self.config = config or PickPlaceConfig()
        c = self.config
        self.time_limit_s = c.time_limit_s
        self.sim_overrides: dict[str, float] = {"gripper_max_force_nm": c.grip_torque_nm}
        self.place_pos_m = c.place_pos_m
        self.cube_start_m = np.array([*np.add(c.start_min_m, c.start_max_m) / 2, c.cube_size_m / 2])
        self.cube_start_yaw_rad = 0.0
        self.cube_id: int | None = None
        self._client_id = -1
        self._lift_z_m = TABLE_TOP_Z_M + c.cube_size_m / 2 + c.lift_height_m
        self._left: tuple[int, ...] = ()
        self._right: tuple[int, ...] = ()
        self._clear()

    def _clear(self) -> None:
        self.lifted = False
        self.max_height_m = 0.0
        """Highest cube bottom above the table so far [m], held or not."""

    def build(self, sim: Sim) -> None:
        """Add the cube to ``sim``'s world and find the links of the two gripper sides."""
        cid = sim.client_id
        c = self.config
        half = [c.cube_size_m / 2] * 3
        self._shape = pb.createCollisionShape(pb.GEOM_BOX, halfExtents=half, physicsClientId=cid)
        self._visual = pb.createVisualShape(pb.GEOM_BOX, halfExtents=half, rgbaColor=[0.85, 0.2, 0.2, 1.0],
                                            physicsClientId=cid)
        links = {}
        for j in range(pb.getNumJoints(sim.robot_id, physicsClientId=cid)):
            links[pb.getJointInfo(sim.robot_id, j, physicsClientId=cid)[12].decode()] = j
        self._left = tuple(links[n] for n in _LEFT_LINKS if n in links)
        self._right = tuple(links[n] for n in _RIGHT_LINKS if n in links)
        if not (self._left and self._right):
            raise ConfigError("pick_place needs a robot with left_/right_ finger links")
        self._client_id = cid
        self._spawn_cube(sim)

    def _spawn_cube(self, sim: Sim) -> None:
        # A new body per episode, not a teleported one: PyBullet keeps contact caches (warm-start
        # impulses) of a body across a reset of its pose, which made an episode's physics depend
        # on the episodes before it. A fresh body makes each seed's outcome the same in any order.
        cid = sim.client_id
        if self.cube_id is not None:
            pb.removeBody(self.cube_id, physicsClientId=cid)
        self.cube_id = pb.createMultiBody(
            baseMass=self.config.cube_mass_kg, baseCollisionShapeIndex=self._shape,
            baseVisualShapeIndex=self._visual, basePosition=self.cube_start_m.tolist(),
            baseOrientation=pb.getQuaternionFromEuler([0.0, 0.0, self.cube_start_yaw_rad]), physicsClientId=cid,
        )
        pb.changeDynamics(self.cube_id, -1, lateralFriction=self.config.cube_friction, physicsClientId=cid)

    def sample_start(self, seed: int) -> tuple[np.ndarray, float]:
        """Cube centre [m] and yaw [rad] that episode ``seed`` starts with."""
        c = self.config
        rng = np.random.default_rng(seed)
        xy = rng.uniform(c.start_min_m, c.start_max_m)
        yaw = float(rng.uniform(-c.start_yaw_rad, c.start_yaw_rad))
        return np.array([xy[0], xy[1], TABLE_TOP_Z_M + c.cube_size_m / 2]), yaw

    def reset(self, sim: Sim, seed: int) -> None:
        """Put a cube at the start pose of episode ``seed``, at rest; clear the lift record."""
        if self.cube_id is None or self._client_id != sim.client_id:
            raise ConfigError("task.build(sim) must be called on this simulator before reset")
        self.cube_start_m, self.cube_start_yaw_rad = self.sample_start(seed)
        self._spawn_cube(sim)
        self._clear()

    def cube_pos_m(self, sim: Sim) -> np.ndarray:
        """The cube's centre now, base frame [m]."""
        return np.array(pb.getBasePositionAndOrientation(self.cube_id, physicsClientId=sim.client_id)[0])

    def goal_pos_m(self, sim: Sim) -> np.ndarray:
        """Where the cube's centre rests when placed [m]."""
        return self.place_pos_m

    def object_pos_m(self, sim: Sim) -> np.ndarray:
        """The cube's centre now [m]."""
        return self.cube_pos_m(sim)

    def object_quat_xyzw(self, sim: Sim) -> np.ndarray:
        """The cube's orientation now (xyzw)."""
        return np.array(pb.getBasePositionAndOrientation(self.cube_id, physicsClientId=sim.client_id)[1])

    def grip(self, sim: Sim) -> tuple[bool, bool]:
        """(both gripper sides touch the cube now, it was lifted while held this episode)."""
        return self.held(sim), self.lifted

    def state(self, sim: Sim, q_rad: np.ndarray, gripper_open: float) -> np.ndarray:
        """q1..q6 [rad], place xyz [m], gripper opening [0, 1], cube xyz [m]."""
        return np.concatenate([
            np.asarray(q_rad, dtype=np.float64), self.place_pos_m, [float(gripper_open)], self.cube_pos_m(sim),
        ])

    def held(self, sim: Sim) -> bool:
        """True when both gripper sides touch the cube."""
        contacts = pb.getContactPoints(sim.robot_id, self.cube_id, physicsClientId=sim.client_id)
        links = {c[3] for c in contacts}
        return bool(links.intersection(self._left)) and bool(links.intersection(self._right))

    def touching(self, sim: Sim) -> bool:
        """True when any part of the robot touches the cube."""
        return bool(pb.getContactPoints(sim.robot_id, self.cube_id, physicsClientId=sim.client_id))

    def on_tick(self, sim: Sim) -> None:
        """Record the cube's highest point; latch *lifted* when it is high and held (contacts only then)."""
        z = pb.getBasePositionAndOrientation(self.cube_id, physicsClientId=sim.client_id)[0][2]
        height = z - self.config.cube_size_m / 2 - TABLE_TOP_Z_M
        if height > self.max_height_m:
            self.max_height_m = height
        if not self.lifted and z >= self._lift_z_m and self.held(sim):
            self.lifted = True

    def placed(self, sim: Sim) -> bool:
        """Cube within the place radius, resting, and released."""
        cid = sim.client_id
        pos = pb.getBasePositionAndOrientation(self.cube_id, physicsClientId=cid)[0]
        if math.dist(pos, self.place_pos_m.tolist()) > self.config.place_radius_m:
            return False
        lin, _ = pb.getBaseVelocity(self.cube_id, physicsClientId=cid)
        return math.hypot(*lin) < self.config.rest_speed_mps and not self.touching(sim)

    def success(self, sim: Sim) -> bool:
        """Lifted by the gripper during the episode, and now placed (resting, released)."""
        return self.lifted and self.placed(sim)

    def info(self, sim: Sim) -> dict[str, float | bool]:
        cube = self.cube_pos_m(sim)
        return {
            "lifted": self.lifted,
            "max_height_m": round(self.max_height_m, 5),
            "place_error_m": round(float(np.linalg.norm(cube - self.place_pos_m)), 5),
            "released": not self.touching(sim),
            "cube_start_m": [round(float(v), 5) for v in self.cube_start_m],
        }
