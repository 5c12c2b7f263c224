"""``vrimit collect``: scripted operator demos through the full pipeline (UDP → engine → store), headless."""

from __future__ import annotations

import argparse
import json
import sys

from vrimit_tui.cli.args import float_in, int_in
from vrimit_tui.hand.protocol import FORMAT_NAMES
from vrimit_tui.tasks.registry import TASK_NAMES

NAME = "collect"
HELP = "record scripted-operator demos of a task through the real pipeline into a demo store"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--task", required=True, choices=TASK_NAMES, help="task to demonstrate")
    parser.add_argument("--episodes", type=int_in(1, 100_000, "episodes"), default=10, help="demos to record (10)")
    parser.add_argument("--store", default=None,
                        help="demo store directory, created when absent; it holds one task's demos "
                             "(default $VRIMIT_RUNS or runs/, then demos-TASK.zarr)")
    parser.add_argument("--seed", type=int_in(0, None, "seed"), default=None,
                        help="seed of the first demo; demo i uses seed + i, always below the evaluation seeds "
                             "(default: the lowest seeds neither in the store nor being recorded by an app)")
    parser.add_argument("--rate", type=float_in(100, 2000, "rate"), default=500.0, help="control rate [Hz] (500)")
    parser.add_argument("--hand-rate", type=float_in(30, 120, "hand rate"), default=90.0,
                        help="hand samples per second streamed to the engine (90)")
    parser.add_argument("--format", choices=FORMAT_NAMES, default="binary", help="wire format (binary)")
    parser.add_argument("--noise-mm", type=float_in(0, 20, "noise"), default=1.0,
                        help="tracking noise per joint, std [mm] (1.0; plus 1 mm of 9 Hz tremor unless 0)")
    parser.add_argument("--nominal", action="store_true", help="no per-episode variation of tempo and aim")
    parser.add_argument("--json", action="store_true", help="print one JSON summary on stdout")


def run(args: argparse.Namespace) -> int:
    from dataclasses import replace

    from vrimit_tui.engine.engine import Engine
    from vrimit_tui.evaluation.stats import wilson_interval
    from vrimit_tui.operators.collect import collect, engine_config_for
    from vrimit_tui.operators.scripted import OperatorConfig
    from vrimit_tui.paths import default_store_path
    from vrimit_tui.store.fit import check_store_fits
    from vrimit_tui.store.seeds import SeedClaims
    from vrimit_tui.store.store import DemoStore
    from vrimit_tui.tasks import make_task
    from vrimit_tui.tasks.seeds import demo_seeds

    task = make_task(args.task)
    store_path = args.store or default_store_path(args.task)
    claims = SeedClaims(store_path, args.task)
    if args.seed is not None:
        seeds = demo_seeds(args.seed, args.episodes)
    else:  # claimed one by one, as they are recorded: an app on the same store gets the others
        seeds = (claims.next() for _ in range(args.episodes))
    check_store_fits(store_path, args.task, task.state_names)  # before an episode is recorded, not at its save
    base = OperatorConfig()
    noise = replace(base.noise, white_std_m=args.noise_mm / 1000.0,
                    tremor_amp_m=base.noise.tremor_amp_m if args.noise_mm > 0 else 0.0)
    operator = replace(base, rate_hz=args.hand_rate, fmt=args.format, noise=noise, humanlike=not args.nominal)

    def report(result) -> None:
        mark = "ok  " if result.success else "FAIL"
        print(f"{mark} seed {result.seed}: {result.pairs} pairs, {result.duration_s:.1f} s → {result.episode_id}",
              file=sys.stderr, flush=True)

    try:
        with DemoStore.open(store_path, writable=True, create=True) as store, \
                Engine(engine_config_for(task, operator=operator, rate_hz=args.rate), task=task) as engine:
            results = collect(engine, store, seeds, operator, sender_seed=args.seed or 0, progress=report)
    finally:
        claims.release()
    wins = sum(r.success for r in results)
    lo, hi = wilson_interval(wins, len(results))
    pairs = [r.pairs for r in results]
    summary = {
        "task": args.task, "store": str(store_path), "episodes": len(results), "successes": wins,
        "success_rate": round(wins / len(results), 4), "wilson_95": [round(lo, 4), round(hi, 4)],
        "pairs": {"min": min(pairs), "max": max(pairs), "mean": round(sum(pairs) / len(pairs), 1)},
        "demos": [r.to_json() for r in results],
    }
    if args.json:
        print(json.dumps(summary))
    else:
        print(f"{args.task}: {wins}/{len(results)} demos succeeded (95% CI {lo:.2f}–{hi:.2f}), "
              f"{summary['pairs']['min']}–{summary['pairs']['max']} pairs each, saved to {store_path}")
    return 0
