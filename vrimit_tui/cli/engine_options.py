"""The engine options every command that runs the live engine shares (``vrimit`` the app, ``vrimit engine``)."""

from __future__ import annotations

import argparse
import sys
from dataclasses import replace
from pathlib import Path
from typing import TYPE_CHECKING

from vrimit_tui.cli.args import add_listen_argument, float_in, int_in

if TYPE_CHECKING:
    from vrimit_tui.engine.engine import EngineConfig


def _no_key_on_the_command_line(_value: str) -> None:
    raise argparse.ArgumentTypeError(
        "a key is never given on the command line (every user sees it in ps, and shell histories keep it): "
        "put it in a file for --key-file or VRIMIT_KEY_FILE, or in the VRIMIT_KEY environment variable"
    )


def add_key_options(parser: argparse.ArgumentParser, help_text: str) -> None:
    """``--key-file PATH``, and a ``--key`` that refuses (without echoing the value) instead of
    being taken by argparse as an abbreviation of ``--key-file``, which would print it in its error."""
    parser.add_argument("--key-file", type=Path, metavar="PATH", help=help_text)
    parser.add_argument("--key", type=_no_key_on_the_command_line, help=argparse.SUPPRESS)


def add_engine_options(parser: argparse.ArgumentParser) -> None:
    """Listen address and access, control rate, hand, clutch, scale, orientation, lost timeout, scheduling."""
    add_listen_argument(parser)
    parser.add_argument("--allow", action="append", default=[], metavar="ADDR",
                        help="accept datagrams only from this source address (repeatable)")
    add_key_options(parser, "file holding the shared key: require HMAC-SHA256 signed binary packets "
                            "(or set VRIMIT_KEY_FILE, or VRIMIT_KEY to the key itself)")
    parser.add_argument("--max-skew", type=float_in(0.05, 60, "max skew"), default=2.0, metavar="S",
                        help="with a key: largest difference between a signed packet's time stamp and this "
                             "machine's clock [s] (2)")
    parser.add_argument("--rate", type=float_in(10, 2000, "rate"), default=500.0, help="control rate [Hz] (500)")
    parser.add_argument("--hand", choices=("right", "left"), default="right", help="hand that drives the arm")
    parser.add_argument("--scale", type=float_in(0.05, 10, "scale"), default=1.0, help="robot m per hand m")
    parser.add_argument("--orientation", choices=("top_down", "follow_wrist"), default="top_down",
                        help="gripper orientation: held pointing down (top_down), or following the wrist")
    parser.add_argument("--manual-clutch", action="store_true", help="engage only on command, not when tracked")
    parser.add_argument("--lost-timeout-ms", type=int_in(10, 10_000, "lost timeout"), default=200,
                        help="the hand counts as lost (and the clutch releases) after this long without a "
                             "sample [ms] (200)")
    parser.add_argument("--realtime", action=argparse.BooleanOptionalAction, default=True,
                        help="run the loop under SCHED_FIFO where permitted, else at a negative nice (on)")
    parser.add_argument("--rt-priority", type=int_in(1, 99, "real-time priority"), default=50,
                        help="SCHED_FIFO priority of the loop, 1..99 (50)")


def engine_config_from(args: argparse.Namespace) -> EngineConfig:
    """The EngineConfig the options describe (raises ConfigError for bad combinations)."""
    from vrimit_tui.engine.engine import EngineConfig
    from vrimit_tui.engine.realtime import RealtimeConfig
    from vrimit_tui.hand.protocol import load_key
    from vrimit_tui.hand.receiver import ReceiverConfig, allows_everyone
    from vrimit_tui.smooth.kalman import SmootherConfig

    loaded = load_key(args.key_file)
    key = loaded[0] if loaded is not None else None
    base = EngineConfig()
    listen = args.listen
    receiver = ReceiverConfig(host=listen.host, port=listen.port, transport=listen.transport,
                              allow_sources=tuple(args.allow), key=key, max_skew_s=args.max_skew)
    everyone = allows_everyone(receiver.allow_sources)
    if everyone is not None:
        print(f"vrimit: warning: --allow {everyone} allows every address: anyone who can reach this machine can "
              "drive the arm; name the headset's address or network instead", file=sys.stderr)
    return EngineConfig(
        rate_hz=args.rate,
        hand=args.hand,
        auto_engage=not args.manual_clutch,
        receiver=receiver,
        smoother=replace(SmootherConfig(), lost_timeout_s=args.lost_timeout_ms / 1000.0),
        retarget=replace(base.retarget, scale=args.scale, orientation=args.orientation),
        realtime=RealtimeConfig(enabled=args.realtime, priority=args.rt_priority),
    )
