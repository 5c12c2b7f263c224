"""``vrimit`` (``vrimit app``): the operator's terminal app; teleoperate, watch the arm, record demos."""

from __future__ import annotations

import argparse
import getpass
import sys
from pathlib import Path

from vrimit_tui.cli.args import float_in, int_in
from vrimit_tui.cli.engine_options import add_engine_options, engine_config_from
from vrimit_tui.hand.protocol import FORMAT_NAMES
from vrimit_tui.tasks.registry import TASK_NAMES

NAME = "app"
HELP = "the operator app (the default command): teleoperate the arm, watch it, record demos"

TASK_OPERATOR = "task"
SYNTHETIC_PATHS = (TASK_OPERATOR, "line", "circle", "reach", "pick", "still")
"""``session.config.SYNTHETIC_PATHS``, spelled out so that ``vrimit --help`` loads no engine (a test checks)."""


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_engine_options(parser)
    parser.add_argument("--task", choices=TASK_NAMES, default="reach", help="task whose scene the arm works in (reach)")
    parser.add_argument("--store", type=Path, metavar="DIR",
                        help="demo store (created on the first save; default $VRIMIT_RUNS or runs/, then "
                             "demos-TASK.zarr, one store per task)")
    parser.add_argument("--operator", default=None, help="who records (kept with every demo; default: your login)")
    parser.add_argument("--seed", type=int_in(0, 999_999, "seed"), default=None,
                        help="scene seed of the first episode (default: the lowest seed neither in the store nor "
                             "being recorded by another app or vrimit collect)")
    parser.add_argument("--synthetic", nargs="?", const=TASK_OPERATOR, choices=SYNTHETIC_PATHS, default=None,
                        metavar="PATH",
                        help="feed the built-in synthetic hand: 'task' (the default) is a synthetic person who "
                             "does each scene's task and then holds still; "
                             f"{', '.join(SYNTHETIC_PATHS[1:])} are fixed wrist paths")
    parser.add_argument("--synthetic-format", choices=FORMAT_NAMES, default="binary",
                        help="wire format of the synthetic hand (binary)")
    parser.add_argument("--synthetic-rate", type=float_in(30, 120, "synthetic rate"), default=90.0,
                        help="hand samples per second of the synthetic hand [Hz] (90, as a Quest tracks)")
    parser.add_argument("--noise-mm", type=float_in(0, 50, "noise"), default=1.0,
                        help="tracking noise of the synthetic hand, std per axis [mm] (1)")
    parser.add_argument("--refresh-hz", type=float_in(1, 30, "refresh rate"), default=10.0,
                        help="screen updates per second (10; lower it over a slow link)")
    parser.add_argument("--headset-video", default="127.0.0.1:8765", metavar="HOST:PORT",
                        help="serve the rendered scene to Hand Tracking Streamer's video client here "
                             "(127.0.0.1:8765; beyond loopback it needs --allow, like the hand stream)")
    parser.add_argument("--no-headset-video", action="store_true", help="no headset view (no renderer process)")
    parser.add_argument("--stats-file", type=Path, metavar="FILE",
                        help="keep FILE updated every second with the engine's counters (JSON), for monitoring")
    add_viewer_options(parser)


def add_viewer_options(parser: argparse.ArgumentParser) -> None:
    """``--viewer HOST:PORT``, ``--no-viewer``, ``--viewer-allow``: the 3D view in the browser."""
    parser.add_argument("--viewer", default="127.0.0.1:8080", metavar="HOST:PORT",
                        help="serve the 3D view of the arm here (127.0.0.1:8080; "
                             "from a laptop: ssh -L 8080:localhost:8080)")
    parser.add_argument("--no-viewer", action="store_true", help="no 3D view")
    parser.add_argument("--viewer-allow", default="", metavar="NET[,NET…]",
                        help="client networks that may open a viewer listening beyond loopback (required there)")


def viewer_config_from(args: argparse.Namespace):
    """The ViewerConfig the arguments ask for (None with --no-viewer); ConfigError for a bad one."""
    from vrimit_tui.viewer.config import ViewerConfig, parse_viewer_address

    if args.no_viewer:
        return None
    host, port = parse_viewer_address(args.viewer)
    allow = tuple(a.strip() for a in args.viewer_allow.split(",") if a.strip())
    return ViewerConfig(host=host, port=port, allow=allow)


def build_app_config(args: argparse.Namespace):
    """The AppConfig the arguments describe (ConfigError for bad combinations)."""
    from vrimit_tui.session.config import SessionConfig, SyntheticConfig
    from vrimit_tui.ui.config import AppConfig

    synthetic = None
    if args.synthetic is not None:
        synthetic = SyntheticConfig(path=args.synthetic, fmt=args.synthetic_format, rate_hz=args.synthetic_rate,
                                    noise_mm=args.noise_mm)
    operator = args.operator if args.operator is not None else _login()
    video = None
    if not args.no_headset_video:
        from vrimit_tui.headset.config import HeadsetVideoConfig, parse_host_port

        host, port = parse_host_port(args.headset_video)
        video = HeadsetVideoConfig(host=host, port=port, allow_sources=tuple(args.allow))
    session = SessionConfig(engine=engine_config_from(args), task=args.task, store=args.store, operator=operator,
                            synthetic=synthetic, first_seed=args.seed, headset_video=video)
    return AppConfig(session=session, refresh_hz=args.refresh_hz, stats_file=args.stats_file,
                     viewer=viewer_config_from(args))


def _login() -> str:
    try:
        return getpass.getuser()[:200]
    except (KeyError, OSError):
        return ""


def run(args: argparse.Namespace) -> int:
    config = build_app_config(args)
    if not sys.stdout.isatty() or not sys.stdin.isatty():
        print("vrimit: error: the operator app needs a terminal (for a headless run: vrimit engine --headless)",
              file=sys.stderr)
        return 2
    from vrimit_tui.ui import make_app

    print("vrimit: starting the engine (PyBullet, placo)…", file=sys.stderr, flush=True)
    app = make_app(config)
    app.run()
    if app.start_error is not None:
        raise app.start_error
    return app.return_code or 0
