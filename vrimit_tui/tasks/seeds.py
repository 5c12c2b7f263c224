"""Episode seeds: demos, evaluations and tests draw from disjoint ranges, so no test scene was ever
demonstrated, and a checkpoint picked for its evaluation score is scored again on scenes it was not picked on.

Demo episode i of ``vrimit collect --seed S`` uses seed ``S + i`` and must stay below
``EVAL_SEED_BASE``; evaluation episode i of ``vrimit eval --seed S`` uses ``EVAL_SEED_BASE + S + i``
and must stay below ``HOLDOUT_SEED_BASE``; the held-out test of ``vrimit train --test-episodes`` uses
``HOLDOUT_SEED_BASE + S + i``.
"""

from __future__ import annotations

from vrimit_tui.errors import ConfigError

DEMO_SEED_BASE = 0
"""First demo seed."""
EVAL_SEED_BASE = 1_000_000
"""First evaluation seed; demo seeds are all below it."""
HOLDOUT_SEED_BASE = 2_000_000
"""First held-out test seed; evaluation seeds are all below it."""


def demo_seeds(seed: int, episodes: int) -> list[int]:
    """Seeds of ``episodes`` demos starting at ``seed``; ConfigError if they would reach the eval range."""
    if seed < DEMO_SEED_BASE or episodes < 0:
        raise ConfigError(f"demo seed must be >= {DEMO_SEED_BASE} and episodes >= 0, got {seed}, {episodes}")
    if seed + episodes > EVAL_SEED_BASE:
        raise ConfigError(
            f"demo seeds {seed}..{seed + episodes - 1} reach the evaluation range (>= {EVAL_SEED_BASE}); "
            "use a smaller --seed"
        )
    return list(range(DEMO_SEED_BASE + seed, DEMO_SEED_BASE + seed + episodes))


def eval_seeds(seed: int, episodes: int) -> list[int]:
    """Seeds of ``episodes`` evaluation rollouts for ``--seed seed``: ``EVAL_SEED_BASE + seed + i``."""
    if seed < 0 or episodes < 0:
        raise ConfigError(f"evaluation seed and episodes must be >= 0, got {seed}, {episodes}")
    if EVAL_SEED_BASE + seed + episodes > HOLDOUT_SEED_BASE:
        raise ConfigError(f"evaluation seeds would reach the held-out test range; keep --seed + episodes "
                          f"<= {HOLDOUT_SEED_BASE - EVAL_SEED_BASE}")
    return list(range(EVAL_SEED_BASE + seed, EVAL_SEED_BASE + seed + episodes))


def holdout_seeds(seed: int, episodes: int) -> list[int]:
    """Seeds of ``episodes`` held-out test rollouts: ``HOLDOUT_SEED_BASE + seed + i``, never an evaluation's."""
    if seed < 0 or episodes < 0:
        raise ConfigError(f"test seed and episodes must be >= 0, got {seed}, {episodes}")
    return list(range(HOLDOUT_SEED_BASE + seed, HOLDOUT_SEED_BASE + seed + episodes))
