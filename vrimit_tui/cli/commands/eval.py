"""``vrimit eval``: closed-loop rollouts of a policy on a task, success rate with a 95 % Wilson interval."""

from __future__ import annotations

import argparse
import json
import sys
import time

from vrimit_tui.cli.args import float_in, int_in
from vrimit_tui.cli.backend import add_backend_arguments, backend_from_args
from vrimit_tui.cli.commands.train import add_progress_file_argument
from vrimit_tui.tasks.registry import TASK_NAMES

NAME = "eval"
HELP = "evaluate a policy (checkpoint, 'expert' or 'random') by closed-loop rollouts in the simulator"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--policy", required=True, metavar="CKPT",
                        help="checkpoint written by `vrimit train`, or a built-in: expert, random")
    parser.add_argument("--task", required=True, choices=TASK_NAMES, help="task to evaluate on")
    parser.add_argument("--episodes", type=int_in(1, 100_000, "episodes"), default=100, help="rollouts (100)")
    parser.add_argument("--seed", type=int_in(0, None, "seed"), default=0,
                        help="rollout i uses seed 1000000 + seed + i: never a demo's seed (0); the JSON names "
                             "the first and last as first_seed, last_seed")
    parser.add_argument("--workers", type=int_in(1, 64, "workers"), default=None,
                        help="worker processes (default: one per core)")
    parser.add_argument("--rate", type=float_in(50, 2000, "rate"), default=500.0, help="control (physics) rate [Hz]")
    parser.add_argument("--demo-rate", type=float_in(1, 100, "demo rate"), default=10.0,
                        help="policy rate [Hz]: each action is held for 1/demo-rate s (10)")
    parser.add_argument("--time-limit", type=float_in(0.1, 600, "time limit"), default=None,
                        help="episode time limit [s] (default: the task's)")
    add_backend_arguments(parser)
    parser.add_argument("--json", action="store_true", help="print one JSON object on stdout")
    add_progress_file_argument(parser)


def run(args: argparse.Namespace) -> int:
    from vrimit_tui.evaluation.parallel import EvaluationInterrupted, default_workers, summarize
    from vrimit_tui.evaluation.policies import check_policy_spec
    from vrimit_tui.evaluation.rollout import RolloutConfig
    from vrimit_tui.jobs.progress import ProgressLog
    from vrimit_tui.learning.checkpoint import CHECKPOINTS
    from vrimit_tui.tasks.seeds import eval_seeds

    check_policy_spec(args.policy, CHECKPOINTS)
    config = RolloutConfig(demo_rate_hz=args.demo_rate, control_rate_hz=args.rate, time_limit_s=args.time_limit)
    seeds = eval_seeds(args.seed, args.episodes)
    workers = min(args.workers or default_workers(), args.episodes)

    log = ProgressLog(args.progress_file)

    def progress(done: int, total: int) -> None:
        log("eval", done, total)
        if done == total or done % 10 == 0:
            print(f"  {done}/{total} episodes", file=sys.stderr, flush=True)

    interrupted = False
    with backend_from_args(args, workers) as backend:
        t0 = time.perf_counter()
        try:
            with log:
                outcomes, steps = backend.run_episodes(args.task, args.policy, seeds, config=config,
                                                       progress=progress, checkpoints=CHECKPOINTS)
        except EvaluationInterrupted as exc:
            outcomes, steps, interrupted = exc.outcomes, exc.physics_steps, True
        wall_s = time.perf_counter() - t0
        workers = backend.workers
    result = {"task": args.task, "policy": args.policy, "seed": args.seed, "first_seed": seeds[0],
              "last_seed": seeds[-1], "planned": len(seeds), "interrupted": interrupted, "backend": args.backend,
              "workers": workers, "wall_s": round(wall_s, 2), "physics_steps": steps}
    result |= summarize(outcomes)
    status = 130 if interrupted else 0
    if args.json:
        print(json.dumps(result))
        return status
    for o in outcomes:
        mark = "ok  " if o.success else "fail"
        extra = f" ({o.error})" if o.error else ""
        print(f"{mark} seed {o.seed}: {o.actions} actions, {o.duration_s:.1f} s{extra}")
    head = f"{args.task} / {args.policy}: "
    if interrupted:
        head += f"stopped after {result['episodes']} of {len(seeds)} episodes; "
    if not outcomes:
        print(head + "no episode finished")
        return status
    lo, hi = result["wilson_95"]
    print(f"{head}success {result['successes']}/{result['episodes']} = "
          f"{result['success_rate']:.2f} (95% Wilson {lo:.2f}–{hi:.2f}), mean length "
          f"{result['mean_length_actions']} actions ({result['mean_length_s']} s), {wall_s:.1f} s wall")
    return status
