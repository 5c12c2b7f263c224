"""Backends without Ray: the install hint, option checks, moving job folders between disks, resuming sweeps
and Figure 4 benches on this machine."""

from __future__ import annotations

import json
import sys
from dataclasses import replace
from pathlib import Path

import pytest
from ray_helpers import local_fig4, toy_store

from vrimit_tui.cli.main import main
from vrimit_tui.errors import ConfigError
from vrimit_tui.evaluation.transfer import install, pack, pack_contents, relocate, relocate_tree, unpack


def test_backend_ray_without_ray_says_how_to_install_it(monkeypatch, capsys) -> None:
    monkeypatch.setitem(sys.modules, "ray", None)  # `import ray` now fails, as where it is not installed
    code = main(["eval", "--policy", "random", "--task", "reach", "--episodes", "1", "--backend", "ray"])
    err = capsys.readouterr().err
    assert code == 1 and err.count("\n") == 1
    assert "needs Ray" in err and "pip install -e '.[ray]'" in err


def test_ray_options_need_the_ray_backend(capsys) -> None:
    code = main(["eval", "--policy", "random", "--task", "reach", "--episodes", "1", "--address", "auto"])
    assert code == 2 and "--backend ray" in capsys.readouterr().err


def test_a_job_folder_travels_packed_and_reads_as_if_it_ran_on_the_driver(tmp_path: Path) -> None:
    from vrimit_tui.learning.run import RunConfig, TrainRun
    from vrimit_tui.learning.train import TrainConfig

    store = toy_store(tmp_path / "demos", demos=2)
    copy = unpack(pack(store), tmp_path / "worker" / "in")  # the worker's copy of the store
    assert copy == tmp_path / "worker" / "in" / "demos" and copy.is_dir()
    work = tmp_path / "worker" / "out"
    run = TrainRun(RunConfig(store=copy, task="reach", out=work / "bc", eval_every=0,
                             train=TrainConfig(epochs=2, hidden=(8,))))
    run.run()
    driver = tmp_path / "driver" / "cell"
    (driver / "bc").mkdir(parents=True)
    (driver / "bc" / "stale.txt").write_text("from an earlier run")
    (driver / "keep.json").write_text("{}")
    mapping = {str(copy.resolve()): str(store.resolve()), str(work.resolve()): str(driver)}
    assert relocate_tree(work, mapping) == 2  # run.json and checkpoint.pt name the store
    assert install(pack_contents(work), driver) == ["bc"]

    assert json.loads((driver / "bc" / "run.json").read_text())["store"] == str(store.resolve())
    from vrimit_tui.learning.checkpoint import load_checkpoint

    assert load_checkpoint(driver / "bc" / "checkpoint.pt").payload["sources"]["demos"]["store"] == str(
        store.resolve())
    assert not (driver / "bc" / "stale.txt").exists() and (driver / "keep.json").exists()
    assert relocate({"a": [f"{work.resolve()}/bc/x.pt", "/elsewhere"], "b": (str(work.resolve()) + "x",)},
                    mapping) == {"a": [f"{driver}/bc/x.pt", "/elsewhere"], "b": (str(work.resolve()) + "x",)}


def test_fig4_refuses_to_mix_cells_of_other_settings() -> None:
    from ray_helpers import fig4_config

    from vrimit_tui.learning.fig4 import run_fig4

    store, reference = local_fig4()
    out = Path(reference["json"]).parent
    before = (out / "fig4.json").read_bytes()
    with pytest.raises(ConfigError, match="epochs"):
        run_fig4(replace(fig4_config(store, out), epochs=6))
    assert (out / "fig4.json").read_bytes() == before
    assert sorted(p.name for p in (out / "n2-seed0").glob("*.cell.json")) == [
        "bc.cell.json", "bc_aug.cell.json", "bc_equal_steps.cell.json"]


def test_sweep_resumes_and_checks_its_grid(tmp_path: Path, capsys) -> None:
    store = toy_store(tmp_path / "demos", demos=2)
    argv = ["sweep", "--store", str(store), "--task", "reach", "--demos", "1,2", "--vary", "lr", "1e-3",
            "--epochs", "2", "--eval-every", "2", "--episodes", "1", "--test-episodes", "0", "--workers", "1",
            "--runs", str(tmp_path / "runs")]
    assert main(argv) == 0
    out, err = capsys.readouterr()
    assert "paper-n1-s0-lr1e-3" in out and "paper-n2-s0-lr1e-3" in out and err.count(": training") == 2
    assert main([*argv, "--json"]) == 0
    out, err = capsys.readouterr()
    summary = json.loads(out)
    assert "2 of 2 points already finished" in err and ": training" not in err
    assert summary["complete"] and [p["grid"]["demos"] for p in summary["points"]] == [1, 2]
    assert summary["points"][1]["final"]["epoch"] == 2 and summary["points"][1]["held_out"] is None
    results = json.loads((tmp_path / "runs" / "sweep-reach.sweep.json").read_text())
    assert results["points"] == summary["points"]

    for bad, says in ((["--vary", "dropout", "0.1"], "--vary takes one of"), (["--vary", "lr", "fast"], "lr"),
                      (["--demos", "9"], "holds 2 usable")):
        code = main([*argv, *bad])
        err = capsys.readouterr().err
        assert code != 0 and err.startswith("vrimit: error:") and says in err, (bad, err)
