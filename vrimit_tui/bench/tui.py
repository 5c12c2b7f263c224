"""``vrimit bench tui``: what the operator app writes to an SSH terminal, and what it costs the engine.

The real app (``vrimit --synthetic``) runs under a pseudo-terminal at 80×24 and at 120×40 with
TERM=xterm-256color (no truecolor); every byte it writes is counted over a window of teleop. The
same engine (same rate, same synthetic hand) also runs without any app, in the same run, and the
on-time fraction of each comes from the engine's own cumulative counters over the same window.
"""

from __future__ import annotations

import argparse
import fcntl
import json
import os
import pty
import select
import signal
import struct
import subprocess
import sys
import tempfile
import termios
import time
from pathlib import Path
from typing import Any

from vrimit_tui.cli.args import float_in

NAME = "tui"
HELP = "bytes per second the operator app writes to its terminal, and the engine's on-time with and without it"

SIZES: tuple[tuple[int, int], ...] = ((80, 24), (120, 40))
TARGET_BYTES_PER_S = 30_000
"""What a slow SSH link must carry at most."""
ON_TIME_DROP_LIMIT = 0.01
"""The app may cost the engine at most this much on-time fraction."""
WARMUP_S = 3.0
"""Teleop before a window starts: the first full screen and the engine's start-up are not steady state."""


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--seconds", type=float_in(2, 600, "seconds"), default=30.0,
                        help="teleop window per run (30)")
    parser.add_argument("--rate", type=float_in(100, 2000, "rate"), default=500.0, help="engine rate [Hz] (500)")
    parser.add_argument("--refresh-hz", type=float_in(1, 30, "refresh rate"), default=10.0,
                        help="the app's refresh rate (10, its default)")
    parser.add_argument("--keys", default="", metavar="KEYS",
                        help="keys typed once the app runs, before the warm-up: measure another screen, e.g. d "
                             "(demos), j (jobs), g (results); a trailing newline is Enter")
    parser.add_argument("--store", type=Path, default=None,
                        help="demo store the app uses (default: a new one in a temporary folder)")


def run(args: argparse.Namespace) -> dict[str, Any]:
    alone = _engine_alone(args.seconds, args.rate)
    keys = args.keys.replace("\\n", "\r").replace("\n", "\r").encode()
    apps = {f"{w}x{h}": _app_in_pty(w, h, args.seconds, args.rate, args.refresh_hz, keys, args.store)
            for w, h in SIZES}
    targets = {f"bytes_per_s_le_{TARGET_BYTES_PER_S}_{size}": r["bytes_per_s"] <= TARGET_BYTES_PER_S
               for size, r in apps.items()}
    targets |= {f"on_time_drop_le_{ON_TIME_DROP_LIMIT}_{size}":
                alone["on_time_fraction"] - r["engine"]["on_time_fraction"] <= ON_TIME_DROP_LIMIT
                for size, r in apps.items()}
    return {"seconds": args.seconds, "rate_hz": args.rate, "refresh_hz": args.refresh_hz, "keys": args.keys,
            "term": "xterm-256color", "engine_alone": alone, "app": apps, "targets": targets}


def _engine_alone(seconds: float, rate_hz: float) -> dict[str, Any]:
    """The app's engine and hand without the app: an engine process and the synthetic sender."""
    from dataclasses import replace

    from vrimit_tui.engine.engine import EngineConfig
    from vrimit_tui.engine.process import EngineProcess
    from vrimit_tui.engine.source import SyntheticSource
    from vrimit_tui.engine.telemetry import window_on_time
    from vrimit_tui.hand.receiver import ReceiverConfig
    from vrimit_tui.session.config import SyntheticConfig

    config = replace(EngineConfig(), rate_hz=rate_hz, receiver=ReceiverConfig(port=0))
    print(f"vrimit bench tui: engine alone for {seconds:g} s", file=sys.stderr, flush=True)
    with EngineProcess(config, task="reach") as engine:
        engine.command("reset_episode", seed=0)
        with SyntheticSource(engine.address, SyntheticConfig(path="circle").sender_args("right")):
            time.sleep(WARMUP_S)
            first = engine.snapshot().counters()
            time.sleep(seconds)
            last = engine.snapshot().counters()
    return window_on_time(first, last)


def _app_in_pty(cols: int, rows: int, seconds: float, rate_hz: float, refresh_hz: float, keys: bytes = b"",
                store: Path | None = None) -> dict[str, Any]:
    """Run ``vrimit --synthetic`` on a pty of ``cols``×``rows``; count its output over the window."""
    from vrimit_tui.engine.telemetry import window_on_time

    print(f"vrimit bench tui: the app at {cols}x{rows} for {seconds:g} s", file=sys.stderr, flush=True)
    with tempfile.TemporaryDirectory(prefix="vrimit-bench-tui-") as tmp:
        stats = Path(tmp) / "stats.json"
        master, slave = pty.openpty()
        fcntl.ioctl(slave, termios.TIOCSWINSZ, struct.pack("HHHH", rows, cols, 0, 0))
        env = {k: v for k, v in os.environ.items() if k not in ("COLORTERM", "NO_COLOR")}
        env.update(TERM="xterm-256color", VRIMIT_RUNS=tmp)
        cmd = [sys.executable, "-m", "vrimit_tui", "--synthetic", "--listen", "127.0.0.1:0", "--rate", f"{rate_hz:g}",
               "--refresh-hz", f"{refresh_hz:g}", "--stats-file", str(stats),
               "--store", str(store or Path(tmp) / "s.zarr")]
        proc = subprocess.Popen(cmd, stdin=slave, stdout=slave, stderr=slave, env=env, start_new_session=True,
                                close_fds=True)
        os.close(slave)
        try:
            _drain_until(master, lambda: stats.exists(), timeout_s=120.0)
            for key in keys:
                os.write(master, bytes([key]))
                _drain_for(master, 0.3)
            _drain_for(master, WARMUP_S)
            first = json.loads(stats.read_text())
            t0 = time.monotonic()
            written = _drain_for(master, seconds)
            elapsed = time.monotonic() - t0
            last = json.loads(stats.read_text())
            os.write(master, b"q")
            _drain_until(master, lambda: proc.poll() is not None, timeout_s=30.0)
        finally:
            if proc.poll() is None:
                os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
            os.close(master)
            _stop_jobs(Path(tmp))
    return {"bytes": written, "bytes_per_s": round(written / elapsed, 1), "exit_status": proc.returncode,
            "engine": window_on_time(first, last)}


def _stop_jobs(runs: Path) -> None:
    """Kill the jobs the typed keys started (a job outlives its app by design)."""
    from vrimit_tui.jobs.board import JobBoard
    from vrimit_tui.jobs.process import wait_gone

    board = JobBoard(runs)
    for status in board.refresh():
        if status.active:
            board.cancel(status.record.id, force=True)
            wait_gone(status.record, 10.0)


def _drain_for(fd: int, seconds: float) -> int:
    """Read everything ``fd`` produces for ``seconds``; the byte count."""
    end = time.monotonic() + seconds
    total = 0
    while (left := end - time.monotonic()) > 0:
        total += _read_some(fd, left)
    return total


def _drain_until(fd: int, done, timeout_s: float) -> None:
    """Keep reading (the app blocks on a full pty otherwise) until ``done()`` or the timeout."""
    end = time.monotonic() + timeout_s
    while not done():
        if time.monotonic() > end:
            raise TimeoutError(f"the app did not get there within {timeout_s:g} s")
        _read_some(fd, 0.1)


def _read_some(fd: int, timeout_s: float) -> int:
    ready, _, _ = select.select([fd], [], [], max(0.0, min(timeout_s, 0.1)))
    if not ready:
        return 0
    try:
        return len(os.read(fd, 65536))
    except OSError:  # the app exited and closed its side
        time.sleep(min(timeout_s, 0.1))
        return 0
