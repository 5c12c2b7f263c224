"""End to end: scripted reach demos through the real pipeline → `vrimit train` → closed-loop evaluation."""

from __future__ import annotations

import json

import numpy as np
import pytest

from vrimit_tui.cli.main import main


@pytest.mark.slow
def test_a_policy_trained_on_collected_demos_reaches_their_targets_and_closes_in_on_new_ones(tmp_path, capsys) -> None:
    from vrimit_tui.evaluation.parallel import run_episodes, summarize
    from vrimit_tui.learning.checkpoint import CHECKPOINTS
    from vrimit_tui.store.store import DemoStore
    from vrimit_tui.tasks.seeds import eval_seeds

    store = tmp_path / "demos"
    assert main(["collect", "--task", "reach", "--episodes", "6", "--store", str(store), "--json"]) == 0
    collected = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert collected["successes"] == 6
    with DemoStore.open(store) as demos:
        demo_seeds = [info.seed for info in demos.episodes()]

    run_dir = tmp_path / "run"
    assert main(["train", "--store", str(store), "--task", "reach", "--preset", "strong", "--members", "1",
                 "--epochs", "1000", "--eval-every", "0", "--out", str(run_dir), "--json"]) == 0
    capsys.readouterr()
    policy = str(run_dir / "checkpoint.pt")

    # On the scenes it was shown, the policy does what the demos did, the TCP within 2 cm of the target,
    # in most of them (six demos leave near misses of 2-3 cm here and there).
    shown, _ = run_episodes("reach", policy, demo_seeds, checkpoints=CHECKPOINTS)
    assert summarize(shown)["successes"] >= 3, [o.info["min_distance_m"] for o in shown]
    # On new scenes six demos teach the way there: it gets far closer than a random policy does.
    seeds = eval_seeds(0, 10)
    learned, _ = run_episodes("reach", policy, seeds, checkpoints=CHECKPOINTS)
    floor, _ = run_episodes("reach", "random", seeds)
    distance = {name: float(np.mean([o.info["min_distance_m"] for o in outcomes]))
                for name, outcomes in (("learned", learned), ("random", floor))}
    assert distance["learned"] < 0.5 * distance["random"], distance
