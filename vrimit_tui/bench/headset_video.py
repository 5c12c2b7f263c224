"""``vrimit bench headset-video``: the headset view's frame rate, frame age and CPU, and its cost to the engine.

One engine process (pick_place, the synthetic hand picking) runs two windows in one run: first with
no headset view, then with the renderer process attached and a stand-in headset (an aiortc peer on
loopback) receiving the stream. The engine's on-time of each window comes from its own cumulative
counters; fps is what the peer decoded; frame age is engine state (telemetry time) → frame handed to
the sender, from the renderer's statistics; the CPU share is the renderer process's user+system time
over the window's wall time (1.0 = one core).
"""

from __future__ import annotations

import argparse
import asyncio
import os
import sys
import time
from typing import Any

from vrimit_tui.cli.args import float_in

NAME = "headset-video"
HELP = "headset view: fps delivered, frame age p50/p99, renderer CPU, engine on-time with and without the stream"

WARMUP_S = 3.0


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--seconds", type=float_in(2, 600, "seconds"), default=15.0, help="window per run (15)")
    parser.add_argument("--rate", type=float_in(100, 2000, "rate"), default=500.0, help="engine rate [Hz] (500)")
    parser.add_argument("--fps", type=float_in(1, 60, "fps"), default=15.0, help="render rate asked for (15)")
    parser.add_argument("--size", default="480x360", metavar="WxH", help="frame size (480x360)")


def _cpu_s(pid: int) -> float:
    with open(f"/proc/{pid}/stat") as f:
        fields = f.read().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def run(args: argparse.Namespace) -> dict[str, Any]:
    from dataclasses import replace

    from vrimit_tui.engine.engine import EngineConfig
    from vrimit_tui.engine.process import EngineProcess
    from vrimit_tui.engine.source import SyntheticSource
    from vrimit_tui.engine.telemetry import window_on_time
    from vrimit_tui.errors import ConfigError
    from vrimit_tui.hand.receiver import ReceiverConfig
    from vrimit_tui.headset.config import HeadsetVideoConfig
    from vrimit_tui.headset.peer import HeadsetPeer
    from vrimit_tui.headset.process import HeadsetVideo
    from vrimit_tui.headset.scene import RenderConfig
    from vrimit_tui.session.config import SyntheticConfig

    try:
        width, height = (int(v) for v in args.size.lower().split("x"))
    except ValueError:
        raise ConfigError(f"--size must be WIDTHxHEIGHT, got {args.size!r}") from None
    video_config = HeadsetVideoConfig(port=0, fps=args.fps, render=RenderConfig(width, height))
    config = replace(EngineConfig(), rate_hz=args.rate, receiver=ReceiverConfig(port=0))
    load_before = os.getloadavg()
    with EngineProcess(config, task="pick_place") as engine:
        engine.command("reset_episode", seed=0)
        with SyntheticSource(engine.address, SyntheticConfig(path="pick").sender_args("right")):
            print(
                f"vrimit bench headset-video: engine without the stream for {args.seconds:g} s",
                file=sys.stderr,
                flush=True,
            )
            time.sleep(WARMUP_S)
            first = engine.snapshot().counters()
            time.sleep(args.seconds)
            without = window_on_time(first, engine.snapshot().counters())
            with HeadsetVideo(video_config) as video:
                video.attach(engine.telemetry_name, "pick_place")
                print(
                    f"vrimit bench headset-video: engine with the stream for {args.seconds:g} s",
                    file=sys.stderr,
                    flush=True,
                )
                streamed = asyncio.run(_watch(HeadsetPeer, video, engine, args.seconds))
    with_stream = window_on_time(streamed.pop("first"), streamed.pop("last"))
    return {
        "seconds": args.seconds,
        "rate_hz": args.rate,
        "fps_asked": args.fps,
        "size": f"{width}x{height}",
        "loadavg_before": [round(v, 2) for v in load_before],
        "loadavg_after": [round(v, 2) for v in os.getloadavg()],
        "cpu_count": os.cpu_count(),
        **streamed,
        "engine_without_stream": without,
        "engine_with_stream": with_stream,
        "on_time_drop": round(without["on_time_fraction"] - with_stream["on_time_fraction"], 5),
    }


async def _watch(peer_type: Any, video: Any, engine: Any, seconds: float) -> dict[str, Any]:
    async with peer_type(video.port) as peer:
        end = time.monotonic() + WARMUP_S
        while time.monotonic() < end:
            await peer.frame()
        first = engine.snapshot().counters()
        cpu0, t0, n = _cpu_s(video.pid), time.monotonic(), 0
        while time.monotonic() - t0 < seconds:
            await peer.frame()
            n += 1
        elapsed = time.monotonic() - t0
        cpu1 = _cpu_s(video.pid)
        last = engine.snapshot().counters()
        await asyncio.sleep(0.6)  # the renderer's next statistics cover the whole window
        stats = video.stats()
    return {
        "first": first,
        "last": last,
        "fps_delivered": round(n / elapsed, 2),
        "frame_age_ms": {
            "p50": round(stats.get("age_ms_p50", float("nan")), 1),
            "p99": round(stats.get("age_ms_p99", float("nan")), 1),
        },
        "render_ms_p50": round(stats.get("render_ms_p50", float("nan")), 1),
        "renderer_cpu_share": round((cpu1 - cpu0) / elapsed, 3),
        "frames": n,
    }
