"""Retargeting: frames, clutch anchoring, scale, workspace clamp, pinch hysteresis."""

from __future__ import annotations

import numpy as np
import pytest

from vrimit_tui.errors import ConfigError
from vrimit_tui.robot.model import quat_angle_rad
from vrimit_tui.teleop.retarget import TOP_DOWN_QUAT_XYZW, RetargetConfig, Retargeter
from vrimit_tui.transforms import R_BASE_XR, matrix_to_quat, quat_mul, quat_normalize, quat_to_matrix
from vrimit_tui.types import HandState

TCP = np.array([0.3, 0.0, 0.3])
TOP = np.array(TOP_DOWN_QUAT_XYZW)


def hand(wrist, tip_gap_m: float = 0.05, quat=None) -> HandState:
    wrist = np.asarray(wrist, dtype=float)
    thumb = wrist + np.array([0.0, 0.0, -0.1])
    return HandState(tracked=True, fingers_tracked=True, wrist_m=wrist, thumb_tip_m=thumb,
                     index_tip_m=thumb + np.array([tip_gap_m, 0, 0]), wrist_quat_xyzw=quat)


def test_headset_to_base_axes() -> None:
    # OpenXR forward (−Z) is robot +X, OpenXR up (+Y) is robot +Z, OpenXR right (+X) is robot −Y.
    np.testing.assert_allclose(R_BASE_XR @ [0, 0, -1], [1, 0, 0])
    np.testing.assert_allclose(R_BASE_XR @ [0, 1, 0], [0, 0, 1])
    np.testing.assert_allclose(R_BASE_XR @ [1, 0, 0], [0, -1, 0])
    assert np.isclose(np.linalg.det(R_BASE_XR), 1.0)


def test_engage_does_not_move_and_motion_is_relative() -> None:
    r = Retargeter(RetargetConfig(scale=2.0))
    start = np.array([0.2, 1.1, -0.4])
    r.engage(hand(start), TCP, TOP)
    np.testing.assert_allclose(r.step(hand(start)).pos_m, TCP)
    moved = r.step(hand(start + [0, 0, -0.05]))  # 5 cm forward in the headset frame
    np.testing.assert_allclose(moved.pos_m, TCP + [0.10, 0, 0])  # scale 2 → 10 cm along robot +X
    assert moved.engaged


def test_reengage_reanchors_without_jump() -> None:
    r = Retargeter()
    r.engage(hand([0, 1, 0]), TCP, TOP)
    far = r.step(hand([0, 1.1, 0]))
    r.release()
    held = r.step(hand([0.3, 1.5, 0.2]))
    np.testing.assert_allclose(held.pos_m, far.pos_m)
    assert not held.engaged
    r.engage(hand([0.3, 1.5, 0.2]), far.pos_m, far.quat_xyzw)
    np.testing.assert_allclose(r.step(hand([0.3, 1.5, 0.2])).pos_m, far.pos_m)


def test_workspace_clamp() -> None:
    cfg = RetargetConfig()
    r = Retargeter(cfg)
    r.engage(hand([0, 1, 0]), TCP, TOP)
    out = r.step(hand([0, -5, 0])).pos_m  # 6 m down
    assert out[2] == pytest.approx(cfg.workspace_min_m[2])
    assert np.all(out >= np.array(cfg.workspace_min_m) - 1e-12)


def test_pinch_hysteresis() -> None:
    r = Retargeter(RetargetConfig())
    r.engage(hand([0, 1, 0]), TCP, TOP)
    assert r.step(hand([0, 1, 0], 0.06)).gripper_open == 1.0
    mid = r.step(hand([0, 1, 0], 0.025)).gripper_open
    assert 0.0 < mid < 1.0
    assert r.step(hand([0, 1, 0], 0.015)).gripper_open == 0.0  # latched closed
    assert r.step(hand([0, 1, 0], 0.025)).gripper_open == 0.0  # still closed inside the band
    assert r.step(hand([0, 1, 0], 0.035)).gripper_open > 0.5  # released above grasp_release_m


def test_untracked_fingertips_hold_the_gripper_while_the_wrist_drives() -> None:
    r = Retargeter(RetargetConfig())
    r.engage(hand([0, 1, 0]), TCP, TOP)
    half_open = r.step(hand([0, 1, 0], 0.03)).gripper_open
    wrist_only = hand([0, 1.05, 0], 0.0)  # tips collapsed on each other, as an untracked joint's coordinates may be
    wrist_only.fingers_tracked = False
    target = r.step(wrist_only)
    assert target.engaged and target.gripper_open == half_open
    np.testing.assert_allclose(target.pos_m, TCP + np.array([0, 0, 0.05]), atol=1e-9)  # the wrist still moves the arm


def test_follow_wrist_rotates_with_the_hand() -> None:
    r = Retargeter(RetargetConfig(orientation="follow_wrist"))
    q0 = np.array([0, 0, 0, 1.0])
    r.engage(hand([0, 1, 0], quat=q0), TCP, TOP)
    # 30° yaw of the hand about the headset's up axis (+Y) is 30° about the robot's +Z.
    a = np.deg2rad(30)
    q_yaw = np.array([0, np.sin(a / 2), 0, np.cos(a / 2)])
    out = r.step(hand([0, 1, 0], quat=q_yaw)).quat_xyzw
    expected = quat_normalize(quat_mul(matrix_to_quat(quat_to_matrix([0, 0, np.sin(a / 2), np.cos(a / 2)])), TOP))
    np.testing.assert_allclose(np.abs(out @ expected), 1.0, atol=1e-9)


def _yaw_xr(deg: float) -> np.ndarray:
    """A turn of the hand about the headset's up axis (+Y), which is the robot's +Z."""
    a = np.deg2rad(deg)
    return np.array([0, np.sin(a / 2), 0, np.cos(a / 2)])


def test_follow_wrist_reengaged_with_the_wrist_turned_reanchors_the_orientation() -> None:
    r = Retargeter(RetargetConfig(orientation="follow_wrist"))
    natural = quat_normalize(np.array([0.2, -0.1, 0.05, 0.97]))  # any wrist orientation will do as the rest pose
    r.engage(hand([0, 1, 0], quat=natural), TCP, TOP)
    turned = r.step(hand([0, 1, 0], quat=quat_mul(_yaw_xr(30), natural)))
    assert quat_angle_rad(turned.quat_xyzw, TOP) == pytest.approx(np.deg2rad(30), abs=1e-9)
    r.release()
    r.hold_at(turned.pos_m, turned.quat_xyzw, turned.gripper_open)
    # Released, the wrist turns a further 40°: the gripper holds its orientation ...
    wrist = quat_mul(_yaw_xr(70), natural)
    held = r.step(hand([0, 1, 0], quat=wrist))
    np.testing.assert_allclose(held.quat_xyzw, turned.quat_xyzw)
    # ... and re-engaging with the wrist turned does not jump: the new anchor is the wrist as it is now.
    r.engage(hand([0, 1, 0], quat=wrist), held.pos_m, held.quat_xyzw)
    again = r.step(hand([0, 1, 0], quat=wrist))
    assert quat_angle_rad(again.quat_xyzw, turned.quat_xyzw) < 1e-9
    # From there the gripper follows the wrist's turn since the second engage, 10° more.
    later = r.step(hand([0, 1, 0], quat=quat_mul(_yaw_xr(80), natural)))
    assert quat_angle_rad(later.quat_xyzw, turned.quat_xyzw) == pytest.approx(np.deg2rad(10), abs=1e-9)
    assert quat_angle_rad(later.quat_xyzw, TOP) == pytest.approx(np.deg2rad(40), abs=1e-9)


def test_lost_hand_holds() -> None:
    r = Retargeter()
    r.engage(hand([0, 1, 0]), TCP, TOP)
    r.step(hand([0, 1.05, 0]))
    lost = HandState(tracked=False)
    assert not r.step(lost).engaged


@pytest.mark.parametrize("kwargs", [
    {"scale": 0.0}, {"scale": float("nan")}, {"workspace_min_m": (1, 0, 0), "workspace_max_m": (0, 1, 1)},
    {"orientation": "sideways"}, {"pinch_closed_m": 0.05, "pinch_open_m": 0.01},
    {"grasp_close_m": 0.04, "grasp_release_m": 0.03},
])
def test_bad_config_is_a_config_error(kwargs) -> None:
    with pytest.raises(ConfigError):
        RetargetConfig(**kwargs)
