"""Many rollouts at once: worker processes, each with its own world and policy, on chunks of seeds.

PyBullet steps one world on one core, and a world with several robots costs as much per robot
as several worlds (``vrimit bench eval`` measures both), so the speed-up comes from processes.
Each worker builds its world and loads the policy once, then runs chunks of seeds; an episode's
outcome depends on its seed alone (see ``PickPlaceTask._spawn_cube``), so results do not depend
on how seeds are split among workers.
"""

from __future__ import annotations

import multiprocessing
import os
import sys
from collections.abc import Callable, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from typing import Any

from vrimit_tui.errors import ConfigError, VrimitError
from vrimit_tui.evaluation.rollout import EpisodeOutcome, RolloutConfig, RolloutWorld
from vrimit_tui.evaluation.stats import wilson_interval

_worker: tuple[RolloutWorld, Any] | None = None
_worker_error: VrimitError | None = None


def default_workers() -> int:
    """One worker per core this process may use."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:
        return max(1, os.cpu_count() or 1)


def _torch_threads(n: int | None) -> int | None:
    """Set torch's intra-op threads if a policy loaded torch; returns the previous count (None: no torch).

    A policy acts on one state per demo interval, where extra threads only spin: with the other
    core busy, 2 threads made a 2×256 MLP step take 11 ms instead of 0.1 ms.
    """
    torch = sys.modules.get("torch")
    if torch is None or n is None:
        return None
    previous = torch.get_num_threads()
    torch.set_num_threads(n)
    return previous


def _init_worker(task: str, policy_spec: str, config: RolloutConfig) -> int | None:
    from vrimit_tui.evaluation.policies import load_policy

    global _worker, _worker_error
    try:
        world = RolloutWorld(task, config)
        try:
            _worker = (world, load_policy(policy_spec, world.task))
        except BaseException:
            world.close()
            raise
    except VrimitError as exc:
        # An initializer that raises only breaks the pool; the first chunk reports the real error.
        _worker_error = exc
    return _torch_threads(1)


def _run_chunk(seeds: Sequence[int]) -> tuple[list[EpisodeOutcome], int]:
    if _worker_error is not None:
        raise _worker_error
    if _worker is None:
        raise RuntimeError("evaluation worker used before its initializer ran")
    world, policy = _worker
    before = world.physics_steps
    return [world.run(policy, seed) for seed in seeds], world.physics_steps - before


def _chunks(seeds: Sequence[int], workers: int) -> list[list[int]]:
    # A few chunks per worker balance the load (pick-and-place episodes vary 2x in length).
    n = min(len(seeds), workers * 4)
    size, extra = divmod(len(seeds), n)
    out, start = [], 0
    for i in range(n):
        end = start + size + (1 if i < extra else 0)
        out.append(list(seeds[start:end]))
        start = end
    return out


def run_episodes(
    task: str, policy_spec: str, seeds: Sequence[int], workers: int = 1, config: RolloutConfig | None = None,
    progress: Callable[[int, int], None] | None = None,
) -> tuple[list[EpisodeOutcome], int]:
    """Roll ``policy_spec`` out on every seed; returns the outcomes in seed order and the physics steps run.

    ``workers`` = 1 runs the plain loop in this process; more start that many processes (spawned,
    so nothing of this process's state, threads or physics clients leaks into them).
    ``progress(done, total)`` is called as episodes finish.
    """
    config = config or RolloutConfig()
    if workers < 1:
        raise ConfigError(f"workers must be >= 1, got {workers}")
    seeds = list(seeds)
    if not seeds:
        return [], 0
    if workers == 1 or len(seeds) == 1:
        threads = _init_worker(task, policy_spec, config)
        try:
            outcomes: list[EpisodeOutcome] = []
            steps = 0
            for seed in seeds:
                chunk, n = _run_chunk([seed])
                outcomes += chunk
                steps += n
                if progress is not None:
                    progress(len(outcomes), len(seeds))
            return outcomes, steps
        finally:
            _close_worker()
            _torch_threads(threads)
    ctx = multiprocessing.get_context("spawn")
    by_seed: dict[int, EpisodeOutcome] = {}
    steps = 0
    with ProcessPoolExecutor(max_workers=min(workers, len(seeds)), mp_context=ctx, initializer=_init_worker,
                             initargs=(task, policy_spec, config)) as pool:
        futures = [pool.submit(_run_chunk, chunk) for chunk in _chunks(seeds, workers)]
        try:
            for future in as_completed(futures):
                chunk, n = future.result()
                steps += n
                by_seed.update((o.seed, o) for o in chunk)
                if progress is not None:
                    progress(len(by_seed), len(seeds))
        except BaseException:
            pool.shutdown(wait=True, cancel_futures=True)
            raise
    return [by_seed[s] for s in seeds], steps


def _close_worker() -> None:
    global _worker, _worker_error
    _worker_error = None
    if _worker is not None:
        _worker[0].close()
        _worker = None


def summarize(outcomes: Sequence[EpisodeOutcome]) -> dict[str, Any]:
    """Success rate with its 95 % Wilson interval, mean episode length, and the per-episode outcomes."""
    n = len(outcomes)
    wins = sum(o.success for o in outcomes)
    lo, hi = wilson_interval(wins, n)
    return {
        "episodes": n,
        "successes": wins,
        "success_rate": round(wins / n, 4) if n else None,
        "wilson_95": [round(lo, 4), round(hi, 4)],
        "mean_length_actions": round(sum(o.actions for o in outcomes) / n, 2) if n else None,
        "mean_length_s": round(sum(o.duration_s for o in outcomes) / n, 3) if n else None,
        "outcomes": [o.to_json() for o in outcomes],
    }
