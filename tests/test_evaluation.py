"""Evaluation: rollouts in PyBullet, built-in policies, seeds, Wilson intervals and the eval command."""

from __future__ import annotations

import json

import numpy as np
import pytest

from vrimit_tui.cli.main import main
from vrimit_tui.errors import ConfigError
from vrimit_tui.evaluation.parallel import run_episodes, summarize
from vrimit_tui.evaluation.policies import ExpertPolicy, Policy, RandomPolicy, load_policy
from vrimit_tui.evaluation.rollout import RolloutConfig, RolloutWorld
from vrimit_tui.evaluation.stats import wilson_interval
from vrimit_tui.tasks.seeds import EVAL_SEED_BASE, HOLDOUT_SEED_BASE, demo_seeds, eval_seeds, holdout_seeds


@pytest.fixture(scope="module")
def reach_world() -> RolloutWorld:
    with RolloutWorld("reach") as world:
        yield world


@pytest.fixture(scope="module")
def pick_world() -> RolloutWorld:
    with RolloutWorld("pick_place") as world:
        yield world


def test_wilson_interval() -> None:
    assert wilson_interval(0, 0) == (0.0, 1.0)
    lo, hi = wilson_interval(100, 100)
    assert hi == 1.0 and lo == pytest.approx(0.9630, abs=1e-4)
    lo, hi = wilson_interval(0, 100)
    assert lo == 0.0 and hi == pytest.approx(0.0370, abs=1e-4)
    lo, hi = wilson_interval(50, 100)
    assert (lo, hi) == (pytest.approx(0.4038, abs=1e-4), pytest.approx(0.5962, abs=1e-4))
    with pytest.raises(ConfigError):
        wilson_interval(5, 4)


def test_demo_and_eval_seeds_never_overlap() -> None:
    assert demo_seeds(10, 3) == [10, 11, 12]
    assert eval_seeds(0, 2) == [EVAL_SEED_BASE, EVAL_SEED_BASE + 1]
    assert max(demo_seeds(EVAL_SEED_BASE - 5, 5)) < min(eval_seeds(0, 1))
    with pytest.raises(ConfigError, match="evaluation range"):
        demo_seeds(EVAL_SEED_BASE - 2, 5)


def test_held_out_test_seeds_follow_every_evaluation_seed() -> None:
    span = HOLDOUT_SEED_BASE - EVAL_SEED_BASE
    assert max(eval_seeds(span - 5, 5)) < min(holdout_seeds(0, 1)) == HOLDOUT_SEED_BASE
    with pytest.raises(ConfigError, match="held-out test range"):
        eval_seeds(span - 2, 5)


def test_expert_scores_high_and_random_near_zero_on_reach(reach_world: RolloutWorld) -> None:
    expert, random = ExpertPolicy(reach_world.task), RandomPolicy()
    assert isinstance(expert, Policy) and isinstance(random, Policy)
    seeds = eval_seeds(0, 8)
    good = [reach_world.run(expert, s) for s in seeds]
    bad = [reach_world.run(random, s) for s in seeds[:4]]
    assert sum(o.success for o in good) >= 7
    assert all(o.info["min_distance_m"] < 0.02 for o in good if o.success)
    assert sum(o.success for o in bad) == 0
    # A random episode runs to the task's 6 s limit: 60 actions held 50 physics steps each.
    assert all(o.actions == 60 and o.duration_s == pytest.approx(6.0) for o in bad)
    assert all(o.actions < 40 for o in good)


def test_expert_scores_high_and_random_near_zero_on_pick_place(pick_world: RolloutWorld) -> None:
    expert = load_policy("expert", pick_world.task)
    seeds = eval_seeds(100, 3)
    good = [pick_world.run(expert, s) for s in seeds]
    assert all(o.success and o.info["lifted"] for o in good), [o.info for o in good]
    bad = pick_world.run(load_policy("random", pick_world.task), seeds[0])
    assert not bad.success and not bad.info["lifted"]


def test_the_same_seed_gives_the_same_outcome_twice(pick_world: RolloutWorld) -> None:
    expert = load_policy("expert", pick_world.task)
    seed = eval_seeds(7, 1)[0]
    first = pick_world.run(expert, seed)
    pick_world.run(expert, seed + 1)  # a different episode in between must not matter
    again = pick_world.run(expert, seed)
    assert first.to_json() == again.to_json()
    with RolloutWorld("pick_place") as fresh:
        assert fresh.run(load_policy("expert", fresh.task), seed).to_json() == first.to_json()


def test_invalid_actions_end_the_episode(reach_world: RolloutWorld) -> None:
    class Broken:
        def reset(self, seed: int | None = None) -> None:
            pass

        def act(self, state: np.ndarray) -> np.ndarray:
            return np.full(7, np.nan)

    outcome = reach_world.run(Broken(), eval_seeds(0, 1)[0])
    assert not outcome.success and outcome.actions == 0 and "invalid action" in outcome.error


@pytest.mark.subprocess  # spawns worker processes
def test_parallel_workers_give_the_serial_outcomes() -> None:
    seeds = eval_seeds(20, 4)
    config = RolloutConfig(time_limit_s=2.0)
    serial, serial_steps = run_episodes("reach", "random", seeds, workers=1, config=config)
    parallel, parallel_steps = run_episodes("reach", "random", seeds, workers=2, config=config)
    assert [o.to_json() for o in serial] == [o.to_json() for o in parallel]
    assert serial_steps == parallel_steps == 4 * 20 * 50
    summary = summarize(serial)
    assert summary["episodes"] == 4 and summary["success_rate"] == 0.0 and summary["mean_length_actions"] == 20


def test_eval_command_json(capsys: pytest.CaptureFixture[str]) -> None:
    rc = main(["eval", "--policy", "expert", "--task", "reach", "--episodes", "3", "--seed", "5", "--workers", "1",
               "--json"])
    assert rc == 0
    out = json.loads(capsys.readouterr().out)
    assert (out["first_seed"], out["last_seed"]) == (EVAL_SEED_BASE + 5, EVAL_SEED_BASE + 7)
    assert out["planned"] == 3 and out["interrupted"] is False
    assert out["episodes"] == 3 and out["successes"] == 3 and out["success_rate"] == 1.0
    lo, hi = out["wilson_95"]
    assert 0.0 < lo < 1.0 == hi
    assert out["mean_length_actions"] > 0 and len(out["outcomes"]) == 3
    assert {"seed", "success", "actions", "duration_s", "info"} <= set(out["outcomes"][0])


def test_eval_command_refuses_what_is_not_a_checkpoint(tmp_path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["eval", "--policy", str(tmp_path / "missing.pt"), "--task", "reach"]) == 2
    assert "no such file" in capsys.readouterr().err
    notes = tmp_path / "notes.txt"
    notes.write_text("not a model\n")
    assert main(["eval", "--policy", str(notes), "--task", "reach"]) == 1
    err = capsys.readouterr().err
    assert f"{notes} is damaged or truncated: it is not a whole checkpoint archive" in err and "Traceback" not in err
    assert main(["eval", "--policy", str(tmp_path), "--task", "reach"]) == 2
    assert "directory" in capsys.readouterr().err


@pytest.mark.subprocess  # spawns worker processes
def test_a_damaged_checkpoint_fails_cleanly_in_worker_processes(tmp_path, capsys: pytest.CaptureFixture[str]) -> None:
    import zipfile

    fake = tmp_path / "policy.pt"  # a whole zip archive, so only torch.load in the workers finds it is no checkpoint
    with zipfile.ZipFile(fake, "w") as archive:
        archive.writestr("policy/notes.txt", "not a model")
    rc = main(["eval", "--policy", str(fake), "--task", "reach", "--episodes", "2", "--workers", "2"])
    err = capsys.readouterr().err
    assert rc == 1 and f"{fake} is damaged or truncated" in err and "Traceback" not in err
