"""A human-like synthetic hand and the wrist paths it follows, for ``vrimit send`` and scripted operators.

``SyntheticHand`` poses a full OpenXR 26-joint skeleton built from a real Hand Tracking Streamer
sample (its bone lengths and relaxed finger curl); ``pinch`` closes thumb and index until the tips
touch. Paths give the wrist pose and pinch over time in the headset frame (OpenXR axes, origin at
the tracking origin on the floor, metres). Everything here is deterministic: randomness (tracking
noise, dropouts) belongs to ``NoiseModel`` and the sender.
"""

from __future__ import annotations

import bisect
import inspect
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from functools import lru_cache
from typing import Any, Final, Protocol

import numpy as np

from vrimit_tui.errors import ConfigError
from vrimit_tui.hand.layout import JOINT_COUNT, MEDIAPIPE21_TO_OPENXR26, OPENXR26_JOINTS, Layout
from vrimit_tui.hand.protocol import UNITY_TO_OPENXR, unity_to_openxr_quat
from vrimit_tui.transforms import quat_to_matrix
from vrimit_tui.types import Hand, HandFrame

# The Hand Tracking Streamer documentation's sample datagram (tests/fixtures/hts_right_hand.txt):
# 21 right-hand landmarks in the wrist's axes, Unity frame. Its "little" joints are shifted by one
# (metacarpal, proximal, intermediate, distal), a bug HTS fixed in v1.0.3: bone lengths show it.
_HTS_SAMPLE_LANDMARKS_UNITY_M: Final = np.array([
    0.0000, 0.0000, 0.0000, -0.0275, -0.0197, 0.0362, -0.0438, -0.0335, 0.0608, -0.0418, -0.0480, 0.0913,
    -0.0329, -0.0595, 0.1111, -0.0236, -0.0073, 0.0960, -0.0179, -0.0226, 0.1302, -0.0150, -0.0428, 0.1435,
    -0.0116, -0.0633, 0.1518, -0.0017, -0.0025, 0.0956, 0.0054, -0.0226, 0.1329, 0.0081, -0.0456, 0.1478,
    0.0100, -0.0680, 0.1589, 0.0175, -0.0065, 0.0887, 0.0252, -0.0222, 0.1236, 0.0279, -0.0407, 0.1424,
    0.0282, -0.0595, 0.1580, 0.0230, -0.0094, 0.0341, 0.0351, -0.0137, 0.0779, 0.0433, -0.0227, 0.1061,
    0.0477, -0.0342, 0.1223,
]).reshape(21, 3)
_HTS_SAMPLE_WRIST_QUAT_UNITY: Final = np.array([0.194, -0.116, 0.094, -0.970])

_J = {name: i for i, name in enumerate(OPENXR26_JOINTS)}
_FINGERS: Final = ("thumb", "index", "middle", "ring", "little")
_METACARPAL_FRACTION = 0.4  # where a finger's metacarpal joint sits on the wrist→knuckle line (HTS little: 0.44)
_PINCH_CONTACT_M = 0.006  # tip-joint gap when thumb and index pads touch
_PINCH_INDEX_MCP_RAD = 0.30  # index flexion in a pinch: the thumb does most of the work
_PINCH_INDEX_PIP_RAD = 0.45
_DIP_PER_PIP = 0.7  # the distal finger joints follow the middle ones (tendon coupling)
_IP_PER_MCP = 0.8
_THUMB_FLEX_RANGE_RAD = (-0.4, 1.2)
_POSE_TABLE_STEPS = 64  # chord error between table poses < 5 µm
_CURL_FOLLOW = 0.35  # the other fingers curl along with the index, as a relaxed hand does


def _rest_skeleton_right() -> np.ndarray:
    """(26, 3) relaxed right hand in the wrist's axes (OpenXR: +Y back of the hand, −Z towards the fingers)."""
    hts = _HTS_SAMPLE_LANDMARKS_UNITY_M * UNITY_TO_OPENXR
    rest = np.zeros((26, 3))
    for i, xr in enumerate(MEDIAPIPE21_TO_OPENXR26[:17]):
        rest[xr] = hts[i]
    rest[_J["little_metacarpal"]: _J["little_distal"] + 1] = hts[17:21]
    distal, intermediate = rest[_J["little_distal"]], rest[_J["little_intermediate"]]
    rest[_J["little_tip"]] = distal + 0.9 * (distal - intermediate)  # ring: distal/intermediate phalanx ≈ 0.92
    for finger in ("index", "middle", "ring"):
        rest[_J[f"{finger}_metacarpal"]] = _METACARPAL_FRACTION * rest[_J[f"{finger}_proximal"]]
    rest[_J["palm"]] = 0.5 * (rest[_J["middle_metacarpal"]] + rest[_J["middle_proximal"]])  # OpenXR's definition
    return rest


def _rotation(axis: np.ndarray, angle_rad: float) -> np.ndarray:
    """Rodrigues: rotation by ``angle_rad`` about the unit ``axis``."""
    x, y, z = axis
    k = np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])
    return np.eye(3) + math.sin(angle_rad) * k + (1.0 - math.cos(angle_rad)) * (k @ k)


def _rotvec(v: np.ndarray) -> np.ndarray:
    angle = float(np.linalg.norm(v))
    return np.eye(3) if angle < 1e-12 else _rotation(v / angle, angle)


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.linalg.norm(v)


class _HandModel:
    """Forward kinematics of the right hand: joint rotations applied to the rest skeleton."""

    PALM_SIDE = np.array([0.0, -1.0, 0.0])  # the palm faces −Y in the wrist's axes

    def __init__(self, rest: np.ndarray) -> None:
        self.rest = rest
        self.chains = {f: [_J[f"{f}_{b}"] for b in ("proximal", "intermediate", "distal", "tip")] for f in _FINGERS[1:]}
        self.chains["thumb"] = [_J[f"thumb_{b}"] for b in ("metacarpal", "proximal", "distal", "tip")]
        # Flexion curls a finger towards the palm: about (finger direction × palm normal).
        self.flex_axis = {
            f: _unit(np.cross(_unit(rest[c[-1]] - rest[c[0]]), self.PALM_SIDE)) for f, c in self.chains.items()
        }

    def pose(self, params: np.ndarray) -> np.ndarray:
        """Skeleton for ``params`` = thumb CMC rotation vector (3), thumb MCP, thumb IP, index MCP, index PIP [rad]."""
        p = self.rest.copy()
        thumb_cmc, (thumb_mcp, thumb_ip, index_mcp, index_pip) = params[:3], params[3:]
        self._flex_chain(p, "thumb", (0.0, thumb_mcp, thumb_ip))
        cmc = self.chains["thumb"][0]
        p[cmc + 1: cmc + 4] = (p[cmc + 1: cmc + 4] - p[cmc]) @ _rotvec(thumb_cmc).T + p[cmc]
        self._flex_chain(p, "index", (index_mcp, index_pip, _DIP_PER_PIP * index_pip))
        for finger in ("middle", "ring", "little"):
            curl_mcp, curl_pip = _CURL_FOLLOW * index_mcp, _CURL_FOLLOW * index_pip
            self._flex_chain(p, finger, (curl_mcp, curl_pip, _DIP_PER_PIP * curl_pip))
        return p

    def _flex_chain(self, p: np.ndarray, finger: str, angles_rad: Sequence[float]) -> None:
        # Distal joint first, about rest-pose axes: each proximal rotation then carries the distal ones.
        chain, axis = self.chains[finger], self.flex_axis[finger]
        for k in (2, 1, 0):
            if angles_rad[k]:
                pivot = p[chain[k]]
                moved = chain[k + 1:]
                p[moved] = (p[moved] - pivot) @ _rotation(axis, angles_rad[k]).T + pivot

    def pinch_params(self) -> np.ndarray:
        """Joint angles of the full pinch: the index flexes a fixed natural amount and the thumb meets it.

        The thumb flexes (MCP and IP together) until its tip is as far from the CMC joint as the
        contact point is, then the CMC joint turns it there by the smallest rotation.
        """
        index = self.pose(np.array([0.0, 0.0, 0.0, 0.0, 0.0, _PINCH_INDEX_MCP_RAD, _PINCH_INDEX_PIP_RAD]))
        cmc = self.rest[_J["thumb_metacarpal"]]
        index_tip = index[_J["index_tip"]]
        target = index_tip + _PINCH_CONTACT_M * _unit(cmc - index_tip)
        reach_m = float(np.linalg.norm(target - cmc))

        def thumb_tip(flex_rad: float) -> np.ndarray:
            params = np.array([0.0, 0.0, 0.0, flex_rad, _IP_PER_MCP * flex_rad, 0.0, 0.0])
            return self.pose(params)[_J["thumb_tip"]]

        lo, hi = _THUMB_FLEX_RANGE_RAD  # the CMC→tip distance shrinks as the thumb flexes
        for _ in range(50):
            mid = 0.5 * (lo + hi)
            lo, hi = (mid, hi) if np.linalg.norm(thumb_tip(mid) - cmc) > reach_m else (lo, mid)
        flex = 0.5 * (lo + hi)
        a, b = thumb_tip(flex) - cmc, target - cmc
        cross = np.cross(a, b)
        turn = _unit(cross) * math.atan2(float(np.linalg.norm(cross)), float(a @ b))
        return np.array([*turn, flex, _IP_PER_MCP * flex, _PINCH_INDEX_MCP_RAD, _PINCH_INDEX_PIP_RAD])


@lru_cache(maxsize=8)
def _pose_table(scale: float) -> np.ndarray:
    """(steps + 1, 26, 3) right-hand skeletons for pinch 0..1: a pose is then two lookups and a blend."""
    model = _HandModel(_rest_skeleton_right() * scale)
    full = model.pinch_params()
    table = np.stack([model.pose(s * full) for s in np.linspace(0.0, 1.0, _POSE_TABLE_STEPS + 1)])
    table.setflags(write=False)
    return table


def _mirror_quat_x(q_xyzw: np.ndarray) -> np.ndarray:
    """The rotation seen in a mirror x → −x: how a left hand's pose relates to the right's."""
    return np.array([q_xyzw[0], -q_xyzw[1], -q_xyzw[2], q_xyzw[3]])


_RIGHT_NATURAL_QUAT = unity_to_openxr_quat(_HTS_SAMPLE_WRIST_QUAT_UNITY / np.linalg.norm(_HTS_SAMPLE_WRIST_QUAT_UNITY))
NATURAL_WRIST_QUAT_XYZW: Final[dict[str, np.ndarray]] = {
    "right": _RIGHT_NATURAL_QUAT, "left": _mirror_quat_x(_RIGHT_NATURAL_QUAT),
}
"""A real operator's wrist orientation (the HTS sample, headset frame): palm down, fingers forward."""

DEFAULT_CENTER_M: Final[dict[str, tuple[float, float, float]]] = {
    "right": (0.15, 1.1, -0.4), "left": (-0.15, 1.1, -0.4),
}
"""Where a standing operator's hand rests: 15 cm to the side, 1.1 m above the floor, 40 cm ahead."""


def _check_hand(hand: str) -> None:
    if hand not in ("left", "right"):
        raise ConfigError(f"hand must be 'left' or 'right', got {hand!r}")


class SyntheticHand:
    """Poses a plausible hand skeleton for a wrist pose and a pinch amount, as a tracker would report it."""

    def __init__(self, hand: Hand = "right", layout: Layout = "openxr26", scale: float = 1.0) -> None:
        _check_hand(hand)
        if layout not in JOINT_COUNT:
            raise ConfigError(f"layout must be 'openxr26' or 'mediapipe21', got {layout!r}")
        if not (math.isfinite(scale) and 0.7 <= scale <= 1.3):
            raise ConfigError(f"hand scale must be in [0.7, 1.3] (size relative to the reference hand), got {scale}")
        self.hand: Hand = hand
        self.layout: Layout = layout
        self.scale = scale
        subset = list(MEDIAPIPE21_TO_OPENXR26) if layout == "mediapipe21" else slice(None)
        mirror = np.array([-1.0, 1.0, 1.0]) if hand == "left" else np.ones(3)  # a left hand is a mirrored right
        self._table = _pose_table(scale)[:, subset] * mirror

    def local_joints_m(self, pinch: float) -> np.ndarray:
        """(N, 3) joints in the wrist's axes for a pinch amount in [0, 1] (clipped)."""
        x = min(max(float(pinch), 0.0), 1.0) * _POSE_TABLE_STEPS
        k = min(int(x), _POSE_TABLE_STEPS - 1)
        w = x - k
        return (1.0 - w) * self._table[k] + w * self._table[k + 1]

    def frame(
        self, wrist_pos_m: Sequence[float] | np.ndarray, wrist_quat_xyzw: Sequence[float] | np.ndarray, pinch: float,
        t_recv_ns: int = 0, seq: int | None = None, t_sample_s: float | None = None,
    ) -> HandFrame:
        """One tracked sample: the skeleton placed at the wrist pose (headset frame)."""
        quat = np.asarray(wrist_quat_xyzw, dtype=np.float64)
        quat = quat / np.linalg.norm(quat)
        local = self.local_joints_m(pinch)
        joints_m = np.asarray(wrist_pos_m, dtype=np.float64) + local @ quat_to_matrix(quat).T
        return HandFrame(
            hand=self.hand, layout=self.layout, joints_m=joints_m, valid=np.ones(len(joints_m), dtype=bool),
            t_recv_ns=t_recv_ns, seq=seq, t_sample_s=t_sample_s, pinch=min(max(float(pinch), 0.0), 1.0),
            wrist_quat_xyzw=quat,
        )


# -- paths --------------------------------------------------------------------------------------


class HandPath(Protocol):
    """Wrist pose and pinch as a function of time; holds its last pose after ``duration_s``."""

    @property
    def duration_s(self) -> float:
        """Length of the path [s]; ``math.inf`` for periodic paths."""
        ...

    def sample(self, t_s: float) -> tuple[np.ndarray, np.ndarray, float]:
        """(wrist_pos_m (3,), wrist_quat_xyzw (4,), pinch in [0, 1]) at time ``t_s`` since the start."""
        ...


def _vec3(value: Sequence[float] | np.ndarray, what: str) -> np.ndarray:
    try:
        v = np.array(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise ConfigError(f"{what} must be 3 numbers, got {value!r}") from None
    if v.shape != (3,) or not np.isfinite(v).all():
        raise ConfigError(f"{what} must be 3 finite numbers [m], got {value!r}")
    return v


def _quat(value: Sequence[float] | np.ndarray | None, hand: str) -> np.ndarray:
    if value is None:
        return NATURAL_WRIST_QUAT_XYZW[hand].copy()
    q = np.array(value, dtype=np.float64)
    if q.shape != (4,) or not np.isfinite(q).all() or np.linalg.norm(q) < 0.5:
        raise ConfigError(f"wrist_quat_xyzw must be a unit quaternion (x, y, z, w), got {value!r}")
    return q / np.linalg.norm(q)


def _check_pinch(pinch: float) -> None:
    if not 0.0 <= pinch <= 1.0:
        raise ConfigError(f"pinch must be in [0, 1], got {pinch}")


def _check_positive(value: float, what: str) -> None:
    if not (math.isfinite(value) and value > 0):
        raise ConfigError(f"{what} must be a finite number > 0, got {value}")


def min_jerk(s: float) -> float:
    """Minimum-jerk profile 10s³ − 15s⁴ + 6s⁵ on s in [0, 1] (clipped): zero velocity and acceleration at both ends."""
    s = min(max(s, 0.0), 1.0)
    return s * s * s * (10.0 + s * (-15.0 + 6.0 * s))


@dataclass(frozen=True, slots=True)
class Waypoint:
    """Move to ``pos_m`` (and ``pinch``) in ``duration_s`` along a minimum-jerk profile, then hold ``hold_s``."""

    pos_m: tuple[float, float, float]
    pinch: float = 0.0
    duration_s: float = 1.0
    hold_s: float = 0.0

    def __post_init__(self) -> None:
        object.__setattr__(self, "pos_m", tuple(_vec3(self.pos_m, "waypoint pos_m")))
        _check_pinch(self.pinch)
        for name in ("duration_s", "hold_s"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0):
                raise ConfigError(f"waypoint {name} must be a finite number >= 0, got {value}")


class WaypointPath:
    """Minimum-jerk moves through waypoints from ``start_pos_m``, wrist orientation held constant."""

    def __init__(
        self, waypoints: Sequence[Waypoint], start_pos_m: Sequence[float] | np.ndarray, start_pinch: float = 0.0,
        wrist_quat_xyzw: Sequence[float] | np.ndarray | None = None, hand: Hand = "right",
    ) -> None:
        _check_hand(hand)
        _check_pinch(start_pinch)
        if not waypoints:
            raise ConfigError("a waypoint path needs at least one waypoint")
        self.waypoints = tuple(waypoints)
        self.start_pos_m = _vec3(start_pos_m, "start_pos_m")
        self.quat = _quat(wrist_quat_xyzw, hand)
        self._from = [(self.start_pos_m, start_pinch)]
        self._starts: list[float] = []
        t = 0.0
        for w in self.waypoints:
            self._starts.append(t)
            t += w.duration_s + w.hold_s
            self._from.append((np.array(w.pos_m), w.pinch))
        self._duration_s = t

    @property
    def duration_s(self) -> float:
        return self._duration_s

    def sample(self, t_s: float) -> tuple[np.ndarray, np.ndarray, float]:
        k = max(bisect.bisect_right(self._starts, t_s) - 1, 0)
        w = self.waypoints[k]
        (pos0, pinch0), (pos1, pinch1) = self._from[k], self._from[k + 1]
        elapsed = t_s - self._starts[k]
        s = 1.0 if w.duration_s == 0 else min_jerk(elapsed / w.duration_s)
        return pos0 + s * (pos1 - pos0), self.quat.copy(), pinch0 + s * (pinch1 - pinch0)


@dataclass(frozen=True)
class StillPath:
    """The hand held at one place (with the tracker's noise added by the sender, it still jitters)."""

    center_m: tuple[float, float, float]
    pinch: float = 0.0
    wrist_quat_xyzw: tuple[float, float, float, float] | None = None
    hand: Hand = "right"
    duration_s: float = field(default=math.inf, init=False)
    _pos: np.ndarray = field(init=False, repr=False, compare=False)
    _quat: np.ndarray = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        _check_hand(self.hand)
        _check_pinch(self.pinch)
        object.__setattr__(self, "_pos", _vec3(self.center_m, "center_m"))
        object.__setattr__(self, "_quat", _quat(self.wrist_quat_xyzw, self.hand))

    def sample(self, t_s: float) -> tuple[np.ndarray, np.ndarray, float]:
        return self._pos.copy(), self._quat.copy(), self.pinch


_AXES: Final = {"x": (1.0, 0.0, 0.0), "y": (0.0, 1.0, 0.0), "z": (0.0, 0.0, 1.0)}


@dataclass(frozen=True)
class LinePath:
    """Back and forth along a straight line through ``center_m`` with a smooth (cosine) speed profile."""

    center_m: tuple[float, float, float]
    length_m: float = 0.10
    axis: str = "x"
    period_s: float = 4.0
    pinch: float = 0.0
    wrist_quat_xyzw: tuple[float, float, float, float] | None = None
    hand: Hand = "right"
    duration_s: float = field(default=math.inf, init=False)
    _pos: np.ndarray = field(init=False, repr=False, compare=False)
    _quat: np.ndarray = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        _check_hand(self.hand)
        _check_pinch(self.pinch)
        _check_positive(self.length_m, "line length_m")
        _check_positive(self.period_s, "line period_s")
        if self.axis not in _AXES:
            raise ConfigError(f"line axis must be x, y or z, got {self.axis!r}")
        object.__setattr__(self, "_pos", _vec3(self.center_m, "center_m"))
        object.__setattr__(self, "_quat", _quat(self.wrist_quat_xyzw, self.hand))

    def sample(self, t_s: float) -> tuple[np.ndarray, np.ndarray, float]:
        offset = -0.5 * self.length_m * math.cos(2.0 * math.pi * t_s / self.period_s)
        return self._pos + offset * np.array(_AXES[self.axis]), self._quat.copy(), self.pinch


@dataclass(frozen=True)
class CirclePath:
    """A circle around ``center_m`` in a plane of the headset frame (default horizontal, "xz")."""

    center_m: tuple[float, float, float]
    radius_m: float = 0.08
    freq_hz: float = 0.2
    plane: str = "xz"
    pinch: float = 0.0
    wrist_quat_xyzw: tuple[float, float, float, float] | None = None
    hand: Hand = "right"
    duration_s: float = field(default=math.inf, init=False)
    _pos: np.ndarray = field(init=False, repr=False, compare=False)
    _quat: np.ndarray = field(init=False, repr=False, compare=False)
    _u: np.ndarray = field(init=False, repr=False, compare=False)
    _v: np.ndarray = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        _check_hand(self.hand)
        _check_pinch(self.pinch)
        _check_positive(self.radius_m, "circle radius_m")
        _check_positive(self.freq_hz, "circle freq_hz")
        if self.plane not in ("xy", "xz", "yz"):
            raise ConfigError(f"circle plane must be xy, xz or yz, got {self.plane!r}")
        object.__setattr__(self, "_pos", _vec3(self.center_m, "center_m"))
        object.__setattr__(self, "_quat", _quat(self.wrist_quat_xyzw, self.hand))
        object.__setattr__(self, "_u", np.array(_AXES[self.plane[0]]))
        object.__setattr__(self, "_v", np.array(_AXES[self.plane[1]]))

    def sample(self, t_s: float) -> tuple[np.ndarray, np.ndarray, float]:
        phase = 2.0 * math.pi * self.freq_hz * t_s
        pos = self._pos + self.radius_m * (math.cos(phase) * self._u + math.sin(phase) * self._v)
        return pos, self._quat.copy(), self.pinch


def reach_path(
    center_m: Sequence[float], target_m: Sequence[float] | None = None, duration_s: float = 1.5, hold_s: float = 1.0,
    start_hold_s: float = 0.5, wrist_quat_xyzw: Sequence[float] | None = None, hand: Hand = "right",
) -> WaypointPath:
    """Rest at ``center_m``, reach ``target_m`` (default 10 cm out, 5 cm down, 15 cm ahead) and stay there."""
    center = _vec3(center_m, "center_m")
    side = 1.0 if hand == "right" else -1.0
    target = center + np.array([0.10 * side, -0.05, -0.15]) if target_m is None else _vec3(target_m, "target_m")
    waypoints = [Waypoint(tuple(center), 0.0, 0.0, start_hold_s), Waypoint(tuple(target), 0.0, duration_s, hold_s)]
    return WaypointPath(waypoints, center, wrist_quat_xyzw=wrist_quat_xyzw, hand=hand)


def pick_path(
    center_m: Sequence[float], object_m: Sequence[float] | None = None, place_m: Sequence[float] | None = None,
    lift_m: float = 0.10, speed_scale: float = 1.0, wrist_quat_xyzw: Sequence[float] | None = None,
    hand: Hand = "right",
) -> WaypointPath:
    """Pick and place: reach down to ``object_m``, pinch, lift, carry to ``place_m``, lower, release, retreat.

    Defaults: the object 10 cm below ``center_m``, the place 15 cm towards the body's midline.
    """
    center = _vec3(center_m, "center_m")
    _check_positive(lift_m, "pick lift_m")
    _check_positive(speed_scale, "pick speed_scale")
    side = 1.0 if hand == "right" else -1.0
    obj = center + np.array([0.0, -0.10, 0.0]) if object_m is None else _vec3(object_m, "object_m")
    place = obj + np.array([-0.15 * side, 0.0, 0.0]) if place_m is None else _vec3(place_m, "place_m")
    up = np.array([0.0, lift_m, 0.0])
    d = 1.0 / speed_scale
    steps = [  # (position, pinch, move time, hold time)
        (center, 0.0, 0.0, 0.5), (obj, 0.0, 1.2, 0.3), (obj, 1.0, 0.5, 0.3), (obj + up, 1.0, 1.0, 0.2),
        (place + up, 1.0, 1.5, 0.2), (place, 1.0, 1.0, 0.3), (place, 0.0, 0.5, 0.3), (place + up, 0.0, 0.8, 0.5),
    ]
    waypoints = [Waypoint(tuple(p), pinch, move * d, hold * d) for p, pinch, move, hold in steps]
    return WaypointPath(waypoints, center, wrist_quat_xyzw=wrist_quat_xyzw, hand=hand)


PATH_NAMES: Final = ("line", "circle", "reach", "pick", "still")
_PATH_FACTORIES: Final[dict[str, Any]] = {
    "line": LinePath, "circle": CirclePath, "reach": reach_path, "pick": pick_path, "still": StillPath,
}


def _accepted_params(name: str) -> set[str]:
    return set(inspect.signature(_PATH_FACTORIES[name]).parameters) - {"center_m", "hand"}


def make_path(
    name: str, center_m: Sequence[float] | None = None, *, hand: Hand = "right", **params: Any,
) -> HandPath:
    """The named path (line, circle, reach, pick, still) around ``center_m`` (default: ``DEFAULT_CENTER_M``)."""
    if name not in _PATH_FACTORIES:
        raise ConfigError(f"unknown path {name!r}; choose one of {', '.join(PATH_NAMES)}")
    _check_hand(hand)
    unknown = set(params) - _accepted_params(name)
    if unknown:
        accepted = ", ".join(sorted(_accepted_params(name)))
        raise ConfigError(f"path {name!r} has no parameter {', '.join(sorted(unknown))}; it takes {accepted}")
    center = tuple(_vec3(DEFAULT_CENTER_M[hand] if center_m is None else center_m, "center_m"))
    return _PATH_FACTORIES[name](center_m=center, hand=hand, **params)
