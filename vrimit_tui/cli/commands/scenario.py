"""``vrimit scenario run|check FILE…``: headless scripted sessions of the whole app (docs/scenarios.md)."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

NAME = "scenario"
HELP = "run scenario files (app + hand source + steps) headless through the real app, or check them"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    sub = parser.add_subparsers(dest="action", metavar="ACTION", required=True)
    run = sub.add_parser("run", help="run each scenario; exit 1 if any fails",
                         description="Run each scenario headless through the real app; one line per step.")
    run.add_argument("files", nargs="+", type=Path, metavar="FILE", help="scenario files (.toml)")
    run.add_argument("--junit", type=Path, metavar="PATH", help="write a JUnit XML report here")
    run.add_argument("--json", action="store_true", help="print the summary as one JSON object on stdout")
    run.add_argument("--screenshots", type=Path, metavar="DIR", help="where screenshot steps write their SVGs")
    check = sub.add_parser("check", help="read and check scenario files without running them")
    check.add_argument("files", nargs="+", type=Path, metavar="FILE")


def run(args: argparse.Namespace) -> int:
    from vrimit_tui.scenario.spec import load_scenario

    scenarios = [load_scenario(f) for f in args.files]  # every file is checked before anything runs
    if args.action == "check":
        for s in scenarios:
            print(f"ok  {s.path}: {s.name} ({len(s.steps)} steps)")
        return 0
    import asyncio

    from vrimit_tui.scenario.report import summary, write_junit
    from vrimit_tui.ui.scenario import run_scenario

    out = sys.stderr if args.json else sys.stdout
    results = []
    for s in scenarios:
        print(f"RUN   {s.name}  ({s.path})", file=out, flush=True)
        result = asyncio.run(run_scenario(s, screenshots=args.screenshots,
                                          echo=lambda line: print(line, file=out, flush=True)))
        if result.error:
            print(f"  FAIL  {result.error}", file=out, flush=True)
        print(f"{'PASS' if result.passed else 'FAIL'}  {s.name}  {result.seconds:.1f} s", file=out, flush=True)
        results.append(result)
    report = summary(results)
    if args.junit is not None:
        write_junit(results, args.junit)
    if args.json:
        print(json.dumps(report))
    else:
        print(f"{report['passed']} of {report['scenarios']} scenarios passed in {report['seconds']:.1f} s")
    return 0 if report["failed"] == 0 else 1
