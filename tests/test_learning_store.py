"""Learning on real demo stores: loading, `vrimit augment`, `vrimit train` (evaluation, resume, Ctrl-C)."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from processes import sigint_at_default

from vrimit_tui.cli.main import main
from vrimit_tui.learning.checkpoint import CHECKPOINTS, load_checkpoint
from vrimit_tui.learning.data import load_augmented, load_demos
from vrimit_tui.learning.errors import DataError
from vrimit_tui.learning.toy import ToyReach
from vrimit_tui.store.episode import Episode
from vrimit_tui.store.store import DemoStore

TOY = ToyReach()
REPO = Path(__file__).resolve().parents[1]


def _episode(states: np.ndarray, actions: np.ndarray, seed: int, success: bool | None = True) -> Episode:
    n = len(states)
    return Episode(task="reach", state_names=TOY.state_names, action_names=TOY.action_names,
                   state=states.astype(np.float32), action=actions.astype(np.float32), t_s=np.arange(n) * 0.1,
                   lost=np.zeros(n, bool), operator="toy", source="synthetic", success=success, seed=seed)


@pytest.fixture(scope="module")
def store(tmp_path_factory) -> Path:
    """Four kept successful demos, one discarded and one failed, in a real zarr store."""
    path = tmp_path_factory.mktemp("learning") / "demos"
    with DemoStore.open(path, writable=True, create=True) as s:
        for k, (states, actions) in enumerate(TOY.demos(6, seed=3)):
            ep_id = s.append_episode(_episode(states, actions, k, success=k != 5))
            if k == 4:
                s.discard(ep_id)
    return path


def _run(argv: list[str], capsys) -> tuple[int, dict | None, str]:
    code = main(argv)
    out, err = capsys.readouterr()
    lines = [line for line in out.splitlines() if line.startswith("{")]
    return code, json.loads(lines[-1]) if lines else None, err


def test_load_demos_takes_the_kept_demos_of_the_task(store: Path) -> None:
    demos = load_demos(store, "reach")
    assert demos.episode_ids == ("ep-00001", "ep-00002", "ep-00003", "ep-00004")
    assert demos.states.shape == (demos.n_pairs, 9) and demos.actions.shape == (demos.n_pairs, 7)
    assert np.array_equal(np.unique(demos.episode_index), np.arange(4))
    assert len(load_demos(store, "reach", include_failed=True).episode_ids) == 5
    assert load_demos(store, "reach", demos=2).episode_ids == ("ep-00001", "ep-00002")
    with pytest.raises(DataError, match="holds 4 usable"):
        load_demos(store, "reach", demos=9)
    with pytest.raises(DataError, match="no kept 'pick_place' demos"):
        load_demos(store, "pick_place")


def test_augment_writes_linked_pairs_into_a_store_of_their_own(store: Path, tmp_path: Path, capsys) -> None:
    out = tmp_path / "aug"
    argv = ["augment", "--store", str(store), "--task", "reach", "--per-state", "2", "--epochs", "30",
            "--demos", "3", "--out", str(out), "--json"]
    code, report, _ = _run(argv, capsys)
    assert code == 0
    demos = load_demos(store, "reach", demos=3)
    assert report["augmented_pairs"] == 2 * demos.n_pairs and report["within_bounds"] is True
    assert report["joint_deviation_l2_rad"]["p50"] > 0
    with DemoStore.open(out) as aug:
        infos = aug.episodes()
        assert [i.source for i in infos] == ["augmented"] * 3
        assert [i.label for i in infos] == [f"from {e}" for e in demos.episode_ids]
    assert len(load_augmented(out, "reach", demos.episode_ids[:1]).episode_ids) == 1
    with DemoStore.open(store) as s:
        assert len(s.episodes(source="augmented")) == 0

    again = ["augment", "--store", str(store), "--task", "reach", "--epochs", "30", "--demos", "3",
             "--out", str(out), "--checkpoint", str(tmp_path / "second.pt")]
    code, _, err = _run(again, capsys)
    assert code == 1 and "already holds augmented pairs" in err
    code, _, _ = _run([*again, "--resume", "--replace"], capsys)
    assert code == 0
    with DemoStore.open(out) as aug:
        assert len(aug.episodes(status="kept")) == 3 and len(aug.episodes(status="discarded")) == 3

    code, _, err = _run(["augment", "--store", str(store), "--task", "reach", "--out", str(store)], capsys)
    assert code == 2 and "store of their own" in err


def test_train_evaluates_logs_and_resumes(store: Path, tmp_path: Path, capsys) -> None:
    from vrimit_tui.evaluation.parallel import run_episodes
    from vrimit_tui.evaluation.policies import load_policy
    from vrimit_tui.tasks import make_task
    from vrimit_tui.tasks.seeds import holdout_seeds

    run_dir = tmp_path / "run"
    argv = ["train", "--store", str(store), "--task", "reach", "--epochs", "40", "--eval-every", "20",
            "--episodes", "2", "--workers", "1", "--out", str(run_dir), "--json"]
    code, summary, _ = _run(argv, capsys)
    assert code == 0 and summary["epoch"] == 40 and summary["demos"] == 4
    records = [json.loads(line) for line in (run_dir / "metrics.jsonl").read_text().splitlines()]
    evals = [r for r in records if r["event"] == "eval"]
    assert [r["epoch"] for r in evals] == [20, 40] and all(r["episodes"] == 2 for r in evals)
    assert all(np.isfinite(r["loss"]) for r in records if r["event"] == "train")

    ckpt = load_checkpoint(run_dir / "checkpoint.pt", kind="train")
    assert ckpt.payload["sources"]["demos"]["episode_ids"] == ["ep-00001", "ep-00002", "ep-00003", "ep-00004"]
    assert ckpt.payload["state_names"] == list(TOY.state_names) and ckpt.task == "reach"
    assert (run_dir / "best.pt").exists()
    policy = load_policy(str(run_dir / "checkpoint.pt"), make_task("reach"), checkpoints=CHECKPOINTS)
    assert policy.act(load_demos(store, "reach").states[0]).shape == (7,)

    code, _, err = _run(argv, capsys)
    assert code == 2 and "--resume" in err
    resumed = [*argv[:-1], "--epochs", "60", "--eval-every", "0", "--test-episodes", "2", "--resume", "--json"]
    code, summary, _ = _run(resumed, capsys)
    assert code == 0 and summary["epoch"] == 60
    # best.pt, picked by its evaluation score, is scored again on held-out seeds, and the file says so
    test = summary["test"]
    assert test["epoch"] == summary["best"]["epoch"] < 60 and test["episodes"] == 2
    logged = [json.loads(line) for line in (run_dir / "metrics.jsonl").read_text().splitlines()][-1]
    assert logged == test and logged["event"] == "test"
    held_out = holdout_seeds(0, 2)
    assert logged["checkpoint"] == str(run_dir / "best.pt") and logged["seeds"] == [held_out[0], held_out[-1]]
    assert [o["seed"] for o in logged["outcomes"]] == held_out

    def rollouts(checkpoint: str, seeds: list[int]) -> list[dict]:
        outcomes, _ = run_episodes("reach", str(run_dir / checkpoint), seeds, checkpoints=CHECKPOINTS)
        return [o.to_json() for o in outcomes]

    # what the test logged is what best.pt does on those scenes, and not what the last checkpoint does
    assert logged["outcomes"] == rollouts("best.pt", held_out)
    assert logged["outcomes"] != rollouts("checkpoint.pt", held_out)

    code, listed, _ = _run(["results", "--runs", str(tmp_path), "--json"], capsys)
    assert code == 0 and listed["problems"] == []
    (result,) = listed["results"]
    assert result["kind"] == "train" and result["task"] == "reach" and result["facts"]["demos"] == 4
    (curve,) = result["curves"]
    assert curve["x"] == [20, 40] and curve["success"] == [r["success_rate"] for r in evals]
    assert result["facts"]["held_out_test"]["success_rate"] == summary["test"]["success_rate"]


def test_train_on_demos_and_augmented_pairs_takes_only_those_of_the_demos_in_use(
        store: Path, tmp_path: Path, capsys) -> None:
    aug = tmp_path / "aug"
    code, _, _ = _run(["augment", "--store", str(store), "--task", "reach", "--per-state", "3", "--epochs", "10",
                       "--out", str(aug)], capsys)
    assert code == 0
    code, summary, _ = _run(["train", "--store", str(store), "--task", "reach", "--augmented", str(aug), "--demos",
                             "2", "--epochs", "5", "--eval-every", "0", "--out", str(tmp_path / "r"), "--json"],
                            capsys)
    assert code == 0
    assert summary["augmented_pairs"] == 3 * summary["demo_pairs"]
    code, _, err = _run(["train", "--store", str(store), "--task", "reach", "--augmented", str(aug), "--chunk", "3",
                         "--epochs", "5", "--eval-every", "0", "--out", str(tmp_path / "r2")], capsys)
    assert code == 2 and "action chunks" in err


def test_ctrl_c_stops_training_with_a_valid_resumable_checkpoint(store: Path, tmp_path: Path) -> None:
    run_dir = tmp_path / "run"
    cmd = [sys.executable, "-m", "vrimit_tui", "train", "--store", str(store), "--task", "reach",
           "--epochs", "1000000", "--eval-every", "0", "--checkpoint-every", "25", "--out", str(run_dir), "--json"]
    proc = subprocess.Popen(cmd, cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            preexec_fn=sigint_at_default)
    try:
        deadline = time.monotonic() + 180  # torch's import and 25 epochs, on a busy machine
        while not (run_dir / "checkpoint.pt").exists() and time.monotonic() < deadline and proc.poll() is None:
            time.sleep(0.05)
        if not (run_dir / "checkpoint.pt").exists():  # its stderr only once it has ended: it trains for ever
            proc.kill()
            pytest.fail(f"no checkpoint within 180 s: {proc.communicate()[1]}")
        os.kill(proc.pid, signal.SIGINT)
        out, _ = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 130
    summary = json.loads(out.strip().splitlines()[-1])
    assert summary["interrupted"] is True
    ckpt = load_checkpoint(run_dir / "checkpoint.pt", kind="train")
    assert ckpt.epoch == summary["epoch"] and ckpt.epoch % 25 == 0


def test_fig4_runs_all_three_conditions_and_writes_curves_and_plot(store: Path, tmp_path: Path) -> None:
    from vrimit_tui.learning.fig4 import CONDITIONS, Fig4Config, run_fig4
    from vrimit_tui.learning.results import scan
    from vrimit_tui.learning.train import TrainConfig
    from vrimit_tui.tasks.seeds import holdout_seeds

    config = Fig4Config(task="reach", out=tmp_path / "fig4", store=store, demos=(2,), seeds=(0,), epochs=4,
                        eval_every=2, episodes=1, per_state=2, stage1_epochs=4, test_episodes=2, train=TrainConfig())
    result = run_fig4(config)
    cell = result["cells"][0]
    assert set(CONDITIONS) <= set(cell)
    for cond in CONDITIONS:  # each arm's chosen checkpoint (its first best evaluation) met the held-out seeds
        curve, held_out = cell[cond]["curve"], cell[cond]["held_out"]
        best = max(curve, key=lambda p: p["success_rate"])
        assert held_out["epoch"] == best["epoch"] and held_out["episodes"] == 2
        assert held_out["seeds"] == [holdout_seeds(0, 2)[0], holdout_seeds(0, 2)[-1]]
        assert result["summary"]["2"][cond]["held_out_success"] == [held_out["success_rate"]]
    assert "selection-biased" in result["notes"]["best_mean_success"]
    assert [p["epoch"] for p in cell["bc"]["curve"]] == [2, 4] == [p["epoch"] for p in cell["bc_aug"]["curve"]]
    # An augmented epoch holds 3x the pairs here; equal-steps pure BC is evaluated at bc_aug's step counts.
    assert [p["steps"] for p in cell["bc_equal_steps"]["curve"]] == [p["steps"] for p in cell["bc_aug"]["curve"]]
    assert cell["bc_aug"]["pairs"] == 3 * cell["bc"]["pairs"]
    assert cell["augmentation"]["within_bounds"] is True
    saved = json.loads((tmp_path / "fig4" / "fig4.json").read_text())
    assert saved["verdict"]["2"].keys() >= {"bc_reached", "aug_faster_in_epochs", "aug_faster_in_steps"}
    assert (tmp_path / "fig4" / "fig4.png").stat().st_size > 1000
    again = run_fig4(config)  # finished runs are picked up, neither trained nor tested again
    assert again["cells"][0]["bc"]["curve"] == cell["bc"]["curve"]
    for cond in CONDITIONS:
        events = [json.loads(line)["event"] for line in (tmp_path / "fig4" / "n2-seed0" / cond / "metrics.jsonl")
                  .read_text().splitlines()]
        assert events.count("test") == 1 and again["cells"][0][cond]["held_out"] == cell[cond]["held_out"]

    (shown,), problems = scan([tmp_path])  # what the evaluation screen and `vrimit results` read
    assert problems == [] and shown.kind == "fig4" and shown.task == "reach" and shown.plot is not None
    by_label = {(c.label, c.x_name): c for c in shown.curves}
    bc = by_label[("pure BC, 2 demos", "epoch")]
    assert bc.x == (2, 4) and list(bc.success) == [p["success_rate"] for p in cell["bc"]["curve"]]
    assert bc.held_out == cell["bc"]["held_out"]["success_rate"]
    equal = by_label[("pure BC, equal steps, 2 demos", "gradient steps")]
    assert equal.x == tuple(p["steps"] for p in cell["bc_aug"]["curve"])


def test_fig4_summary_reports_when_each_condition_crossed_the_threshold() -> None:
    from vrimit_tui.learning.fig4 import summarize_cells, verdict

    def curve(rates: list[float], spe: int) -> dict:
        return {"curve": [{"epoch": 100 * (i + 1), "steps": 100 * (i + 1) * spe, "success_rate": r,
                           "wilson_95": [0, 1]} for i, r in enumerate(rates)]}

    cells = [{"demos": 10, "seed": s, "bc": curve([0.2, 0.5, 0.92], 2), "bc_aug": curve([0.6, 0.95, 0.97], 10),
              "bc_equal_steps": curve([0.5, 0.91, 0.9], 2)} for s in (0, 1)]
    summary = summarize_cells(cells, 0.9)
    assert summary["10"]["bc"]["epochs_to_0.9"] == [300, 300]
    assert summary["10"]["bc_aug"]["epochs_to_0.9"] == [200, 200]
    answer = verdict(summary, 0.9)["10"]
    assert answer["aug_faster_in_epochs"] is True
    assert answer["median_steps_bc_aug"] == 2000 and answer["median_steps_bc_equal_steps"] == 400
    assert answer["aug_faster_in_steps"] is False

    never = [{**c, "bc_aug": curve([0.3, 0.5, 0.6], 10)} for c in cells]  # pure BC got there, augmentation never
    assert verdict(summarize_cells(never, 0.9), 0.9)["10"]["aug_faster_in_epochs"] is False
    neither = [{**c, "bc": curve([0.3, 0.5, 0.6], 2)} for c in never]
    assert verdict(summarize_cells(neither, 0.9), 0.9)["10"]["aug_faster_in_epochs"] is None
    # two of three seeds of augmentation got there at epoch 100; the median seed did, before pure BC's 300
    mixed = [*cells, {**cells[0], "seed": 2, "bc_aug": curve([0.3, 0.5, 0.6], 10)}]
    mixed[0] = {**mixed[0], "bc_aug": curve([0.95, 0.5, 0.6], 10)}
    mixed[1] = {**mixed[1], "bc_aug": curve([0.95, 0.5, 0.6], 10)}
    answer = verdict(summarize_cells(mixed, 0.9), 0.9)["10"]
    assert answer["median_epochs_bc_aug"] == 100 and answer["aug_faster_in_epochs"] is True
    assert answer["bc_aug_reached"] == "2/3"
    # equal-steps evaluations land at whole epochs, a few steps off the augmented run's: the same point, a tie
    tie = [{**c, "bc_equal_steps": {"curve": [{**p, "steps": p["steps"] + 5}
                                               for p in c["bc_aug"]["curve"]]}} for c in cells]
    assert verdict(summarize_cells(tie, 0.9), 0.9)["10"]["aug_faster_in_steps"] is False


def test_fig4_takes_the_strong_options_that_single_step_bc_allows(store: Path, tmp_path: Path, capsys) -> None:
    base = ["bench", "fig4", "--task", "reach", "--store", str(store), "--demos", "2", "--epochs", "2",
            "--eval-every", "2", "--episodes", "1", "--stage1-epochs", "2", "--per-state", "2", "--workers", "1",
            "--preset", "strong", "--members", "1", "--out", str(tmp_path / "fig4")]
    assert main(base) == 2
    assert "--chunk 1" in capsys.readouterr().err
    assert main([*base, "--chunk", "1"]) == 0
    result = json.loads(capsys.readouterr().out)
    trained = result["config"]["train"]
    assert (trained["chunk"], trained["chunk_exec"], trained["features"], trained["gripper"]) == (1, 1, "ik", "sample")
    assert result["cells"][0]["bc_aug"]["pairs"] == 3 * result["cells"][0]["bc"]["pairs"]


def test_fig4_extra_arms_run_at_pure_bcs_gradient_steps_on_the_chosen_eval_seeds(store: Path, tmp_path: Path) -> None:
    from vrimit_tui.learning.fig4 import Fig4Config, run_fig4
    from vrimit_tui.learning.results import scan
    from vrimit_tui.learning.train import TrainConfig
    from vrimit_tui.tasks.seeds import eval_seeds, holdout_seeds

    config = Fig4Config(task="reach", out=tmp_path / "fig4", store=store, demos=(2,), seeds=(0,), epochs=4,
                        eval_every=2, episodes=1, per_state=2, stage1_epochs=2, test_episodes=2, equal_steps=False,
                        extra_arms=("bc_hindsight", "bc_state_noise"), eval_seed=7, train=TrainConfig())
    result = run_fig4(config)
    cell = result["cells"][0]
    bc, hindsight, noise = cell["bc"], cell["bc_hindsight"], cell["bc_state_noise"]
    assert hindsight["pairs"] > bc["pairs"] == noise["pairs"] and hindsight["epoch_ratio"] < 1
    # Fewer epochs of more pairs: evaluated at (about) pure BC's gradient steps, on the seeds --eval-seed chose.
    for ours, theirs in zip(hindsight["curve"], bc["curve"], strict=True):
        assert abs(ours["steps"] - theirs["steps"]) <= hindsight["steps_per_epoch"]
    assert [p["steps"] for p in noise["curve"]] == [p["steps"] for p in bc["curve"]]
    for arm in (bc, hindsight, noise):
        assert arm["held_out"]["seeds"] == [holdout_seeds(7, 2)[0], holdout_seeds(7, 2)[-1]]
    evals = [json.loads(line) for line in (tmp_path / "fig4" / "n2-seed0" / "bc_hindsight" / "metrics.jsonl")
             .read_text().splitlines()]
    assert {tuple(e["seeds"]) for e in evals if e["event"] == "eval"} == {(eval_seeds(7, 1)[0], eval_seeds(7, 1)[0])}
    row = result["verdict"]["2"]
    assert row["held_out_mean_success_bc_hindsight"] == hindsight["held_out"]["success_rate"]
    assert row["bc_hindsight_beats_bc_beyond_intervals"] in (True, False)
    (shown,), problems = scan([tmp_path])
    labels = {(c.label, c.x_name) for c in shown.curves}
    assert problems == [] and ("BC + hindsight, 2 demos", "gradient steps") in labels


def test_fig4_names_its_extra_arms_when_given_an_unknown_one(capsys) -> None:
    with pytest.raises(SystemExit) as exited:
        main(["bench", "fig4", "--task", "reach", "--arms", "bc_hindsight,bc_magic"])
    assert exited.value.code == 2
    assert "unknown arm 'bc_magic'" in capsys.readouterr().err
