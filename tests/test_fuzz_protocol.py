"""Property-based fuzzing of the wire decoders: JSON v1, binary v1 unsigned and signed, HTS text.

(a) Whatever bytes arrive, ``decode`` returns a valid frame or raises ``DecodeError`` with a reason
of ``DECODE_REASONS``: random bytes, and mutations of valid datagrams that hypothesis builds
(bytes flipped, cut, inserted or spliced, header fields rewritten and then signed again so the
HMAC passes, JSON fields replaced by any JSON, HTS numbers replaced by troublesome tokens).
(b) Valid frames drawn by hypothesis (either hand, both layouts, joints anywhere in range,
validity masks, sequence numbers, sample times, keys) round-trip encode → decode exactly (JSON at
its 1 µm rounding, binary at float32), HTS within its 4 printed decimals.
"""

from __future__ import annotations

import hmac
import json
import os
import struct
import warnings

import numpy as np
from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from vrimit_tui.hand.layout import JOINT_COUNT, MEDIAPIPE21_TO_OPENXR26
from vrimit_tui.hand.protocol import (
    BINARY_HEADER,
    DECODE_REASONS,
    FLAG_HMAC,
    HMAC_BYTES,
    MAX_ABS_COORD_M,
    MAX_DATAGRAM_BYTES,
    DecodeError,
    HtsWristMemory,
    binary_sample_ns,
    decode,
    encode_binary,
    encode_hts,
    encode_json,
)
from vrimit_tui.transforms import quat_to_matrix
from vrimit_tui.types import HandFrame

SCALE = float(os.environ.get("VRIMIT_FUZZ_SCALE", "1"))
"""Examples per test times this; at 1 (CI) the examples are fixed, so a run never fails by chance. A
longer campaign: ``VRIMIT_FUZZ_SCALE=20 python -m pytest tests/test_fuzz_protocol.py``."""
KEY = b"fuzzing-key-0123456789abcdef"
T_RECV_NS = 1_800_000_000_000_000_000


def fuzz(examples: int) -> settings:
    return settings(max_examples=round(examples * SCALE), derandomize=SCALE == 1, deadline=None,
                    suppress_health_check=[HealthCheck.too_slow])


# -- valid frames ---------------------------------------------------------------------------------

hands = st.sampled_from(["left", "right"])
layouts = st.sampled_from(["openxr26", "mediapipe21"])
coords_f32 = st.floats(-MAX_ABS_COORD_M, MAX_ABS_COORD_M, width=32, allow_nan=False)
coords = st.floats(-MAX_ABS_COORD_M, MAX_ABS_COORD_M, allow_nan=False)
keys = st.binary(min_size=16, max_size=64)


@st.composite
def frames(draw: st.DrawFn, coord: st.SearchStrategy[float] = coords) -> HandFrame:
    """Any valid JSON/binary frame: joints anywhere in range, any validity mask, seq, time, pinch."""
    hand, layout = draw(hands), draw(layouts)
    n = JOINT_COUNT[layout]
    joints = draw(arrays(np.float64, (n, 3), elements=coord))
    valid = draw(arrays(np.bool_, n))
    return HandFrame(
        hand=hand, layout=layout, joints_m=joints, valid=valid, t_recv_ns=0,
        seq=draw(st.integers(0, 2**63 - 1)),
        t_sample_s=draw(st.floats(0.0, 1.8e10, allow_nan=False)),  # ns then fit the binary u64
        pinch=draw(st.none() | st.floats(0.0, 1.0)),
    )


def unit_quaternions() -> st.SearchStrategy[np.ndarray]:
    component = st.floats(-1.0, 1.0, allow_nan=False)
    identity = np.array([0.0, 0.0, 0.0, 1.0])
    return st.tuples(component, component, component, component).map(np.array).map(
        lambda q: q / np.linalg.norm(q) if np.linalg.norm(q) > 0.1 else identity)


@st.composite
def hts_frames(draw: st.DrawFn) -> tuple[HandFrame, np.ndarray]:
    """A hand as Hand Tracking Streamer sees one: a wrist pose anywhere, landmarks within 25 cm of it,
    each at least 1 mm off the wrist on some axis (HTS writes an untracked joint as 0, 0, 0)."""
    hand, layout = draw(hands), draw(layouts)
    quat = draw(unit_quaternions())
    wrist = draw(arrays(np.float64, 3, elements=st.floats(-2.5, 2.5)))
    local = draw(arrays(np.float64, (21, 3), elements=st.floats(-0.25, 0.25)))
    local[:, 0] = np.copysign(np.maximum(np.abs(local[:, 0]), 1e-3), local[:, 0])
    local[0] = 0.0
    subset = wrist + local @ quat_to_matrix(quat).T  # the 21 landmarks in the headset frame
    if layout == "mediapipe21":
        joints = subset
    else:
        joints = np.repeat(wrist[None, :], 26, axis=0)  # palm and metacarpals: not sent by HTS
        joints[list(MEDIAPIPE21_TO_OPENXR26)] = subset
    frame = HandFrame(hand=hand, layout=layout, joints_m=joints, valid=np.ones(len(joints), dtype=bool),
                      t_recv_ns=0, seq=draw(st.integers(0, 10**10 - 1)),
                      t_sample_s=draw(st.floats(0.0, 1e10)), wrist_quat_xyzw=quat)
    return frame, local


# -- (b) round trips ------------------------------------------------------------------------------


@fuzz(150)
@given(frame=frames())
def test_json_round_trips_at_its_micrometre_rounding(frame: HandFrame) -> None:
    out = decode(encode_json(frame), T_RECV_NS)
    assert (out.hand, out.layout, out.seq, out.wire) == (frame.hand, frame.layout, frame.seq, "json")
    np.testing.assert_array_equal(out.joints_m, np.round(frame.joints_m, 6))
    np.testing.assert_array_equal(out.valid, frame.valid)
    assert out.t_sample_s == frame.t_sample_s and out.pinch == frame.pinch and out.t_recv_ns == T_RECV_NS


@fuzz(150)
@given(frame=frames(coords_f32), key=st.none() | keys)
def test_binary_round_trips_exactly_signed_or_not(frame: HandFrame, key: bytes | None) -> None:
    datagram = encode_binary(frame, key)
    out = decode(datagram, T_RECV_NS, key)
    assert (out.hand, out.layout, out.seq, out.wire) == (frame.hand, frame.layout, frame.seq & 0xFFFFFFFF, "binary")
    np.testing.assert_array_equal(out.joints_m, frame.joints_m)  # float32 values: exact
    np.testing.assert_array_equal(out.valid, frame.valid)
    t_ns = round(frame.t_sample_s * 1e9)
    assert binary_sample_ns(datagram) == t_ns and out.t_sample_s == t_ns * 1e-9
    if key is not None:
        assert decode(datagram, T_RECV_NS).seq == out.seq  # without a key the signature is not checked
        other = bytes(b ^ 0x5A for b in key)
        try:
            decode(datagram, T_RECV_NS, other)
        except DecodeError as exc:
            assert exc.reason == "bad_hmac"
        else:
            raise AssertionError("a datagram signed with another key was accepted")


@fuzz(100)
@given(case=hts_frames(), debug=st.booleans())
def test_hts_round_trips_within_its_four_decimals(case: tuple[HandFrame, np.ndarray], debug: bool) -> None:
    frame, local = case
    out = decode(encode_hts(frame, debug), T_RECV_NS)
    assert (out.hand, out.layout, out.wire, out.partial) == (frame.hand, "mediapipe21", "hts", None)
    assert out.valid.all()
    expected = frame.joints_m[list(MEDIAPIPE21_TO_OPENXR26)] if frame.layout == "openxr26" else frame.joints_m
    # The wrist is printed with 4 decimals; each landmark adds its own 4-decimal rounding and the
    # wrist quaternion's 3 decimals (at most ~0.002 rad) acting on its distance from the wrist.
    np.testing.assert_allclose(out.joints_m[0], expected[0], rtol=0, atol=5.1e-5)
    bound = 1.1e-4 + 0.003 * np.linalg.norm(local, axis=1)
    assert (np.abs(out.joints_m - expected).max(axis=1) <= bound).all()
    assert abs(float(out.wrist_quat_xyzw @ frame.wrist_quat_xyzw)) >= 1 - 1e-5
    if debug:
        assert out.seq == frame.seq and out.t_sample_s == round(frame.t_sample_s * 1e9) * 1e-9
    else:
        assert out.seq is None and out.t_sample_s is None


# -- (a) nothing but DecodeError --------------------------------------------------------------------


def _wrists() -> HtsWristMemory:
    """A wrist memory that knows both hands, so landmarks-only mutations reach their placement code."""
    memory = HtsWristMemory(max_age_s=1e9)
    for hand in ("left", "right"):
        memory.remember(HandFrame(hand=hand, layout="mediapipe21", joints_m=np.zeros((21, 3)),
                                  valid=np.ones(21, dtype=bool), t_recv_ns=T_RECV_NS, wire="hts",
                                  wrist_quat_xyzw=np.array([0.0, 0.0, 0.0, 1.0])))
    return memory


def check_decode(datagram: bytes, key: bytes | None) -> str:
    """Decode (silently); a frame must be valid, an error a DecodeError with a known reason. The outcome."""
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("error")  # nor a numpy RuntimeWarning on the engine's stderr
            out = decode(datagram, T_RECV_NS, key, _wrists())
    except DecodeError as exc:
        assert exc.reason in DECODE_REASONS, exc.reason
        event(f"key={key is not None}: {exc.reason}")  # --hypothesis-show-statistics: how deep the inputs reach
        return exc.reason
    assert len(datagram) <= MAX_DATAGRAM_BYTES
    assert out.joints_m.shape == (JOINT_COUNT[out.layout], 3) and out.valid.shape == (len(out.joints_m),)
    assert np.isfinite(out.joints_m).all() and np.abs(out.joints_m).max() <= MAX_ABS_COORD_M
    assert out.hand in ("left", "right") and out.wire in ("json", "binary", "hts")
    if key is not None:
        assert out.wire == "binary"
    event(f"key={key is not None}: decoded {out.wire}")
    return "ok"


@fuzz(250)
@given(data=st.binary(max_size=MAX_DATAGRAM_BYTES + 64), key=st.none() | st.just(KEY))
def test_random_bytes_raise_only_decode_error(data: bytes, key: bytes | None) -> None:
    check_decode(data, key)


@fuzz(150)
@given(prefix=st.sampled_from([b"VRH1", b"VRH2", b"{", b"  {", b"Right wrist:,", b"Left landmarks:,",
                               b"\nRight landmarks:, ", b"Head pose:,", b"Right wrist | f = 1 | t = 2:,"]),
       rest=st.binary(max_size=600) | st.text(max_size=600).map(str.encode))
def test_random_bodies_behind_each_format_prefix_raise_only_decode_error(prefix: bytes, rest: bytes) -> None:
    for key in (None, KEY):
        check_decode(prefix + rest, key)


TOKENS = [b"NaN", b"nan", b"Infinity", b"-inf", b"1e999", b"-1e999", b"3.0001", b"true", b"null", b"[]",
          b"{}", b'"x"', b"1" * 400, b"\xff", b"\x00", b",", b", ", b"]", b"}", b"\n", b"\r\n",
          b"| f = 9 | t = 9:", b"0,5", b"-0", b"1e-400", b"Right", b"Left", b"wrist:", b"landmarks:"]


@st.composite
def byte_mutations(draw: st.DrawFn, datagram: bytes) -> bytes:
    """One to four edits of ``datagram``: flip, cut, insert, splice a troublesome token, overwrite."""
    data = bytearray(datagram)
    for _ in range(draw(st.integers(1, 4))):
        op = draw(st.sampled_from(["flip", "cut", "insert", "token", "overwrite"]))
        pos = draw(st.integers(0, len(data)))
        if op == "flip" and data:
            index = min(pos, len(data) - 1)
            data[index] ^= draw(st.integers(1, 255))
        elif op == "cut":
            data = data[:pos] + data[pos + draw(st.integers(1, 64)):] if draw(st.booleans()) else data[:pos]
        elif op == "insert":
            data[pos:pos] = draw(st.binary(min_size=1, max_size=32))
        elif op == "token":
            data[pos:pos + draw(st.integers(0, 8))] = draw(st.sampled_from(TOKENS))
        else:
            chunk = draw(st.binary(min_size=1, max_size=8))
            data[pos:pos + len(chunk)] = chunk
    return bytes(data)


def _seed_datagrams(frame: HandFrame) -> list[bytes]:
    return [encode_json(frame), encode_binary(frame), encode_binary(frame, KEY), encode_hts(frame),
            encode_hts(frame, debug=True), encode_hts(frame).split(b"\n")[0],
            b"\n" + encode_hts(frame).split(b"\n")[1]]


@fuzz(250)
@given(frame=frames(coords_f32), which=st.integers(0, 6), data=st.data())
def test_mutated_datagrams_of_every_format_raise_only_decode_error(frame: HandFrame, which: int, data) -> None:
    frame.joints_m = np.clip(frame.joints_m, -0.2, 0.2) + [0.1, 1.1, -0.4]  # a hand HTS can print too
    seed = _seed_datagrams(frame)[which]
    mutated = data.draw(byte_mutations(seed))
    for key in (None, KEY):
        check_decode(mutated, key)


@fuzz(200)
@given(frame=frames(coords_f32), data=st.data())
def test_rewritten_and_re_signed_binary_headers_raise_only_decode_error(frame: HandFrame, data) -> None:
    """Header fields set to any value and the datagram signed again: the checks behind the HMAC run."""
    body = bytearray(encode_binary(frame)[: -4 if not frame.valid.all() else None])
    fields = list(BINARY_HEADER.unpack_from(body))
    for index in data.draw(st.lists(st.integers(1, 6), min_size=1, max_size=3)):
        fields[index] = data.draw(st.integers(0, 2**32 - 1 if index == 5 else 2**64 - 1 if index == 6 else 255))
    BINARY_HEADER.pack_into(body, 0, *fields)
    if data.draw(st.booleans()):  # a mask, any bits
        body += struct.pack("<I", data.draw(st.integers(0, 2**32 - 1)))
    if data.draw(st.booleans()):  # joint values as raw float32 bit patterns: NaNs, infinities, huge values
        for _ in range(data.draw(st.integers(1, 4))):
            offset = BINARY_HEADER.size + 4 * data.draw(st.integers(0, 3 * 26 - 1))
            body[offset:offset + 4] = data.draw(st.binary(min_size=4, max_size=4))
    body = body[: data.draw(st.integers(BINARY_HEADER.size, len(body)))] if data.draw(st.booleans()) else body
    to_sign = bytearray(body)
    to_sign[6] |= FLAG_HMAC  # the flags byte says "signed", whatever else the draw put there
    signed = bytes(to_sign) + hmac.digest(KEY, bytes(to_sign), "sha256")
    for datagram, key in ((bytes(body), None), (signed, KEY), (signed, None)):
        check_decode(datagram, key)
    assert len(signed) - len(body) == HMAC_BYTES


HTS_NUMBERS = st.sampled_from(["1e300", "-1e200", "NaN", "nan", "inf", "-Infinity", "1e999", "3.5", "-3.0001",
                               "0,5", "", " ", "1.5.2", "0x10", "1_0", "-0", "0.0000", "9" * 400, "1e-400", "+1",
                               "١٢"]) | st.floats().map(repr)


@fuzz(200)
@given(case=hts_frames(), data=st.data())
def test_hts_lines_with_troublesome_values_raise_only_decode_error(case: tuple[HandFrame, np.ndarray], data) -> None:
    """HTS text edited as text: numbers replaced, lines dropped, duplicated, relabelled or joined."""
    frame, _ = case
    lines = encode_hts(frame, debug=data.draw(st.booleans())).decode().split("\n")
    for _ in range(data.draw(st.integers(1, 3))):
        op = data.draw(st.sampled_from(["number", "number", "drop", "duplicate", "side", "label", "join", "count"]))
        row = data.draw(st.integers(0, len(lines) - 1)) if lines else 0
        if not lines:
            break
        label, *values = lines[row].split(", ")
        if op == "number" and values:
            values[data.draw(st.integers(0, len(values) - 1))] = data.draw(HTS_NUMBERS)
            lines[row] = ", ".join([label, *values])
        elif op == "drop":
            del lines[row]
        elif op == "duplicate":
            lines.insert(row, lines[row])
        elif op == "side":
            swap = ("Right", "Left") if "Right" in label else ("Left", "Right")
            lines[row] = lines[row].replace(*swap, 1)
        elif op == "label":
            lines[row] = ", ".join([data.draw(st.sampled_from(["Head pose:", "Right wrist | f = 1 | t = 2:",
                                                             "Left landmarks | f = 99999999999 | t = 1:",
                                                             "right wrist:", "Right palm:", "Right wrist"])),
                                    *values])
        elif op == "join":
            lines[row:row + 2] = [", ".join(lines[row:row + 2])]
        else:  # too few or too many values
            cut = data.draw(st.integers(0, len(values)))
            lines[row] = ", ".join([label, *(values[:cut] if data.draw(st.booleans()) else values + values[:cut])])
    text = data.draw(st.sampled_from(["\n", "\r\n", "\n\n"])).join(lines)
    check_decode(text.encode(), None)


json_values = st.recursive(
    st.none() | st.booleans() | st.integers() | st.floats() | st.text(max_size=20),
    lambda children: st.lists(children, max_size=30) | st.dictionaries(st.text(max_size=8), children, max_size=5),
    max_leaves=80,
)


@fuzz(250)
@given(frame=frames(), data=st.data())
def test_json_fields_replaced_by_any_json_raise_only_decode_error(frame: HandFrame, data) -> None:
    obj = json.loads(encode_json(frame))
    for _ in range(data.draw(st.integers(1, 3))):
        field = data.draw(st.sampled_from(["v", "seq", "t", "hand", "layout", "joints", "valid", "pinch", "extra"]))
        op = data.draw(st.sampled_from(["replace", "delete", "joint", "coordinate"]))
        if op == "delete":
            obj.pop(field, None)
        elif op == "joint" and isinstance(obj.get("joints"), list) and obj["joints"]:
            obj["joints"][data.draw(st.integers(0, len(obj["joints"]) - 1))] = data.draw(json_values)
        elif op == "coordinate" and isinstance(obj.get("joints"), list) and obj["joints"]:
            joint = obj["joints"][data.draw(st.integers(0, len(obj["joints"]) - 1))]
            if isinstance(joint, list) and joint:
                joint[data.draw(st.integers(0, len(joint) - 1))] = data.draw(st.floats() | json_values)
        else:
            obj[field] = data.draw(json_values)
    text = json.dumps(obj)  # allow_nan: NaN and Infinity go on the wire as Python writes them
    check_decode(text.encode(), None)
    check_decode(text.encode(), KEY)
