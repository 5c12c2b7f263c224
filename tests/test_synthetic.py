"""The synthetic hand: real proportions, a pinch that closes, natural pose; paths a scripted operator uses."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest

from vrimit_tui.errors import ConfigError
from vrimit_tui.hand.layout import INDEX_TIP, MEDIAPIPE21_TO_OPENXR26, OPENXR26_JOINTS, THUMB_TIP, WRIST
from vrimit_tui.hand.synthetic import (
    DEFAULT_CENTER_M,
    NATURAL_WRIST_QUAT_XYZW,
    PATH_NAMES,
    SyntheticHand,
    Waypoint,
    WaypointPath,
    make_path,
    min_jerk,
)
from vrimit_tui.transforms import quat_to_matrix

J = {name: i for i, name in enumerate(OPENXR26_JOINTS)}
BONES = [(J[f"{f}_{a}"], J[f"{f}_{b}"]) for f in ("index", "middle", "ring", "little")
         for a, b in (("proximal", "intermediate"), ("intermediate", "distal"), ("distal", "tip"))]
BONES += [(J["thumb_metacarpal"], J["thumb_proximal"]), (J["thumb_proximal"], J["thumb_distal"]),
          (J["thumb_distal"], J["thumb_tip"])]
# Thumb-tip to index-tip distance of the relaxed right hand in the Hand Tracking Streamer sample.
HTS_RELAXED_PINCH_GAP_M = float(np.linalg.norm(np.array([-0.0329, -0.0595, 0.1111]) - [-0.0116, -0.0633, 0.1518]))


def tip_gap_m(joints: np.ndarray, layout: str = "openxr26") -> float:
    return float(np.linalg.norm(joints[THUMB_TIP[layout]] - joints[INDEX_TIP[layout]]))


def bone_lengths(joints: np.ndarray) -> np.ndarray:
    return np.array([np.linalg.norm(joints[a] - joints[b]) for a, b in BONES])


def test_relaxed_hand_has_the_reference_proportions() -> None:
    hand = SyntheticHand()
    local = hand.local_joints_m(0.0)
    assert local.shape == (26, 3)
    assert tip_gap_m(local) == pytest.approx(HTS_RELAXED_PINCH_GAP_M, abs=1e-3)
    np.testing.assert_allclose(local[J["wrist"]], 0.0)
    assert 0.15 < np.linalg.norm(local[J["middle_tip"]]) < 0.20  # wrist to middle tip of an adult hand
    lengths = bone_lengths(local)
    assert lengths.min() > 0.015 and lengths.max() < 0.06
    # The palm joint sits on the middle metacarpal, between wrist and knuckles (OpenXR).
    assert 0.0 < -local[J["palm"]][2] < -local[J["middle_proximal"]][2]


def test_pinch_closes_monotonically_and_keeps_bone_lengths() -> None:
    hand = SyntheticHand()
    gaps = [tip_gap_m(hand.local_joints_m(p)) for p in np.linspace(0.0, 1.0, 41)]
    assert all(b < a for a, b in itertools.pairwise(gaps))
    assert gaps[-1] < 0.01
    rest = bone_lengths(hand.local_joints_m(0.0))
    for pinch in (0.33, 0.71, 1.0):
        np.testing.assert_allclose(bone_lengths(hand.local_joints_m(pinch)), rest, atol=1e-4)
    closed = hand.local_joints_m(1.0)
    # Only the tips meet: the thumb tip stays clear of the rest of the index finger.
    for joint in ("index_proximal", "index_intermediate", "middle_tip"):
        assert np.linalg.norm(closed[J["thumb_tip"]] - closed[J[joint]]) > 0.015
    # Out-of-range pinch is clipped, not extrapolated.
    assert tip_gap_m(hand.local_joints_m(-3.0)) == pytest.approx(gaps[0])
    assert tip_gap_m(hand.local_joints_m(7.0)) == pytest.approx(gaps[-1])


def test_frame_places_skeleton_at_wrist_pose_palm_down() -> None:
    hand = SyntheticHand("right")
    quat = NATURAL_WRIST_QUAT_XYZW["right"]
    frame = hand.frame(DEFAULT_CENTER_M["right"], quat, 0.2, t_recv_ns=5, seq=3, t_sample_s=1.5)
    assert frame.hand == "right" and frame.layout == "openxr26" and frame.valid.all()
    assert (frame.seq, frame.t_sample_s, frame.t_recv_ns, frame.pinch) == (3, 1.5, 5, 0.2)
    np.testing.assert_allclose(frame.joints_m[WRIST["openxr26"]], DEFAULT_CENTER_M["right"])
    rot = quat_to_matrix(quat)
    palm_normal = rot @ np.array([0.0, -1.0, 0.0])
    assert palm_normal[1] < -0.8  # palm faces down-ish
    finger_dir = frame.joints_m[J["middle_proximal"]] - frame.joints_m[J["wrist"]]
    assert finger_dir[2] < -0.05  # fingers point ahead (−Z)
    np.testing.assert_allclose(frame.joints_m - frame.joints_m[1], hand.local_joints_m(0.2) @ rot.T, atol=1e-12)


def test_left_hand_mirrors_right_and_subset_layout() -> None:
    right, left = SyntheticHand("right").local_joints_m(0.5), SyntheticHand("left").local_joints_m(0.5)
    np.testing.assert_allclose(left, right * [-1.0, 1.0, 1.0])
    assert right[J["thumb_tip"]][0] < 0 < left[J["thumb_tip"]][0]  # thumbs on the inner side
    mp = SyntheticHand("right", "mediapipe21").frame((0, 1, 0), (0, 0, 0, 1), 0.3)
    full = SyntheticHand("right").frame((0, 1, 0), (0, 0, 0, 1), 0.3)
    np.testing.assert_allclose(mp.joints_m, full.joints_m[list(MEDIAPIPE21_TO_OPENXR26)])
    assert tip_gap_m(mp.joints_m, "mediapipe21") == pytest.approx(tip_gap_m(full.joints_m))


def test_hand_scale_and_bad_arguments() -> None:
    small = SyntheticHand(scale=0.8)
    assert tip_gap_m(small.local_joints_m(0.0)) == pytest.approx(0.8 * HTS_RELAXED_PINCH_GAP_M, abs=1e-3)
    assert tip_gap_m(small.local_joints_m(1.0)) < 0.01
    for kwargs in ({"hand": "middle"}, {"layout": "vive"}, {"scale": 3.0}):
        with pytest.raises(ConfigError):
            SyntheticHand(**kwargs)


def test_min_jerk_profile() -> None:
    assert min_jerk(0.0) == 0.0 and min_jerk(1.0) == 1.0 and min_jerk(0.5) == pytest.approx(0.5)
    assert min_jerk(-1.0) == 0.0 and min_jerk(2.0) == 1.0
    h = 1e-5
    assert (min_jerk(h) - min_jerk(0.0)) / h == pytest.approx(0.0, abs=1e-6)
    assert (min_jerk(0.5 + h) - min_jerk(0.5 - h)) / (2 * h) == pytest.approx(1.875)  # peak speed 15/8


def test_waypoint_path_moves_holds_and_ends() -> None:
    start = np.array([0.1, 1.0, -0.3])
    path = WaypointPath(
        [Waypoint((0.2, 1.0, -0.3), pinch=0.0, duration_s=1.0, hold_s=0.5),
         Waypoint((0.2, 0.9, -0.3), pinch=1.0, duration_s=2.0, hold_s=0.0)],
        start_pos_m=start,
    )
    assert path.duration_s == pytest.approx(3.5)
    pos, quat, pinch = path.sample(0.0)
    assert pinch == 0.0
    np.testing.assert_allclose(pos, start)
    np.testing.assert_allclose(quat, NATURAL_WRIST_QUAT_XYZW["right"])
    np.testing.assert_allclose(path.sample(0.5)[0], [0.15, 1.0, -0.3])  # min-jerk midpoint is the midpoint
    np.testing.assert_allclose(path.sample(1.2)[0], [0.2, 1.0, -0.3])  # holding
    assert path.sample(2.5)[2] == pytest.approx(0.5)
    np.testing.assert_allclose(path.sample(3.5)[0], [0.2, 0.9, -0.3])
    np.testing.assert_allclose(path.sample(100.0)[0], [0.2, 0.9, -0.3])
    assert path.sample(100.0)[2] == 1.0 and path.sample(-1.0)[2] == 0.0
    # Smooth: speed is ~0 at each waypoint and peaks mid-move.
    step = 1e-4
    speed = lambda t: np.linalg.norm(path.sample(t + step)[0] - path.sample(t)[0]) / step  # noqa: E731
    assert speed(0.0) < 1e-3 and speed(0.999) < 1e-3 and speed(0.5) > 0.15
    for bad in (lambda: Waypoint((0, 0)), lambda: Waypoint((0, 0, 0), pinch=2.0),
                lambda: Waypoint((0, 0, 0), duration_s=-1.0), lambda: WaypointPath([], start)):
        with pytest.raises(ConfigError):
            bad()


def test_named_paths() -> None:
    center = np.array(DEFAULT_CENTER_M["right"])
    line = make_path("line")
    xs = np.array([line.sample(t)[0] for t in np.linspace(0, 4, 81)])
    assert xs[:, 0].max() - xs[:, 0].min() == pytest.approx(0.10, abs=1e-6) and np.ptp(xs[:, 1:], axis=0).max() == 0
    circle = make_path("circle", radius_m=0.08)
    pts = np.array([circle.sample(t)[0] for t in np.linspace(0, 5, 60)])
    np.testing.assert_allclose(np.linalg.norm(pts - center, axis=1), 0.08)
    np.testing.assert_allclose(circle.sample(5.0)[0], circle.sample(0.0)[0], atol=1e-12)  # 0.2 Hz
    reach = make_path("reach", target_m=(0.3, 1.0, -0.5))
    assert math.isfinite(reach.duration_s)
    np.testing.assert_allclose(reach.sample(reach.duration_s)[0], [0.3, 1.0, -0.5])
    pick = make_path("pick")
    ts = np.linspace(0, pick.duration_s, 400)
    pinches = np.array([pick.sample(t)[2] for t in ts])
    heights = np.array([pick.sample(t)[0][1] for t in ts])
    assert pinches[0] == 0 and pinches.max() == 1 and pinches[-1] == 0
    closed = pinches == 1
    assert heights[closed].max() - heights[closed].min() > 0.09  # lifted while held
    first_close = ts[np.argmax(pinches > 0)]
    assert heights[ts < first_close].min() == pytest.approx(center[1] - 0.10, abs=1e-6)  # reached down first
    still = make_path("still", hand="left")
    np.testing.assert_allclose(still.sample(3.0)[0], DEFAULT_CENTER_M["left"])
    np.testing.assert_allclose(still.sample(3.0)[1], NATURAL_WRIST_QUAT_XYZW["left"])
    for name, params in (("spiral", {}), ("line", {"speed": 1}), ("circle", {"radius_m": 0.0}),
                         ("line", {"axis": "w"}), ("reach", {"target_m": (1, 2)})):
        with pytest.raises(ConfigError):
            make_path(name, **params)


def test_paths_are_deterministic_functions_of_time() -> None:
    for name in PATH_NAMES:
        a, b = make_path(name), make_path(name)
        for t in (0.0, 0.37, 2.5, 7.9):
            pa, pb = a.sample(t), b.sample(t)
            np.testing.assert_array_equal(pa[0], pb[0])
            assert pa[2] == pb[2] and 0.0 <= pa[2] <= 1.0
