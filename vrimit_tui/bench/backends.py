"""``vrimit bench backends``: what an episode costs on Ray against the local worker processes, side by side.

The same evaluation (same policy, same seeds, the same number of workers) runs on the local
backend and on Ray in alternating rounds after one warm-up each, at two sizes. Each backend's wall
time is a fixed cost per evaluation (the local backend starts its worker processes every time; Ray
keeps its workers, and their world and policy while the policy is the same) plus a cost per
episode: the slope between the two sizes. The bench reports both, Ray's overhead per episode
(the difference of the slopes), Ray's start-up and first (cold) evaluation, and whether both
backends gave the same outcomes (they must).
"""

from __future__ import annotations

import argparse
import statistics
import time

from vrimit_tui.cli.args import int_in, int_list_in
from vrimit_tui.tasks.registry import TASK_NAMES

NAME = "backends"
HELP = "time one evaluation on the local backend and on Ray, alternating rounds: Ray's overhead per episode"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--task", choices=TASK_NAMES, default="reach", help="task (reach)")
    parser.add_argument("--policy", default="random", help="policy: checkpoint, expert or random (random)")
    parser.add_argument("--episodes", type=int_list_in(1, 10_000, "episodes"), default=(10, 40), metavar="N,M",
                        help="the two evaluation sizes [episodes] (10,40)")
    parser.add_argument("--rounds", type=int_in(1, 100, "rounds"), default=3, help="timed rounds per backend (3)")
    parser.add_argument("--workers", type=int_in(1, 64, "workers"), default=None,
                        help="local worker processes and CPUs of the private Ray instance (default: one per core)")
    parser.add_argument("--address", default=None, metavar="ADDR",
                        help="a Ray cluster to join instead of starting a private instance")


def run(args: argparse.Namespace) -> dict:
    from vrimit_tui.errors import ConfigError
    from vrimit_tui.evaluation.backends import LocalBackend
    from vrimit_tui.evaluation.parallel import default_workers
    from vrimit_tui.evaluation.policies import check_policy_spec
    from vrimit_tui.evaluation.ray_backend import RayBackend
    from vrimit_tui.learning.checkpoint import CHECKPOINTS
    from vrimit_tui.tasks.seeds import eval_seeds

    check_policy_spec(args.policy, CHECKPOINTS)
    if len(args.episodes) != 2 or args.episodes[0] >= args.episodes[1]:
        raise ConfigError(f"--episodes takes two sizes, the smaller first, got {list(args.episodes)}")
    workers = args.workers or default_workers()
    sizes = tuple(args.episodes)
    seeds = eval_seeds(0, sizes[1])
    local = LocalBackend(workers)
    t0 = time.perf_counter()
    with RayBackend.connect(address=args.address, workers=workers) as ray:
        start_s = time.perf_counter() - t0
        reference: dict[int, list] = {}

        def timed(backend, n: int) -> tuple[float, list]:
            t = time.perf_counter()
            outcomes, _ = backend.run_episodes(args.task, args.policy, seeds[:n], checkpoints=CHECKPOINTS)
            return time.perf_counter() - t, [o.to_json() for o in outcomes]

        cold_s, reference[sizes[1]] = timed(ray, sizes[1])
        reference[sizes[0]] = reference[sizes[1]][:sizes[0]]
        timed(local, sizes[0])
        walls: dict[str, dict[int, list[float]]] = {"local": {n: [] for n in sizes}, "ray": {n: [] for n in sizes}}
        same = True
        for k in range(args.rounds):
            for n in sizes:
                for name, backend in (("local", local), ("ray", ray))[:: 1 if k % 2 == 0 else -1]:
                    wall_s, outcomes = timed(backend, n)
                    walls[name][n].append(wall_s)
                    same = same and outcomes == reference[n]
        ray_workers = ray.workers
    median = {name: {n: statistics.median(v) for n, v in by_n.items()} for name, by_n in walls.items()}
    per_episode = {name: (m[sizes[1]] - m[sizes[0]]) / (sizes[1] - sizes[0]) for name, m in median.items()}
    fixed = {name: m[sizes[0]] - per_episode[name] * sizes[0] for name, m in median.items()}
    return {
        "task": args.task, "policy": args.policy, "episodes": list(sizes), "rounds": args.rounds,
        "local_workers": workers, "ray_cpus": ray_workers,
        "ray_start_s": round(start_s, 2), "ray_first_evaluation_s": round(cold_s, 2),
        "wall_s": {name: {str(n): [round(x, 3) for x in v] for n, v in by_n.items()} for name, by_n in walls.items()},
        "median_wall_s": {name: {str(n): round(x, 3) for n, x in m.items()} for name, m in median.items()},
        "s_per_episode": {name: round(v, 4) for name, v in per_episode.items()},
        "fixed_s_per_evaluation": {name: round(v, 3) for name, v in fixed.items()},
        "ray_overhead_s_per_episode": round(per_episode["ray"] - per_episode["local"], 4),
        "same_outcomes": same,
    }
