"""Hand Tracking Streamer as the app really behaves: its SDK's frame, half samples, missing joints,
decimal-comma locales, its send cadence and debug labels; the engine on half samples."""

from __future__ import annotations

import logging
import socket
import time
from dataclasses import replace

import numpy as np
import pytest
from hts_fixture import HTS_DOC_DATAGRAM

from vrimit_tui.bench.hts import sdk_joints_m
from vrimit_tui.engine.engine import Engine, EngineConfig
from vrimit_tui.hand.layout import INDEX_TIP, THUMB_TIP
from vrimit_tui.hand.protocol import (
    DROP_HINTS,
    SDK_TO_HEADSET,
    DecodeError,
    HtsWristMemory,
    decode,
    encode_hts,
)
from vrimit_tui.hand.receiver import ReceiverConfig, UdpReceiver
from vrimit_tui.hand.sender import HandSender, SenderConfig
from vrimit_tui.hand.synthetic import DEFAULT_CENTER_M, NATURAL_WRIST_QUAT_XYZW, SyntheticHand

T_NS = 1_700_000_000_000_000_000
HAND = SyntheticHand("right", "mediapipe21")
THUMB, INDEX = THUMB_TIP["mediapipe21"], INDEX_TIP["mediapipe21"]


def hts(pos_m=DEFAULT_CENTER_M["right"], pinch: float = 0.0, seq: int = 0) -> bytes:
    return encode_hts(HAND.frame(pos_m, NATURAL_WRIST_QUAT_XYZW["right"], pinch, seq=seq, t_sample_s=1.0 + seq / 90))


def lines(datagram: bytes) -> tuple[str, str]:
    wrist, landmarks = datagram.decode().splitlines()
    return wrist, landmarks


def without_joints(datagram: bytes, *indices: int) -> bytes:
    """The datagram with the given landmarks written as HTS writes a joint the runtime did not return."""
    wrist, landmarks = lines(datagram)
    label, *values = landmarks.split(", ")
    for i in indices:
        values[3 * i:3 * i + 3] = ["0", "0", "0"]
    return f"{wrist}\n{', '.join([label, *values])}".encode()


# -- the SDK's frame ----------------------------------------------------------------------------


@pytest.mark.parametrize("datagram", [HTS_DOC_DATAGRAM, hts(pinch=0.7), hts((0.3, 0.9, -0.2), 0.2)],
                         ids=["documented", "synthetic-pinch", "synthetic-elsewhere"])
def test_the_sdk_decodes_the_same_hand_half_a_turn_about_x_away(datagram: bytes) -> None:
    ours = decode(datagram, T_NS)
    side, sdk_m = sdk_joints_m(datagram)
    assert side == ours.hand == "right"
    # Positions print with 4 decimals, the quaternion with 3: the SDK and vrimit normalise that quaternion
    # differently (matrix round trip vs division), which moves a fingertip 15 cm out by up to ~0.1 mm.
    np.testing.assert_allclose(ours.joints_m, sdk_m @ SDK_TO_HEADSET.T, atol=1.5e-4)
    np.testing.assert_allclose(ours.joints_m[0], SDK_TO_HEADSET @ sdk_m[0], atol=1e-12)  # the wrist: exact
    assert np.abs(ours.joints_m - sdk_m).max() > 1.0  # the frames really differ (y up vs down)


# -- half samples and missing joints --------------------------------------------------------------


def test_a_wrist_only_sample_carries_the_wrist_and_nothing_else() -> None:
    wrist, _ = lines(HTS_DOC_DATAGRAM)
    frame = decode(wrist.encode(), T_NS)
    full = decode(HTS_DOC_DATAGRAM, T_NS)
    assert frame.partial == "wrist_only" and frame.valid.tolist() == [True] + [False] * 20
    np.testing.assert_array_equal(frame.joints_m[0], full.joints_m[0])
    np.testing.assert_array_equal(frame.wrist_quat_xyzw, full.wrist_quat_xyzw)


def test_a_landmarks_only_sample_is_placed_at_the_last_wrist_pose() -> None:
    _, landmarks = lines(HTS_DOC_DATAGRAM)
    alone = f"\n{landmarks}".encode()  # exactly what HTS sends when the root pose fails
    memory = HtsWristMemory()
    with pytest.raises(DecodeError) as info:
        decode(alone, T_NS, wrists=memory)
    assert info.value.reason == "no_wrist_pose"
    full = decode(HTS_DOC_DATAGRAM, T_NS)
    memory.remember(full)
    frame = decode(alone, T_NS + 100_000_000, wrists=memory)
    assert frame.partial == "landmarks_only" and not frame.valid[0] and frame.valid[1:].all()
    np.testing.assert_allclose(frame.joints_m, full.joints_m, atol=1e-12)
    assert frame.wrist_quat_xyzw is None  # no new wrist measurement
    with pytest.raises(DecodeError) as info:  # the remembered pose is too old to place them
        decode(alone, T_NS + 600_000_000, wrists=memory)
    assert info.value.reason == "no_wrist_pose"


def test_joints_written_as_zeros_are_invalid_and_the_rest_is_kept() -> None:
    datagram = hts(pinch=0.3)
    frame = decode(without_joints(datagram, THUMB, INDEX), T_NS)
    expected = np.ones(21, dtype=bool)
    expected[[THUMB, INDEX]] = False
    assert frame.valid.tolist() == expected.tolist() and frame.partial is None
    np.testing.assert_allclose(frame.joints_m[expected], decode(datagram, T_NS).joints_m[expected], atol=1e-12)
    assert decode(datagram, T_NS).valid.all()  # landmark 0 is the wrist: always at the origin, always valid


def test_the_udp_receiver_counts_half_samples_by_kind() -> None:
    wrist, landmarks = lines(HTS_DOC_DATAGRAM)
    with UdpReceiver(ReceiverConfig(port=0)) as rx, socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as tx:
        for datagram in (f"\n{landmarks}", HTS_DOC_DATAGRAM.decode(), wrist, f"\n{landmarks}"):
            tx.sendto(datagram.encode(), rx.address)
            time.sleep(0.002)
        deadline = time.monotonic() + 2.0
        while rx.stats.received < 4 and time.monotonic() < deadline:
            rx.drain()
            time.sleep(0.005)
        stats = rx.stats
    assert stats.accepted == 3 and stats.dropped["no_wrist_pose"] == 1  # the first came before any wrist
    assert stats.partial == {"wrist_only": 1, "landmarks_only": 1}


# -- locale -------------------------------------------------------------------------------------


def comma_locale(datagram: bytes) -> bytes:
    """How HTS prints on a headset whose culture writes 0,2502 (its ToString("F4") follows the locale)."""
    return datagram.replace(b".", b",")


def test_a_decimal_comma_locale_has_its_own_reason_and_one_message(caplog: pytest.LogCaptureFixture) -> None:
    for datagram in (comma_locale(HTS_DOC_DATAGRAM), comma_locale(without_joints(hts(), THUMB))):
        with pytest.raises(DecodeError) as info:
            decode(datagram, T_NS)
        assert info.value.reason == "decimal_comma"
    with pytest.raises(DecodeError) as info:  # one stray comma is a broken line, not a locale
        decode(HTS_DOC_DATAGRAM.replace(b"0.1589", b"0,1589"), T_NS)
    assert info.value.reason == "malformed"
    caplog.set_level(logging.WARNING, logger="vrimit_tui.hand.receiver")
    with UdpReceiver(ReceiverConfig(port=0)) as rx, socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as tx:
        for _ in range(5):
            tx.sendto(comma_locale(HTS_DOC_DATAGRAM), rx.address)
        deadline = time.monotonic() + 2.0
        while rx.stats.received < 5 and time.monotonic() < deadline:
            rx.drain()
            time.sleep(0.005)
        assert rx.stats.dropped["decimal_comma"] == 5
    hints = [r.getMessage() for r in caplog.records if "decimal_comma" in r.getMessage()]
    assert len(hints) == 1 and DROP_HINTS["decimal_comma"] in hints[0]


# -- the sender ---------------------------------------------------------------------------------


@pytest.mark.parametrize(("tracking_hz", "sent_hz"), [(72.0, 72.0), (90.0, 90.0), (120.0, 60.0)])
def test_the_synthetic_hts_sender_keeps_the_apps_10_ms_cadence(tracking_hz: float, sent_hz: float) -> None:
    sender = HandSender(SenderConfig(fmt="hts", rate_hz=tracking_hz, duration_s=1.0, path="still"))
    packets = list(sender.packets())
    sender.close()
    gaps_s = np.diff([p.send_at_s for p in packets])
    assert gaps_s.min() >= 0.010 - 1e-9
    assert len(packets) == pytest.approx(sent_hz, abs=1)


def test_the_synthetic_hts_sender_writes_the_debug_labels() -> None:
    sender = HandSender(SenderConfig(fmt="hts", hts_debug=True, rate_hz=90.0, duration_s=0.1, path="still"))
    packets = list(sender.packets(t0_s=100.0))
    sender.close()
    wrist, landmarks = lines(packets[3].payload)
    assert wrist.startswith("Right wrist | f = 3 | t = ") and landmarks.startswith("Right landmarks | f = 3 | t = ")
    frame = decode(packets[3].payload, T_NS)
    assert frame.seq == 3 and frame.t_sample_s == pytest.approx(100.0 + 3 / 90.0, abs=1e-6)


# -- the engine on half samples -------------------------------------------------------------------


def run_engine(datagrams: list[bytes], ticks_per_datagram: int = 5,
               pause_s: float = 0.001) -> tuple[Engine, list[np.ndarray], list[float]]:
    """Send each datagram over UDP, wait ``pause_s`` and tick the real engine after it; returns the TCP
    path and gripper commands."""
    engine = Engine(replace(EngineConfig(), receiver=ReceiverConfig(port=0)))
    tcp, gripper = [], []
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as tx:
        for datagram in datagrams:
            tx.sendto(datagram, engine.receiver.address)
            time.sleep(pause_s)
            for _ in range(ticks_per_datagram):
                engine.tick()
            tcp.append(engine.sim.tcp_pose()[0])
            gripper.append(engine.gripper_cmd)
    return engine, tcp, gripper


def test_wrist_only_samples_drive_the_arm_with_the_gripper_held() -> None:
    start = np.array(DEFAULT_CENTER_M["right"])
    full = [hts(start, pinch=0.0, seq=k) for k in range(40)]
    up = [lines(hts(start + [0, 0.002 * k, 0], pinch=0.0, seq=40 + k))[0].encode() for k in range(1, 81)]
    # 80 wrist-only samples at least 4 ms apart: the fingertips go unseen for longer than the 0.2 s lost
    # timeout (the smoother's clock is the wall clock, so the pause, not the tick count, must say so).
    engine, tcp, gripper = run_engine(full + up, pause_s=0.004)
    with engine:
        stats = engine.receiver.stats
        assert stats.partial["wrist_only"] == 80 and engine.hand_state.tracked and engine.engaged
        assert not engine.hand_state.fingers_tracked
    rise_m = tcp[-1][2] - tcp[39][2]
    assert rise_m > 0.10  # the hand rose 16 cm (headset +Y is the robot's +Z); the arm followed
    assert gripper[-1] == gripper[39] == 1.0


@pytest.mark.parametrize("tips_missing", [False, True])
def test_a_pinch_from_missing_fingertips_never_closes_the_gripper(tips_missing: bool) -> None:
    start = np.array(DEFAULT_CENTER_M["right"])
    open_hand = [hts(start, pinch=0.0, seq=k) for k in range(30)]
    pinched = [hts(start, pinch=1.0, seq=30 + k) for k in range(30)]
    if tips_missing:  # zeros would put both tips on the wrist: a zero pinch distance if they were believed
        pinched = [without_joints(d, THUMB, INDEX) for d in pinched]
    engine, _tcp, gripper = run_engine(open_hand + pinched)
    engine.close()
    assert gripper[29] == 1.0
    assert gripper[-1] == (1.0 if tips_missing else 0.0)


def test_bench_hts_reports_both_costs_and_their_agreement() -> None:
    import argparse

    from vrimit_tui.bench.hts import run

    out = run(argparse.Namespace(datagrams=10, rounds=1))
    assert out["vrimit_decode_us"]["median"] > 0 and out["sdk_parse_assemble_convert_us"]["median"] > 0
    assert out["sdk_over_vrimit"] > 0 and out["max_position_difference_m"] < 1.5e-4
