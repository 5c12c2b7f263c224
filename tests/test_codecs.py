"""The codec table (hand/protocol.py ``CODECS``) is the one source of the wire formats: decoding dispatches
through it, the sender encodes through it, telemetry numbers formats by it and every choice list reads it; a
format it does not hold is an error, never a fall-through to another format."""

from __future__ import annotations

import argparse
import socket
from dataclasses import replace
from typing import get_args

import numpy as np
import pytest

from vrimit_tui.cli.main import build_parser
from vrimit_tui.engine.telemetry import WIRE_FORMATS
from vrimit_tui.errors import ConfigError
from vrimit_tui.hand import protocol
from vrimit_tui.hand.protocol import (
    CODECS,
    FORMAT_NAMES,
    TCP_DEFAULT_FORMAT,
    TCP_FORMAT_NAMES,
    Codec,
    DecodeError,
    codec_named,
    decode,
)
from vrimit_tui.hand.sender import HandSender, SenderConfig
from vrimit_tui.hand.synthetic import DEFAULT_CENTER_M, SyntheticHand
from vrimit_tui.scenario.spec import FORMATS as SCENARIO_FORMATS
from vrimit_tui.session.config import SyntheticConfig
from vrimit_tui.types import WireFormat

KEY = b"0123456789abcdef-codec-key"


def _frame(layout: str = "openxr26"):
    return SyntheticHand("right", layout).frame(np.asarray(DEFAULT_CENTER_M["right"]), [0.0, 0.0, 0.0, 1.0], 0.3,
                                                seq=5, t_sample_s=12.5)


@pytest.mark.parametrize("codec", CODECS, ids=lambda c: c.name)
def test_every_codec_round_trips_and_is_sniffed_as_itself(codec: Codec) -> None:
    key = KEY if codec.signable else None
    datagram = codec.encode(_frame(codec.layout), key, False)
    assert [c.name for c in CODECS if c.sniff(datagram)] == [codec.name]
    frame = decode(datagram, 1_000, key=key)
    assert frame.wire == codec.name and frame.hand == "right"


def test_the_names_of_the_formats_are_the_tables_everywhere() -> None:
    assert get_args(WireFormat) == FORMAT_NAMES
    assert WIRE_FORMATS[1:] == FORMAT_NAMES and WIRE_FORMATS[0] == "", "telemetry codes: 0 none, then the table"
    assert SCENARIO_FORMATS == FORMAT_NAMES
    assert TCP_DEFAULT_FORMAT in TCP_FORMAT_NAMES and "binary" not in TCP_FORMAT_NAMES
    choices = {}
    for action in build_parser()._subparsers._group_actions[0].choices.values():  # argparse's own tree
        for option in action._actions:
            if {"--format", "--synthetic-format"} & set(option.option_strings):
                choices[(action.prog, option.dest)] = tuple(option.choices)
    assert len(choices) >= 4 and set(choices.values()) == {FORMAT_NAMES}, choices


def test_an_unknown_format_is_an_error_at_every_door() -> None:
    with pytest.raises(ConfigError, match="wire format must be one of json, binary, hts, got 'msgpack'"):
        codec_named("msgpack")
    with pytest.raises(ConfigError, match="msgpack"):
        SenderConfig(fmt="msgpack")
    with pytest.raises(ConfigError, match="msgpack"):
        SyntheticConfig(fmt="msgpack")
    parser = build_parser()
    parser.exit = lambda status=0, message=None: (_ for _ in ()).throw(argparse.ArgumentError(None, message))
    with pytest.raises((argparse.ArgumentError, SystemExit)):
        parser.parse_args(["send", "--format", "msgpack"])


def test_a_key_accepts_only_the_formats_the_table_says_can_be_signed() -> None:
    for codec in CODECS:
        datagram = codec.encode(_frame(codec.layout), None, False)
        if codec.signable:
            with pytest.raises(DecodeError) as unsigned:
                decode(datagram, 1_000, key=KEY)
            assert unsigned.value.reason != "bad_magic"
        else:
            with pytest.raises(DecodeError, match="cannot be signed") as refused:
                decode(datagram, 1_000, key=KEY)
            assert refused.value.reason == "missing_hmac"
    with pytest.raises(ConfigError, match="only the binary format can be signed"):
        SenderConfig(fmt="json", key=KEY)
    with pytest.raises(ConfigError, match="use the json or hts format"):
        SenderConfig(fmt="binary", transport="tcp")


def test_a_new_row_of_the_table_is_decoded_and_sent_without_another_change(monkeypatch: pytest.MonkeyPatch) -> None:
    """What adding a wire format takes: a row. Here a toy format ("T:" + JSON) rides on the JSON codec."""
    json_codec = codec_named("json")
    toy = Codec("toy", "toy text", lambda d: d[:2] == b"T:",
                lambda d, t, k, w: replace(json_codec.decode(d[2:], t, k, w), wire="toy"),
                lambda f, k, debug: b"T:" + json_codec.encode(f, k, debug), tcp_framed=True, signable=False,
                layout="openxr26")
    monkeypatch.setattr(protocol, "CODECS", (*CODECS, toy))
    assert decode(toy.encode(_frame(), None, False), 1_000).wire == "toy"
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as rx:
        rx.bind(("127.0.0.1", 0))
        rx.settimeout(10)
        config = SenderConfig(target=rx.getsockname(), fmt="toy", rate_hz=60, duration_s=0.1, path="still")
        HandSender(config).run()
        datagram, _ = rx.recvfrom(4096)
    assert datagram.startswith(b"T:{") and decode(datagram, 1_000).wire == "toy"
