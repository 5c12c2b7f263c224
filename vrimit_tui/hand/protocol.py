"""The UDP wire formats of hand samples: vrimit JSON v1, vrimit binary v1, Hand Tracking Streamer text.

One datagram is one hand sample. ``decode`` recognises the format of each datagram, validates it
and returns a ``HandFrame`` in the headset frame (OpenXR convention: right-handed, +Y up, −Z
forward, metres); any other input raises ``DecodeError`` with a reason from ``DROP_REASONS``.
The contract, byte layout and frame conversions are written down in docs/protocol.md.
"""

from __future__ import annotations

import hmac
import json
import logging
import os
import re
import stat
import struct
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Final

import numpy as np

from vrimit_tui.errors import ConfigError, VrimitError
from vrimit_tui.hand.layout import JOINT_COUNT, LAYOUT_CODES, MEDIAPIPE21_TO_OPENXR26, WRIST, Layout
from vrimit_tui.transforms import quat_to_matrix
from vrimit_tui.types import HandFrame, HeadPose

_log = logging.getLogger(__name__)

DEFAULT_PORT: Final = 9000
"""UDP port of the contract; Hand Tracking Streamer's default too, so it works without configuration."""
MAX_DATAGRAM_BYTES: Final = 4096
"""Larger datagrams are dropped unread ("oversized"); the biggest valid one is ~1.5 kB."""
MAX_ABS_COORD_M: Final = 3.0
"""A decoded joint farther than this from the headset-frame origin on any axis is "out_of_range"."""
MIN_KEY_BYTES: Final = 16
"""Shortest accepted HMAC key: shorter keys are guessable."""
KEY_FILE_ENV: Final = "VRIMIT_KEY_FILE"
"""Environment variable naming the key file, when ``--key-file`` is not given."""
KEY_ENV: Final = "VRIMIT_KEY"
"""Environment variable holding the key itself (a secret injected by a service manager or container)."""

DECODE_REASONS: Final[tuple[str, ...]] = (
    "oversized", "truncated", "malformed", "bad_magic", "bad_version", "unknown_layout", "bad_hand",
    "joint_count", "non_finite", "out_of_range", "bad_hmac", "missing_hmac", "unsupported",
    "decimal_comma", "no_wrist_pose",
)
"""Why ``decode`` rejected a datagram (see docs/protocol.md for each)."""
RECEIVER_REASONS: Final[tuple[str, ...]] = (
    "stale_seq", "source_not_allowed", "connection_limit", "overflow", "clock_skew", "replayed",
    "blank_line", "evicted",
)
"""Why the receiver dropped a datagram that may well decode (or, over TCP, a connection)."""
DROP_REASONS: Final[tuple[str, ...]] = DECODE_REASONS + RECEIVER_REASONS
DROP_HINTS: Final[dict[str, str]] = {
    "decimal_comma": (
        "the headset prints numbers with a decimal comma (its language or region): set the Quest's "
        "language/region to one that writes 1.5 (e.g. English (US)) and restart Hand Tracking Streamer"
    ),
    "clock_skew": (
        "signed datagrams carry the sender's wall-clock time, and the sender's clock is off this machine's "
        "by more than the allowed skew (ReceiverConfig.max_skew_s, --max-skew): synchronise both clocks "
        "(NTP; on a Quest, automatic date and time), or raise the bound"
    ),
    "replayed": (
        "signed datagrams no newer than a sample already accepted for that hand: two senders signing the same "
        "hand, a sender whose clock stepped back (it recovers once its clock passes its last sample), or "
        "someone replaying captured packets; check what sends to this port"
    ),
}
"""What the operator can do about a drop reason that only a change on the sender's side cures."""
PARTIAL_KINDS: Final[tuple[str, ...]] = ("wrist_only", "landmarks_only")
"""Half Hand Tracking Streamer samples that are used, not dropped (``HandFrame.partial``)."""
HTS_WRIST_MAX_AGE_S: Final = 0.5
"""A landmarks-only HTS sample is placed at its hand's wrist pose if that is at most this old [s]."""

BINARY_MAGIC: Final = b"VRH1"
_BINARY_FAMILY = b"VRH"  # the magic without its version byte: b"VRH2" is a version we do not speak
BINARY_HEADER: Final = struct.Struct("<4sBBBBIQ")
"""magic, layout, hand, flags, n_joints, seq (u32), t_ns (u64): 20 bytes, little-endian."""
FLAG_VALID_MASK: Final = 0x01
FLAG_HMAC: Final = 0x02
HMAC_BYTES: Final = 32
HAND_CODES: Final[dict[str, int]] = {"left": 0, "right": 1}
_HAND_BY_CODE = {code: hand for hand, code in HAND_CODES.items()}
_LAYOUT_BY_CODE = {code: layout for layout, code in LAYOUT_CODES.items()}
_MASK = struct.Struct("<I")
_T_NS = struct.Struct("<Q")
_T_NS_OFFSET = 12

UNITY_TO_OPENXR: Final = np.array([1.0, 1.0, -1.0])
"""Per-axis sign that maps a Unity (left-handed, +Y up, +Z forward) vector to OpenXR and back."""
IDENTITY_QUAT_XYZW: Final = np.array([0.0, 0.0, 0.0, 1.0])
SDK_TO_HEADSET: Final = np.diag([1.0, -1.0, -1.0])
"""hand-tracking-sdk's right-handed frame (Unity with Y mirrored, +Y down) → vrimit's headset frame
(Unity with Z mirrored, +Y up): a half turn about X, ``p_vrimit = SDK_TO_HEADSET @ p_sdk``."""

_HTS_LABEL = re.compile(r"(Right|Left) (wrist|landmarks)(?: \| f = (\d{1,10}) \| t = (\d{1,20}))?:")
_HTS_SIDES = {"Right": "right", "Left": "left"}
_HTS_STARTS = (b"Right ", b"Left ", b"Head ")
_HTS_LANDMARKS = 21
_HTS_TO_SIDE = {hand: side for side, hand in _HTS_SIDES.items()}
_HTS_WRIST_VALUES = 7
_HTS_HEAD_LABEL = re.compile(r"Head pose(?: \| f = \d{1,10} \| t = \d{1,20})?:")
_HTS_HEAD_MARK = b"Head pose"
_DECIMAL_COMMA_TOKEN = re.compile(r"-?\d+(?:,\d+)?")  # "0,2502" or HTS's "0" of a missing joint
_QUAT_NORM_TOL = 0.05  # 3 printed decimals put a real quaternion within ±0.001 of unit norm; more is not one
_NUMBER_TYPES = frozenset((int, float))  # type() not isinstance(): bool is an int subclass


class DecodeError(VrimitError):
    """A datagram that is not a valid hand sample; ``reason`` is one of ``DROP_REASONS``."""

    title = "Bad hand datagram"

    def __init__(self, reason: str, detail: str) -> None:
        super().__init__(f"{reason}: {detail}")
        self.reason = reason
        self.detail = detail


# -- frame conversions --------------------------------------------------------------------------


def unity_to_openxr_quat(q_xyzw: np.ndarray) -> np.ndarray:
    """Re-express a Unity rotation in OpenXR axes (mirroring z negates the x and y parts); self-inverse."""
    q = np.asarray(q_xyzw, dtype=np.float64)
    return np.array([-q[0], -q[1], q[2], q[3]])


class HtsWristMemory:
    """The newest wrist pose of each hand from Hand Tracking Streamer, to place landmarks-only samples.

    HTS sends landmarks alone when the runtime has no root pose; they are relative to the wrist, so
    they are placed at the hand's last known wrist pose (``HTS_WRIST_MAX_AGE_S`` at most).
    """

    __slots__ = ("_max_age_ns", "_poses")

    def __init__(self, max_age_s: float = HTS_WRIST_MAX_AGE_S) -> None:
        self._max_age_ns = round(max_age_s * 1e9)
        self._poses: dict[str, tuple[np.ndarray, np.ndarray, int]] = {}

    def remember(self, frame: HandFrame) -> None:
        """Keep ``frame``'s wrist pose if it carries one (an accepted HTS sample with a wrist line)."""
        if frame.wrist_quat_xyzw is not None and frame.valid[WRIST["mediapipe21"]] and frame.layout == "mediapipe21":
            self._poses[frame.hand] = (frame.joints_m[WRIST["mediapipe21"]], frame.wrist_quat_xyzw, frame.t_recv_ns)

    def pose(self, hand: str, t_recv_ns: int) -> tuple[np.ndarray, np.ndarray] | None:
        """(wrist position, wrist quaternion) of ``hand`` in the headset frame, if recent enough at ``t_recv_ns``."""
        known = self._poses.get(hand)
        if known is None or t_recv_ns - known[2] > self._max_age_ns:
            return None
        return known[0], known[1]


# -- decoding -----------------------------------------------------------------------------------


def decode(
    datagram: bytes, t_recv_ns: int, key: bytes | None = None, wrists: HtsWristMemory | None = None,
) -> HandFrame:
    """Decode and validate one datagram of any supported format into a headset-frame ``HandFrame``.

    With a ``key``, only HMAC-signed binary datagrams are accepted. ``wrists`` places HTS
    landmarks-only samples (without it they are dropped as ``no_wrist_pose``). Raises ``DecodeError`` only.
    """
    size = len(datagram)
    if size > MAX_DATAGRAM_BYTES:
        raise DecodeError("oversized", f"{size} bytes, the limit is {MAX_DATAGRAM_BYTES}")
    if size == 0:
        raise DecodeError("truncated", "empty datagram")
    for codec in CODECS:
        if codec.sniff(datagram):
            if key is not None and not codec.signable:
                raise DecodeError("missing_hmac", f"a key is configured: {codec.title} cannot be signed; only "
                                  f"signed {', '.join(c.name for c in CODECS if c.signable)} datagrams are accepted")
            return codec.decode(datagram, t_recv_ns, key, wrists)
    raise DecodeError("bad_magic", f"not a vrimit or Hand Tracking Streamer datagram (starts {bytes(datagram[:8])!r})")


def _check_coordinates(joints_m: np.ndarray) -> None:
    # One reduction on the fast path: max() propagates NaN, and inf is beyond any bound.
    worst = float(np.max(np.abs(joints_m)))
    if worst <= MAX_ABS_COORD_M:
        return
    if not np.isfinite(worst):
        raise DecodeError("non_finite", "a joint coordinate is NaN or infinite")
    raise DecodeError("out_of_range", f"a joint coordinate is {worst:.3f} m off the origin, limit ±{MAX_ABS_COORD_M} m")


def _decode_binary(datagram: bytes, t_recv_ns: int, key: bytes | None) -> HandFrame:
    size = len(datagram)
    if size < BINARY_HEADER.size:
        raise DecodeError("truncated", f"{size} bytes, a binary header is {BINARY_HEADER.size}")
    magic, layout_code, hand_code, flags, n_joints, seq, t_ns = BINARY_HEADER.unpack_from(datagram)
    if magic != BINARY_MAGIC:
        raise DecodeError("bad_version", f"binary magic {magic!r}, this receiver speaks {BINARY_MAGIC!r}")
    layout = _LAYOUT_BY_CODE.get(layout_code)
    if layout is None:
        raise DecodeError("unknown_layout", f"layout code {layout_code}")
    hand = _HAND_BY_CODE.get(hand_code)
    if hand is None:
        raise DecodeError("bad_hand", f"hand code {hand_code}, expected 0 (left) or 1 (right)")
    if flags & ~(FLAG_VALID_MASK | FLAG_HMAC):
        raise DecodeError("malformed", f"reserved flag bits set (flags 0x{flags:02x})")
    if n_joints != JOINT_COUNT[layout]:
        raise DecodeError("joint_count", f"{n_joints} joints, layout {layout} has {JOINT_COUNT[layout]}")
    joints_end = BINARY_HEADER.size + 12 * n_joints
    mask_end = joints_end + (_MASK.size if flags & FLAG_VALID_MASK else 0)
    expected = mask_end + (HMAC_BYTES if flags & FLAG_HMAC else 0)
    if size < expected:
        raise DecodeError("truncated", f"{size} bytes, the header announces {expected}")
    if size > expected:
        raise DecodeError("malformed", f"{size - expected} trailing bytes after a {expected}-byte datagram")
    if key is not None:
        if not flags & FLAG_HMAC:
            raise DecodeError("missing_hmac", "a key is configured and the datagram is unsigned")
        digest = hmac.digest(key, datagram[:mask_end], "sha256")
        if not hmac.compare_digest(digest, datagram[mask_end:expected]):
            raise DecodeError("bad_hmac", "HMAC-SHA256 does not match the configured key")
    joints_f32 = np.frombuffer(datagram, dtype="<f4", count=3 * n_joints, offset=BINARY_HEADER.size)
    _check_coordinates(joints_f32)  # before the cast, which warns on signalling NaNs
    joints_m = joints_f32.astype(np.float64).reshape(n_joints, 3)
    if flags & FLAG_VALID_MASK:
        (mask,) = _MASK.unpack_from(datagram, joints_end)
        if mask >> n_joints:
            raise DecodeError("malformed", f"validity mask 0x{mask:08x} has bits beyond joint {n_joints - 1}")
        valid = np.unpackbits(np.frombuffer(datagram, np.uint8, 4, joints_end), bitorder="little")[:n_joints]
        valid = valid.astype(bool)
    else:
        valid = np.ones(n_joints, dtype=bool)
    return HandFrame(
        hand=hand, layout=layout, joints_m=joints_m, valid=valid, t_recv_ns=t_recv_ns,
        seq=seq, t_sample_s=t_ns * 1e-9, wire="binary",
    )


def binary_sample_ns(datagram: bytes) -> int:
    """The exact t_ns field [ns] of a binary datagram that ``decode`` accepted (``t_sample_s`` rounds it)."""
    return _T_NS.unpack_from(datagram, _T_NS_OFFSET)[0]


def _json_float(value: object, what: str) -> float:
    if type(value) not in _NUMBER_TYPES:
        raise DecodeError("malformed", f"{what} must be a number, got {type(value).__name__}")
    try:
        number = float(value)  # type: ignore[arg-type]
    except OverflowError:
        raise DecodeError("out_of_range", f"{what} is too large") from None
    if not np.isfinite(number):
        raise DecodeError("non_finite", f"{what} is NaN or infinite")
    return number


def _decode_json(datagram: bytes, t_recv_ns: int) -> HandFrame:
    try:
        obj = json.loads(datagram)
    except (ValueError, RecursionError) as exc:  # JSONDecodeError and UnicodeDecodeError are ValueErrors
        raise DecodeError("malformed", f"not valid JSON: {exc}") from None
    if type(obj) is not dict:
        raise DecodeError("malformed", f"JSON datagram must be an object, got {type(obj).__name__}")
    if "v" not in obj:
        raise DecodeError("malformed", "JSON datagram has no version field 'v'")
    version = obj["v"]
    if type(version) is not int or version != 1:
        raise DecodeError("bad_version", f"JSON version {version!r}, this receiver speaks 1")
    seq = obj.get("seq")
    if type(seq) is not int or not 0 <= seq < 2**63:
        raise DecodeError("malformed", f"'seq' must be an integer in [0, 2**63), got {seq!r:.40}")
    if "t" not in obj:
        raise DecodeError("malformed", "JSON datagram has no sample time 't'")
    t_sample_s = _json_float(obj["t"], "'t'")
    hand = obj.get("hand")
    if type(hand) is not str or hand not in HAND_CODES:  # type first: an unhashable value cannot be looked up
        raise DecodeError("bad_hand", f"'hand' must be 'left' or 'right', got {hand!r:.40}")
    layout = obj.get("layout")
    if type(layout) is not str or layout not in JOINT_COUNT:
        raise DecodeError("unknown_layout", f"'layout' must be 'openxr26' or 'mediapipe21', got {layout!r:.40}")
    n_joints = JOINT_COUNT[layout]
    joints = obj.get("joints")
    if type(joints) is not list:
        raise DecodeError("malformed", "'joints' must be a list of [x, y, z]")
    if len(joints) != n_joints:
        raise DecodeError("joint_count", f"{len(joints)} joints, layout {layout} has {n_joints}")
    for point in joints:
        if type(point) is not list or len(point) != 3:
            raise DecodeError("malformed", "each joint must be a list of 3 numbers")
    flat = [c for point in joints for c in point]
    if not {type(c) for c in flat} <= _NUMBER_TYPES:
        raise DecodeError("malformed", "joint coordinates must be numbers (not bool, string or null)")
    try:
        joints_m = np.array(flat, dtype=np.float64).reshape(n_joints, 3)
    except OverflowError:
        raise DecodeError("out_of_range", "a joint coordinate is too large") from None
    _check_coordinates(joints_m)
    valid_list = obj.get("valid")
    if valid_list is None:
        valid = np.ones(n_joints, dtype=bool)
    else:
        if type(valid_list) is not list or len(valid_list) != n_joints or any(type(b) is not bool for b in valid_list):
            raise DecodeError("malformed", f"'valid' must be a list of {n_joints} booleans")
        valid = np.array(valid_list, dtype=bool)
    pinch = obj.get("pinch")
    if pinch is not None:
        pinch = _json_float(pinch, "'pinch'")
        if not 0.0 <= pinch <= 1.0:
            raise DecodeError("out_of_range", f"'pinch' must be in [0, 1], got {pinch}")
    return HandFrame(
        hand=hand, layout=layout, joints_m=joints_m, valid=valid, t_recv_ns=t_recv_ns,
        seq=seq, t_sample_s=t_sample_s, pinch=pinch, wire="json",
    )


def _hts_values(kind: str, text: str, expected: int) -> np.ndarray:
    """The numbers of one HTS line, ``expected`` of them; a decimal-comma locale gets its own reason."""
    try:
        values = np.array([float(v) for v in text.split(",")])
    except ValueError:
        values = None
    if values is not None and values.size == expected:
        return values
    tokens = text.strip().split(", ")
    if any("," in t for t in tokens) and all(_DECIMAL_COMMA_TOKEN.fullmatch(t) for t in tokens):
        raise DecodeError("decimal_comma", f"{kind} line writes numbers with a decimal comma ({tokens[0]!r})")
    if values is None:
        raise DecodeError("malformed", f"{kind} line holds a value that is not a number")
    if kind in ("wrist", "head pose"):
        raise DecodeError("malformed", f"{kind} line has {values.size} values, expected 7 (x, y, z, qx, qy, qz, qw)")
    if values.size % 3:
        raise DecodeError("malformed", f"landmarks line has {values.size} values, not a multiple of 3")
    raise DecodeError("joint_count", f"{values.size // 3} landmarks, expected {_HTS_LANDMARKS}")


def split_hts_head(datagram: bytes, t_recv_ns: int) -> tuple[HeadPose | None, bytes]:
    """The Hand Tracking Streamer head pose a datagram (or TCP line) carries, and the hand lines beside it.

    ``(None, datagram)`` when there is no ``Head pose:`` line (the hot path: one substring test);
    the rest is ``b""`` when the datagram held the head pose alone. A bad head line raises
    ``DecodeError`` (``malformed``, ``decimal_comma``, ``non_finite``, ``out_of_range``).
    """
    if datagram[:3] == _BINARY_FAMILY or _HTS_HEAD_MARK not in datagram:
        return None, datagram
    try:
        text = datagram.decode("utf-8")
    except UnicodeDecodeError:
        raise DecodeError("malformed", "Hand Tracking Streamer text is not UTF-8") from None
    head: HeadPose | None = None
    rest: list[str] = []
    for line in text.splitlines():
        label, _, values = line.strip().partition(",")
        if _HTS_HEAD_LABEL.fullmatch(label.strip()) is None:
            rest.append(line)
            continue
        if head is not None:
            raise DecodeError("malformed", "two head pose lines in one datagram")
        pose = _hts_values("head pose", values, _HTS_WRIST_VALUES)
        if not np.isfinite(pose).all():
            raise DecodeError("non_finite", "a head pose value is NaN or infinite")
        norm = float(np.linalg.norm(pose[3:])) if np.abs(pose[3:]).max() <= 1.0 + _QUAT_NORM_TOL else np.inf
        if abs(norm - 1.0) > _QUAT_NORM_TOL:
            raise DecodeError("malformed", f"head pose quaternion has norm {norm:.3f}, expected 1")
        pos_m = pose[:3] * UNITY_TO_OPENXR
        _check_coordinates(pos_m)
        head = HeadPose(pos_m=pos_m, quat_xyzw=unity_to_openxr_quat(pose[3:] / norm), t_recv_ns=t_recv_ns)
    if head is None:
        return None, datagram
    remainder = "\n".join(rest)
    return head, remainder.encode() if remainder.strip() else b""


def _decode_hts(datagram: bytes, t_recv_ns: int, wrists: HtsWristMemory | None) -> HandFrame:
    try:
        text = datagram.decode("utf-8")
    except UnicodeDecodeError:
        raise DecodeError("malformed", "Hand Tracking Streamer text is not UTF-8") from None
    side: str | None = None
    lines: dict[str, str] = {}
    meta: set[tuple[str, str]] = set()
    for line in text.splitlines():
        line = line.strip()
        if not line:
            continue
        label, _, rest = line.partition(",")
        match = _HTS_LABEL.fullmatch(label.strip())
        if match is None:
            if label.startswith("Head "):
                raise DecodeError("unsupported", "Hand Tracking Streamer head pose (``split_hts_head`` reads it)")
            raise DecodeError("malformed", f"unknown Hand Tracking Streamer line label {label[:40]!r}")
        line_side, kind, frame_id, stamp = match.groups()
        if side is not None and line_side != side:
            raise DecodeError("malformed", "wrist and landmarks lines of different hands in one datagram")
        side = line_side
        if kind in lines:
            raise DecodeError("malformed", f"two {kind} lines in one datagram")
        lines[kind] = rest
        if frame_id is not None:
            meta.add((frame_id, stamp))
    if side is None:
        raise DecodeError("malformed", "no Hand Tracking Streamer line")
    if len(meta) > 1:
        raise DecodeError("malformed", "wrist and landmarks lines carry different frame ids")
    hand = _HTS_SIDES[side]
    wrist = _hts_values("wrist", lines["wrist"], _HTS_WRIST_VALUES) if "wrist" in lines else None
    landmarks = _hts_values("landmarks", lines["landmarks"], 3 * _HTS_LANDMARKS) if "landmarks" in lines else None
    if not ((wrist is None or np.isfinite(wrist).all()) and (landmarks is None or np.isfinite(landmarks).all())):
        raise DecodeError("non_finite", "a wrist or landmark value is NaN or infinite")
    valid = np.ones(_HTS_LANDMARKS, dtype=bool)
    partial = None
    if wrist is not None:
        # Bound the components first: the norm of huge ones overflows (a RuntimeWarning) before it is refused.
        norm = float(np.linalg.norm(wrist[3:])) if np.abs(wrist[3:]).max() <= 1.0 + _QUAT_NORM_TOL else np.inf
        if abs(norm - 1.0) > _QUAT_NORM_TOL:
            raise DecodeError("malformed", f"wrist quaternion has norm {norm:.3f}, expected 1")
        quat: np.ndarray | None = unity_to_openxr_quat(wrist[3:] / norm)
        wrist_m, place_quat = wrist[:3] * UNITY_TO_OPENXR, quat
    else:
        # The root pose failed: place the landmarks at the hand's last wrist pose, the wrist itself unmeasured.
        known = wrists.pose(hand, t_recv_ns) if wrists is not None else None
        if known is None:
            raise DecodeError("no_wrist_pose", f"landmarks-only sample and no {hand} wrist pose in the last "
                                               f"{HTS_WRIST_MAX_AGE_S:g} s to place them at")
        wrist_m, place_quat = known
        quat = None
        valid[0] = False
        partial = "landmarks_only"
    if landmarks is None:
        joints_m = np.repeat(wrist_m[None, :], _HTS_LANDMARKS, axis=0)
        valid[1:] = False
        partial = "wrist_only"
    else:
        # HTS landmarks are IHand.GetJointPosesFromWrist: in the wrist's own axes (docs/protocol.md).
        local = landmarks.reshape(_HTS_LANDMARKS, 3)
        missing = ~local.any(axis=1)  # HTS writes "0, 0, 0" for a joint the runtime did not return
        missing[0] = False  # landmark 0 is the wrist itself, always at the origin of its own axes
        valid &= ~missing
        joints_m = wrist_m + (local * UNITY_TO_OPENXR) @ quat_to_matrix(place_quat).T
    _check_coordinates(joints_m)
    seq = t_sample_s = None
    if meta:
        frame_id, stamp = next(iter(meta))
        seq, t_sample_s = int(frame_id), int(stamp) * 1e-9
    return HandFrame(
        hand=hand, layout="mediapipe21", joints_m=joints_m, valid=valid, t_recv_ns=t_recv_ns, seq=seq,
        t_sample_s=t_sample_s, wrist_quat_xyzw=quat, wire="hts", partial=partial,
    )


# -- encoding -----------------------------------------------------------------------------------


def _checked_joints(frame: HandFrame) -> np.ndarray:
    if frame.hand not in HAND_CODES:
        raise ConfigError(f"hand must be 'left' or 'right', got {frame.hand!r}")
    if frame.layout not in JOINT_COUNT:
        raise ConfigError(f"unknown layout {frame.layout!r}")
    joints_m = np.asarray(frame.joints_m, dtype=np.float64)
    n_joints = JOINT_COUNT[frame.layout]
    if joints_m.shape != (n_joints, 3):
        raise ConfigError(f"layout {frame.layout} needs joints of shape ({n_joints}, 3), got {joints_m.shape}")
    return joints_m


def _sample_time_s(frame: HandFrame) -> float:
    return frame.t_sample_s if frame.t_sample_s is not None else frame.t_recv_ns * 1e-9


def _required_seq(frame: HandFrame, fmt: str) -> int:
    if frame.seq is None:
        raise ConfigError(f"the {fmt} format carries a sequence number: set HandFrame.seq before encoding")
    if frame.seq < 0:
        raise ConfigError(f"sequence numbers are >= 0, got {frame.seq}")
    return int(frame.seq)


def encode_json(frame: HandFrame) -> bytes:
    """vrimit JSON v1; coordinates rounded to 1 µm, ``valid`` sent only when some joint is untracked."""
    joints_m = _checked_joints(frame)
    obj: dict[str, object] = {
        "v": 1, "seq": _required_seq(frame, "json"), "t": float(_sample_time_s(frame)), "hand": frame.hand,
        "layout": frame.layout, "joints": np.round(joints_m, 6).tolist(),
    }
    valid = np.asarray(frame.valid, dtype=bool)
    if not valid.all():
        obj["valid"] = valid.tolist()
    if frame.pinch is not None:
        obj["pinch"] = float(frame.pinch)
    return json.dumps(obj, separators=(",", ":")).encode()


def encode_binary(frame: HandFrame, key: bytes | None = None) -> bytes:
    """vrimit binary v1, signed with HMAC-SHA256 when ``key`` is given; seq is sent modulo 2**32."""
    joints_m = _checked_joints(frame)
    seq = _required_seq(frame, "binary") & 0xFFFFFFFF
    t_ns = round(_sample_time_s(frame) * 1e9)
    if not 0 <= t_ns < 2**64:
        raise ConfigError(f"binary sample time must be in [0, 2**64) ns, got {t_ns}")
    valid = np.asarray(frame.valid, dtype=bool)
    flags = (0 if valid.all() else FLAG_VALID_MASK) | (FLAG_HMAC if key is not None else 0)
    n_joints = len(joints_m)
    body = BINARY_HEADER.pack(
        BINARY_MAGIC, LAYOUT_CODES[frame.layout], HAND_CODES[frame.hand], flags, n_joints, seq, t_ns,
    ) + joints_m.astype("<f4").tobytes()
    if flags & FLAG_VALID_MASK:
        body += _MASK.pack(sum(1 << int(i) for i in np.flatnonzero(valid)))
    if key is not None:
        body += hmac.digest(key, body, "sha256")
    return body


def _fixed(value: float, decimals: int) -> str:
    text = f"{value:.{decimals}f}"
    return text[1:] if text.startswith("-") and not text.strip("-0.") else text  # "-0.0000" → "0.0000"


def encode_hts(frame: HandFrame, debug: bool = False) -> bytes:
    """Hand Tracking Streamer text, as the Quest app prints it (Unity frame, landmarks in wrist axes).

    The wrist orientation is ``frame.wrist_quat_xyzw`` (identity when absent); an openxr26 frame
    sends its mediapipe21 subset. ``debug`` writes the labels of the app's debug option, which
    carry the frame counter (``frame.seq``) and the sample time [ns]: ``Right wrist | f = 7 | t = …:``.
    """
    joints_m = _checked_joints(frame)
    if frame.layout == "openxr26":
        joints_m = joints_m[list(MEDIAPIPE21_TO_OPENXR26)]
    quat = IDENTITY_QUAT_XYZW if frame.wrist_quat_xyzw is None else np.asarray(frame.wrist_quat_xyzw, float)
    quat = quat / np.linalg.norm(quat)
    wrist_m = joints_m[0]
    local_m = (joints_m - wrist_m) @ quat_to_matrix(quat)  # row-vector form of R^T (p - wrist)
    pose = [*(wrist_m * UNITY_TO_OPENXR), *unity_to_openxr_quat(quat)]
    side = _HTS_TO_SIDE[frame.hand]
    header = f" | f = {_required_seq(frame, 'hts debug')} | t = {round(_sample_time_s(frame) * 1e9)}" if debug else ""
    wrist_values = [_fixed(v, 4) for v in pose[:3]] + [_fixed(v, 3) for v in pose[3:]]
    wrist_line = f"{side} wrist{header}:, " + ", ".join(wrist_values)
    landmark_values = [_fixed(v, 4) for v in (local_m * UNITY_TO_OPENXR).ravel()]
    landmark_line = f"{side} landmarks{header}:, " + ", ".join(landmark_values)
    return f"{wrist_line}\n{landmark_line}".encode()


def encode_hts_head(pos_m: np.ndarray, quat_xyzw: np.ndarray, debug: tuple[int, int] | None = None) -> bytes:
    """A Hand Tracking Streamer head pose line from a headset-frame pose (Unity frame on the wire);
    ``debug`` = (frame id, sample time [ns]) writes the labels of the app's debug option."""
    quat = np.asarray(quat_xyzw, dtype=np.float64)
    quat = quat / np.linalg.norm(quat)
    values = [*(np.asarray(pos_m, dtype=np.float64) * UNITY_TO_OPENXR), *unity_to_openxr_quat(quat)]
    header = "" if debug is None else f" | f = {debug[0]} | t = {debug[1]}"
    text = ", ".join([_fixed(v, 4) for v in values[:3]] + [_fixed(v, 3) for v in values[3:]])
    return f"Head pose{header}:, {text}".encode()


# -- the codec table ----------------------------------------------------------------------------


@dataclass(frozen=True)
class Codec:
    """One wire format, everything the receiver, the sender, the benches, telemetry and the choice lists need
    to know of it. A new format is a new row of ``CODECS`` (and its section of docs/protocol.md)."""

    name: str
    """The ``--format`` value and ``HandFrame.wire``."""
    title: str
    """How messages name it."""
    sniff: Callable[[bytes], bool]
    """Whether a datagram is in this format (asked in table order; the first yes decodes it)."""
    decode: Callable[[bytes, int, bytes | None, HtsWristMemory | None], HandFrame]
    """(datagram, t_recv_ns, key, wrists) -> frame, or DecodeError."""
    encode: Callable[[HandFrame, bytes | None, bool], bytes]
    """(frame, key, debug) -> one datagram (no TCP line end)."""
    tcp_framed: bool
    """Whether it travels over TCP as newline-terminated text lines (binary may hold a newline byte)."""
    signable: bool
    """Whether it carries an HMAC (with a key configured only signed formats are accepted)."""
    layout: Layout
    """The joint layout a stream of this format sends."""


def _sniff_hts(datagram: bytes) -> bool:
    return datagram.lstrip()[:6].startswith(_HTS_STARTS)  # HTS sends "\nRight landmarks:…" alone without a wrist


CODECS: Final[tuple[Codec, ...]] = (
    Codec("json", "vrimit JSON", lambda d: d.lstrip()[:1] == b"{", lambda d, t, k, w: _decode_json(d, t),
          lambda f, k, debug: encode_json(f), tcp_framed=True, signable=False, layout="openxr26"),
    Codec("binary", "vrimit binary", lambda d: d[:3] == _BINARY_FAMILY, lambda d, t, k, w: _decode_binary(d, t, k),
          lambda f, k, debug: encode_binary(f, k), tcp_framed=False, signable=True, layout="openxr26"),
    Codec("hts", "Hand Tracking Streamer text", _sniff_hts, lambda d, t, k, w: _decode_hts(d, t, w),
          lambda f, k, debug: encode_hts(f, debug), tcp_framed=True, signable=False, layout="mediapipe21"),
)
"""Every wire format, in the order telemetry numbers them (code i + 1; 0 is "none yet")."""
FORMAT_NAMES: Final[tuple[str, ...]] = tuple(c.name for c in CODECS)
"""Every choice list of a wire format reads this."""
TCP_FORMAT_NAMES: Final[tuple[str, ...]] = tuple(c.name for c in CODECS if c.tcp_framed)
TCP_DEFAULT_FORMAT: Final = "hts"
"""What a synthetic hand speaks over TCP unless told a TCP format: what Hand Tracking Streamer sends there."""


def codec_named(name: str) -> Codec:
    """The codec of ``--format name``; ConfigError naming the formats for any other name (never a fall-through)."""
    found = next((c for c in CODECS if c.name == name), None)
    if found is None:
        raise ConfigError(f"wire format must be one of {', '.join(c.name for c in CODECS)}, got {name!r}")
    return found


MAX_KEY_FILE_BYTES: Final = 4096
"""A key file holds one key: anything longer (``/dev/zero``, a log named by mistake) is refused unread."""


def read_key_file(path: str | Path) -> bytes:
    """The shared HMAC key: the file's bytes without surrounding whitespace, at least ``MIN_KEY_BYTES`` long.

    Only a regular file is read (a FIFO would block, a device never end), at most ``MAX_KEY_FILE_BYTES``;
    a file other users may read or write is used with a warning, as ssh does for its keys."""
    try:
        fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK | getattr(os, "O_NOCTTY", 0))
    except OSError as exc:
        raise ConfigError(f"cannot read key file {path}: {exc.strerror or exc}") from None
    try:
        st = os.fstat(fd)
        if not stat.S_ISREG(st.st_mode):
            raise ConfigError(f"key file {path} is not a regular file; name the file that holds the key")
        if st.st_size > MAX_KEY_FILE_BYTES:
            raise ConfigError(f"key file {path} holds {st.st_size} bytes; a key file holds only the key "
                              f"(at most {MAX_KEY_FILE_BYTES} bytes)")
        data = os.read(fd, MAX_KEY_FILE_BYTES + 1)
    except OSError as exc:
        raise ConfigError(f"cannot read key file {path}: {exc.strerror or exc}") from None
    finally:
        os.close(fd)
    if len(data) > MAX_KEY_FILE_BYTES:
        raise ConfigError(f"key file {path} holds more than {MAX_KEY_FILE_BYTES} bytes; a key file holds only the key")
    if st.st_mode & 0o077:
        _log.warning("vrimit: key file %s is %s by other users (mode %s): anyone who reads it can sign hand samples; "
                     "run `chmod 600 %s`", path, "writable" if st.st_mode & 0o022 else "readable",
                     oct(stat.S_IMODE(st.st_mode)), path)
    key = data.strip()
    if len(key) < MIN_KEY_BYTES:
        raise ConfigError(f"key file {path} holds {len(key)} bytes; a shared key needs at least {MIN_KEY_BYTES}")
    return key


def load_key(key_file: str | Path | None, environ: Mapping[str, str] | None = None) -> tuple[bytes, str] | None:
    """The shared key and where it came from, or None when none is configured.

    In order: ``key_file`` (the ``--key-file`` option), the file ``$VRIMIT_KEY_FILE`` names, the
    value of ``$VRIMIT_KEY`` itself. Never a command-line value: arguments are visible to every user
    of the machine (``ps``) and kept in shell histories. Raises ``ConfigError`` for an unreadable,
    empty or too-short key, or both variables set.
    """
    env = os.environ if environ is None else environ
    if key_file is not None:
        return read_key_file(key_file), f"--key-file {key_file}"
    path, value = env.get(KEY_FILE_ENV), env.get(KEY_ENV)
    if path is not None and value is not None:
        raise ConfigError(f"both {KEY_FILE_ENV} and {KEY_ENV} are set: unset one of them")
    if path is not None:
        if not path.strip():
            raise ConfigError(f"{KEY_FILE_ENV} is set but empty: name the key file, or unset it")
        return read_key_file(path), f"{KEY_FILE_ENV}={path}"
    if value is not None:
        key = value.strip().encode()
        if len(key) < MIN_KEY_BYTES:
            raise ConfigError(f"{KEY_ENV} holds {len(key)} bytes; a shared key needs at least {MIN_KEY_BYTES}")
        return key, KEY_ENV
    return None
