"""``vrimit bench headset-video``: the headset view's frame rate, frame age and CPU, and its cost to the engine.

One engine process (pick_place, the synthetic hand picking) and one renderer process run for the whole
bench; its windows alternate, ``--rounds`` times: *without* (the renderer attached, no headset), *with*
(a stand-in headset, an aiortc peer on loopback, connected and decoding) and, with ``--neighbour``, a
CPU-bound process at the renderer's priority instead of the stream (what any such neighbour costs the
engine). The engine's on-time of each window comes from its own cumulative counters; medians over the
rounds and their ratio make the verdict. fps is what the peer decoded; frame age is engine state
(telemetry time) → frame handed to the sender, from the renderer's statistics; a CPU share is user+system
time over the window's wall time (1.0 = one core). The peer stands in for a headset, whose decoder is
not on this machine: its thread runs at the lowest priority, and its CPU share is reported.
"""

from __future__ import annotations

import argparse
import asyncio
import os
import statistics
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from typing import Any

from vrimit_tui.cli.args import float_in

NAME = "headset-video"
HELP = "headset view: fps delivered, frame age p50/p99, renderer CPU, engine on-time with and without the stream"

WARMUP_S = 3.0
PEER_WARMUP_S = 1.5
"""Frames taken after the peer connects before its window starts (the encoder's first frames)."""
SETTLE_S = 1.0
"""Between windows: a peer's close, a neighbour's end."""


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--seconds", type=float_in(2, 600, "seconds"), default=10.0, help="window length (10)")
    parser.add_argument(
        "--rounds", type=int, choices=range(1, 21), default=3, metavar="N", help="rounds of alternating windows (3)"
    )
    parser.add_argument("--rate", type=float_in(100, 2000, "rate"), default=500.0, help="engine rate [Hz] (500)")
    parser.add_argument("--fps", type=float_in(1, 60, "fps"), default=15.0, help="render rate asked for (15)")
    parser.add_argument("--size", default="480x360", metavar="WxH", help="frame size (480x360)")
    parser.add_argument(
        "--neighbour",
        action="store_true",
        help="a window per round with a CPU-bound process at the renderer's priority",
    )
    parser.add_argument(
        "--no-adapt", action="store_true", help="render at --fps always (no cut while the engine is late)"
    )
    parser.add_argument(
        "--no-realtime",
        action="store_true",
        help="the engine at normal scheduling, as for a user without an rtprio grant",
    )


def _cpu_s(pid: int, tid: int | None = None) -> float:
    path = f"/proc/{pid}/stat" if tid is None else f"/proc/{pid}/task/{tid}/stat"
    with open(path) as f:
        fields = f.read().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def _median(values: list[float]) -> float:
    return round(statistics.median(values), 5) if values else float("nan")


def run(args: argparse.Namespace) -> dict[str, Any]:
    from dataclasses import replace

    from vrimit_tui.engine.engine import EngineConfig
    from vrimit_tui.engine.process import EngineProcess
    from vrimit_tui.engine.realtime import RealtimeConfig
    from vrimit_tui.engine.source import SyntheticSource
    from vrimit_tui.errors import ConfigError
    from vrimit_tui.hand.receiver import ReceiverConfig
    from vrimit_tui.headset.config import HeadsetVideoConfig
    from vrimit_tui.headset.process import HeadsetVideo
    from vrimit_tui.headset.scene import RenderConfig
    from vrimit_tui.session.config import SyntheticConfig

    try:
        width, height = (int(v) for v in args.size.lower().split("x"))
    except ValueError:
        raise ConfigError(f"--size must be WIDTHxHEIGHT, got {args.size!r}") from None
    video_config = HeadsetVideoConfig(port=0, fps=args.fps, render=RenderConfig(width, height), adapt=not args.no_adapt)
    config = replace(
        EngineConfig(),
        rate_hz=args.rate,
        receiver=ReceiverConfig(port=0),
        realtime=RealtimeConfig(enabled=not args.no_realtime),
    )
    load_before = os.getloadavg()
    with EngineProcess(config, task="pick_place") as engine:
        engine.command("reset_episode", seed=0)
        with (
            SyntheticSource(engine.address, SyntheticConfig(path="pick").sender_args("right")),
            HeadsetVideo(video_config) as video,
        ):
            video.attach(
                engine.telemetry_name, "pick_place", engine.scheduling is not None and engine.scheduling.realtime
            )
            bench = _Bench(engine, video, args.seconds)
            kinds = ("without", "with", "neighbour") if args.neighbour else ("without", "with")
            _run_lowered(lambda: _windows(bench, kinds, args.rounds, args.seconds))
            scheduling = engine.scheduling
    return {
        "seconds": args.seconds,
        "rounds": args.rounds,
        "rate_hz": args.rate,
        "fps_asked": args.fps,
        "adapt": not args.no_adapt,
        "size": f"{width}x{height}",
        "engine_scheduling": scheduling.panel_line() if scheduling is not None else "",
        "loadavg_before": [round(v, 2) for v in load_before],
        "loadavg_after": [round(v, 2) for v in os.getloadavg()],
        "cpu_count": os.cpu_count(),
        **bench.summary(),
    }


def _windows(bench: _Bench, kinds: tuple[str, ...], rounds: int, seconds: float) -> None:
    time.sleep(WARMUP_S)
    for r in range(rounds):
        for kind in kinds:
            print(f"vrimit bench headset-video: round {r + 1}/{rounds}, {kind} ({seconds:g} s)", file=sys.stderr,
                  flush=True)
            bench.window(kind)
            time.sleep(SETTLE_S)


def _run_lowered(work: Callable[[], None]) -> None:
    """``work()`` on a thread of its own at the lowest priority (it and the threads it starts, the peer's
    decoder among them, yield to everything: the peer stands in for the headset, which decodes on its own
    CPU), so the process that runs the bench, a test suite say, keeps its own priority."""
    from vrimit_tui.engine.realtime import lower_this_thread

    failed: list[BaseException] = []

    def run() -> None:
        lower_this_thread()
        try:
            work()
        except BaseException as exc:  # handed to the caller's thread
            failed.append(exc)

    thread = threading.Thread(target=run, name="vrimit-bench-peer")
    thread.start()
    thread.join()
    if failed:
        raise failed[0]


class _Bench:
    """The windows of one run and what each measured."""

    def __init__(self, engine: Any, video: Any, seconds: float) -> None:
        self.engine, self.video, self.seconds = engine, video, seconds
        self.on_time: dict[str, list[float]] = {"without": [], "with": [], "neighbour": []}
        self.streams: list[dict[str, Any]] = []
        self.neighbour_cpu: list[float] = []

    def window(self, kind: str) -> None:
        from vrimit_tui.engine.telemetry import window_on_time

        if kind == "with":
            first, last, stream = asyncio.run(self._watch())
            self.streams.append(stream)
        elif kind == "neighbour":
            proc = _start_neighbour()
            try:
                time.sleep(PEER_WARMUP_S)
                first, cpu0, t0 = self.engine.snapshot().counters(), _cpu_s(proc.pid), time.monotonic()
                time.sleep(self.seconds)
                last = self.engine.snapshot().counters()
                self.neighbour_cpu.append(round((_cpu_s(proc.pid) - cpu0) / (time.monotonic() - t0), 3))
            finally:
                proc.kill()
                proc.wait()
        else:
            first = self.engine.snapshot().counters()
            time.sleep(self.seconds)
            last = self.engine.snapshot().counters()
        self.on_time[kind].append(window_on_time(first, last)["on_time_fraction"])

    async def _watch(self) -> tuple[dict[str, Any], dict[str, Any], dict[str, Any]]:
        from vrimit_tui.headset.peer import HeadsetPeer

        video, engine = self.video, self.engine
        async with HeadsetPeer(video.port) as peer:
            end = time.monotonic() + PEER_WARMUP_S
            while time.monotonic() < end:
                await peer.frame()
            first = engine.snapshot().counters()
            cpu0, own0, t0, n = _cpu_s(video.pid), _cpu_s(os.getpid()), time.monotonic(), 0
            while time.monotonic() - t0 < self.seconds:
                await peer.frame()
                n += 1
            elapsed = time.monotonic() - t0
            cpu1, own1 = _cpu_s(video.pid), _cpu_s(os.getpid())
            last = engine.snapshot().counters()
            await asyncio.sleep(0.6)  # the renderer's next statistics cover the whole window
            stats = video.stats()
        return (
            first,
            last,
            {
                "fps_delivered": n / elapsed,
                "age_p50": stats.get("age_ms_p50", float("nan")),
                "age_p99": stats.get("age_ms_p99", float("nan")),
                "render_p50": stats.get("render_ms_p50", float("nan")),
                "renderer_cpu": (cpu1 - cpu0) / elapsed,
                "peer_cpu": (own1 - own0) / elapsed,
                "fps_cap": stats.get("fps_cap", float("nan")),
            },
        )

    def summary(self) -> dict[str, Any]:
        def med(key: str, digits: int) -> float:
            return round(statistics.median(s[key] for s in self.streams), digits)

        without, with_ = _median(self.on_time["without"]), _median(self.on_time["with"])
        out: dict[str, Any] = {
            "fps_delivered": med("fps_delivered", 2),
            "frame_age_ms": {"p50": med("age_p50", 1), "p99": med("age_p99", 1)},
            "render_ms_p50": med("render_p50", 1),
            "renderer_cpu_share": med("renderer_cpu", 3),
            "fps_cap_at_window_end": [round(s["fps_cap"], 1) for s in self.streams],
            "peer_cpu_share": med("peer_cpu", 3),
            "on_time_without": self.on_time["without"],
            "on_time_with": self.on_time["with"],
            "on_time_without_median": without,
            "on_time_with_median": with_,
            "on_time_ratio_with_to_without": round(with_ / without, 5) if without else float("nan"),
            "on_time_drop": round(without - with_, 5),
            "targets": {
                # "Equals" on a shared machine: the median with the stream is inside the spread of the
                # windows without it (their own noise), not below the worst of them.
                "on_time_with_within_spread_without": with_ >= min(self.on_time["without"]),
            },
        }
        if self.on_time["neighbour"]:
            neighbour = _median(self.on_time["neighbour"])
            out |= {
                "on_time_neighbour": self.on_time["neighbour"],
                "on_time_neighbour_median": neighbour,
                "neighbour_cpu_share": _median(self.neighbour_cpu),
                "on_time_ratio_neighbour_to_without": round(neighbour / without, 5) if without else float("nan"),
            }
        return out


def _start_neighbour() -> subprocess.Popen[bytes]:
    """A process that burns one core at the renderer's priority: any such neighbour."""
    from vrimit_tui.headset.process import lower_to_renderer_priority

    return subprocess.Popen([sys.executable, "-c", "while True: pass"], preexec_fn=lower_to_renderer_priority)
