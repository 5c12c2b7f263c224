"""Each bench at a tiny size: its JSON has the figures it promises, and every ``targets`` boolean says what
the figures beside it say (the test recomputes each one from them). Timing itself is never judged here."""

from __future__ import annotations

import json

import pytest

from vrimit_tui.cli.main import main

RUN_FIGURES = {"epochs", "seconds", "cpu_seconds", "epochs_per_s_median", "epochs_per_s_per_round",
               "seconds_per_10k_epochs", "cpu_ms_per_epoch", "final_train_loss"}


def _bench(capsys, *argv: str) -> dict:
    assert main(["bench", *argv]) == 0
    return json.loads(capsys.readouterr().out)


def test_bench_loop_targets_agree_with_its_figures(capsys) -> None:
    result = _bench(capsys, "loop", "--seconds", "1", "--window", "0.5", "--rate", "200", "--modes", "default")
    (row,) = result["table"]
    mode = result["modes"]["default"]
    engine, reference = mode["engine"], mode["reference"]
    assert result["windows"] == 2 == len(engine["on_time_per_window"]) == len(reference["on_time_per_window"])
    assert engine["ticks"] > 0 and reference["ticks"] > 0 and engine["latency_samples"] > 0
    assert engine["period_ms"].keys() == {"p50", "p99", "max"} == reference["period_ms"].keys()
    assert engine["latency_ms"].keys() == {"p50", "p90", "p99", "max"}
    assert set(engine["compute_us"]) >= {"total", "sim", "ik"}
    assert (row["engine_on_time"], row["reference_on_time"], row["overrun_fraction"], row["latency_p99_ms"]) == (
        engine["on_time_fraction"], reference["on_time_fraction"], engine["overrun_fraction"],
        engine["latency_ms"]["p99"])
    total = engine["compute_us"]["total"]
    assert mode["targets"] == {
        "on_time_at_least_99.5_percent": engine["on_time_fraction"] >= 0.995,
        "on_time_at_least_reference": engine["on_time_fraction"] >= reference["on_time_fraction"],
        "overrun_below_0.1_percent": engine["overrun_fraction"] < 0.001,
        "latency_p99_below_2_ms": engine["latency_ms"]["p99"] < 2.0,
        "compute_p50_below_0.4_ms": total["p50"] < 400,
        "compute_p99_below_1_ms": total["p99"] < 1000,
    }


def test_bench_loop_with_saves_beside_the_loop_reports_them_and_its_targets_agree(capsys) -> None:
    result = _bench(capsys, "loop", "--seconds", "1.6", "--window", "0.8", "--rate", "200", "--modes", "default",
                    "--save-every", "0.5")
    saves = result["modes"]["default"]["saves"]
    engine = result["modes"]["default"]["engine"]
    assert saves["saved"] >= 2 and not saves["errors"] and result["save_every_s"] == 0.5
    assert result["store"] == {"episodes": saves["saved"], "saved_reported": saves["saved"], "damaged": [],
                               "each_saved_episode_once": True}
    assert saves["slots_during_saves"] + saves["slots_outside_saves"] == engine["ticks"] + engine["skipped_slots"]
    assert saves["on_time_all_slots"] == pytest.approx(engine["on_time_fraction"], abs=1e-4)
    assert saves["largest_tick_gap_during_save_ms"].keys() == {"p50", "max"}
    outside, points = saves["on_time_outside_saves"], saves["all_minus_outside_points"]
    if outside is not None:
        assert points == pytest.approx(100 * (saves["on_time_all_slots"] - outside), abs=1e-3)
    assert saves["targets"] == {
        "on_time_with_saves_within_half_a_point_of_outside_saves": points is not None and abs(points) <= 0.5,
        "largest_tick_gap_during_saves_at_most_5_ms": saves["largest_tick_gap_during_save_ms"]["max"] <= 5.0,
    }


def test_bench_store_targets_agree_with_its_figures(capsys) -> None:
    result = _bench(capsys, "store", "--episodes", "10", "--pairs", "4", "--tick-hz", "100", "--packet-hz", "10",
                    "--no-compact")
    save, listing = result["save_ms"], result["open_and_list"]
    assert result["episode"]["pairs"] == 4 and listing["episodes"] == 10 and result["compact"] is None
    assert save["all"].keys() == {"median", "p95", "max"} and result["rss_mb"]["from_to"] == [1, 10]
    assert result["targets"] == {
        "save_median_within_50_ms": save["all"]["median"] < save["budget_ms"] == 50.0,
        "open_and_list_within_1_s": listing["in_process_ms"] < listing["budget_ms"] == 1000.0,
        "cli_list_within_1_s": listing["cli_ok"] and listing["cli_subprocess_ms"] < listing["budget_ms"],
    }
    assert listing["cli_ok"] is True


def test_bench_eval_measures_both_loops_on_the_same_seeds_and_its_targets_agree(capsys) -> None:
    result = _bench(capsys, "eval", "--episodes", "2", "--task", "reach", "--workers", "2", "--world-robots", "2")
    reach = result["tasks"]["reach"]
    plain, parallel = reach["plain_loop"], reach["parallel"]
    assert plain["episodes"] == parallel["episodes"] == reach["outcomes_compared"] == 2
    assert "nothing is projected" in result["method"] and "projected" not in json.dumps(result["tasks"])
    assert reach["speedup_wall"] == round(plain["wall_s"] / parallel["wall_s"], 3)
    assert reach["fastest"] == ("parallel" if parallel["wall_s"] <= plain["wall_s"] else "plain")
    assert reach["outcomes_same"] == 2  # an episode's outcome depends on its seed alone
    # the 100-episode wall-time budget is judged only on 100 episodes
    assert result["targets"] == {"reach_parallel_outcomes_same_as_plain_loop": reach["outcomes_same"] == 2}


def test_bench_train_reports_both_baselines_and_its_target_agrees(capsys) -> None:
    result = _bench(capsys, "train", "--epochs", "20", "--baseline-epochs", "4", "--pairs", "64", "--rounds", "2")
    fast, torch_loop, loader = result["fast"], result["baseline_torch"], result["baseline_dataloader"]
    assert fast.keys() == torch_loop.keys() == loader.keys() == RUN_FIGURES
    assert (fast["epochs"], torch_loop["epochs"], loader["epochs"]) == (20, 4, 4)
    assert len(fast["epochs_per_s_per_round"]) == 2
    for name, run in (("vs_torch_loop", torch_loop), ("vs_dataloader", loader)):
        assert result["speedup"][name]["median"] == round(fast["epochs_per_s_median"] / run["epochs_per_s_median"], 2)
        assert result["speedup"][name]["cpu_time"] == round(run["cpu_ms_per_epoch"] / fast["cpu_ms_per_epoch"], 2)
    # one minibatch holds every pair: both baselines take the same full-batch Adam steps from the same weights
    assert torch_loop["final_train_loss"] == pytest.approx(loader["final_train_loss"], rel=1e-4)
    assert result["targets"] == {"10k_epochs_within_60_s": fast["seconds_per_10k_epochs"] <= 60.0}


def test_bench_headset_video_alternates_its_windows_and_its_target_agrees(capsys) -> None:
    result = _bench(capsys, "headset-video", "--seconds", "2", "--rounds", "2", "--neighbour", "--size", "160x120")
    assert result["rounds"] == 2
    for kind in ("without", "with", "neighbour"):
        assert len(result[f"on_time_{kind}"]) == 2 and all(0.0 <= v <= 1.0 for v in result[f"on_time_{kind}"])
    assert result["fps_delivered"] > 0 and result["frame_age_ms"].keys() == {"p50", "p99"}
    assert result["renderer_cpu_share"] > 0.0 and result["neighbour_cpu_share"] > 0.0
    assert result["on_time_ratio_with_to_without"] == round(
        result["on_time_with_median"] / result["on_time_without_median"], 5
    )
    assert result["targets"] == {
        "on_time_with_within_spread_without": result["on_time_with_median"] >= min(result["on_time_without"])
    }
