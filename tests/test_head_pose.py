"""Hand Tracking Streamer head pose lines: decoded beside the hand lines, carried into the telemetry in the
robot's frame by the hands' calibration (real UDP and TCP on loopback, the real engine)."""

from __future__ import annotations

import socket
import time
from dataclasses import replace

import numpy as np
import pytest
from hts_fixture import HTS_DOC_DATAGRAM

from vrimit_tui.engine.engine import Engine, EngineConfig
from vrimit_tui.hand.protocol import DecodeError, encode_hts_head, split_hts_head
from vrimit_tui.hand.receiver import ReceiverConfig, UdpReceiver, open_receiver
from vrimit_tui.hand.sender import HandSender, SenderConfig
from vrimit_tui.hand.synthetic import DEFAULT_CENTER_M, Waypoint, WaypointPath
from vrimit_tui.transforms import quat_to_matrix

HEAD_LINE = b"Head pose:, 0.1000, 1.6000, -0.2000, 0.000, 0.259, 0.000, 0.966"
"""Unity frame: 1.6 m up, 20 cm behind the origin, turned 30 degrees about +Y."""


def drain_until(rx, done, timeout_s: float = 5.0):
    end = time.monotonic() + timeout_s
    latest = {}
    while time.monotonic() < end:
        latest.update(rx.drain().latest)
        if done():
            return latest
        time.sleep(0.005)
    raise AssertionError("timed out waiting for the receiver")


def test_head_pose_line_is_decoded_into_the_headset_frame() -> None:
    head, rest = split_hts_head(HEAD_LINE, 123)
    assert rest == b"" and head is not None and head.t_recv_ns == 123
    np.testing.assert_allclose(head.pos_m, [0.1, 1.6, 0.2])  # Unity +Z forward is OpenXR −Z
    np.testing.assert_allclose(head.quat_xyzw, np.array([0.0, -0.259, 0.0, 0.966]) / np.linalg.norm([0.259, 0.966]))
    # Round trip through the encoder the tests and benches send with, debug labels included.
    again, _ = split_hts_head(encode_hts_head(head.pos_m, head.quat_xyzw, debug=(7, 99)), 0)
    np.testing.assert_allclose(again.pos_m, head.pos_m, atol=1e-4)
    np.testing.assert_allclose(again.quat_xyzw, head.quat_xyzw, atol=1e-3)


def test_head_pose_beside_hand_lines_leaves_the_hand_sample() -> None:
    head, rest = split_hts_head(HTS_DOC_DATAGRAM + b"\n" + HEAD_LINE, 0)
    assert head is not None and rest == HTS_DOC_DATAGRAM
    assert split_hts_head(HTS_DOC_DATAGRAM, 0) == (None, HTS_DOC_DATAGRAM)


@pytest.mark.parametrize(
    ("line", "reason"),
    [
        (b"Head pose:, 0.1, 1.6, -0.2, 0, 0, 0", "malformed"),
        (b"Head pose:, 0.1, 1.6, -0.2, 0, 0, 0, 2", "malformed"),
        (b"Head pose:, 0.1, nan, -0.2, 0, 0, 0, 1", "non_finite"),
        (b"Head pose:, 0.1, 9.0, -0.2, 0, 0, 0, 1", "out_of_range"),
        (b"Head pose:, 0,1, 1,6, 0,2, 0, 0, 0, 1", "decimal_comma"),
        (HEAD_LINE + b"\n" + HEAD_LINE, "malformed"),
    ],
)
def test_bad_head_pose_lines_are_refused_with_a_reason(line: bytes, reason: str) -> None:
    with pytest.raises(DecodeError) as err:
        split_hts_head(line, 0)
    assert err.value.reason == reason


def test_udp_receiver_keeps_the_newest_head_pose_and_counts_it() -> None:
    with UdpReceiver(ReceiverConfig(port=0)) as rx, socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as tx:
        tx.sendto(HEAD_LINE, rx.address)
        tx.sendto(HTS_DOC_DATAGRAM + b"\n" + HEAD_LINE.replace(b"1.6000", b"1.7000"), rx.address)
        tx.sendto(b"Head pose:, 1, 2", rx.address)
        latest = drain_until(rx, lambda: rx.stats.received >= 3)
        stats = rx.stats
    assert "right" in latest and rx.head is not None and rx.head.pos_m[1] == pytest.approx(1.7)
    assert stats.head_poses == 2 and stats.accepted == 2 and stats.dropped["malformed"] == 1
    assert stats.received == stats.accepted + stats.dropped_total


def test_tcp_receiver_reads_head_pose_lines() -> None:
    rx = open_receiver(ReceiverConfig(port=0, transport="tcp"))
    try:
        with socket.create_connection(rx.address, timeout=5) as conn:
            conn.sendall(HEAD_LINE + b"\n")
            drain_until(rx, lambda: rx.head is not None)
        assert rx.stats.dropped_total == 0 and rx.stats.head_poses == 1
    finally:
        rx.close()


def test_engine_publishes_the_head_in_the_base_frame_by_the_hands_calibration() -> None:
    start = np.array(DEFAULT_CENTER_M["right"])
    path = WaypointPath([Waypoint(tuple(start), duration_s=0.0, hold_s=2.0)], start_pos_m=start)
    head_xr = start + [0.0, 0.35, 0.30]  # 35 cm above the hand and 30 cm behind it (headset +Z is back)
    cfg = replace(EngineConfig(), receiver=ReceiverConfig(port=0))
    with (
        Engine(cfg) as engine,
        HandSender(SenderConfig(target=engine.receiver.address, fmt="hts", rate_hz=90.0), path),
        socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as tx,
    ):
        engine.run(duration_s=0.3)
        assert np.isnan(engine.telemetry.snapshot().head_pos_m).all()  # no head pose yet
        engine.run(duration_s=0.6)
        assert engine.engaged
        for _ in range(5):
            tx.sendto(encode_hts_head(head_xr, [0.0, 0.0, 0.0, 1.0]), engine.receiver.address)
            engine.run(duration_s=0.05)
        snap = engine.telemetry.snapshot()
        tcp = engine.sim.tcp_pose()[0]
        wrist = engine.hand_state.wrist_m
    assert snap.head_sample_ns > 0
    # The hand anchors to the TCP: the head is where the hand-to-head offset puts it, in base axes
    # (headset +Y is base +Z, headset +Z is base −X), within the hand's smoothing and the IK's lag.
    expected = tcp + np.array([-(head_xr[2] - wrist[2]), -(head_xr[0] - wrist[0]), head_xr[1] - wrist[1]])
    np.testing.assert_allclose(snap.head_pos_m, expected, atol=0.01)
    forward = quat_to_matrix(snap.head_quat_xyzw) @ [0.0, 0.0, -1.0]
    np.testing.assert_allclose(forward, [1.0, 0.0, 0.0], atol=1e-6)  # looking along the robot's +X


def test_to_base_needs_anchors_and_follows_each_engage() -> None:
    from vrimit_tui.teleop.retarget import Retargeter
    from vrimit_tui.types import HandState

    r = Retargeter()
    head = np.array([0.0, 1.6, 0.3])
    assert r.to_base(head, [0.0, 0.0, 0.0, 1.0]) is None  # no engage yet: no calibration
    count = r.anchor_count
    r.engage(
        HandState(tracked=True, wrist_m=np.array([0.0, 1.2, 0.0])),
        np.array([0.3, 0.0, 0.2]),
        np.array([1.0, 0.0, 0.0, 0.0]),
    )
    first, _ = r.to_base(head, [0.0, 0.0, 0.0, 1.0])
    np.testing.assert_allclose(first, [0.3 - 0.3, 0.0, 0.2 + 0.4])  # 30 cm behind (headset +Z), 40 cm up
    r.release()
    r.engage(
        HandState(tracked=True, wrist_m=np.array([0.1, 1.2, 0.0])),
        np.array([0.3, 0.0, 0.2]),
        np.array([1.0, 0.0, 0.0, 0.0]),
    )
    again, _ = r.to_base(head, [0.0, 0.0, 0.0, 1.0])
    assert r.anchor_count == count + 2
    np.testing.assert_allclose(again - first, [0.0, 0.1, 0.0])  # the hand was 10 cm further right: head is left
