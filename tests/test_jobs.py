"""Jobs: the specs are command lines the CLI takes, real augmentation and evaluation processes say what they
produced and are found again from disk by a fresh board (a new app), and a signal never reaches a process that
is not the job's. Training jobs, cancel and resume are driven from the jobs screen (test_ui_jobs)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path

import pytest
from store_helpers.episodes import make_episode

from vrimit_tui.cli.main import build_parser
from vrimit_tui.errors import ConfigError
from vrimit_tui.jobs.board import JobBoard
from vrimit_tui.jobs.process import cancel, is_running, process_start_ticks
from vrimit_tui.jobs.progress import ProgressLog, ProgressReader
from vrimit_tui.jobs.record import JobError, JobRecord, write_record
from vrimit_tui.jobs.specs import BEST_CHECKPOINT, TRAIN_CHECKPOINT, AugmentSpec, EvalSpec, TrainSpec
from vrimit_tui.jobs.status import JobWatcher
from vrimit_tui.learning import run as learning_run
from vrimit_tui.store.store import DemoStore
from vrimit_tui.waiting import wait_for

JOB_TIMEOUT_S = 120.0


@pytest.fixture(scope="module")
def demos(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("jobs") / "demos.zarr"
    with DemoStore.create(path) as store:
        for seed in range(6):
            store.append_episode(make_episode(seed))
    return path


def test_checkpoint_names_match_the_training_run() -> None:
    assert (TRAIN_CHECKPOINT, BEST_CHECKPOINT) == (learning_run.CHECKPOINT_NAME, learning_run.BEST_NAME)


def test_every_spec_is_a_command_line_the_cli_accepts(demos: Path, tmp_path: Path) -> None:
    parser = build_parser()
    for spec in (TrainSpec(demos, "reach", demos=3, preset="strong"), AugmentSpec(demos, "reach", per_state=2),
                 EvalSpec(Path("expert"), "reach", episodes=5)):
        args = parser.parse_args(spec.command(tmp_path / "run"))
        assert args.command == spec.kind
    with pytest.raises(ConfigError, match="no demo store at"):
        TrainSpec(tmp_path / "nowhere.zarr", "reach")
    with pytest.raises(ConfigError, match="epochs must be a whole number >= 1"):
        TrainSpec(demos, "reach", epochs=0)
    with pytest.raises(ConfigError, match="no such file"):
        EvalSpec(tmp_path / "missing.pt", "reach")


def test_a_pid_the_system_reused_is_never_signalled(tmp_path: Path) -> None:
    mine = process_start_ticks(os.getpid())
    assert mine is not None
    record = JobRecord(id="train-x", kind="train", task="reach", argv=("train",), folder=tmp_path / "j",
                       created_unix_s=time.time() - 60, pid=os.getpid(), pid_start_ticks=mine + 1)
    write_record(record)
    assert not is_running(record)
    with pytest.raises(JobError, match="not running"):
        cancel(record)
    assert JobWatcher(record).status().state == "died"


def test_a_job_killed_without_a_word_is_said_to_have_died(tmp_path: Path) -> None:
    proc = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(30)"])
    record = JobRecord(id="eval-x", kind="eval", task="reach", argv=("eval",), folder=tmp_path / "j",
                       created_unix_s=time.time(), pid=proc.pid, pid_start_ticks=process_start_ticks(proc.pid))
    write_record(record)
    assert JobWatcher(record).status().state == "running"
    proc.kill()
    proc.wait()
    assert JobWatcher(record).status().state == "died"


def test_the_progress_reader_never_takes_half_a_line(tmp_path: Path) -> None:
    path = tmp_path / "progress.jsonl"
    reader = ProgressReader(path)
    assert not reader.update()
    with ProgressLog(path) as log:
        log("train", 25, 100, loss=0.5)
    with path.open("a") as f:
        f.write('{"t": 1, "phase": "train", "done": 5')
    assert reader.update() and reader.latest.done == 25 and reader.losses == [(25, 0.5)]
    with path.open("a") as f:
        f.write('0, "total": 100, "loss": 0.25}\n')
    assert reader.update() and reader.latest.done == 50 and reader.losses == [(25, 0.5), (50, 0.25)]


def test_a_training_has_an_eta_from_its_first_chunk_and_adds_its_evaluations_once_one_is_timed(
        tmp_path: Path) -> None:
    path = tmp_path / "progress.jsonl"
    lines = [{"t": 100.0, "phase": "train", "done": 0, "total": 100, "eval_every": 50, "episodes": 10,
              "test_episodes": 20}]
    lines.append({"t": 102.0, "phase": "train", "done": 25, "total": 100, "loss": 0.5})
    path.write_text("".join(json.dumps(line) + "\n" for line in lines))
    reader = ProgressReader(path)
    reader.update()
    eta = reader.eta()
    assert eta is not None and eta.partial, "after the first chunk: the training part, evaluations not timed"
    assert eta.seconds == pytest.approx(75 * 2 / 25)
    later = [{"t": 104.0, "phase": "train", "done": 50, "total": 100, "loss": 0.4}]
    later += [{"t": 104.0 + 0.5 * k, "phase": "eval", "done": k, "total": 10, "epoch": 50} for k in range(1, 11)]
    later.append({"t": 111.0, "phase": "train", "done": 75, "total": 100, "loss": 0.3})
    with path.open("a") as f:
        f.write("".join(json.dumps(line) + "\n" for line in later))
    reader.update()
    eta = reader.eta()
    assert eta is not None and not eta.partial
    # 25 epochs at 2 s per 25 (the chunk after the evaluation counts from its end), then the evaluation at
    # epoch 100 and the 20 held-out rollouts at 0.5 s each.
    assert eta.seconds == pytest.approx(2.0 + 30 * 0.5)
    assert reader.eta(now_unix_s=112.0).seconds == pytest.approx(eta.seconds - 1.0)
    with path.open("a") as f:  # the last chunk: its evaluation and the held-out test are still to come
        f.write(json.dumps({"t": 113.0, "phase": "train", "done": 100, "total": 100, "loss": 0.2}) + "\n")
    reader.update()
    assert reader.eta().seconds == pytest.approx(30 * 0.5), "the evaluation at epoch 100, then the test"
    with path.open("a") as f:
        f.write("".join(json.dumps({"t": 113.0 + 0.5 * k, "phase": "eval", "done": k, "total": 10, "epoch": 100})
                        + "\n" for k in range(1, 11)))
        f.write(json.dumps({"t": 118.5, "phase": "test", "done": 1, "total": 20, "epoch": 100}) + "\n")
    reader.update()
    assert reader.eta().seconds == pytest.approx(19 * 0.5), "the test's rollouts left"


def test_augmentation_and_evaluation_jobs_say_what_they_produced(demos: Path, tmp_path: Path) -> None:
    board = JobBoard(tmp_path)
    aug = board.start(AugmentSpec(demos, "reach", per_state=1, stage1_epochs=25))
    ev = board.start(EvalSpec(Path("expert"), "reach", episodes=2))
    wait_for(lambda: not board.status(aug.id).active and not board.status(ev.id).active, JOB_TIMEOUT_S, "both jobs")
    augmented = board.status(aug.id, curves=True)
    assert augmented.state == "done", augmented.outcome
    assert augmented.outcome.startswith("48 augmented pairs from 48 demo pairs"), "4 successful demos × 12"
    assert [label for label, _x, _y in augmented.losses] == ["BC", "IBC"]
    with DemoStore.open(aug.run_dir / "augmented.zarr") as store:
        assert sum(i.n_pairs for i in store.episodes()) == 48
    evaluated = board.status(ev.id)
    assert evaluated.state == "done" and evaluated.outcome.startswith("success 1.00 (2/2)"), evaluated.outcome
    later = JobBoard(tmp_path).refresh()  # a new app instance finds both from their folders
    assert sorted((s.record.id, s.state) for s in later) == sorted([(aug.id, "done"), (ev.id, "done")])


def test_a_job_folder_without_a_readable_record_is_named_not_fatal(tmp_path: Path) -> None:
    from vrimit_tui.jobs.record import jobs_dir

    broken = jobs_dir(tmp_path) / "train-reach-broken"
    broken.mkdir(parents=True)
    (broken / "job.json").write_text('{"id": "train-reach-broken"')
    board = JobBoard(tmp_path)
    assert board.refresh() == []
    assert list(board.unreadable) == [broken] and "job.json" in board.unreadable[broken]
