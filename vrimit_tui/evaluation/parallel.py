"""Many rollouts at once: worker processes, each with its own world and policy, on chunks of seeds.

PyBullet steps one world on one core, and a world with several robots costs as much per robot
as several worlds (``vrimit bench eval`` measures both), so the speed-up comes from processes.
Each worker builds its world and loads the policy once, then runs one episode per task; an
episode's outcome depends on its seed alone (see ``PickPlaceTask._spawn_cube``), so results do not
depend on how seeds are split among workers. Ctrl-C reaches this process alone: it ends the workers
at once and raises ``EvaluationInterrupted`` with the episodes that finished.
"""

from __future__ import annotations

import contextlib
import multiprocessing
import os
import signal
import sys
import threading
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from typing import TYPE_CHECKING, Any

from vrimit_tui.errors import ConfigError, VrimitError
from vrimit_tui.evaluation.rollout import EpisodeOutcome, RolloutConfig, RolloutWorld
from vrimit_tui.evaluation.stats import wilson_interval

if TYPE_CHECKING:
    from vrimit_tui.evaluation.policies import CheckpointLoader

_worker: tuple[RolloutWorld, Any] | None = None
_worker_error: VrimitError | None = None
_WORKER_EXIT_S = 5.0
"""How long a terminated worker may take to exit [s] (PyBullet DIRECT exits at once)."""


class EvaluationInterrupted(KeyboardInterrupt):
    """Ctrl-C ended ``run_episodes`` early; ``outcomes`` are the episodes that finished, in seed order.

    A KeyboardInterrupt, so a caller that does not want the partial result still just stops.
    """

    def __init__(self, outcomes: list[EpisodeOutcome], physics_steps: int, planned: int) -> None:
        super().__init__(f"evaluation interrupted after {len(outcomes)} of {planned} episodes")
        self.outcomes = outcomes
        self.physics_steps = physics_steps
        self.planned = planned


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


def _init_worker(task: str, policy_spec: str, config: RolloutConfig,
                 checkpoints: CheckpointLoader | None = None) -> int | None:
    from vrimit_tui.evaluation.policies import load_policy

    global _worker, _worker_error
    try:
        world = RolloutWorld(task, config)
        try:
            _worker = (world, load_policy(policy_spec, world.task, checkpoints=checkpoints))
        except BaseException:
            world.close()
            raise
    except VrimitError as exc:
        # An initializer that raises only breaks the pool; the first chunk reports the real error.
        _worker_error = exc
    return _torch_threads(1)


def _init_pool_worker(task: str, policy_spec: str, config: RolloutConfig,
                      checkpoints: CheckpointLoader | None) -> int | None:
    # The parent alone decides what Ctrl-C does (it ends the workers); a worker that raised
    # KeyboardInterrupt mid-episode would only hand the parent a failed episode.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    return _init_worker(task, policy_spec, config, checkpoints)


@contextlib.contextmanager
def _sigint_ignored() -> Iterator[None]:
    """Ignore SIGINT while worker processes start, so they inherit that before their first import
    (a terminal's Ctrl-C reaches the whole process group); a no-op off the main thread."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)


def _end_workers(pool: ProcessPoolExecutor) -> None:
    """Terminate the pool's workers now instead of waiting for their running episodes
    (what Python 3.14's ``ProcessPoolExecutor.terminate_workers`` does)."""
    processes = list((pool._processes or {}).values())
    pool.shutdown(wait=False, cancel_futures=True)
    for process in processes:
        if process.is_alive():
            process.terminate()
    for process in processes:
        process.join(_WORKER_EXIT_S)
    pool.shutdown(wait=True)


def _run_chunk(seeds: Sequence[int]) -> tuple[list[EpisodeOutcome], int]:
    if _worker_error is not None:
        raise _worker_error
    if _worker is None:
        raise RuntimeError("evaluation worker used before its initializer ran")
    world, policy = _worker
    before = world.physics_steps
    return [world.run(policy, seed) for seed in seeds], world.physics_steps - before


def run_episodes(
    task: str, policy_spec: str, seeds: Sequence[int], workers: int = 1, config: RolloutConfig | None = None,
    progress: Callable[[int, int], None] | None = None, checkpoints: CheckpointLoader | None = None,
) -> tuple[list[EpisodeOutcome], int]:
    """Roll ``policy_spec`` out on every seed; returns the outcomes in seed order and the physics steps run.
    A checkpoint file as ``policy_spec`` is read by ``checkpoints``.

    ``workers`` = 1 runs the plain loop in this process; more start that many processes (spawned,
    so nothing of this process's state, threads or physics clients leaks into them), each given one
    episode at a time. ``progress(done, total)`` is called as episodes finish. A KeyboardInterrupt
    (Ctrl-C) ends the workers at once and raises ``EvaluationInterrupted`` with what finished.
    """
    config = config or RolloutConfig()
    if workers < 1:
        raise ConfigError(f"workers must be >= 1, got {workers}")
    seeds = list(seeds)
    if not seeds:
        return [], 0
    if workers == 1 or len(seeds) == 1:
        return _run_here(task, policy_spec, seeds, config, progress, checkpoints)
    by_seed: dict[int, EpisodeOutcome] = {}
    steps = 0
    pool = ProcessPoolExecutor(max_workers=min(workers, len(seeds)), mp_context=multiprocessing.get_context("spawn"),
                               initializer=_init_pool_worker, initargs=(task, policy_spec, config, checkpoints))
    try:
        with _sigint_ignored():
            futures = [pool.submit(_run_chunk, [seed]) for seed in seeds]
        for future in as_completed(futures):
            chunk, n = future.result()
            steps += n
            by_seed.update((o.seed, o) for o in chunk)
            if progress is not None:
                progress(len(by_seed), len(seeds))
    except KeyboardInterrupt:
        _end_workers(pool)
        raise EvaluationInterrupted([by_seed[s] for s in seeds if s in by_seed], steps, len(seeds)) from None
    except BaseException:
        _end_workers(pool)
        raise
    pool.shutdown(wait=True)
    return [by_seed[s] for s in seeds], steps


def _run_here(task: str, policy_spec: str, seeds: list[int], config: RolloutConfig,
              progress: Callable[[int, int], None] | None,
              checkpoints: CheckpointLoader | None) -> tuple[list[EpisodeOutcome], int]:
    """``run_episodes`` in this process, one world for every seed."""
    outcomes: list[EpisodeOutcome] = []
    steps = 0
    threads = None
    try:
        threads = _init_worker(task, policy_spec, config, checkpoints)
        for seed in seeds:
            chunk, n = _run_chunk([seed])
            outcomes += chunk
            steps += n
            if progress is not None:
                progress(len(outcomes), len(seeds))
    except KeyboardInterrupt:
        raise EvaluationInterrupted(outcomes, steps, len(seeds)) from None
    finally:
        _close_worker()
        _torch_threads(threads)
    return outcomes, steps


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
