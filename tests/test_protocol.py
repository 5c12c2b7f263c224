"""Wire formats: round trips, the real Hand Tracking Streamer datagram, every drop reason, and a fuzz run."""

from __future__ import annotations

import json
import random
import struct
from pathlib import Path

import numpy as np
import pytest
from hts_fixture import HTS_DOC_DATAGRAM

from vrimit_tui.bench._mutations import MUTATIONS, mutate
from vrimit_tui.errors import ConfigError, VrimitError
from vrimit_tui.hand.layout import INDEX_TIP, MEDIAPIPE21_TO_OPENXR26, THUMB_TIP, WRIST
from vrimit_tui.hand.protocol import (
    BINARY_HEADER,
    DECODE_REASONS,
    DROP_REASONS,
    MAX_DATAGRAM_BYTES,
    DecodeError,
    decode,
    encode_binary,
    encode_hts,
    encode_json,
    load_key,
    read_key_file,
    unity_to_openxr_quat,
)
from vrimit_tui.hand.synthetic import NATURAL_WRIST_QUAT_XYZW, SyntheticHand
from vrimit_tui.transforms import quat_to_matrix
from vrimit_tui.types import HandFrame

KEY = b"0123456789abcdef-shared-key"
T_RECV_NS = 1_700_000_000_123_456_789


def fixture_bytes() -> bytes:
    return HTS_DOC_DATAGRAM


def synthetic_frame(hand: str = "right", layout: str = "openxr26", pinch: float = 0.4, seq: int = 7) -> HandFrame:
    pos = (0.15, 1.1, -0.4) if hand == "right" else (-0.15, 1.1, -0.4)
    return SyntheticHand(hand, layout).frame(pos, NATURAL_WRIST_QUAT_XYZW[hand], pinch, seq=seq, t_sample_s=12.25)


def reason_of(datagram: bytes, key: bytes | None = None) -> str:
    with pytest.raises(DecodeError) as info:
        decode(datagram, T_RECV_NS, key)
    assert info.value.reason in DROP_REASONS
    return info.value.reason


# -- round trips --------------------------------------------------------------------------------


@pytest.mark.parametrize("hand", ["right", "left"])
@pytest.mark.parametrize("layout", ["openxr26", "mediapipe21"])
def test_json_and_binary_round_trip(hand: str, layout: str) -> None:
    frame = synthetic_frame(hand, layout)
    for datagram, key in ((encode_json(frame), None), (encode_binary(frame), None), (encode_binary(frame, KEY), KEY)):
        out = decode(datagram, T_RECV_NS, key)
        assert out.hand == hand and out.layout == layout
        # float32 on the wire (binary), 1 µm rounding (JSON)
        np.testing.assert_allclose(out.joints_m, frame.joints_m, atol=1e-6)
        assert out.seq == 7 and out.t_sample_s == pytest.approx(12.25, abs=1e-9)
        assert out.t_recv_ns == T_RECV_NS and out.valid.all()
    assert decode(encode_json(frame), 0).pinch == pytest.approx(frame.pinch)


@pytest.mark.parametrize("hand", ["right", "left"])
def test_hts_round_trip_within_its_four_decimals(hand: str) -> None:
    frame = synthetic_frame(hand, "openxr26")
    out = decode(encode_hts(frame), T_RECV_NS)
    assert out.wire == "hts" and out.hand == hand and out.layout == "mediapipe21"
    assert out.seq is None and out.t_sample_s is None and out.t_recv_ns == T_RECV_NS
    # 4-decimal positions and a 3-decimal quaternion: well under a millimetre at the fingertips.
    np.testing.assert_allclose(out.joints_m, frame.joints_m[list(MEDIAPIPE21_TO_OPENXR26)], atol=5e-4)
    assert abs(float(out.wrist_quat_xyzw @ frame.wrist_quat_xyzw)) == pytest.approx(1.0, abs=1e-5)


def test_hts_without_wrist_orientation_uses_identity() -> None:
    frame = synthetic_frame("right", "mediapipe21")
    frame.wrist_quat_xyzw = None
    text = encode_hts(frame).decode()
    assert text.splitlines()[0].endswith("0.000, 0.000, 0.000, 1.000")
    np.testing.assert_allclose(decode(text.encode(), 0).joints_m, frame.joints_m, atol=1e-4)


def test_validity_mask_round_trips() -> None:
    frame = synthetic_frame()
    frame.valid[[0, 5, 25]] = False
    for datagram in (encode_binary(frame), encode_json(frame)):
        np.testing.assert_array_equal(decode(datagram, 0).valid, frame.valid)
    assert struct.unpack_from("<B", encode_binary(frame), 6)[0] & 1


# -- the real Hand Tracking Streamer datagram ---------------------------------------------------


def test_fixture_decodes_in_openxr_frame() -> None:
    frame = decode(fixture_bytes(), T_RECV_NS)
    assert frame.hand == "right" and frame.layout == "mediapipe21" and frame.joints_m.shape == (21, 3)
    # Unity (x, y, z) → OpenXR (x, y, −z): the hand is 25 cm in front of the origin, at 1.06 m.
    np.testing.assert_allclose(frame.joints_m[WRIST["mediapipe21"]], [0.2502, 1.0635, -0.2540])
    q = np.array([-0.194, 0.116, 0.094, -0.970])
    np.testing.assert_allclose(frame.wrist_quat_xyzw, q / np.linalg.norm(q))
    # Fingers point forward (−Z) and the palm faces down: the pose of a real operator.
    rot = quat_to_matrix(frame.wrist_quat_xyzw)
    assert rot[:, 1][1] > 0.8  # the back of the hand (+Y of the wrist) looks up
    middle_tip = frame.joints_m[12] - frame.joints_m[0]
    assert middle_tip[2] < -0.12
    pinch_gap_m = np.linalg.norm(frame.joints_m[THUMB_TIP["mediapipe21"]] - frame.joints_m[INDEX_TIP["mediapipe21"]])
    assert pinch_gap_m == pytest.approx(0.0461, abs=5e-4)  # rotations keep distances


def test_fixture_landmarks_are_in_wrist_axes() -> None:
    """Rotating the landmarks by the wrist orientation is what places them: undoing it gives the text back."""
    text = fixture_bytes()
    frame = decode(text, 0)
    assert encode_hts(frame).decode().splitlines() == text.decode().strip().splitlines()


def test_unity_to_openxr_quaternion_is_the_mirrored_rotation() -> None:
    rng = np.random.default_rng(3)
    mirror = np.diag([1.0, 1.0, -1.0])
    for _ in range(20):
        q = rng.normal(size=4)
        q /= np.linalg.norm(q)
        np.testing.assert_allclose(quat_to_matrix(unity_to_openxr_quat(q)), mirror @ quat_to_matrix(q) @ mirror,
                                   atol=1e-12)


def test_hts_left_hand_and_debug_header() -> None:
    text = fixture_bytes().decode().replace("Right", "Left")
    assert decode(text.encode(), 0).hand == "left"
    wrist, landmarks = text.strip().splitlines()
    stamped = (wrist.replace("Left wrist:", "Left wrist | f = 42 | t = 1500000000:") + "\n"
               + landmarks.replace("Left landmarks:", "Left landmarks | f = 42 | t = 1500000000:"))
    frame = decode(stamped.encode(), 0)
    assert frame.seq == 42 and frame.t_sample_s == pytest.approx(1.5)


def test_hts_rejects_incomplete_and_foreign_text() -> None:
    wrist, landmarks = fixture_bytes().decode().strip().splitlines()
    assert reason_of(f"\n{landmarks}".encode()) == "no_wrist_pose"  # landmarks alone, and no wrist seen before
    assert reason_of(f"{wrist}\n{landmarks.replace('Right', 'Left')}".encode()) == "malformed"
    assert reason_of(f"{wrist}\n{wrist}\n{landmarks}".encode()) == "malformed"
    assert reason_of(f"{wrist}\n{landmarks.rsplit(',', 3)[0]}".encode()) == "joint_count"
    assert reason_of(f"{wrist}\n{landmarks}, 0.1".encode()) == "malformed"
    assert reason_of(f"{wrist.rsplit(',', 1)[0]}, 0.5\n{landmarks}".encode()) == "malformed"  # quaternion norm
    assert reason_of(f"{wrist}\n{landmarks.replace('0.1589', 'nan')}".encode()) == "non_finite"
    assert reason_of(f"{wrist.replace('1.0635', '3.5')}\n{landmarks}".encode()) == "out_of_range"
    assert reason_of(f"{wrist}\n{landmarks.replace('0.1589', '0,1589')}".encode()) == "malformed"  # locale comma
    assert reason_of(b"Head pose:, 0.1, 1.6, 0.0, 0.0, 0.0, 0.0, 1.0") == "unsupported"
    assert reason_of(b"Right elbow:, 1, 2, 3") == "malformed"
    assert reason_of(fixture_bytes(), KEY) == "missing_hmac"


# -- JSON validation ----------------------------------------------------------------------------


def json_datagram(**changes: object) -> bytes:
    obj = json.loads(encode_json(synthetic_frame()))
    for name, value in changes.items():
        if value is _DELETE:
            del obj[name]
        else:
            obj[name] = value
    return json.dumps(obj).encode()


_DELETE = object()


@pytest.mark.parametrize(("changes", "reason"), [
    ({"v": 2}, "bad_version"),
    ({"v": True}, "bad_version"),
    ({"v": _DELETE}, "malformed"),
    ({"seq": -1}, "malformed"),
    ({"seq": 1.0}, "malformed"),
    ({"seq": True}, "malformed"),
    ({"t": "12"}, "malformed"),
    ({"t": False}, "malformed"),
    ({"hand": "Right"}, "bad_hand"),
    ({"hand": ["right"]}, "bad_hand"),
    ({"layout": "openxr21"}, "unknown_layout"),
    ({"layout": {"a": 1}}, "unknown_layout"),
    ({"joints": [[0.0, 0.0, 0.0]] * 25}, "joint_count"),
    ({"joints": "nope"}, "malformed"),
    ({"joints": [[0.0, 0.0]] * 26}, "malformed"),
    ({"joints": [[0.0, 0.0, True]] * 26}, "malformed"),
    ({"joints": [[0.0, 0.0, "1.0"]] * 26}, "malformed"),
    ({"joints": [[0.0, 0.0, None]] * 26}, "malformed"),
    ({"joints": [[0.0, 1.0, 3.5]] * 26}, "out_of_range"),
    ({"joints": [[0.0, 1.0, 10**400]] + [[0.0, 1.0, 0.0]] * 25}, "out_of_range"),
    ({"valid": [True] * 25}, "malformed"),
    ({"valid": [1] * 26}, "malformed"),
    ({"pinch": 1.5}, "out_of_range"),
    ({"pinch": "0.5"}, "malformed"),
])
def test_json_strict_validation(changes: dict, reason: str) -> None:
    assert reason_of(json_datagram(**changes)) == reason


def test_json_non_finite_and_syntax() -> None:
    nan_joint = json.loads(json_datagram())
    nan_joint["joints"][3][1] = float("nan")
    assert reason_of(json.dumps(nan_joint).encode()) == "non_finite"
    nan_joint["joints"][3][1] = float("inf")
    assert reason_of(json.dumps(nan_joint).encode()) == "non_finite"
    assert reason_of(json_datagram(t=float("nan"))) == "non_finite"
    assert reason_of(b'{"v": 1,') == "malformed"
    assert reason_of(b'{"a":' + b"[" * 1500 + b"]" * 1500 + b"}") == "malformed"
    assert reason_of(b"{\xff\xfe}") == "malformed"
    assert reason_of(json_datagram(), KEY) == "missing_hmac"


# -- binary validation --------------------------------------------------------------------------


def test_binary_rejections() -> None:
    frame = synthetic_frame()
    good = encode_binary(frame)
    assert reason_of(good[:10]) == "truncated"
    assert reason_of(good[:-1]) == "truncated"
    assert reason_of(good + b"\0") == "malformed"
    assert reason_of(b"VRH2" + good[4:]) == "bad_version"
    assert reason_of(b"XRH1" + good[4:]) == "bad_magic"
    assert reason_of(good[:4] + b"\x07" + good[5:]) == "unknown_layout"
    assert reason_of(good[:5] + b"\x02" + good[6:]) == "bad_hand"
    assert reason_of(good[:6] + b"\x80" + good[7:]) == "malformed"
    assert reason_of(good[:7] + b"\x15" + good[8:]) == "joint_count"
    nan = bytearray(good)
    struct.pack_into("<f", nan, BINARY_HEADER.size + 4, float("nan"))
    assert reason_of(bytes(nan)) == "non_finite"
    struct.pack_into("<f", nan, BINARY_HEADER.size + 4, float("-inf"))
    assert reason_of(bytes(nan)) == "non_finite"
    struct.pack_into("<f", nan, BINARY_HEADER.size + 4, -3.01)
    assert reason_of(bytes(nan)) == "out_of_range"
    frame.valid[2] = False
    masked = bytearray(encode_binary(frame))
    masked[-1] |= 0x80  # bit 31: a joint that does not exist
    assert reason_of(bytes(masked)) == "malformed"


def test_binary_hmac() -> None:
    frame = synthetic_frame()
    signed = encode_binary(frame, KEY)
    assert decode(signed, 0, KEY).seq == 7
    assert decode(signed, 0).seq == 7  # without a key, a signature cannot be checked and is ignored
    assert reason_of(signed, b"another-key-of-16-bytes") == "bad_hmac"
    tampered = bytearray(signed)
    tampered[BINARY_HEADER.size] ^= 0x01
    assert reason_of(bytes(tampered), KEY) == "bad_hmac"
    assert reason_of(encode_binary(frame), KEY) == "missing_hmac"
    assert reason_of(signed[:-1], KEY) == "truncated"


def test_size_and_magic() -> None:
    assert reason_of(b"") == "truncated"
    assert reason_of(b"{" + b" " * MAX_DATAGRAM_BYTES) == "oversized"
    assert reason_of(b"hello") == "bad_magic"
    assert reason_of(b"\x00" * 64) == "bad_magic"


def test_binary_sequence_wraps_and_encoders_need_seq() -> None:
    frame = synthetic_frame(seq=2**32 + 5)
    assert decode(encode_binary(frame), 0).seq == 5
    frame.seq = None
    for encode in (encode_json, encode_binary):
        with pytest.raises(ConfigError):
            encode(frame)
    frame.seq, frame.joints_m = 1, frame.joints_m[:21]
    with pytest.raises(ConfigError):
        encode_json(frame)


def test_decode_error_is_a_vrimit_error() -> None:
    with pytest.raises(VrimitError, match="bad_magic"):
        decode(b"nonsense", 0)
    assert set(DECODE_REASONS) < set(DROP_REASONS)
    assert {"stale_seq", "source_not_allowed", "replayed", "clock_skew"} <= set(DROP_REASONS)
    assert not {"replayed", "clock_skew"} & set(DECODE_REASONS)  # the receiver's checks, not decode's


# -- never anything but DecodeError ------------------------------------------------------------


def _mutations(seed_datagrams: list[bytes], rng: random.Random, n: int):
    """``n`` datagrams damaged by the reliability benches' own mutations (``vrimit bench fuzz``)."""
    for _ in range(n):
        yield mutate(rng.choice(seed_datagrams), rng.choice(MUTATIONS), rng, seed_datagrams)


@pytest.mark.slow
def test_fuzz_decode_raises_only_decode_error() -> None:
    rng = random.Random(20240601)
    frame = synthetic_frame()
    frame.valid[4] = False
    seeds = [encode_json(frame), encode_binary(frame), encode_binary(frame, KEY), encode_hts(frame),
             encode_json(synthetic_frame("left", "mediapipe21")), fixture_bytes()]
    outcomes = {"ok": 0}
    for datagram in _mutations(seeds, rng, 6000):
        for key in (None, KEY):
            try:
                out = decode(datagram, 0, key)
            except DecodeError as exc:
                assert exc.reason in DECODE_REASONS
                outcomes[exc.reason] = outcomes.get(exc.reason, 0) + 1
            else:
                outcomes["ok"] += 1
                assert np.isfinite(out.joints_m).all() and np.abs(out.joints_m).max() <= 3.0
                assert out.valid.shape == (len(out.joints_m),)
    for _ in range(2000):
        try:
            decode(rng.randbytes(rng.randint(0, 5000)), 0)
        except DecodeError as exc:
            assert exc.reason in DECODE_REASONS
    # The mutations reach deep into every decoder, not just its first check.
    assert outcomes["ok"] > 100
    assert {"malformed", "truncated", "bad_magic", "bad_hmac", "non_finite", "joint_count"} <= set(outcomes)


def test_read_key_file(tmp_path: Path) -> None:
    path = tmp_path / "key"
    path.write_bytes(KEY + b"\n")
    assert read_key_file(path) == KEY
    path.write_bytes(b"short\n")
    with pytest.raises(ConfigError, match="at least 16"):
        read_key_file(path)
    with pytest.raises(ConfigError, match="cannot read"):
        read_key_file(tmp_path / "missing")


def test_load_key_from_option_or_environment(tmp_path: Path) -> None:
    path = tmp_path / "key"
    path.write_bytes(KEY + b"\n")
    other = tmp_path / "other"
    other.write_bytes(b"another-key-of-16-bytes")
    assert load_key(None, {}) is None
    assert load_key(path, {"VRIMIT_KEY_FILE": str(other)}) == (KEY, f"--key-file {path}")  # the option wins
    assert load_key(None, {"VRIMIT_KEY_FILE": str(path)}) == (KEY, f"VRIMIT_KEY_FILE={path}")
    assert load_key(None, {"VRIMIT_KEY": f" {KEY.decode()}\n"}) == (KEY, "VRIMIT_KEY")
    for env, message in (({"VRIMIT_KEY": "too-short"}, "VRIMIT_KEY holds 9 bytes"),
                         ({"VRIMIT_KEY_FILE": ""}, "VRIMIT_KEY_FILE is set but empty"),
                         ({"VRIMIT_KEY_FILE": str(tmp_path / "missing")}, "cannot read key file"),
                         ({"VRIMIT_KEY_FILE": str(path), "VRIMIT_KEY": KEY.decode()}, "unset one of them")):
        with pytest.raises(ConfigError, match=message):
            load_key(None, env)
