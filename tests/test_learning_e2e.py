"""End to end: scripted reach demos through the real pipeline → `vrimit train` → closed-loop evaluation."""

from __future__ import annotations

import json

import numpy as np
import pytest

from vrimit_tui.cli.main import main


@pytest.mark.slow
def test_a_policy_trained_on_collected_demos_beats_a_random_one(tmp_path, capsys) -> None:
    from vrimit_tui.evaluation.parallel import run_episodes, summarize
    from vrimit_tui.evaluation.seeds import eval_seeds

    store = tmp_path / "demos"
    assert main(["collect", "--task", "reach", "--episodes", "3", "--store", str(store), "--json"]) == 0
    collected = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert collected["successes"] == 3

    run_dir = tmp_path / "run"
    assert main(["train", "--store", str(store), "--task", "reach", "--preset", "strong", "--members", "1",
                 "--epochs", "400", "--eval-every", "0", "--out", str(run_dir), "--json"]) == 0
    capsys.readouterr()

    seeds = eval_seeds(0, 8)
    learned, _ = run_episodes("reach", str(run_dir / "checkpoint.pt"), seeds)
    floor, _ = run_episodes("reach", "random", seeds)
    distance = {name: float(np.mean([o.info["min_distance_m"] for o in outcomes]))
                for name, outcomes in (("learned", learned), ("random", floor))}
    assert summarize(learned)["successes"] >= summarize(floor)["successes"]
    assert distance["learned"] < 0.5 * distance["random"], distance
