"""``vrimit demos``: every action through the real command line, on real stores, with real PyBullet."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from store_helpers.episodes import ACTION_NAMES, STATE_NAMES, make_episode

from vrimit_tui.cli.main import main
from vrimit_tui.robot.model import HOME_Q_RAD
from vrimit_tui.store.recorder import EpisodeRecorder
from vrimit_tui.store.store import DemoStore

TESTS = Path(__file__).resolve().parent


def vrimit(capsys: pytest.CaptureFixture[str], *argv: str) -> tuple[int, str, str]:
    code = main(list(argv))
    out, err = capsys.readouterr()
    return code, out, err


@pytest.fixture()
def store_path(tmp_path: Path) -> Path:
    path = tmp_path / "demos.zarr"
    with DemoStore.create(path) as store:
        for seed in range(1, 5):
            store.append_episode(make_episode(seed, task="reach" if seed < 4 else "pick"))
    return path


def test_list_show_label_discard_restore(capsys: pytest.CaptureFixture[str], store_path: Path) -> None:
    s = str(store_path)
    code, out, _ = vrimit(capsys, "demos", "list", "--store", s)
    assert code == 0
    lines = out.splitlines()
    assert lines[0].split()[:4] == ["ID", "TASK", "STATUS", "OK"]
    assert [line.split()[0] for line in lines[1:5]] == ["ep-00001", "ep-00002", "ep-00003", "ep-00004"]
    assert lines[-1] == "4 of 4 episodes shown (4 kept, 0 discarded)"

    assert vrimit(capsys, "demos", "label", "--store", s, "ep-00002", "too fast", "--success", "no")[0] == 0
    out = vrimit(capsys, "demos", "discard", "--store", s, "ep-00001", "ep-00003")[1].splitlines()
    assert out[:2] == ["discarded ep-00001", "discarded ep-00003"]
    assert "a plain zarr reader (Diffusion Policy's ReplayBuffer) still sees them" in out[2]
    assert "`vrimit demos export`" in out[2] and "until `vrimit demos compact`" in out[2]
    assert vrimit(capsys, "demos", "restore", "--store", s, "ep-00003")[0] == 0
    code, out, _ = vrimit(capsys, "demos", "list", "--store", s, "--json", "--task", "reach", "--status", "kept")
    listed = json.loads(out)
    assert [e["id"] for e in listed["episodes"]] == ["ep-00002", "ep-00003"]
    assert listed["episodes"][0]["label"] == "too fast" and listed["episodes"][0]["success"] is False
    assert (listed["total"], listed["kept"]) == (4, 3)
    assert set(listed["episodes"][0]["quality"]) == {"path_length_rad", "jerk_rms_rad_s3", "idle_fraction",
                                                    "lost_s", "lost_pairs"}
    code, out, _ = vrimit(capsys, "demos", "list", "--store", s, "--label", "too fast")
    assert out.splitlines()[1].startswith("ep-00002")

    code, out, _ = vrimit(capsys, "demos", "show", "--store", s, "ep-00002", "--width", "60", "--height", "12")
    assert code == 0
    assert "label     too fast" in out and "pairs     12 at 10 Hz" in out
    assert "hand lost 0.12 s (3 pairs flagged)" in out
    assert "measured joint angles [rad]" in out and out.rstrip().endswith("6 q6"), "a plot, each joint its digit"
    assert "\x1b[" not in out, "no colour codes when stdout is not a terminal"
    shown = json.loads(vrimit(capsys, "demos", "show", "--store", s, "ep-00002", "--json")[1])
    assert shown["id"] == "ep-00002" and shown["state_names"] == list(STATE_NAMES)


def test_compact_export_and_errors(capsys: pytest.CaptureFixture[str], store_path: Path, tmp_path: Path) -> None:
    s = str(store_path)
    vrimit(capsys, "demos", "discard", "--store", s, "ep-00001")
    code, out, _ = vrimit(capsys, "demos", "compact", "--store", s, "--json")
    report = json.loads(out)
    assert code == 0 and report["dropped_ids"] == ["ep-00001"] and report["kept"] == 3
    assert "nothing to drop" in vrimit(capsys, "demos", "compact", "--store", s)[1]

    dest = tmp_path / "reach.zarr"
    code, out, _ = vrimit(capsys, "demos", "export", "--store", s, "--to", str(dest), "--task", "reach", "--json")
    assert code == 0 and json.loads(out)["exported"] == ["ep-00002", "ep-00003"]
    code, _, err = vrimit(capsys, "demos", "export", "--store", s, "--to", str(dest))
    assert code == 1 and "never overwrites" in err

    code, _, err = vrimit(capsys, "demos", "show", "--store", s, "ep-00001")
    assert code == 1 and "no episode 'ep-00001'" in err
    code, _, err = vrimit(capsys, "demos", "list", "--store", str(tmp_path / "missing.zarr"))
    assert code == 1 and "does not exist" in err and "Traceback" not in err
    with DemoStore.open(store_path, writable=True):
        code, _, err = vrimit(capsys, "demos", "label", "--store", s, "ep-00002", "x")
        assert code == 1 and "open for writing by pid" in err
        assert vrimit(capsys, "demos", "list", "--store", s)[0] == 0, "listing needs no lock"
    with pytest.raises(SystemExit) as exc:
        main(["demos", "label", "--store", s, "ep-00002", "x", "--success", "maybe"])
    assert exc.value.code == 2


@pytest.mark.subprocess
def test_recover_an_unfinished_save(capsys: pytest.CaptureFixture[str], store_path: Path) -> None:
    proc = subprocess.run(
        [sys.executable, "-m", "store_helpers.writer", "crash-after-pending", str(store_path)], cwd=TESTS,
        capture_output=True, text=True, timeout=60,
    )
    assert proc.returncode == -signal.SIGKILL
    code, out, err = vrimit(capsys, "demos", "list", "--store", str(store_path))
    assert code == 0 and "waits to be recovered" in err and "4 of 4" in out
    code, out, _ = vrimit(capsys, "demos", "recover", "--store", str(store_path), "--json")
    assert code == 0 and json.loads(out) == {"recovered": "ep-00005", "discarded": None}
    assert "nothing to do" in vrimit(capsys, "demos", "recover", "--store", str(store_path))[1]
    with DemoStore.open(store_path) as store:
        assert store.info("ep-00005").seed == 5


def _near_home_episode() -> object:
    """One second of a small joint wiggle around HOME, recorded as the engine would (500 Hz)."""
    rec = EpisodeRecorder()
    rec.start("free", STATE_NAMES, ACTION_NAMES, operator="cli")
    for i in range(500):
        t = i / 500
        q = HOME_Q_RAD + 0.15 * np.sin(2 * np.pi * 0.5 * t) * np.array([1, 0.5, -0.5, 0, 0.3, 1])
        rec.on_tick(1_700_000_000_000_000_000 + i * 2_000_000, q, q, 1.0 - t, np.concatenate([q, [0.3, 0, 0.25]]),
                    False)
    return rec.episode()


def test_replay_drives_the_simulator(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    path = tmp_path / "demos.zarr"
    with DemoStore.create(path) as store:
        full = store.append_episode(_near_home_episode())
    code, out, _ = vrimit(capsys, "demos", "replay", "--store", str(path), full, "--json")
    result = json.loads(out)
    assert code == 0 and result["source"] == "trajectory" and result["steps"] == 499
    assert result["tracking_max_rad"] < 0.05, "the sim follows the recorded joints"
    assert 0.05 < result["tcp_path_m"] < 1.0
    np.testing.assert_allclose(result["q_final_rad"], _near_home_episode().traj_q_rad[-1], atol=0.05)
    assert result["gripper_final"] < 0.3, "the gripper closed as commanded"
    code, out, _ = vrimit(capsys, "demos", "replay", "--store", str(path), full)
    assert code == 0 and "path" in out and "tracking vs recorded q" in out
