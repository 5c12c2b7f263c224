"""The README's run command as an operator over SSH meets it: `vrimit --synthetic` in an 80×24 tmux pane,
read with capture-pane and driven with send-keys (letter keys only)."""

from __future__ import annotations

import os
import shutil
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

from vrimit_tui.engine.process import INTERRUPTED_LABEL
from vrimit_tui.store.store import DemoStore

REPO = Path(__file__).resolve().parents[1]
START_TIMEOUT_S = 120.0

pytestmark = pytest.mark.skipif(shutil.which("tmux") is None and os.environ.get("CI") != "true",
                                reason="tmux is not installed (.ci/run installs it)")


class Pane:
    """One tmux server of its own (its own socket), one 80×24 pane running ``command``."""

    def __init__(self, command: str, socket_name: str) -> None:
        self.tmux = ["tmux", "-L", socket_name]
        subprocess.run([*self.tmux, "new-session", "-d", "-s", "op", "-x", "80", "-y", "24", command], check=True)

    def text(self) -> str:
        return subprocess.run([*self.tmux, "capture-pane", "-p", "-t", "op"], capture_output=True, text=True).stdout

    def keys(self, *keys: str) -> None:
        subprocess.run([*self.tmux, "send-keys", "-t", "op", *keys], check=True)

    def wait_for(self, *needles: str, timeout_s: float) -> str:
        deadline = time.monotonic() + timeout_s
        text = ""
        while time.monotonic() < deadline:
            text = self.text()
            if all(n in text for n in needles):
                return text
            time.sleep(0.2)
        raise AssertionError(f"{needles} never appeared; the pane shows:\n{text}")

    def kill(self) -> None:
        subprocess.run([*self.tmux, "kill-server"], capture_output=True)


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def joint_lines(text: str) -> list[str]:
    return [line for line in text.splitlines() if any(f"j{k} " in line for k in range(1, 7))]


def launch(tmp_path: Path, name: str) -> tuple[Pane, Path]:
    rc = tmp_path / "rc"
    command = (f"cd {REPO} && VRIMIT_RUNS={tmp_path} TERM=xterm-256color {sys.executable} -m vrimit_tui "
               f"--synthetic --listen 127.0.0.1:{free_udp_port()} --no-viewer; echo $? > {rc}")
    return Pane(command, f"{name}-{os.getpid()}"), rc


def show_hand_panel(pane: Pane) -> None:
    """At 80×24 the side panel opens on the guide; ``l`` turns it to the hand panel, which shows the clutch."""
    pane.wait_for("Guide", timeout_s=START_TIMEOUT_S)
    pane.keys("l")


def test_live_joints_change_between_captures_and_q_quits_with_status_0(tmp_path: Path) -> None:
    pane, rc = launch(tmp_path, "vrimit-quit")
    try:
        show_hand_panel(pane)
        pane.wait_for("tracked", "ENGAGED", "j6", timeout_s=START_TIMEOUT_S)
        first = joint_lines(pane.text())
        pane.keys("r")  # the synthetic operator reaches once a recording runs
        pane.wait_for("● REC", timeout_s=20)  # else q below finds no demo to ask about, and quits at once
        deadline = time.monotonic() + 10
        while joint_lines(pane.text()) == first and time.monotonic() < deadline:
            time.sleep(0.3)
        assert joint_lines(pane.text()) != first, "the joint values did not change while the hand moved"
        pane.keys("q")  # a demo is being recorded: the app asks, and x discards it, then quits
        pane.wait_for("discard it, then quit", timeout_s=10)
        pane.keys("x")
        deadline = time.monotonic() + 30
        while not rc.exists() and time.monotonic() < deadline:
            time.sleep(0.2)
        assert rc.read_text().strip() == "0"
    finally:
        pane.kill()


def test_a_dropped_terminal_leaves_the_demo_in_progress_saved(tmp_path: Path) -> None:
    pane, _rc = launch(tmp_path, "vrimit-hup")
    store = tmp_path / "demos-reach.zarr"
    try:
        show_hand_panel(pane)
        pane.wait_for("tracked", "ENGAGED", timeout_s=START_TIMEOUT_S)
        pane.keys("r")
        pane.wait_for("REC", timeout_s=20)
        time.sleep(1.5)
    finally:
        pane.kill()  # the terminal goes away: every process in the pane gets SIGHUP, as when SSH drops
    deadline = time.monotonic() + 30
    while time.monotonic() < deadline and not (store / "meta").exists():
        time.sleep(0.2)
    time.sleep(0.5)
    with DemoStore.open(store) as s:
        infos = s.episodes()
    assert [i.label for i in infos] == [INTERRUPTED_LABEL]
    assert infos[0].n_pairs >= 5


def test_the_save_prompt_states_the_pairs_saved_and_the_replay_ends_with_the_verdict(tmp_path: Path) -> None:
    import re

    pane, rc = launch(tmp_path, "vrimit-save-verdict")
    store = tmp_path / "demos-reach.zarr"
    try:
        show_hand_panel(pane)
        pane.wait_for("tracked", "ENGAGED", timeout_s=START_TIMEOUT_S)
        pane.keys("r")
        pane.wait_for("REC", timeout_s=20)
        time.sleep(5.0)  # the synthetic operator reaches within about 5 s, then holds still
        pane.keys("s")  # while recording: the prompt comes once the recording has stopped
        text = pane.wait_for("Save ", " pairs, ", timeout_s=20)
        prompt = int(re.search(r"Save (\d+) pairs", text).group(1))
        pane.keys("Enter")
        pane.wait_for("saved ep-00001", timeout_s=30)
        with DemoStore.open(store) as s:
            [info] = s.episodes()
        assert info.n_pairs == prompt, f"the prompt said {prompt} pairs, the store holds {info.n_pairs}"
        pane.keys("d")
        pane.wait_for("ep-00001", "jerk", timeout_s=20)
        pane.keys("i")
        verdict = f"reach {'succeeded' if info.success else 'failed'}"
        text = pane.wait_for(verdict, "paused", timeout_s=60)
        border = next(line for line in text.splitlines() if "paused" in line)
        assert border.rstrip().rstrip("─╯").rstrip().endswith(verdict), border
        pane.keys("q")
        deadline = time.monotonic() + 30
        while not rc.exists() and time.monotonic() < deadline:
            time.sleep(0.2)
        assert rc.read_text().strip() == "0"
    finally:
        pane.kill()
