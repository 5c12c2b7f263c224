"""What the operator app relies on from the engine: the telemetry it draws, scene seeds on every demo,
a smooth home move, and the engine saving an episode by itself when its client dies.

Real parts throughout: the engine in its own process, a synthetic hand over UDP on loopback,
PyBullet, placo and a zarr store on disk.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from processes import alive
from store_helpers.episodes import make_episode

from vrimit_tui.engine.engine import Engine, EngineConfig
from vrimit_tui.engine.process import INTERRUPTED_LABEL, EngineProcess
from vrimit_tui.engine.source import SyntheticSource
from vrimit_tui.errors import ConfigError
from vrimit_tui.hand.receiver import ReceiverConfig
from vrimit_tui.learning.data import load_demos
from vrimit_tui.learning.errors import DataError
from vrimit_tui.robot.model import ARM_POINTS, HOME_Q_RAD
from vrimit_tui.store.store import DemoStore
from vrimit_tui.tasks.registry import make_task
from vrimit_tui.tasks.seeds import EVAL_SEED_BASE, HOLDOUT_SEED_BASE
from vrimit_tui.waiting import wait_for

REPO = Path(__file__).resolve().parents[1]
LOOPBACK = EngineConfig(receiver=ReceiverConfig(port=0))


@pytest.fixture(scope="module")
def pick_engine():
    """One engine process with the pick-and-place scene, fed by the synthetic hand (binary format)."""
    engine = EngineProcess(LOOPBACK, task="pick_place")
    engine.start()
    source = SyntheticSource(engine.address, ["--path", "circle", "--format", "binary", "--rate", "90"])
    source.start()
    try:
        engine.command("reset_episode", seed=7)
        wait_for(lambda: engine.snapshot().engaged, 20, "the synthetic hand to engage the clutch")
        yield engine
    finally:
        source.stop()
        engine.stop()


def test_telemetry_carries_what_the_arm_view_draws(pick_engine: EngineProcess) -> None:
    t = pick_engine.snapshot()
    assert t.arm_points_m.shape == (len(ARM_POINTS), 3)
    np.testing.assert_allclose(t.arm_points_m[ARM_POINTS.index("base")], [0, 0, 0], atol=1e-9)
    # The TCP point is the telemetry's TCP (same link, published in the same update).
    np.testing.assert_allclose(t.arm_points_m[ARM_POINTS.index("tcp")], t.tcp_pos_m, atol=5e-3)
    task = make_task("pick_place")
    np.testing.assert_allclose(t.goal_pos_m, task.config.place_pos_m)
    cube_start, _yaw = task.sample_start(7)
    np.testing.assert_allclose(t.object_pos_m[:2], cube_start[:2], atol=0.01)
    assert t.episode_seed == 7
    assert t.wire == "binary"
    host, port = t.sender.rsplit(":", 1)
    assert host == "127.0.0.1" and 0 < int(port) < 65536
    assert t.pinch_m is not None and 0.01 < t.pinch_m < 0.12
    assert t.success_now is False
    assert t.hand_age_s is not None and 0 <= t.hand_age_s < 0.5


def test_the_fingers_open_and_close_with_the_gripper(pick_engine: EngineProcess) -> None:
    def opening(t) -> float:
        left, right = (t.arm_points_m[ARM_POINTS.index(n)] for n in ("finger_left", "finger_right"))
        return float(np.linalg.norm(left - right))

    t = pick_engine.snapshot()
    assert t.gripper_open > 0.9
    assert opening(t) > 0.09  # fully open: the finger centres are ~11 cm apart


def test_recorded_demo_keeps_its_scene_seed(tmp_path: Path, pick_engine: EngineProcess) -> None:
    store = tmp_path / "pick.zarr"
    pick_engine.command("record_start", operator="tester", store=str(store))
    wait_for(lambda: pick_engine.snapshot().pair_count >= 3, 10, "three pairs")
    episode_id = pick_engine.saved(pick_engine.command("save", store=str(store), label="seeded"))
    with DemoStore.open(store) as s:
        info = s.info(episode_id)
    assert (info.seed, info.label, info.operator, info.task) == (7, "seeded", "tester", "pick_place")


def test_demos_are_refused_on_evaluation_and_heldout_scenes() -> None:
    with Engine(LOOPBACK, task=make_task("reach")) as engine:
        for seed in (EVAL_SEED_BASE, EVAL_SEED_BASE + 5, HOLDOUT_SEED_BASE + 1):
            engine.reset_episode(seed)
            with pytest.raises(ConfigError, match="outside the demo range"):
                engine.start_recording()
        engine.reset_episode(EVAL_SEED_BASE - 1)
        engine.start_recording()
        assert engine.recorder.is_recording


def test_training_refuses_demos_recorded_on_evaluation_scenes(tmp_path: Path) -> None:
    path = tmp_path / "s.zarr"
    with DemoStore.open(path, writable=True, create=True) as store:
        store.append_episode(make_episode(3))
        bad = store.append_episode(replace(make_episode(4), seed=EVAL_SEED_BASE + 4))
    with pytest.raises(DataError, match=f"{bad} \\(seed {EVAL_SEED_BASE + 4}\\)"):
        load_demos(path, "reach")
    assert load_demos(path, "reach", ids=("ep-00001",)).episode_ids == ("ep-00001",)


def test_home_brings_the_arm_back_smoothly_within_the_speed_limit() -> None:
    with Engine(replace(LOOPBACK, rate_hz=500.0)) as engine:
        away = HOME_Q_RAD + np.array([0.6, 0.3, -0.3, 0.0, 0.2, -0.5])
        engine.reset_arm(away)
        engine.home()
        assert not engine.engaged
        q_prev = engine.sim.q_rad()
        steps = []
        for _ in range(1500):  # 3 s at 500 Hz
            engine.tick()
            q = engine.sim.q_rad()
            steps.append(np.abs(q - q_prev).max())
            q_prev = q
        np.testing.assert_allclose(engine.sim.q_rad(), HOME_Q_RAD, atol=2e-3)
        # The servo target moves at most 3.14 rad/s: 6.3 mrad per 2 ms tick (a little slack for the physics).
        assert max(steps) < 3.14 / 500 * 1.5
        assert steps[0] < 0.01  # no jump on the first tick


_CLIENT = textwrap.dedent("""
    import os, sys, time
    from vrimit_tui.engine.engine import EngineConfig
    from vrimit_tui.engine.process import EngineProcess
    from vrimit_tui.engine.source import SyntheticSource
    from vrimit_tui.hand.receiver import ReceiverConfig

    def main():
        engine = EngineProcess(EngineConfig(receiver=ReceiverConfig(port=0)), task="reach")
        engine.start()
        SyntheticSource(engine.address, ["--path", "circle", "--rate", "90"]).start()
        engine.command("reset_episode", seed=11)
        engine.command("record_start", operator="op", store=sys.argv[1])
        while engine.snapshot().pair_count < 5:
            time.sleep(0.05)
        print(engine._proc.pid, flush=True)
        if sys.argv[2] == "exit":
            os._exit(0)  # the client vanishes without a word (as a SIGKILLed UI does)
        time.sleep(60)

    if __name__ == "__main__":
        main()
""")


@pytest.mark.parametrize("how", ["client_vanishes", "engine_sigterm"])
def test_the_engine_saves_the_episode_in_progress_when_it_must_stop(tmp_path: Path, how: str) -> None:
    store = tmp_path / "rescue.zarr"
    script = tmp_path / "client.py"
    script.write_text(_CLIENT)
    client = subprocess.Popen([sys.executable, str(script), str(store), "exit" if how == "client_vanishes" else "stay"],
                              cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        engine_pid = int(client.stdout.readline())
        if how == "engine_sigterm":
            os.kill(engine_pid, signal.SIGTERM)
        wait_for(lambda: not alive(engine_pid), 20, "the engine process to exit")
    finally:
        client.kill()
        client.wait()
    with DemoStore.open(store) as s:
        infos = s.episodes()
    assert [(i.label, i.seed, i.operator) for i in infos] == [(INTERRUPTED_LABEL, 11, "op")]
    assert infos[0].n_pairs >= 5
