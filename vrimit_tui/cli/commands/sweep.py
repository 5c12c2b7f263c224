"""``vrimit sweep``: a grid of training runs (presets × demos × seeds × chosen options), a table of their success."""

from __future__ import annotations

import argparse
import itertools
import json
import re
import sys
from pathlib import Path

from vrimit_tui.cli.args import int_in, int_list_in
from vrimit_tui.cli.backend import add_backend_arguments, backend_from_args
from vrimit_tui.cli.commands.train import add_training_arguments, training_config
from vrimit_tui.tasks.registry import TASK_NAMES

NAME = "sweep"
HELP = "train one run per point of a grid (presets, demos, seeds, training options) and tabulate their success"

VARIABLE = ("batch-size", "lr", "hidden", "members", "parametrisation", "features", "state-noise", "chunk",
            "chunk-exec", "gripper", "hindsight", "yaw-copies", "yaw-range")
"""Training options ``--vary`` takes, spelt as ``vrimit train`` spells them."""


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--store", required=True, type=Path, help="demo store to train on")
    parser.add_argument("--task", required=True, choices=TASK_NAMES, help="task of the demos")
    parser.add_argument("--presets", type=_presets, default=("paper",), metavar="P[,P…]",
                        help="training presets, e.g. paper,strong (paper)")
    parser.add_argument("--demos", type=int_list_in(1, 1_000_000, "numbers of demos"), default=(None,),
                        metavar="N[,N…]", help="numbers of demos, the first N kept ones (default: all)")
    parser.add_argument("--seeds", type=int_list_in(0, None, "seeds"), default=(0,), metavar="S[,S…]",
                        help="training seeds (0)")
    parser.add_argument("--vary", nargs="+", action="append", default=[], metavar=("OPTION", "VALUE"),
                        help=f"a training option and its values, e.g. --vary lr 1e-3 3e-4 or --vary hidden 256,256 "
                             f"512,512; repeatable; one value fixes it for every point ({', '.join(VARIABLE)})")
    parser.add_argument("--epochs", type=int_in(1, 10_000_000, "epochs"), default=2000,
                        help="training epochs of every run (2000)")
    parser.add_argument("--eval-every", type=int_in(0, 10_000_000, "eval every"), default=500, metavar="K",
                        help="evaluate every K epochs (500)")
    parser.add_argument("--episodes", type=int_in(1, 100_000, "episodes"), default=100,
                        help="rollouts per evaluation (100)")
    parser.add_argument("--test-episodes", type=int_in(0, 100_000, "test episodes"), default=100, metavar="N",
                        help="held-out rollouts of each run's best.pt after its last epoch (100; 0 = none)")
    parser.add_argument("--eval-seed", type=int_in(0, None, "eval seed"), default=0,
                        help="evaluation seeds start at 1000000 + this, held-out test seeds at 2000000 + this (0)")
    parser.add_argument("--workers", type=int_in(1, 64, "workers"), default=None,
                        help="evaluation worker processes, or the CPUs of a private Ray instance (default: one per "
                             "core)")
    parser.add_argument("--name", default=None,
                        help="sweep name: run folders RUNS/NAME-POINT, summary RUNS/NAME.sweep.json "
                             "(default sweep-TASK); the same name resumes a sweep")
    parser.add_argument("--runs", type=Path, default=None, metavar="DIR",
                        help="runs root (default $VRIMIT_RUNS or runs/)")
    add_backend_arguments(parser)
    parser.add_argument("--json", action="store_true", help="print one JSON summary on stdout")


def _presets(text: str) -> tuple[str, ...]:
    from vrimit_tui.learning.train import PRESETS

    names = tuple(p.strip() for p in text.split(","))
    bad = [p for p in names if p not in PRESETS]
    if bad:
        raise argparse.ArgumentTypeError(f"unknown preset {bad[0]!r}; choose from {', '.join(PRESETS)}")
    return names


def _training_parser() -> argparse.ArgumentParser:
    """``vrimit train``'s own training options, to read each point's settings exactly as ``train`` would."""
    parser = argparse.ArgumentParser(prog="vrimit sweep --vary", add_help=False, exit_on_error=False)
    add_training_arguments(parser, epochs_default=2000)
    return parser


def _label_part(value: str) -> str:
    return re.sub(r"[^A-Za-z0-9.+-]", "_", value.replace(",", "x"))


def points(args: argparse.Namespace):
    """Every point of the grid, its training settings read by ``train``'s parser; ConfigError for a bad value."""
    from vrimit_tui.errors import ConfigError
    from vrimit_tui.learning.sweep import SweepPoint

    varied: dict[str, list[str]] = {}
    for option, *values in args.vary:
        option = option.removeprefix("--")
        if option not in VARIABLE:
            raise ConfigError(f"--vary takes one of {', '.join(VARIABLE)}, not {option!r}")
        if not values:
            raise ConfigError(f"--vary {option} needs at least one value")
        if option in varied:
            raise ConfigError(f"--vary {option} is given twice")
        varied[option] = values
    parser = _training_parser()
    out = []
    for preset, demos, seed, *chosen in itertools.product(args.presets, args.demos, args.seeds, *varied.values()):
        options = dict(zip(varied, chosen, strict=True))
        argv = ["--preset", preset, "--seed", str(seed), "--epochs", str(args.epochs)]
        for option, value in options.items():
            argv += [f"--{option}", value]
        try:
            namespace, extra = parser.parse_known_args(argv)
        except argparse.ArgumentError as exc:
            raise ConfigError(f"--vary: {exc}") from None
        if extra:
            raise ConfigError(f"--vary: cannot read {' '.join(extra)}")
        label = "-".join([preset, f"n{demos or 'all'}", f"s{seed}",
                          *(f"{_label_part(o)}{_label_part(v)}" for o, v in options.items())])
        grid = {"preset": preset, "demos": demos, "seed": seed, **options}
        out.append(SweepPoint(label=label, train=training_config(namespace), demos=demos, grid=grid))
    return out


def _fmt(record: dict | None, with_interval: bool = False) -> str:
    if not record:
        return "-"
    text = f"{record['success_rate']:.2f} @ {record['epoch']}"
    if with_interval and record.get("wilson_95"):
        lo, hi = record["wilson_95"]
        text += f" [{lo:.2f}–{hi:.2f}]"
    return text


def table(summary: dict) -> str:
    """The summary as a plain text table, one row per finished point."""
    rows = [("point", "best", "final", "held-out [95%]")]
    rows += [(p["label"], _fmt(p["best"]), _fmt(p["final"]), _fmt(p["held_out"], with_interval=True))
             for p in summary["points"]]
    widths = [max(len(r[i]) for r in rows) for i in range(4)]
    lines = ["  ".join(cell.ljust(w) for cell, w in zip(r, widths, strict=True)).rstrip() for r in rows]
    lines.append(f"{summary['points_done']}/{summary['points_planned']} points on {summary['backend']}, "
                 f"{summary['wall_s']:.0f} s; summary {summary['root']}/{summary['name']}.sweep.json")
    return "\n".join(lines)


def run(args: argparse.Namespace) -> int:
    from vrimit_tui.evaluation.parallel import default_workers
    from vrimit_tui.learning.sweep import SweepConfig, run_sweep
    from vrimit_tui.paths import runs_root

    workers = args.workers or default_workers()
    config = SweepConfig(store=args.store, task=args.task, root=args.runs or runs_root(),
                         name=args.name or f"sweep-{args.task}", points=tuple(points(args)),
                         eval_every=args.eval_every, episodes=args.episodes, test_episodes=args.test_episodes,
                         eval_seed=args.eval_seed, workers=workers)
    with backend_from_args(args, workers) as backend:
        summary = run_sweep(config, log=lambda message: print(f"sweep: {message}", file=sys.stderr, flush=True),
                            backend=backend)
    print(json.dumps(summary) if args.json else table(summary))
    return 0
