"""``vrimit bench NAME``: run one benchmark and print its JSON result on stdout."""

from __future__ import annotations

import argparse
import contextlib
import importlib
import json
import pkgutil
import sys
import time
from collections.abc import Iterator

from vrimit_tui import bench

NAME = "bench"
HELP = "run a benchmark (loop, filter, ik, ...) and print its result as JSON"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    sub = parser.add_subparsers(dest="bench", metavar="BENCH", required=True)
    for info in sorted(pkgutil.iter_modules(bench.__path__), key=lambda m: m.name):
        if info.name.startswith("_"):
            continue
        module = importlib.import_module(f"{bench.__name__}.{info.name}")
        cmd = sub.add_parser(module.NAME, help=module.HELP, description=module.HELP)
        module.add_arguments(cmd)
        cmd.add_argument("--json", action="store_true",
                         help="accepted as by every command that reports figures: a bench always prints JSON")
        cmd.set_defaults(_bench_run=module.run)


def run(args: argparse.Namespace) -> int:
    with _running(f"bench {args.bench}"):
        result = args._bench_run(args)
    print(json.dumps(result, indent=2, sort_keys=False))
    return 0


@contextlib.contextmanager
def _running(what: str) -> Iterator[None]:
    """Say on stderr when a benchmark starts and ends: they take seconds to minutes and print only at
    the end. A line each, no live display: a thread redrawing it would disturb what is being timed."""
    print(f"{what}: running (the JSON result follows on stdout when it is done)", file=sys.stderr, flush=True)
    t0 = time.monotonic()
    yield
    print(f"{what}: done in {time.monotonic() - t0:.1f} s", file=sys.stderr, flush=True)
