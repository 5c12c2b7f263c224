"""``vrimit engine``: run the teleop engine, live in the terminal or headless with a JSON summary."""

from __future__ import annotations

import argparse
import json
import sys
import time

from vrimit_tui.cli.args import float_in
from vrimit_tui.cli.engine_options import add_engine_options, engine_config_from

NAME = "engine"
HELP = "run the teleop engine (UDP hand stream → IK → simulated arm); headless with --headless"

PATHS = ("line", "circle", "reach", "pick", "still")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_engine_options(parser)
    parser.add_argument("--headless", action="store_true", help="no live display; print a summary at the end")
    parser.add_argument("--duration", type=float_in(0.1, None, "duration"), help="stop after S seconds")
    parser.add_argument("--json", action="store_true", help="print the summary as one JSON object")
    parser.add_argument("--synthetic", choices=PATHS, help="feed the built-in synthetic hand along this path")
    parser.add_argument("--synthetic-format", choices=("json", "binary", "hts"),
                        help="wire format of the synthetic hand (default binary; hts over tcp://)")
    parser.add_argument("--synthetic-rate", type=float_in(30, 120, "synthetic rate"), default=90.0)
    parser.add_argument("--noise-mm", type=float_in(0, 50, "noise"), default=2.0, help="synthetic tracking noise")


def _sender_args(args: argparse.Namespace, duration_s: float | None) -> list[str]:
    fmt = args.synthetic_format or ("hts" if args.listen.transport == "tcp" else "binary")
    extra = ["--path", args.synthetic, "--format", fmt, "--rate", str(args.synthetic_rate),
             "--hand", args.hand, "--noise-mm", str(args.noise_mm)]
    if duration_s is not None:
        extra += ["--duration", str(duration_s)]
    return extra


def run(args: argparse.Namespace) -> int:
    config = engine_config_from(args)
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
            source = SyntheticSource(engine.receiver.address, _sender_args(args, args.duration), args.listen.transport)
            source.start()
        _say(engine.enter_realtime())  # after the sender started: it must not inherit the pinned CPU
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


def _say(scheduling) -> None:
    """The scheduling the loop got, once, on stderr (a summary carries it too)."""
    print(f"vrimit: scheduling: {scheduling.message}", file=sys.stderr)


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
        _say(engine.scheduling)
        source = (SyntheticSource(engine.address, _sender_args(args, args.duration), args.listen.transport)
                  if args.synthetic else None)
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
