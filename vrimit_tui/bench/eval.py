"""``vrimit bench eval``: 100-episode evaluations of each task, timed, against a plain one-env loop.

For each task the bench runs the plain loop (one world, one process) and the parallel runner (one
process per core) on the same seeds, one after the other in the same run, and reports each one's
measured wall time, per-physics-step cost, the speed-up and whether every outcome agreed. It also
times one PyBullet world holding several robots, the other way to batch rollouts, to show whether
it pays on this machine.
"""

from __future__ import annotations

import argparse
import time

from vrimit_tui.cli.args import int_in
from vrimit_tui.tasks.registry import TASK_NAMES

NAME = "eval"
HELP = "time 100-episode evaluations (reach, pick_place) against a plain one-env loop"

BUDGET_S = {"reach": 30.0, "pick_place": 90.0}
"""Wall-time targets for 100 episodes on the 2-core reference machine [s]."""


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--episodes", type=int_in(1, 10_000, "episodes"), default=100, help="episodes per task (100)")
    parser.add_argument("--policy", default="expert", help="policy to roll out (expert)")
    parser.add_argument("--task", action="append", choices=TASK_NAMES,
                        help="task to bench (repeatable; default both)")
    parser.add_argument("--workers", type=int_in(1, 64, "workers"), default=None,
                        help="worker processes of the parallel runner (default: one per core)")
    parser.add_argument("--world-robots", type=int_in(2, 16, "world robots"), default=4,
                        help="robots in the one-world comparison (4)")


def _us(wall_s: float, steps: int) -> float | None:
    return round(wall_s / steps * 1e6, 2) if steps else None


def _world_step_cost(n_robots: int, steps: int = 1000) -> dict[str, float]:
    """PyBullet step cost of one world holding ``n_robots`` arms at HOME vs one holding a single arm."""
    from vrimit_tui.robot.bullet import pybullet_module
    from vrimit_tui.robot.model import ARM_JOINTS, HOME_Q_RAD, robot_urdf_path
    from vrimit_tui.robot.sim import SimConfig

    pb = pybullet_module()

    cfg = SimConfig()
    out = {}
    for n in (1, n_robots):
        cid = pb.connect(pb.DIRECT)
        try:
            pb.setTimeStep(cfg.dt_s, physicsClientId=cid)
            pb.setGravity(0.0, 0.0, -cfg.gravity_mps2, physicsClientId=cid)
            pb.setPhysicsEngineParameter(numSolverIterations=cfg.solver_iterations, physicsClientId=cid)
            for i in range(n):
                rid = pb.loadURDF(str(robot_urdf_path()), basePosition=[1.5 * i, 0.0, 0.0], useFixedBase=True,
                                  physicsClientId=cid)
                names = {pb.getJointInfo(rid, j, physicsClientId=cid)[1].decode(): j
                         for j in range(pb.getNumJoints(rid, physicsClientId=cid))}
                joints = [names[name] for name in ARM_JOINTS]
                for j, q in zip(joints, HOME_Q_RAD, strict=True):
                    pb.resetJointState(rid, j, float(q), physicsClientId=cid)
                pb.setJointMotorControlArray(rid, joints, pb.POSITION_CONTROL, targetPositions=HOME_Q_RAD.tolist(),
                                             physicsClientId=cid)
            t0 = time.perf_counter()
            for _ in range(steps):
                pb.stepSimulation(physicsClientId=cid)
            out[f"{n}_robots_us_per_robot_step"] = round((time.perf_counter() - t0) / steps / n * 1e6, 2)
        finally:
            pb.disconnect(cid)
    return out


def run(args: argparse.Namespace) -> dict:
    from vrimit_tui.evaluation.parallel import default_workers, run_episodes, summarize
    from vrimit_tui.evaluation.policies import check_policy_spec
    from vrimit_tui.learning.checkpoint import CHECKPOINTS
    from vrimit_tui.tasks.seeds import eval_seeds

    check_policy_spec(args.policy, CHECKPOINTS)
    workers = args.workers or default_workers()
    tasks = args.task or list(TASK_NAMES)
    result: dict = {"policy": args.policy, "episodes": args.episodes, "workers": workers,
                    "method": "the plain loop and the parallel runner each roll out the same seeds and each is timed "
                              "whole: nothing is projected, and every outcome is compared",
                    "tasks": {}}
    targets = {}
    for task in tasks:
        seeds = eval_seeds(0, args.episodes)
        t0 = time.perf_counter()
        plain, plain_steps = run_episodes(task, args.policy, seeds, workers=1, checkpoints=CHECKPOINTS)
        plain_s = time.perf_counter() - t0
        t0 = time.perf_counter()
        fast, fast_steps = run_episodes(task, args.policy, seeds, workers=workers, checkpoints=CHECKPOINTS)
        fast_s = time.perf_counter() - t0
        summary = summarize(fast)
        summary.pop("outcomes")
        plain_us, fast_us = _us(plain_s, plain_steps), _us(fast_s, fast_steps)
        same = sum(a.to_json() == b.to_json() for a, b in zip(plain, fast, strict=True))
        plain_wall, fast_wall = round(plain_s, 2), round(fast_s, 2)
        result["tasks"][task] = {
            "plain_loop": {
                "episodes": len(plain), "wall_s": plain_wall, "physics_steps": plain_steps,
                "us_per_step": plain_us, "s_per_episode": round(plain_s / len(plain), 4),
            },
            "parallel": {
                "episodes": len(fast), "workers": workers, "wall_s": fast_wall, "physics_steps": fast_steps,
                "us_per_step": fast_us, "s_per_episode": round(fast_s / len(fast), 4),
            },
            "speedup_wall": round(plain_wall / fast_wall, 3) if fast_wall else None,
            "speedup_per_step": round(plain_us / fast_us, 3) if plain_us and fast_us else None,
            "fastest": "parallel" if fast_wall <= plain_wall else "plain",
            "outcomes_compared": len(seeds),
            "outcomes_same": same,
            "result": summary,
        }
        targets[f"{task}_parallel_outcomes_same_as_plain_loop"] = same == len(seeds)
        if args.episodes == 100:
            targets[f"{task}_100_within_{BUDGET_S[task]:g}_s"] = fast_wall <= BUDGET_S[task]
    result["one_world_several_robots"] = _world_step_cost(args.world_robots)
    result["targets"] = targets
    return result
