"""Hand → end-effector target: headset→base frame, a clutch with anchors, scale, workspace clamp, pinch.

The clutch makes teleoperation relative: on engage, the current hand pose is anchored to the
current TCP pose, and the target moves by the hand's displacement since then (times ``scale``).
So engaging or re-engaging never moves the arm, and the operator can re-centre their hand.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import numpy as np

from vrimit_tui.errors import ConfigError
from vrimit_tui.transforms import R_BASE_XR, matrix_to_quat, quat_conj, quat_mul, quat_normalize, yaw_matrix
from vrimit_tui.types import EETarget, HandState

TOP_DOWN_QUAT_XYZW = (1.0, 0.0, 0.0, 0.0)
"""TCP pointing straight down (−Z of the base): a half turn about +X."""


@dataclass(frozen=True, slots=True)
class RetargetConfig:
    """How hand motion maps onto the end effector."""

    scale: float = 1.0
    """Robot displacement per hand displacement [m/m]."""
    operator_yaw_deg: float = 0.0
    """Where the operator faces, about the vertical, relative to the robot's +X (0 = standing behind it)."""
    workspace_min_m: tuple[float, float, float] = (0.15, -0.30, 0.02)
    """Lower corner of the box the TCP target is clamped into, base frame [m]."""
    workspace_max_m: tuple[float, float, float] = (0.60, 0.30, 0.50)
    """Upper corner of that box, base frame [m]."""
    orientation: Literal["top_down", "follow_wrist"] = "top_down"
    """Fixed gripper orientation, or the wrist's rotation since engage applied to the anchored TCP."""
    fixed_quat_xyzw: tuple[float, float, float, float] = TOP_DOWN_QUAT_XYZW
    """The orientation held in ``top_down`` mode (and whenever the hand carries no wrist rotation)."""
    pinch_closed_m: float = 0.015
    """Thumb–index tip distance at which the opening reaches 0 [m]."""
    pinch_open_m: float = 0.045
    """Tip distance at which the opening reaches 1 [m] (a relaxed hand is ≈ 4.6 cm)."""
    grasp_close_m: float = 0.020
    """Below this tip distance the gripper latches fully closed [m] …"""
    grasp_release_m: float = 0.030
    """… and stays closed until the distance exceeds this (hysteresis) [m]."""

    def __post_init__(self) -> None:
        if not (np.isfinite(self.scale) and 0.05 <= self.scale <= 10.0):
            raise ConfigError(f"scale must be in [0.05, 10], got {self.scale}")
        lo, hi = np.asarray(self.workspace_min_m), np.asarray(self.workspace_max_m)
        if lo.shape != (3,) or hi.shape != (3,) or not np.all(np.isfinite(lo) & np.isfinite(hi)) or np.any(lo >= hi):
            raise ConfigError(f"workspace box must have min < max on each axis, got {lo.tolist()} .. {hi.tolist()}")
        if self.orientation not in ("top_down", "follow_wrist"):
            raise ConfigError(f"orientation must be top_down or follow_wrist, got {self.orientation!r}")
        if not 0.0 < self.pinch_closed_m < self.pinch_open_m:
            raise ConfigError("pinch distances must satisfy 0 < pinch_closed_m < pinch_open_m")
        if not self.grasp_close_m < self.grasp_release_m:
            raise ConfigError("grasp_close_m must be below grasp_release_m (hysteresis)")


class Retargeter:
    """Turns ``HandState`` into ``EETarget``; holds the clutch anchors and the grasp latch."""

    def __init__(self, config: RetargetConfig | None = None) -> None:
        self.config = config or RetargetConfig()
        c = self.config
        self._R = yaw_matrix(np.deg2rad(c.operator_yaw_deg)) @ R_BASE_XR
        self._q_R = matrix_to_quat(self._R)
        self._lo = np.asarray(c.workspace_min_m, dtype=np.float64)
        self._hi = np.asarray(c.workspace_max_m, dtype=np.float64)
        self._fixed_quat = quat_normalize(np.asarray(c.fixed_quat_xyzw))
        self.anchor_count = 0
        """Changes whenever the anchors do (engage, reset): what ``to_base`` maps with is then new."""
        self.reset()

    def reset(self) -> None:
        """Forget anchors and latch: released clutch, open gripper, no target."""
        self._engaged = False
        self._anchored = False
        self.anchor_count += 1
        self._hand_anchor_m = np.zeros(3)
        self._hand_anchor_quat: np.ndarray | None = None
        self._tcp_anchor_m = np.zeros(3)
        self._tcp_anchor_quat = self._fixed_quat.copy()
        self._hold = EETarget(pos_m=np.zeros(3), quat_xyzw=self._fixed_quat.copy(), gripper_open=1.0, engaged=False)
        self._latched_closed = False

    @property
    def engaged(self) -> bool:
        return self._engaged

    def hold_at(self, tcp_pos_m: np.ndarray, tcp_quat_xyzw: np.ndarray, gripper_open: float) -> None:
        """Set the pose that is held while the clutch is released (the engine's current command)."""
        self._hold = EETarget(
            pos_m=np.array(tcp_pos_m, dtype=np.float64), quat_xyzw=quat_normalize(tcp_quat_xyzw),
            gripper_open=float(gripper_open), engaged=False,
        )

    def engage(self, hand: HandState, tcp_pos_m: np.ndarray, tcp_quat_xyzw: np.ndarray) -> None:
        """Anchor the current hand pose to the current TCP pose; motion is relative from here on."""
        self._hand_anchor_m = np.array(hand.wrist_m, dtype=np.float64)
        self._hand_anchor_quat = None if hand.wrist_quat_xyzw is None else quat_normalize(hand.wrist_quat_xyzw)
        self._tcp_anchor_m = np.clip(np.asarray(tcp_pos_m, dtype=np.float64), self._lo, self._hi)
        self._tcp_anchor_quat = quat_normalize(tcp_quat_xyzw)
        self._engaged = True
        self._anchored = True
        self.anchor_count += 1
        # ``points_to_base`` as one affine map, p @ M + b, fixed until the next engage (the engine maps the
        # hand's points at every publish).
        self._points_m = self.config.scale * self._R.T
        self._points_b = self._tcp_anchor_m - self._hand_anchor_m @ self._points_m

    def to_base(self, pos_xr_m: np.ndarray, quat_xr_xyzw: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
        """A headset-frame pose (the operator's head) in the base frame by the hands' calibration: the map
        the clutch's anchors give the wrist, unclamped, so the head sees the gripper where it sees the hand.
        None before the first engage (no anchors yet); the anchors of the last engage hold after a release."""
        if not self._anchored:
            return None
        pos = self._tcp_anchor_m + self.config.scale * (self._R @ (np.asarray(pos_xr_m) - self._hand_anchor_m))
        quat = quat_normalize(quat_mul(self._q_R, quat_normalize(np.asarray(quat_xr_xyzw, dtype=np.float64))))
        return pos, quat

    def points_to_base(self, points_m: np.ndarray) -> np.ndarray | None:
        """Hand points (N, 3) in the headset frame mapped as the wrist maps onto the target (the last
        engage's anchors and the scale, unclamped), base frame [m]; None before the first engage."""
        if not self._anchored:
            return None
        return np.asarray(points_m) @ self._points_m + self._points_b

    def wrist_quat_in_base(self, wrist_quat_xyzw: np.ndarray) -> np.ndarray:
        """A headset-frame wrist orientation in the base frame (the retargeting's frame change)."""
        return quat_normalize(quat_mul(self._q_R, quat_normalize(wrist_quat_xyzw)))

    def release(self) -> None:
        """Release the clutch: the target freezes where it was (see ``hold_at``)."""
        self._engaged = False

    def gripper_opening(self, hand: HandState) -> float:
        """Pinch distance → opening in [0, 1], latched closed below ``grasp_close_m`` until ``grasp_release_m``.

        Without tracked fingertips the opening holds: an untracked tip must never close the gripper.
        """
        c = self.config
        if not hand.fingers_tracked:
            return self._hold.gripper_open
        d = math.dist(hand.thumb_tip_m, hand.index_tip_m)
        if self._latched_closed and d > c.grasp_release_m:
            self._latched_closed = False
        elif not self._latched_closed and d < c.grasp_close_m:
            self._latched_closed = True
        if self._latched_closed:
            return 0.0
        return min(1.0, max(0.0, (d - c.pinch_closed_m) / (c.pinch_open_m - c.pinch_closed_m)))

    def step(self, hand: HandState) -> EETarget:
        """The target for this tick: relative hand motion while engaged, else the held pose."""
        if not (self._engaged and hand.tracked):
            return self._hold
        delta_base = self._R @ (hand.wrist_m - self._hand_anchor_m)
        # minimum/maximum: np.clip costs several µs on a 3-vector, and this runs every tick.
        pos = np.minimum(np.maximum(self._tcp_anchor_m + self.config.scale * delta_base, self._lo), self._hi)
        quat = self._tcp_anchor_quat
        if (
            self.config.orientation == "follow_wrist"
            and hand.wrist_quat_xyzw is not None
            and self._hand_anchor_quat is not None
        ):
            rel_xr = quat_mul(quat_normalize(hand.wrist_quat_xyzw), quat_conj(self._hand_anchor_quat))
            rel_base = quat_mul(quat_mul(self._q_R, rel_xr), quat_conj(self._q_R))
            quat = quat_normalize(quat_mul(rel_base, self._tcp_anchor_quat))
        target = EETarget(pos_m=pos, quat_xyzw=quat, gripper_open=self.gripper_opening(hand), engaged=True)
        self._hold = EETarget(pos_m=pos, quat_xyzw=quat, gripper_open=target.gripper_open, engaged=False)
        return target
