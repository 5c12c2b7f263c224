"""Stopping long commands: Ctrl-C during an evaluation (in `eval` and inside `train`), SIGTERM of the engine.

Each test runs the real `vrimit` in a subprocess and signals it as a terminal or `kill` would.
"""

from __future__ import annotations

import json
import os
import pty
import select
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
from processes import children, descendants, sigint_at_default
from store_helpers.toy import toy_demo_store

from vrimit_tui.learning.checkpoint import load_checkpoint

REPO = Path(__file__).resolve().parents[1]


def _start(*args: str) -> tuple[subprocess.Popen[str], list[str]]:
    """`vrimit ARGS` in a session of its own (so a signal to its group is a terminal's Ctrl-C); its
    stderr lines gather in the returned list as they come."""
    proc = subprocess.Popen([sys.executable, "-m", "vrimit_tui", *args], cwd=REPO, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, start_new_session=True,
                            preexec_fn=sigint_at_default)
    lines: list[str] = []
    threading.Thread(target=lambda: lines.extend(proc.stderr), daemon=True).start()
    return proc, lines


def _wait_for(predicate, proc: subprocess.Popen[str], lines: list[str], timeout_s: float = 120.0) -> None:
    deadline = time.monotonic() + timeout_s
    while not predicate() and proc.poll() is None and time.monotonic() < deadline:
        time.sleep(0.05)
    assert predicate(), f"rc {proc.poll()}, stderr: {''.join(lines)}"


def _ended(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except FileNotFoundError:
        return True
    return state in ("Z", "X")


def _finish(proc: subprocess.Popen[str], timeout_s: float = 60.0) -> str:
    try:
        out, _ = proc.communicate(timeout=timeout_s)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.communicate()
    return out


@pytest.fixture(scope="module")
def toy_store(tmp_path_factory) -> Path:
    return toy_demo_store(tmp_path_factory.mktemp("interrupt") / "demos.zarr", 3, seed=1)


def test_one_ctrl_c_ends_an_evaluation_and_its_workers_with_the_partial_result() -> None:
    proc, lines = _start("eval", "--policy", "random", "--task", "reach", "--episodes", "5000", "--workers", "2",
                         "--time-limit", "0.5", "--json")
    try:
        _wait_for(lambda: any("10/5000 episodes" in line for line in lines), proc, lines)
        workers = children(proc.pid)
        os.killpg(proc.pid, signal.SIGINT)  # what Ctrl-C in a terminal sends: to the command and its workers
    finally:
        out = _finish(proc)
    assert proc.returncode == 130, "".join(lines)
    result = json.loads(out)
    assert result["interrupted"] is True and result["planned"] == 5000
    assert 10 <= result["episodes"] < 5000 == result["last_seed"] - result["first_seed"] + 1
    seeds = [o["seed"] for o in result["outcomes"]]
    assert len(seeds) == result["episodes"] and seeds == sorted(seeds)
    assert result["success_rate"] is not None and len(result["wilson_95"]) == 2
    assert workers and all(_ended(pid) for pid in workers)
    assert "Traceback" not in "".join(lines)


def test_one_ctrl_c_during_a_training_evaluation_stops_it_and_keeps_the_checkpoint(
        toy_store: Path, tmp_path: Path) -> None:
    run_dir = tmp_path / "run"
    proc, lines = _start("train", "--store", str(toy_store), "--task", "reach", "--epochs", "100000",
                         "--eval-every", "25", "--checkpoint-every", "0", "--episodes", "5000", "--workers", "1",
                         "--out", str(run_dir), "--json")
    try:
        # The evaluation writes the checkpoint it rolls out, then runs 5000 episodes of the untrained policy.
        _wait_for((run_dir / "checkpoint.pt").exists, proc, lines)
        time.sleep(1.0)
        os.kill(proc.pid, signal.SIGINT)
    finally:
        out = _finish(proc)
    assert proc.returncode == 130, "".join(lines)
    summary = json.loads(out.strip().splitlines()[-1])
    cut = summary["cut_short"]
    assert summary["interrupted"] is True and summary["epoch"] == 25 and summary["evaluations"] == []
    assert cut["event"] == "eval" and cut["epoch"] == 25 and cut["planned"] == 5000 and cut["episodes"] < 5000
    # The cut-short evaluation is not a point of the curve and picked no best checkpoint.
    events = [json.loads(line)["event"] for line in (run_dir / "metrics.jsonl").read_text().splitlines()]
    assert "eval" not in events and not (run_dir / "best.pt").exists()
    assert load_checkpoint(run_dir / "checkpoint.pt", kind="train").epoch == 25


@pytest.mark.parametrize("mode", ["live", "headless"])
def test_sigterm_ends_the_engine_as_ctrl_c_does(mode: str) -> None:
    extra = ["--headless"] if mode == "headless" else []
    proc, lines = _start("engine", *extra, "--synthetic", "circle", "--listen", "127.0.0.1:0")
    try:
        if mode == "headless":
            _wait_for(lambda: any("listening on" in line for line in lines), proc, lines)
        else:  # the engine's own process is up once the forkserver has forked it
            _wait_for(lambda: len(descendants(proc.pid)) >= 2, proc, lines)
        time.sleep(1.0)
        children = descendants(proc.pid)
        proc.send_signal(signal.SIGTERM)
    finally:
        out = _finish(proc)
    err = "".join(lines)
    assert proc.returncode == 0, err
    assert "leaked shared_memory" not in err and "Traceback" not in err
    assert all(_ended(pid) for pid in children)
    if mode == "headless":
        assert out.startswith("ticks ")


def test_ctrl_c_in_a_terminal_leaves_the_engine_panel_drawn_once() -> None:
    """The terminal echoes "^C" after the panel; a panel as wide as the terminal made that wrap, and the
    final redraw then left a second title line above it."""
    import fcntl
    import struct
    import termios

    import pyte

    columns, rows = 100, 40
    argv = [sys.executable, "-m", "vrimit_tui", "engine", "--synthetic", "circle", "--listen", "127.0.0.1:0"]
    env = {**os.environ, "COLUMNS": str(columns), "LINES": str(rows)}
    pid, fd = pty.fork()
    if pid == 0:  # the child, on the pseudo-terminal: nothing but exec (the test process has threads)
        os.chdir(REPO)
        os.execve(sys.executable, argv, env)
    fcntl.ioctl(fd, termios.TIOCSWINSZ, struct.pack("HHHH", rows, columns, 0, 0))
    output, sent, deadline = b"", False, time.monotonic() + 120
    while time.monotonic() < deadline:
        if not sent and output.count(b"ENGAGED") >= 3:  # a few frames with the hand streaming
            os.write(fd, b"\x03")  # Ctrl-C typed at the terminal
            sent = True
        if select.select([fd], [], [], 0.2)[0]:
            try:
                chunk = os.read(fd, 65536)
            except OSError:  # the child closed the terminal
                break
            if not chunk:
                break
            output += chunk
    if not sent or time.monotonic() >= deadline:
        os.kill(pid, signal.SIGKILL)
    _, status = os.waitpid(pid, 0)
    screen = pyte.Screen(columns, rows)
    pyte.ByteStream(screen).feed(output)
    text = "\n".join(screen.display)
    assert sent and os.waitstatus_to_exitcode(status) == 0, text
    assert text.count("vrimit engine") == 1 and "packets" in text, text
