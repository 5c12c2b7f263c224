"""The Ray backend on a real local Ray (2 CPUs): evaluation, Figure 4 and sweeps give the local backend's results,
inputs and outputs travel through the object store, a killed worker changes nothing, a restart skips what finished."""

from __future__ import annotations

import json
import shutil
from dataclasses import replace
from pathlib import Path

import pytest
from ray_helpers import RAY_INIT, Killer, fig4_config, local_fig4, outcomes, toy_store

ray = pytest.importorskip("ray")

from vrimit_tui.cli.main import main  # noqa: E402
from vrimit_tui.evaluation.backends import LocalBackend  # noqa: E402
from vrimit_tui.evaluation.ray_backend import RayBackend, _episodes_on_worker, _job_on_worker  # noqa: E402
from vrimit_tui.learning.checkpoint import CHECKPOINTS, load_checkpoint  # noqa: E402
from vrimit_tui.tasks.seeds import eval_seeds  # noqa: E402


@pytest.fixture(scope="module")
def ray_session():
    """One Ray instance for the whole module: starting one costs seconds."""
    ray.init(address="local", num_cpus=2, **RAY_INIT)
    yield RayBackend()
    ray.shutdown()


@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory) -> Path:
    """A (barely) trained BC checkpoint of the toy reach demos."""
    from vrimit_tui.learning.run import RunConfig, TrainRun
    from vrimit_tui.learning.train import TrainConfig

    root = tmp_path_factory.mktemp("ckpt")
    store = toy_store(root / "demos", demos=2)
    run = TrainRun(RunConfig(store=store, task="reach", out=root / "run", eval_every=0,
                             train=TrainConfig(epochs=3, hidden=(32, 32))))
    run.run()
    return run.checkpoint_path


def test_eval_on_ray_gives_the_local_outcomes(ray_session: RayBackend, checkpoint: Path, tmp_path: Path,
                                              capsys) -> None:
    seeds = eval_seeds(0, 5)
    for policy in (str(checkpoint), "random"):
        local, local_steps = LocalBackend(1).run_episodes("reach", policy, seeds, checkpoints=CHECKPOINTS)
        remote, remote_steps = ray_session.run_episodes("reach", policy, seeds, checkpoints=CHECKPOINTS)
        assert [o.to_json() for o in remote] == [o.to_json() for o in local] and remote_steps == local_steps
    # The command line: the checkpoint reaches the workers as bytes, not as a path on this disk.
    moved = tmp_path / "policy.pt"
    shutil.copyfile(checkpoint, moved)
    argv = ["eval", "--policy", str(moved), "--task", "reach", "--episodes", "5", "--json"]
    assert main([*argv, "--workers", "1"]) == 0
    on_local = json.loads(capsys.readouterr().out)
    assert main([*argv, "--backend", "ray"]) == 0
    on_ray = json.loads(capsys.readouterr().out)
    assert on_ray["backend"] == "ray" and on_ray["workers"] == 2
    assert on_ray["outcomes"] == on_local["outcomes"] and on_ray["success_rate"] == on_local["success_rate"]


def test_a_ray_task_of_a_missing_checkpoint_fails_with_a_one_line_error(ray_session: RayBackend, tmp_path: Path,
                                                                        capsys) -> None:
    bad = tmp_path / "broken.pt"
    bad.write_bytes(b"PK\x03\x04 not really a checkpoint")
    assert main(["eval", "--policy", str(bad), "--task", "reach", "--episodes", "2", "--backend", "ray"]) == 1
    err = capsys.readouterr().err
    assert err.startswith("vrimit: error:") and "broken.pt" in err and err.count("\n") == 1


def test_fig4_on_ray_equals_local_survives_killed_workers_and_resumes(ray_session: RayBackend,
                                                                      tmp_path: Path) -> None:
    from vrimit_tui.learning.fig4 import run_fig4

    reference_store, reference = local_fig4()
    store = Path(shutil.copytree(reference_store, tmp_path / "demos"))
    away = tmp_path / "demos-away"

    def take_the_store_away(message: str) -> None:
        # Once the first cell has started, its inputs are in the object store: no worker may need this disk.
        if store.exists():
            store.rename(away)

    out = tmp_path / "fig4-ray"
    killers = [Killer(f"ray::{_job_on_worker.__name__}"), Killer(f"ray::{_episodes_on_worker.__name__}")]
    for k in killers:
        k.start()
    result = run_fig4(fig4_config(store, out), log=take_the_store_away, backend=ray_session)
    killed = [k.stop() for k in killers]
    away.rename(store)
    assert all(killed), f"a worker of each kind should have been killed mid-task, killed {killed}"

    assert outcomes(result) == outcomes(reference)
    saved = json.loads((out / "fig4.json").read_text())
    assert saved["complete"] and saved["cells_done"] == saved["cells_planned"] == 3
    assert len(saved["cells"]) == 1 and outcomes(saved) == outcomes(reference)
    # What came back reads as if it had run here: the paths in it are this machine's, not the workers'.
    cell = out / "n2-seed0"
    assert json.loads((cell / "bc_aug" / "run.json").read_text())["augmented"] == str(cell / "augmented")
    sources = load_checkpoint(cell / "bc_aug" / "checkpoint.pt").payload["sources"]
    assert sources["demos"]["store"] == str(store.resolve()) and sources["augmented"]["store"] == str(
        (cell / "augmented").resolve())
    assert result["cells"][0]["augmentation"]["demo_store"] == str(store.resolve())

    # A restarted driver runs only what did not finish.
    (cell / "bc_equal_steps.cell.json").unlink()
    messages: list[str] = []
    again = run_fig4(fig4_config(store, out), log=messages.append, backend=ray_session)
    started = [m for m in messages if m.startswith("n=2 seed=0:")]
    assert started == ["n=2 seed=0: pure BC at equal gradient steps"], messages
    assert outcomes(again) == outcomes(reference)


def test_sweep_on_ray_equals_local(ray_session: RayBackend, tmp_path: Path, capsys) -> None:
    store = toy_store(tmp_path / "demos", demos=2)
    argv = ["sweep", "--store", str(store), "--task", "reach", "--seeds", "0,1", "--vary", "hidden", "16,16",
            "--epochs", "4", "--eval-every", "2", "--episodes", "2", "--test-episodes", "2", "--json"]
    assert main([*argv, "--runs", str(tmp_path / "local"), "--workers", "1"]) == 0
    local = json.loads(capsys.readouterr().out)
    assert main([*argv, "--runs", str(tmp_path / "ray"), "--backend", "ray"]) == 0
    remote = json.loads(capsys.readouterr().out)

    def strip(summary: dict) -> list[dict]:
        return [{k: v for k, v in p.items() if k not in ("wall_s", "folder")} for p in summary["points"]]

    assert remote["backend"] == "ray" and remote["complete"] and strip(remote) == strip(local)
    assert [p["label"] for p in remote["points"]] == ["paper-nall-s0-hidden16x16", "paper-nall-s1-hidden16x16"]
    folder = tmp_path / "ray" / "sweep-reach-paper-nall-s0-hidden16x16"
    assert json.loads((folder / "run.json").read_text())["store"] == str(store.resolve())
    assert load_checkpoint(folder / "best.pt").payload["sources"]["demos"]["store"] == str(store.resolve())


def test_under_shared_folders_workers_use_the_files_in_place(ray_session: RayBackend, checkpoint: Path,
                                                             tmp_path: Path) -> None:
    from vrimit_tui.errors import VrimitError
    from vrimit_tui.learning.run import RunConfig, TrainRun
    from vrimit_tui.learning.sweep import SweepConfig, SweepPoint, run_sweep
    from vrimit_tui.learning.train import TrainConfig

    # A checkpoint rewritten in place (as a training run does) is the new policy, not the one a worker kept.
    other = TrainRun(RunConfig(store=toy_store(tmp_path / "other-demos", demos=2), task="reach", out=tmp_path / "b",
                               eval_every=0, train=TrainConfig(epochs=3, hidden=(32, 32), seed=7)))
    other.run()
    shared = RayBackend(shared=(tmp_path,))
    seeds = eval_seeds(0, 2)
    policy = tmp_path / "policy.pt"
    for source in (checkpoint, other.checkpoint_path):
        shutil.copyfile(source, policy)
        on_ray, _ = shared.run_episodes("reach", str(policy), seeds, checkpoints=CHECKPOINTS)
        here, _ = LocalBackend(1).run_episodes("reach", str(source), seeds, checkpoints=CHECKPOINTS)
        assert [o.to_json() for o in on_ray] == [o.to_json() for o in here]

    store = toy_store(tmp_path / "demos", demos=2)
    point = SweepPoint("p", TrainConfig(epochs=2, hidden=(8,)))
    config = SweepConfig(store=store, task="reach", root=tmp_path / "runs", name="s", points=(point,), eval_every=2,
                         episodes=1, test_episodes=0)
    local = run_sweep(config, backend=LocalBackend(1))
    in_place = run_sweep(replace(config, name="t"), backend=shared)
    assert [{k: v for k, v in p.items() if k not in ("wall_s", "folder")} for p in in_place["points"]] == [
        {k: v for k, v in p.items() if k not in ("wall_s", "folder")} for p in local["points"]]

    def take_the_store_away(message: str) -> None:
        if store.exists():
            store.rename(tmp_path / "away")

    with pytest.raises(VrimitError, match="no demo store"):  # read where it lies, so gone once it is moved
        run_sweep(replace(config, name="u"), log=take_the_store_away, backend=shared)


def test_bench_backends_json(ray_session: RayBackend, capsys) -> None:
    assert main(["bench", "backends", "--episodes", "1,2", "--rounds", "1", "--workers", "1"]) == 0
    result = json.loads(capsys.readouterr().out)
    assert result["same_outcomes"] is True and result["ray_cpus"] == 2
    assert set(result["s_per_episode"]) == set(result["fixed_s_per_evaluation"]) == {"local", "ray"}
    assert isinstance(result["ray_overhead_s_per_episode"], float)
