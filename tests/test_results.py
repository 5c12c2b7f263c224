"""Reading learning results back from disk: what the evaluation screen and `vrimit results` rely on."""

from __future__ import annotations

import json
from pathlib import Path

from vrimit_tui.cli.main import main
from vrimit_tui.learning.results import BEST_NOTE, load, scan
from vrimit_tui.paths import RUNS_ENV, runs_root


def _eval(epoch: int, rate: float) -> str:
    return json.dumps({"event": "eval", "epoch": epoch, "success_rate": rate, "successes": int(rate * 100),
                       "episodes": 100, "wilson_95": [max(0.0, rate - 0.1), min(1.0, rate + 0.1)]})


def _train_run(folder: Path, lines: list[str]) -> Path:
    folder.mkdir(parents=True)
    train = {"hidden": [256, 256], "members": 5, "parametrisation": "delta", "features": "tcp",
             "state_noise_rad": 0.02, "chunk": 5, "chunk_exec": 3, "gripper": "sample"}
    (folder / "run.json").write_text(json.dumps({"task": "pick_place", "demos": 49, "episodes": 100, "train": train}))
    (folder / "metrics.jsonl").write_text("\n".join(lines) + "\n")
    return folder


def test_a_train_run_killed_mid_write_keeps_its_evaluations(tmp_path: Path) -> None:
    lines = [_eval(500, 0.73), json.dumps({"event": "train", "epoch": 525, "loss": 0.1}), _eval(1000, 0.89)]
    folder = _train_run(tmp_path / "run", [*lines, '{"event": "ev'])
    result = load(folder)
    assert result is not None and result.task == "pick_place" and result.facts["demos"] == 49
    assert result.facts["model"] == ("MLP 256-256, ensemble of 5, delta, features tcp, noise 0.02 rad, chunk 5/3, "
                                     "gripper sample")
    (curve,) = result.curves
    assert curve.x == (500, 1000) and curve.success == (0.73, 0.89) and curve.best == (1000, 0.89)
    assert curve.low == (0.63, 0.79) and curve.first_reaching(0.8) == 1000 and curve.first_reaching(0.9) is None


def test_malformed_results_are_problems_with_a_reason_and_never_raise(tmp_path: Path) -> None:
    _train_run(tmp_path / "good", [_eval(500, 0.5)])
    _train_run(tmp_path / "garbled", ["not json", _eval(500, 0.5)])
    (tmp_path / "bad-fig4").mkdir()
    (tmp_path / "bad-fig4" / "fig4.json").write_text('{"config": {"task": "reach"}}')
    (tmp_path / "half-fig4").mkdir()
    (tmp_path / "half-fig4" / "fig4.json").write_text('{"config": ')
    (tmp_path / "unrelated").mkdir()
    (tmp_path / "a-file.txt").write_text("x")
    results, problems = scan([tmp_path, tmp_path / "missing"])
    assert [r.name for r in results] == ["good"]
    reasons = {p.path.name: p.reason for p in problems}
    assert set(reasons) == {"garbled", "bad-fig4", "half-fig4"}
    assert "line 1" in reasons["garbled"] and "summary" in reasons["bad-fig4"] and "fig4.json" in reasons["half-fig4"]


def test_runs_root_follows_the_environment() -> None:
    assert runs_root({}) == Path("runs")
    assert runs_root({RUNS_ENV: "/data/vrimit-runs"}) == Path("/data/vrimit-runs")


def test_results_command_lists_curves_and_says_where_nothing_is(tmp_path: Path, capsys) -> None:
    _train_run(tmp_path / "run-a", [_eval(500, 0.73), _eval(1000, 0.91)])
    assert main(["results", "--runs", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    assert "run-a  [train]" in out and "final 0.91" in out and "≥0.9 at 1000" in out
    assert main(["results", "--runs", str(tmp_path / "nowhere")]) == 0
    assert capsys.readouterr().out.startswith(f"no results under {tmp_path / 'nowhere'}")


def test_the_published_results_read_cleanly() -> None:
    published = Path(__file__).resolve().parents[1] / "docs" / "results"
    results, problems = scan([published])
    assert problems == [] and results
    for r in results:
        assert r.task in ("reach", "pick_place") and r.curves and all(c.x and len(c.x) == len(c.success)
                                                                       for c in r.curves)
        assert r.kind == "train" or (r.plot is not None and r.plot.stat().st_size > 1000)


def test_best_is_marked_selection_biased_and_shown_beside_the_held_out_test(tmp_path: Path, capsys) -> None:
    test = json.dumps({"event": "test", "epoch": 1000, "success_rate": 0.84, "successes": 84, "episodes": 100,
                       "wilson_95": [0.76, 0.9], "seeds": [2000000, 2000099], "checkpoint": "run-a/best.pt"})
    _train_run(tmp_path / "run-a", [_eval(500, 0.73), _eval(1000, 0.91), test])
    (result,), _ = scan([tmp_path])
    (curve,) = result.curves
    assert curve.best == (1000, 0.91) and curve.held_out == 0.84
    assert result.facts["held_out_test"]["seeds"] == [2000000, 2000099]

    assert main(["results", "--runs", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    assert "held-out 0.84  best* 0.91 @ 1000" in out and f"* {BEST_NOTE}" in out
    assert "seeds 2000000–2000099" in out
    assert main(["results", "--runs", str(tmp_path), "--json"]) == 0
    listed = json.loads(capsys.readouterr().out)
    shown = listed["results"][0]["curves"][0]
    assert shown["best"] == [1000, 0.91] and shown["best_selection_biased"] is True and shown["held_out"] == 0.84
    assert listed["notes"]["best"] == BEST_NOTE and "selection-biased" in BEST_NOTE
