"""The curves the jobs and results screens draw beside the success curve: a run's loss as it goes, and every
single run of a Figure 4 bench (what its mean curves average)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from vrimit_tui.learning.results import ResultError, fig4_seed_curves, load, load_fig4, read_losses

PUBLISHED = Path(__file__).resolve().parents[1] / "docs" / "results"


def test_the_loss_of_a_run_being_written_reads_up_to_its_last_whole_line(tmp_path: Path) -> None:
    lines = [{"event": "train", "epoch": 25, "loss": 0.5}, {"event": "eval", "epoch": 25, "success_rate": 0.1},
             {"event": "train", "epoch": 50, "loss": 0.25}]
    (tmp_path / "metrics.jsonl").write_text("".join(json.dumps(r) + "\n" for r in lines) + '{"event": "train", "ep')
    assert read_losses(tmp_path) == ((25, 50), (0.5, 0.25))
    assert read_losses(tmp_path / "nothing-here") == ((), ())


def test_a_run_says_its_preset_and_planned_epochs(tmp_path: Path) -> None:
    (tmp_path / "run.json").write_text(json.dumps({"task": "reach", "demos": 3, "epochs": 2000, "preset": "strong"}))
    (tmp_path / "metrics.jsonl").write_text(json.dumps({"event": "train", "epoch": 25, "loss": 0.5}) + "\n")
    result = load(tmp_path)
    assert result is not None and result.facts["preset"] == "strong" and result.facts["epochs"] == 2000


def test_every_seed_of_a_published_bench_averages_to_its_mean_curve() -> None:
    folder = PUBLISHED / "fig4-reach-sweep"
    seeds = fig4_seed_curves(folder)
    means = load_fig4(folder).curves
    for mean in means:
        runs = [c for c in seeds if c.x_name == mean.x_name and c.label.startswith(mean.label + ", seed ")]
        assert len(runs) == 3, mean.label
        assert all(c.low and c.high and all(lo <= s <= hi for lo, s, hi in zip(c.low, c.success, c.high, strict=True))
                   for c in runs)
        np.testing.assert_allclose(np.mean([c.success for c in runs], axis=0), mean.success, atol=0.006)


def test_a_bench_with_a_garbled_cell_is_a_result_error(tmp_path: Path) -> None:
    (tmp_path / "fig4.json").write_text(json.dumps({"cells": [{"demos": 10, "seed": 0, "bc": {"curve": [{}]}}]}))
    with pytest.raises(ResultError, match=r"fig4\.json has a cell without"):
        fig4_seed_curves(tmp_path)
