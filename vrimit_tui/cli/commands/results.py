"""``vrimit results``: the learning results on disk (Figure 4 benches, training runs) and their curves."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

NAME = "results"
HELP = "list Figure 4 benches and training runs with their success-vs-training curves"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--runs", type=Path, action="append", default=None, metavar="DIR",
                        help="folder holding result folders; repeatable (default $VRIMIT_RUNS or runs/)")
    parser.add_argument("--json", action="store_true", help="print one JSON object on stdout")


def _fmt(value: float | None) -> str:
    return "-" if value is None else f"{value:.2f}"


def _fact(key: str, value: object) -> str:
    if key == "held_out_test" and isinstance(value, dict):
        lo, hi = value["wilson_95"]
        seeds = f", seeds {value['seeds'][0]}–{value['seeds'][1]}" if "seeds" in value else ""
        return (f"held-out test {value['success_rate']:.2f} [{lo:.2f}–{hi:.2f}] on {value['episodes']} episodes "
                f"of epoch {value['epoch']}{seeds}")
    return f"{key} {value}"


def run(args: argparse.Namespace) -> int:
    from vrimit_tui.learning.results import BEST_NOTE, HELD_OUT_NOTE, scan
    from vrimit_tui.paths import runs_root

    roots = args.runs or [runs_root()]
    results, problems = scan(roots)  # an absent folder holds no results, as an empty one
    if args.json:
        print(json.dumps({"roots": [str(r) for r in roots], "notes": {"best": BEST_NOTE, "held_out": HELD_OUT_NOTE},
                          "results": [r.to_dict() for r in results],
                          "problems": [{"path": str(p.path), "reason": p.reason} for p in problems]}))
        return 0
    for r in results:
        facts = ", ".join(_fact(k, v) for k, v in r.facts.items())
        print(f"{r.name}  [{r.kind}] {r.title}" + (f"  ({facts})" if facts else ""))
        for c in r.curves:
            best = c.best
            reach = c.first_reaching(r.threshold)
            print(f"  {c.label:<36} by {c.x_name:<14} {len(c.x):>3} points  final {_fmt(c.final)}  "
                  f"held-out {_fmt(c.held_out)}  best* {_fmt(best[1] if best else None)}"
                  + (f" @ {best[0]}" if best else "") + f"  ≥{r.threshold:g} at {'-' if reach is None else reach}")
        if r.plot:
            print(f"  plot: {r.plot}")
    for p in problems:
        print(f"vrimit: warning: {p.path}: {p.reason}", file=sys.stderr)
    if results:
        print(f"* {BEST_NOTE}\n  {HELD_OUT_NOTE}")
    else:
        print(f"no results under {', '.join(str(r) for r in roots)} (train a policy or run `vrimit bench fig4` "
              "first, or pass --runs DIR)")
    return 0
