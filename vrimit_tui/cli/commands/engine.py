"""``vrimit engine``: run the teleop engine, live in the terminal or headless with a JSON summary."""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

from vrimit_tui.cli.args import add_listen_argument, float_in, int_in

NAME = "engine"
HELP = "run the teleop engine (UDP hand stream → IK → simulated arm); headless with --headless"

PATHS = ("line", "circle", "reach", "pick", "still")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_listen_argument(parser)
    parser.add_argument("--rate", type=float_in(10, 2000, "rate"), default=500.0, help="control rate [Hz] (500)")
    parser.add_argument("--hand", choices=("right", "left"), default="right", help="hand that drives the arm")
    parser.add_argument("--headless", action="store_true", help="no live display; print a summary at the end")
    parser.add_argument("--duration", type=float_in(0.1, None, "duration"), help="stop after S seconds")
    parser.add_argument("--json", action="store_true", help="print the summary as one JSON object")
    parser.add_argument("--synthetic", choices=PATHS, help="feed the built-in synthetic hand along this path")
    parser.add_argument("--synthetic-format", choices=("json", "binary", "hts"), default="binary")
    parser.add_argument("--synthetic-rate", type=float_in(30, 120, "synthetic rate"), default=90.0)
    parser.add_argument("--noise-mm", type=float_in(0, 50, "noise"), default=2.0, help="synthetic tracking noise")
    parser.add_argument("--scale", type=float_in(0.05, 10, "scale"), default=1.0, help="robot m per hand m")
    parser.add_argument("--orientation", choices=("top_down", "follow_wrist"), default="top_down")
    parser.add_argument("--manual-clutch", action="store_true", help="engage only on command, not when tracked")
    parser.add_argument("--lost-timeout-ms", type=int_in(10, 10_000, "lost timeout"), default=200)
    parser.add_argument("--allow", action="append", default=[], metavar="ADDR",
                        help="accept datagrams only from this source address (repeatable)")
    parser.add_argument("--key-file", type=Path, help="shared key: require HMAC-SHA256 signed binary packets")


def build_config(args: argparse.Namespace):
    """The EngineConfig the arguments describe (raises ConfigError for bad combinations)."""
    from dataclasses import replace

    from vrimit_tui.engine.engine import EngineConfig
    from vrimit_tui.hand.protocol import read_key_file
    from vrimit_tui.hand.receiver import ReceiverConfig
    from vrimit_tui.smooth.kalman import SmootherConfig

    key = read_key_file(args.key_file) if args.key_file is not None else None
    base = EngineConfig()
    host, port = args.listen
    return EngineConfig(
        rate_hz=args.rate,
        hand=args.hand,
        auto_engage=not args.manual_clutch,
        receiver=ReceiverConfig(host=host, port=port, allow_sources=tuple(args.allow), key=key),
        smoother=replace(SmootherConfig(), lost_timeout_s=args.lost_timeout_ms / 1000.0),
        retarget=replace(base.retarget, scale=args.scale, orientation=args.orientation),
    )


def _sender_args(args: argparse.Namespace, duration_s: float | None) -> list[str]:
    extra = ["--path", args.synthetic, "--format", args.synthetic_format, "--rate", str(args.synthetic_rate),
             "--hand", args.hand, "--noise-mm", str(args.noise_mm)]
    if duration_s is not None:
        extra += ["--duration", str(duration_s)]
    return extra


def run(args: argparse.Namespace) -> int:
    config = build_config(args)
    if args.headless or args.json:
        return _run_headless(args, config)
    return _run_live(args, config)


def _run_headless(args: argparse.Namespace, config) -> int:
    from vrimit_tui.engine.engine import Engine
    from vrimit_tui.engine.runlog import RunLog
    from vrimit_tui.engine.source import SyntheticSource

    with Engine(config) as engine:
        engine.log = RunLog()
        source = None
        if args.synthetic:
            source = SyntheticSource(engine.receiver.address, _sender_args(args, args.duration))
            source.start()
        try:
            engine.run(duration_s=args.duration)
        except KeyboardInterrupt:
            pass
        finally:
            error = source.check() if source else None
            if source:
                source.stop()
        summary = engine.summary()
    if error:
        print(f"vrimit: warning: {error}", file=sys.stderr)
    if args.json:
        print(json.dumps(summary))
    else:
        _print_summary(summary)
    return 0


def _print_summary(summary: dict) -> None:
    loop = summary.get("loop", {})
    print(f"ticks {summary['ticks']} at {loop.get('achieved_rate_hz')} Hz, on time {loop.get('on_time_fraction')}")
    print(f"engaged {summary['engaged']} (engagements {summary['engage_count']}), TCP at engage "
          f"{summary['tcp_at_engage_m']}, final {summary['tcp_final_m']}")
    p = summary["packets"]
    print(f"packets received {p['received']} accepted {p['accepted']} dropped "
          f"{ {k: v for k, v in p['dropped'].items() if v} }")
    if "latency_ms" in loop:
        print(f"receive→command latency [ms] {loop['latency_ms']}")


def _run_live(args: argparse.Namespace, config) -> int:
    from rich.console import Console
    from rich.live import Live

    from vrimit_tui.cli.status import status_table
    from vrimit_tui.engine.process import EngineProcess
    from vrimit_tui.engine.source import SyntheticSource

    console = Console()
    with EngineProcess(config) as engine:
        source = SyntheticSource(engine.address, _sender_args(args, args.duration)) if args.synthetic else None
        if source:
            source.start()
        end = None if args.duration is None else time.monotonic() + args.duration
        try:
            with Live(status_table(engine.snapshot()), console=console, refresh_per_second=10) as live:
                while engine.alive and (end is None or time.monotonic() < end):
                    time.sleep(0.1)
                    live.update(status_table(engine.snapshot()))
        except KeyboardInterrupt:
            pass
        finally:
            if source:
                source.stop()
    return 0
