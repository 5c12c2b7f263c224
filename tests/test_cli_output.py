"""What a person reads from the command line: summaries, refusals, damaged checkpoints, what a run trained on."""

from __future__ import annotations

import json
import os
import re
import socket
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from store_helpers.episodes import make_episode
from store_helpers.toy import toy_demo_store

from vrimit_tui.cli.commands.engine import _print_summary
from vrimit_tui.cli.main import main
from vrimit_tui.engine.engine import Engine, EngineConfig
from vrimit_tui.engine.runlog import RunLog
from vrimit_tui.hand.receiver import ReceiverConfig
from vrimit_tui.store.plot import plot_joints
from vrimit_tui.store.store import DemoStore


@pytest.fixture(scope="module")
def toy_store(tmp_path_factory) -> Path:
    """Four kept successful demos, then one discarded and one failed."""
    return toy_demo_store(tmp_path_factory.mktemp("output") / "demos.zarr", 6, seed=2, failed={5}, discarded={4})


@pytest.fixture(scope="module")
def trained(toy_store: Path, tmp_path_factory) -> Path:
    """A finished run with one evaluation, so that it holds checkpoint.pt and best.pt."""
    run_dir = tmp_path_factory.mktemp("trained") / "run"
    assert main(["train", "--store", str(toy_store), "--task", "reach", "--epochs", "2", "--eval-every", "2",
                 "--episodes", "1", "--workers", "1", "--out", str(run_dir)]) == 0
    return run_dir


def _free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_train_says_which_demos_it_used_and_which_it_left_out_and_why(toy_store: Path, tmp_path: Path,
                                                                      capsys) -> None:
    run_dir = tmp_path / "run"
    assert main(["train", "--store", str(toy_store), "--task", "reach", "--demos", "3", "--epochs", "2",
                 "--eval-every", "0", "--out", str(run_dir), "--json"]) == 0
    out, err = capsys.readouterr()
    summary = json.loads(out)
    left_out = {"failed": ["ep-00006"], "discarded": ["ep-00005"], "beyond_demos": ["ep-00004"]}
    assert summary["demo_ids"] == ["ep-00001", "ep-00002", "ep-00003"] and summary["left_out"] == left_out
    described = json.loads((run_dir / "run.json").read_text())
    assert described["demos"] == 3 and described["demo_pairs"] == summary["demo_pairs"] > 0
    assert described["left_out"] == left_out
    assert (f"training on 3 demos ({summary['demo_pairs']} pairs)" in err and "1 failed" in err
            and "1 discarded (ep-00005)" in err and "1 beyond --demos (ep-00004)" in err)
    # a resumed run knows what its start left out
    assert main(["train", "--store", str(toy_store), "--task", "reach", "--epochs", "3", "--eval-every", "0",
                 "--out", str(run_dir), "--resume", "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["left_out"] == left_out


def test_train_refuses_zero_epochs(toy_store: Path, tmp_path: Path, capsys) -> None:
    with pytest.raises(SystemExit) as exc:
        main(["train", "--store", str(toy_store), "--task", "reach", "--epochs", "0", "--out", str(tmp_path / "r")])
    assert exc.value.code == 2 and "epochs must be in [1," in capsys.readouterr().err
    assert not (tmp_path / "r").exists()


def test_checkpoint_and_best_get_the_same_mode(trained: Path) -> None:
    umask = os.umask(0)
    os.umask(umask)
    modes = {name: (trained / name).stat().st_mode & 0o777 for name in ("checkpoint.pt", "best.pt")}
    assert modes == {"checkpoint.pt": 0o666 & ~umask, "best.pt": 0o666 & ~umask}


def _damaged_copies(ckpt: Path, folder: Path) -> dict[str, Path]:
    data = ckpt.read_bytes()
    middle = bytearray(data)
    middle[len(data) // 2: len(data) // 2 + 64] = bytes(64)  # torch itself loads this without a word
    copies = {"half": data[: len(data) // 2], "head": data[:100], "empty": b"", "middle": bytes(middle),
              "text": b"not a model\n"}
    folder.mkdir()
    for name, content in copies.items():
        (folder / f"{name}.pt").write_bytes(content)
    return {name: folder / f"{name}.pt" for name in copies}


def test_every_damaged_checkpoint_gets_one_message_and_one_exit_status(trained: Path, tmp_path: Path,
                                                                       capsys) -> None:
    for name, path in _damaged_copies(trained / "checkpoint.pt", tmp_path / "bad").items():
        rc = main(["eval", "--policy", str(path), "--task", "reach", "--episodes", "1", "--workers", "1"])
        err = capsys.readouterr().err
        assert rc == 1 and err.startswith(f"vrimit: error: {path} is damaged or truncated: "), (name, err)
        assert err.count("\n") == 1 and "Traceback" not in err, (name, err)


def test_resuming_a_truncated_checkpoint_gets_the_same_message(toy_store: Path, trained: Path, tmp_path: Path,
                                                               capsys) -> None:
    run_dir = tmp_path / "run"
    run_dir.mkdir()
    data = (trained / "checkpoint.pt").read_bytes()
    (run_dir / "checkpoint.pt").write_bytes(data[: len(data) // 3])
    rc = main(["train", "--store", str(toy_store), "--task", "reach", "--out", str(run_dir), "--resume"])
    err = capsys.readouterr().err
    assert rc == 1 and err == f"vrimit: error: {run_dir / 'checkpoint.pt'} is damaged or truncated: " \
                              "it is not a whole checkpoint archive (a file `vrimit train` writes)\n"


def test_collect_refuses_a_store_of_another_task_before_recording(tmp_path: Path, capsys) -> None:
    path = tmp_path / "reach.zarr"
    with DemoStore.open(path, writable=True, create=True) as store:
        store.append_episode(make_episode(1))
    rc = main(["collect", "--task", "pick_place", "--episodes", "1", "--store", str(path)])
    err = capsys.readouterr().err
    assert rc != 0 and err == f"vrimit: error: {path} holds reach demos; use another --store for pick_place\n"
    with DemoStore.open(path) as store:
        assert len(store.episodes()) == 1


def test_send_into_nothing_says_so_once_and_keeps_sending(capsys) -> None:
    port = _free_udp_port()
    assert main(["send", "--to", f"127.0.0.1:{port}", "--duration", "0.4", "--rate", "60"]) == 0
    out, err = capsys.readouterr()
    assert err.count("nothing listens there") == 1
    sent, samples, refused = map(int, re.search(r"sent (\d+) of (\d+) .* (\d+) refused", out).groups())
    assert refused > 0 and sent > 1 and sent + refused == samples == 24
    assert main(["send", "--to", f"127.0.0.1:{port}", "--duration", "0.2", "--json"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["refused"] > 0 and summary["last_send_error"] == "Connection refused"


def test_headless_engine_summary_reads_without_python_reprs(capsys) -> None:
    assert main(["engine", "--headless", "--duration", "0.5", "--listen", "127.0.0.1:0"]) == 0
    out = capsys.readouterr().out
    assert "never engaged; TCP at the end (+" in out and "dropped: none" in out
    assert not re.search(r"None|True|False|[{}\[\]']", out), out


def test_results_say_the_same_of_an_absent_and_an_empty_runs_folder(tmp_path: Path, capsys) -> None:
    said = []
    for folder in (tmp_path / "absent", tmp_path / "empty"):
        if folder.name == "empty":
            folder.mkdir()
        assert main(["results", "--runs", str(folder)]) == 0
        said.append(capsys.readouterr().out.replace(str(folder), "DIR"))
    assert said[0] == said[1] and said[0].startswith("no results under DIR")


def test_demos_restore_says_when_an_episode_was_already_kept(tmp_path: Path, capsys) -> None:
    path = tmp_path / "demos.zarr"
    with DemoStore.open(path, writable=True, create=True) as store:
        store.append_episode(make_episode(1))
        store.append_episode(make_episode(2))
        store.discard("ep-00002")
    assert main(["demos", "restore", "ep-00001", "ep-00002", "--store", str(path)]) == 0
    assert capsys.readouterr().out.splitlines() == ["ep-00001 was already kept", "restored ep-00002"]
    assert main(["demos", "discard", "ep-00001", "--store", str(path), "--json"]) == 0
    assert json.loads(capsys.readouterr().out) == {"discarded": ["ep-00001"], "already_discarded": []}


def test_demos_replay_explains_its_step_count_against_the_recorded_ticks(tmp_path: Path, capsys) -> None:
    path = tmp_path / "demos.zarr"
    with DemoStore.open(path, writable=True, create=True) as store:
        store.append_episode(make_episode(1))  # ticks at 200 Hz, replayed at 500 Hz
        ticks = store.info("ep-00001").n_ticks
    assert main(["demos", "replay", "ep-00001", "--store", str(path)]) == 0
    first = capsys.readouterr().out.splitlines()[0]
    steps = int(re.search(r"in (\d+) physics steps at 500 Hz", first).group(1))
    assert steps != ticks and f"({ticks} ticks recorded over that time" in first


def test_the_plot_legend_sits_under_the_plot_and_plain_curves_carry_their_digit() -> None:
    ep = make_episode(3)
    ep = replace(ep, traj_q_rad=ep.traj_q_rad + 2.0 * np.arange(6))  # six curves apart, none hides another
    lines = plot_joints(ep, width=70, height=30).splitlines()
    assert lines[-1].split() == ["1", "q1", "2", "q2", "3", "q3", "4", "q4", "5", "q5", "6", "q6"]
    inside = [m.group(1) for m in (re.match(r"^\s*[-\d.]*[┤│](.*)│\s*$", line) for line in lines) if m]
    assert inside and not any("q1" in row for row in inside)
    assert all(any(str(j) in row for row in inside) for j in range(1, 7))


def test_bench_says_when_it_starts_and_ends(capsys) -> None:
    assert main(["bench", "filter", "--seconds", "3", "--other-seeds", "1"]) == 0
    out, err = capsys.readouterr()
    assert json.loads(out)["kalman"]
    assert err.startswith("bench filter: running") and re.search(r"bench filter: done in [\d.]+ s\n$", err)


def test_a_headless_run_stopped_within_its_first_ticks_still_prints_its_summary(capsys) -> None:
    """SIGTERM right after the start leaves a loop log of under two ticks, which has no rates to print."""
    with Engine(replace(EngineConfig(), receiver=ReceiverConfig(port=0))) as engine:
        engine.log = RunLog()  # as the headless command keeps it
        engine.tick()
        _print_summary(engine.summary())
    out = capsys.readouterr().out
    assert out.startswith("ticks 1, 0 overruns"), out
