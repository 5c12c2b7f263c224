"""The values that flow between the stages of the data path, as drawn below.

receive ──HandFrame──▶ smooth ──HandState──▶ retarget ──EETarget──▶ ik ──JointTarget──▶ sim

Frames: ``HandFrame`` and ``HandState`` are in the *headset frame*, OpenXR's convention
(right-handed, +Y up, −Z forward, metres). Decoders convert other conventions (Unity's
left-handed frame) into it. ``EETarget`` and ``JointTarget`` are in the robot base frame
(+Z up, +X forward).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

import numpy as np

from vrimit_tui.hand.layout import Layout

Hand = Literal["left", "right"]
WireFormat = Literal["json", "binary", "hts"]


@dataclass(slots=True)
class HandFrame:
    """One decoded, validated hand sample as it came off the wire."""

    hand: Hand
    layout: Layout
    joints_m: np.ndarray
    """(N, 3) float64 joint positions in the headset frame [m]; N follows ``layout``."""
    valid: np.ndarray
    """(N,) bool: which joints the tracker reported as tracked."""
    t_recv_ns: int
    """Receive time, ``time.time_ns()`` clock (the kernel's socket time stamp where available)."""
    seq: int | None = None
    """Sender's sequence number; None for formats without one (Hand Tracking Streamer)."""
    t_sample_s: float | None = None
    """Sender's sample time [s], its own clock; None when the format has none."""
    pinch: float | None = None
    """Sender-side pinch strength in [0, 1] where the format carries it."""
    wrist_quat_xyzw: np.ndarray | None = None
    """Wrist orientation in the headset frame where the format carries it (HTS does)."""
    wire: WireFormat = "json"
    partial: Literal["wrist_only", "landmarks_only"] | None = None
    """Which half of a Hand Tracking Streamer sample this is (its runtime lost one pose); None = whole.
    The missing half's joints are marked invalid in ``valid``."""


@dataclass(frozen=True, slots=True)
class HeadPose:
    """The operator's head (the headset) as Hand Tracking Streamer reports it, in the headset frame."""

    pos_m: np.ndarray
    """(3,) position [m], headset frame (OpenXR axes, like ``HandFrame.joints_m``)."""
    quat_xyzw: np.ndarray
    """(4,) orientation, headset frame; the head looks along its own −Z, +Y up."""
    t_recv_ns: int
    """Receive time, ``time.time_ns()`` clock."""


@dataclass(slots=True)
class HandState:
    """The smoothed hand: the tracked points the retargeting needs, in the headset frame."""

    tracked: bool
    """False once no valid wrist sample arrived for longer than the smoother's lost timeout."""
    fingers_tracked: bool = False
    """Thumb and index tips both tracked: only then does the pinch move the gripper."""
    wrist_m: np.ndarray = field(default_factory=lambda: np.zeros(3))
    thumb_tip_m: np.ndarray = field(default_factory=lambda: np.zeros(3))
    index_tip_m: np.ndarray = field(default_factory=lambda: np.zeros(3))
    wrist_vel_mps: np.ndarray = field(default_factory=lambda: np.zeros(3))
    wrist_quat_xyzw: np.ndarray | None = None
    """Wrist orientation (headset frame), when one is known; used only if retargeting follows it."""
    t_last_sample_ns: int = 0
    """Receive time of the newest sample the state contains (for receive→command latency)."""
    new_sample: bool = False
    """True on the tick in which a new sample was fused."""


@dataclass(slots=True)
class EETarget:
    """Where the gripper TCP should be, in the robot base frame, and how open the gripper is."""

    pos_m: np.ndarray
    """(3,) TCP position [m], base frame."""
    quat_xyzw: np.ndarray
    """(4,) TCP orientation, base frame."""
    gripper_open: float
    """Gripper opening in [0, 1]: 0 closed, 1 fully open (the paper's action convention)."""
    engaged: bool
    """False while the clutch is released: the arm holds its pose."""


@dataclass(slots=True)
class JointTarget:
    """Joint position commands for the arm and the gripper."""

    q_rad: np.ndarray
    """(6,) arm joint targets [rad]."""
    gripper_open: float
    """Gripper opening in [0, 1]."""
