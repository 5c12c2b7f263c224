"""``vrimit bench hts``: the cost of decoding one Hand Tracking Streamer datagram, vrimit's decoder
against the official SDK (``hand-tracking-sdk``) as a parser, measured side by side.

The SDK path is what a user of the SDK writes to get the same answer as ``protocol.decode``:
parse both lines, assemble the frame, convert it to the SDK's right-handed frame and place the
wrist-relative landmarks in the world (``sdk_joints_m``). Both are timed on the same datagrams in
alternating rounds, so machine load affects them alike.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from vrimit_tui.cli.args import int_in
from vrimit_tui.errors import ConfigError

NAME = "hts"
HELP = "decode cost per Hand Tracking Streamer datagram: vrimit's decoder vs the hand-tracking-sdk parser (JSON)"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--datagrams", type=int_in(10, 1_000_000, "datagrams"), default=2000,
                        help="datagrams decoded per round (default 2000)")
    parser.add_argument("--rounds", type=int_in(1, 100, "rounds"), default=7,
                        help="alternating rounds of each decoder; the median is reported (default 7)")


def sdk_joints_m(datagram: bytes) -> tuple[str, np.ndarray]:
    """(hand, (21, 3) joint positions) of one HTS datagram decoded with the SDK, in the SDK's frame
    (Unity with Y flipped), landmarks placed at the wrist pose as the SDK's own viewer does."""
    try:
        from hand_tracking_sdk import HandFrameAssembler, convert_hand_frame_unity_left_to_right
        from hand_tracking_sdk.convert import basis_transform_rotation_matrix
    except ImportError:
        raise ConfigError("the SDK comparison needs hand-tracking-sdk: pip install 'vrimit[hts-sdk]'") from None
    assembler = HandFrameAssembler(include_wall_time=False)
    frame = None
    for line in datagram.decode().splitlines():
        if line.strip():
            frame = assembler.push_line(line) or frame
    if frame is None:
        raise ConfigError("the SDK assembled no hand frame from this datagram (it needs both lines)")
    frame = convert_hand_frame_unity_left_to_right(frame)
    w = frame.wrist
    rotation = np.array(basis_transform_rotation_matrix(w.qx, w.qy, w.qz, w.qw, ((1, 0, 0), (0, 1, 0), (0, 0, 1))))
    local = np.array(frame.landmarks.points)
    return frame.side.value.lower(), np.array([w.x, w.y, w.z]) + local @ rotation.T


def _datagrams(n: int) -> list[bytes]:
    from vrimit_tui.hand.protocol import encode_hts
    from vrimit_tui.hand.synthetic import SyntheticHand, make_path

    path, hand = make_path("pick"), SyntheticHand("right", "mediapipe21")
    out = []
    for k in range(n):
        pos, quat, pinch = path.sample(k / 90.0)
        out.append(encode_hts(hand.frame(pos, quat, pinch, seq=k, t_sample_s=k / 90.0)))
    return out


def _time_us(decode, datagrams: list[bytes]) -> float:
    t0 = time.perf_counter_ns()
    for d in datagrams:
        decode(d)
    return (time.perf_counter_ns() - t0) / len(datagrams) / 1e3


def run(args: argparse.Namespace) -> dict:
    from vrimit_tui.hand.protocol import SDK_TO_HEADSET, decode

    datagrams = _datagrams(args.datagrams)
    ours = lambda d: decode(d, 0)  # noqa: E731
    sdk = sdk_joints_m
    worst_m = max(float(np.max(np.abs(ours(d).joints_m - sdk(d)[1] @ SDK_TO_HEADSET.T))) for d in datagrams[:50])
    ours_us, sdk_us = [], []
    for _ in range(args.rounds):
        ours_us.append(_time_us(ours, datagrams))
        sdk_us.append(_time_us(sdk, datagrams))
    ours_med, sdk_med = float(np.median(ours_us)), float(np.median(sdk_us))
    return {
        "datagrams": args.datagrams, "rounds": args.rounds,
        "vrimit_decode_us": {"median": round(ours_med, 2), "rounds": [round(v, 2) for v in ours_us]},
        "sdk_parse_assemble_convert_us": {"median": round(sdk_med, 2), "rounds": [round(v, 2) for v in sdk_us]},
        "sdk_over_vrimit": round(sdk_med / ours_med, 2),
        "max_position_difference_m": worst_m,
    }
