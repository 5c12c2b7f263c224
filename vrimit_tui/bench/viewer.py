"""``vrimit bench viewer``: what the 3D viewer costs the loop, and how old the pose is that its page shows.

One engine process with the synthetic hand, measured in the same run over windows: the engine alone,
with the viewer serving and no page open, with a connected headless browser (chromium, software WebGL,
at nice ``--browser-nice``: a stand-in for the laptop or headset the page would be on), and alone
again. The page's pose age is Date.now() − the stamp of the snapshot the page shows, taken each time
the page sees a new one (same clock: this machine's wall clock).
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from typing import Any

import numpy as np

NAME = "viewer"
HELP = "engine on-time with the 3D viewer and a connected headless browser against without, and the page's pose age"
AGE_P99_GOAL_MS = 50.0
WARMUP_S = 3.0


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--seconds", type=float, default=20.0, help="length of each measured window (20)")
    parser.add_argument("--rate", type=float, default=500.0, help="engine rate [Hz] (500)")
    parser.add_argument("--browser-nice", type=int, default=19, help="nice value of the headless browser (19)")


def _window(engine: Any, seconds: float) -> dict[str, Any]:
    from vrimit_tui.engine.telemetry import window_on_time

    first = engine.snapshot().counters()
    time.sleep(seconds)
    return window_on_time(first, engine.snapshot().counters())


def run(args: argparse.Namespace) -> dict[str, Any]:
    from dataclasses import replace

    from vrimit_tui.engine.engine import EngineConfig
    from vrimit_tui.engine.process import EngineProcess
    from vrimit_tui.engine.source import SyntheticSource
    from vrimit_tui.hand.receiver import ReceiverConfig
    from vrimit_tui.session.config import SyntheticConfig
    from vrimit_tui.teleop.retarget import RetargetConfig
    from vrimit_tui.viewer.browser import HeadlessPage
    from vrimit_tui.viewer.config import ViewerConfig
    from vrimit_tui.viewer.live import LiveViewer

    config = replace(EngineConfig(), rate_hz=args.rate, receiver=ReceiverConfig(port=0))
    r = RetargetConfig()
    out: dict[str, Any] = {"seconds": args.seconds, "rate_hz": args.rate, "load_avg_1m": os.getloadavg()[0]}
    with EngineProcess(config, task="pick_place") as engine:
        engine.command("reset_episode", seed=3)
        with SyntheticSource(engine.address, SyntheticConfig().sender_args("right")):
            time.sleep(WARMUP_S)
            print("bench viewer: engine alone", file=sys.stderr, flush=True)
            alone_before = _window(engine, args.seconds)
            viewer = LiveViewer(ViewerConfig(port=0), engine.snapshot, lambda: "pick_place",
                                (r.workspace_min_m, r.workspace_max_m))
            viewer.start()
            try:
                viewer.ready.wait(300)
                if viewer.notice:
                    raise RuntimeError(viewer.notice)
                print("bench viewer: with the viewer, no page", file=sys.stderr, flush=True)
                frames0 = viewer.frames
                no_page = _window(engine, args.seconds)
                no_page["viewer_frames_per_s"] = round((viewer.frames - frames0) / args.seconds, 2)
                print(f"bench viewer: with the viewer and a headless browser on {viewer.url}", file=sys.stderr,
                      flush=True)
                with HeadlessPage(viewer.url, nice=args.browser_nice) as page:
                    page.wait_connected()
                    page.start_ages()
                    frames0 = viewer.frames
                    with_viewer = _window(engine, args.seconds)
                    frames = viewer.frames - frames0
                    ages = np.array(page.ages_ms())
            finally:
                viewer.stop()
            print("bench viewer: engine alone again", file=sys.stderr, flush=True)
            alone_after = _window(engine, args.seconds)
    alone = (alone_before["on_time_fraction"] + alone_after["on_time_fraction"]) / 2
    out |= {
        "browser_nice": args.browser_nice,
        "engine_alone_before": alone_before, "engine_with_viewer_no_page": no_page,
        "engine_with_viewer_and_browser": with_viewer,
        "engine_alone_after": alone_after,
        "on_time_drop_viewer_no_page": round(alone - no_page["on_time_fraction"], 5),
        "on_time_drop": round(alone - with_viewer["on_time_fraction"], 5),
        "viewer_frames_per_s": round(frames / args.seconds, 2),
        "page_pose_age_ms": {
            "n": int(ages.size),
            "p50": round(float(np.percentile(ages, 50)), 1) if ages.size else None,
            "p99": round(float(np.percentile(ages, 99)), 1) if ages.size else None,
            "max": round(float(ages.max()), 1) if ages.size else None,
        },
    }
    out["targets"] = {f"page_pose_age_p99_le_{AGE_P99_GOAL_MS:g}_ms":
                      bool(ages.size) and out["page_pose_age_ms"]["p99"] <= AGE_P99_GOAL_MS}
    return out
