"""``vrimit engine``: run the teleop engine, live in the terminal or headless with a JSON summary."""

from __future__ import annotations

import argparse
import contextlib
import json
import select
import signal
import sys
import threading
import time
from collections.abc import Iterator

from vrimit_tui.cli.args import float_in
from vrimit_tui.cli.engine_options import add_engine_options, engine_config_from
from vrimit_tui.hand.protocol import FORMAT_NAMES, TCP_DEFAULT_FORMAT
from vrimit_tui.hand.synthetic import PATH_NAMES

NAME = "engine"
HELP = "run the teleop engine (UDP hand stream → IK → simulated arm); headless with --headless"



def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_engine_options(parser)
    parser.add_argument("--headless", action="store_true", help="no live display; print a summary at the end")
    parser.add_argument("--duration", type=float_in(0.1, None, "duration"),
                        help="stop after S seconds (with --synthetic, counted from the sender's first datagram)")
    parser.add_argument("--json", action="store_true", help="print the summary as one JSON object")
    parser.add_argument("--synthetic", choices=PATH_NAMES, help="feed the built-in synthetic hand along this path")
    parser.add_argument("--synthetic-format", choices=FORMAT_NAMES,
                        help="wire format of the synthetic hand (default binary; hts over tcp://)")
    parser.add_argument("--synthetic-rate", type=float_in(30, 120, "synthetic rate"), default=90.0,
                        help="hand samples per second of the synthetic hand [Hz] (90)")
    parser.add_argument("--noise-mm", type=float_in(0, 50, "noise"), default=2.0, help="synthetic tracking noise")


def _sender_args(args: argparse.Namespace, duration_s: float | None) -> list[str]:
    fmt = args.synthetic_format or (TCP_DEFAULT_FORMAT if args.listen.transport == "tcp" else "binary")
    extra = ["--path", args.synthetic, "--format", fmt, "--rate", str(args.synthetic_rate),
             "--hand", args.hand, "--noise-mm", str(args.noise_mm)]
    if duration_s is not None:
        extra += ["--duration", str(duration_s)]
    return extra


def run(args: argparse.Namespace) -> int:
    config = engine_config_from(args)
    with _sigterm_as_ctrl_c():
        if args.headless or args.json:
            return _run_headless(args, config)
        return _run_live(args, config)


@contextlib.contextmanager
def _sigterm_as_ctrl_c() -> Iterator[None]:
    """SIGTERM (``kill``, a service manager) ends the engine as Ctrl-C does: the summary is printed and
    the engine process and its shared memory are released (no leaked-shared_memory warning)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def handler(signum: int, frame: object) -> None:
        raise KeyboardInterrupt

    previous = signal.signal(signal.SIGTERM, handler)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)


def _run_headless(args: argparse.Namespace, config) -> int:
    from vrimit_tui.engine.engine import Engine
    from vrimit_tui.engine.realtime import leave_realtime
    from vrimit_tui.engine.runlog import RunLog
    from vrimit_tui.engine.source import SyntheticSource

    with Engine(config) as engine:
        engine.log = RunLog()
        host, port = engine.receiver.address
        until = "until Ctrl-C" if args.duration is None else f"for {args.duration:g} s"
        print(f"vrimit engine: headless, listening on {args.listen.transport.upper()} {host}:{port} {until}",
              file=sys.stderr, flush=True)
        source = None
        if args.synthetic:
            source = SyntheticSource(engine.receiver.address, _sender_args(args, args.duration), args.listen.transport,
                                     key=config.receiver.key)
            source.start()
        _say(engine.enter_realtime())  # after the sender started: it must not inherit the pinned CPU
        try:
            if source is not None:
                _wait_for_stream(engine.receiver, source)
            engine.run(duration_s=args.duration)
        except KeyboardInterrupt:
            pass
        finally:
            error = source.check() if source else None
            if source:
                source.stop()
        summary = engine.summary()
        # The loop ran in this very process: hand it back its scheduling, CPUs and collector, so a
        # caller that runs the command in-process (a test, a notebook) is not left real-time and pinned.
        leave_realtime()
    if error:
        print(f"vrimit: warning: {error}", file=sys.stderr)
    if args.json:
        print(json.dumps(summary))
    else:
        _print_summary(summary)
    return 0


SENDER_START_TIMEOUT_S = 30.0
"""How long a headless run waits for its synthetic sender's first datagram before it starts anyway."""


def _wait_for_stream(receiver, source) -> None:
    """Block until the synthetic sender's first datagram (or connection) is waiting, so ``--duration S`` is S
    seconds of streamed hand, not S seconds minus the sender's start (about 2 s on a busy machine)."""
    deadline = time.monotonic() + SENDER_START_TIMEOUT_S
    while time.monotonic() < deadline and source.running():
        if select.select([receiver.fileno()], [], [], 0.1)[0]:
            return


def _say(scheduling) -> None:
    """The scheduling the loop got, once, on stderr (a summary carries it too)."""
    print(f"vrimit: scheduling: {scheduling.message}", file=sys.stderr)


def _xyz(values: list[float] | None) -> str:
    return "(" + ", ".join(f"{v:+.3f}" for v in values) + ") m" if values is not None else "-"


def _print_summary(summary: dict) -> None:
    """The headless summary for a person: units, no Python reprs (``--json`` has every figure)."""
    loop = summary.get("loop", {})
    line = f"ticks {summary['ticks']}"
    if loop.get("achieved_rate_hz") is not None:  # a run stopped within its first ticks has no rates
        line += (f" at {loop['achieved_rate_hz']:.0f} Hz (set {summary['rate_hz']:g}), "
                 f"{100 * loop['on_time_fraction']:.1f}% on time, {loop['skipped_slots']} slots skipped")
    print(f"{line}, {summary['overruns']} overruns")
    n = summary["engage_count"]
    if n:
        state = "engaged" if summary["engaged"] else "released"
        print(f"{state} at the end ({n} engagement{'s' if n != 1 else ''}); TCP at the first engage "
              f"{_xyz(summary['tcp_at_engage_m'])}, at the end {_xyz(summary['tcp_final_m'])}")
    else:
        print(f"never engaged; TCP at the end {_xyz(summary['tcp_final_m'])}")
    p = summary["packets"]
    dropped = ", ".join(f"{reason} {k}" for reason, k in p["dropped"].items() if k) or "none"
    print(f"packets received {p['received']}, accepted {p['accepted']}, dropped: {dropped}")
    if "latency_ms" in loop:
        lat = loop["latency_ms"]
        print("receive→command latency " + ", ".join(f"{k} {v:.2f} ms" for k, v in lat.items()))


def _run_live(args: argparse.Namespace, config) -> int:
    from rich.console import Console
    from rich.constrain import Constrain
    from rich.live import Live

    from vrimit_tui.cli.status import status_table
    from vrimit_tui.engine.process import EngineProcess
    from vrimit_tui.engine.source import SyntheticSource

    console = Console()

    def panel(snapshot) -> Constrain:
        # Two columns short of the terminal: the "^C" a terminal echoes after a full-width last line
        # wraps and scrolls, and the final redraw then repeats the title line.
        return Constrain(status_table(snapshot), width=max(20, console.width - 2))

    engine = EngineProcess(config)
    source = None
    try:
        engine.start()  # inside the try: Ctrl-C or SIGTERM while it starts must still free its shared memory
        _say(engine.scheduling)
        if args.synthetic:
            source = SyntheticSource(engine.address, _sender_args(args, args.duration), args.listen.transport,
                                     key=config.receiver.key)
            source.start()
        end = None if args.duration is None else time.monotonic() + args.duration
        with Live(panel(engine.snapshot()), console=console, refresh_per_second=10) as live:
            while engine.alive and (end is None or time.monotonic() < end):
                time.sleep(0.1)
                live.update(panel(engine.snapshot()))
    except KeyboardInterrupt:
        pass
    finally:
        if source:
            source.stop()
        engine.stop()
    return 0
