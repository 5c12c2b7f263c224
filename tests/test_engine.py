"""The whole engine on real parts: UDP on loopback, Kalman smoothing, placo IK, PyBullet.

The synthetic hand moves; the simulated TCP (measured by PyBullet) must follow it.
"""

from __future__ import annotations

import json
import math
import socket
import subprocess
import sys
import threading
import time
from dataclasses import replace

import numpy as np
import pytest

from vrimit_tui.engine.engine import Engine, EngineConfig
from vrimit_tui.engine.process import EngineProcess
from vrimit_tui.hand.noise import NoiseConfig
from vrimit_tui.hand.protocol import encode_json
from vrimit_tui.hand.receiver import ReceiverConfig
from vrimit_tui.hand.sender import HandSender, SenderConfig
from vrimit_tui.hand.synthetic import (
    DEFAULT_CENTER_M,
    NATURAL_WRIST_QUAT_XYZW,
    SyntheticHand,
    Waypoint,
    WaypointPath,
    min_jerk,
)
from vrimit_tui.robot.model import quat_angle_rad
from vrimit_tui.transforms import quat_mul

START = np.array(DEFAULT_CENTER_M["right"])
FORWARD_10CM = START + [0.0, 0.0, -0.10]  # headset −Z is the robot's +X
QUAT = NATURAL_WRIST_QUAT_XYZW["right"]


def make_engine(**kwargs) -> Engine:
    return Engine(replace(EngineConfig(), receiver=ReceiverConfig(port=0), **kwargs))


def sender_for(engine_address, path, noise_mm: float = 1.0, fmt: str = "binary") -> HandSender:
    cfg = SenderConfig(target=engine_address, fmt=fmt, rate_hz=90.0,
                       noise=NoiseConfig(white_std_m=noise_mm / 1000.0), seed=3)
    return HandSender(cfg, path)


class TcpTrace:
    """Records the measured TCP and the IK target every tick (the test's view of the arm)."""

    def __init__(self, engine: Engine) -> None:
        self.engine = engine
        self.tcp: list[np.ndarray] = []
        self.target: list[np.ndarray] = []
        self.engaged: list[bool] = []
        self.wrist: list[np.ndarray] = []
        """The smoothed wrist (headset frame), as the retargeter saw it."""

    def __call__(self) -> bool:
        self.tcp.append(self.engine.sim.tcp_pose()[0])
        self.target.append(np.array(self.engine._target_pos_m))
        self.engaged.append(self.engine.engaged)
        self.wrist.append(np.array(self.engine._hand.wrist_m))
        return False

    def arrays(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        return np.array(self.tcp), np.array(self.target), np.array(self.engaged)


def test_tcp_follows_a_10cm_hand_motion_within_1cm() -> None:
    path = WaypointPath([Waypoint(tuple(START), duration_s=0.0, hold_s=0.6),
                         Waypoint(tuple(FORWARD_10CM), duration_s=1.5, hold_s=1.0)], start_pos_m=START)
    with make_engine() as engine, sender_for(engine.receiver.address, path):
        trace = TcpTrace(engine)
        engine.run(duration_s=3.4, between_ticks=trace)
    tcp, target, engaged = trace.arrays()
    assert engaged.any(), "the engine never engaged on the synthetic hand"
    first = int(np.argmax(engaged))
    tcp_engaged, target_engaged = tcp[first:], target[first:]
    moved = tcp_engaged[-1] - tcp_engaged[0]
    assert moved[0] == pytest.approx(0.10, abs=0.01)
    assert abs(moved[1]) < 0.01 and abs(moved[2]) < 0.01
    err = np.linalg.norm(tcp_engaged - target_engaged, axis=1)
    assert err.max() < 0.01, f"TCP lagged its target by {1000 * err.max():.1f} mm"


def test_engage_and_reengage_never_jump() -> None:
    # The hand rests, moves 6 cm up while the clutch is released, then comes back to the middle engaged.
    mid = START + [0.0, 0.03, 0.0]
    path = WaypointPath([Waypoint(tuple(START), duration_s=0.0, hold_s=1.0),
                         Waypoint(tuple(START + [0, 0.06, 0]), duration_s=0.8, hold_s=0.4),
                         Waypoint(tuple(mid), duration_s=0.6, hold_s=2.0)], start_pos_m=START)
    with make_engine(auto_engage=False) as engine, sender_for(engine.receiver.address, path):
        trace = TcpTrace(engine)
        schedule = [(0.5, engine.engage), (1.1, engine.release), (2.0, engine.engage), (2.85, engine.release)]
        t0 = time.monotonic()
        times: list[float] = []

        def step() -> bool:
            t = time.monotonic() - t0
            while schedule and t >= schedule[0][0]:
                schedule.pop(0)[1]()
            trace()
            times.append(t)
            return False

        engine.run(duration_s=3.2, between_ticks=step)
    tcp, target, engaged = trace.arrays()
    t, wrist = np.array(times), np.array(trace.wrist)

    def during(a: float, b: float) -> np.ndarray:
        return (t > a) & (t < b)

    assert engaged[during(0.6, 1.05)].all() and not engaged[during(1.2, 1.95)].any()
    assert engaged[during(2.1, 2.8)].all()
    jumps = np.linalg.norm(np.diff(tcp, axis=0), axis=1)
    assert jumps.max() < 0.005, f"largest TCP step between ticks {1000 * jumps.max():.2f} mm"
    # Released, the TCP held still while the hand went up 6 cm.
    assert np.ptp(tcp[during(1.3, 1.95), 2]) < 0.002
    # Engaged the second time, the hand came back down towards the middle and the TCP followed it:
    # headset +Y is the robot's +Z, so the TCP fell as far as the wrist did (scale 1), tracking its target.
    second = np.flatnonzero(during(2.05, 2.8))
    hand_dy = wrist[second[-1], 1] - wrist[second[0], 1]
    tcp_moved = tcp[second[-1]] - tcp[second[0]]
    assert hand_dy < -0.015, f"the hand moved only {1000 * hand_dy:.1f} mm while engaged: the test saw no motion"
    assert tcp_moved[2] == pytest.approx(hand_dy, abs=0.005)
    assert abs(tcp_moved[0]) < 0.005 and abs(tcp_moved[1]) < 0.005
    assert np.linalg.norm(tcp[second] - target[second], axis=1).max() < 0.01


class TurningWrist:
    """The hand resting at START while its wrist turns about the headset's up axis (the robot's +Z):
    ``turns`` are (start s, end s, to degrees), each a smooth turn from where the last one ended."""

    duration_s = math.inf

    def __init__(self, turns: list[tuple[float, float, float]]) -> None:
        self.turns = turns

    def yaw_deg(self, t_s: float) -> float:
        deg = 0.0
        for start, end, to in self.turns:
            if t_s >= start:
                deg += (to - deg) * min_jerk((t_s - start) / (end - start))
        return deg

    def sample(self, t_s: float) -> tuple[np.ndarray, np.ndarray, float]:
        a = np.deg2rad(self.yaw_deg(t_s))
        return START.copy(), quat_mul(np.array([0.0, np.sin(a / 2), 0.0, np.cos(a / 2)]), QUAT), 0.0


def test_follow_wrist_reengaged_with_the_wrist_turned_holds_then_follows_the_new_turn() -> None:
    # Engaged, the wrist turns 30°; released, it turns on to 60°; re-engaged there, it turns to 75°.
    wrist = TurningWrist([(1.0, 1.6, 30.0), (2.3, 2.9, 60.0), (3.9, 4.4, 75.0)])
    retarget = replace(EngineConfig().retarget, orientation="follow_wrist")
    with make_engine(auto_engage=False, retarget=retarget) as engine, \
            sender_for(engine.receiver.address, wrist, fmt="hts"):
        top = engine.sim.tcp_pose()[1]
        t0 = time.monotonic()
        schedule = [(0.5, engine.engage), (2.0, engine.release), (3.3, engine.engage)]
        trace: list[tuple[float, np.ndarray, bool]] = []

        def step() -> bool:
            t = time.monotonic() - t0
            while schedule and t >= schedule[0][0]:
                schedule.pop(0)[1]()
            trace.append((t, engine.sim.tcp_pose()[1], engine.engaged))
            return t > 5.0

        engine.run(duration_s=8.0, between_ticks=step)
    t = np.array([s[0] for s in trace])
    engaged = np.array([s[2] for s in trace])

    def quat_at(after_s: float) -> np.ndarray:
        return trace[int(np.searchsorted(t, after_s))][1]

    def yaw_at(after_s: float) -> float:
        """The TCP's turn from top-down [deg] at the first tick after ``after_s``."""
        return float(np.degrees(quat_angle_rad(quat_at(after_s), top)))

    assert engaged[(t > 0.7) & (t < 1.9)].all() and not engaged[(t > 2.1) & (t < 3.2)].any()
    assert engaged[t > 3.5].all()
    assert yaw_at(1.95) == pytest.approx(30.0, abs=2.0)  # followed the first turn
    assert yaw_at(3.25) == pytest.approx(yaw_at(2.1), abs=0.5)  # released: held while the wrist turned on
    # re-engaged with the wrist 30° further round: no jump, the orientation stays where it was held ...
    held = [quat_angle_rad(q, quat_at(3.25)) for tt, q, _ in trace if 3.3 <= tt < 3.85]
    assert np.degrees(max(held)) < 1.0, f"the gripper turned {np.degrees(max(held)):.1f}° on re-engaging"
    # ... and from there follows the wrist's turn since the second engage (15° more)
    assert yaw_at(4.95) == pytest.approx(45.0, abs=2.0)


def _garbage_flood(address, stop: threading.Event, counts: dict[str, int]) -> None:
    rng = np.random.default_rng(1)
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    hand = SyntheticHand()
    good = hand.frame(START, QUAT, 0.0, seq=5)
    nan = json.loads(encode_json(good))
    nan["joints"][3] = [float("nan"), 0, 0]
    bad_json = json.dumps(nan).encode()
    short = dict(json.loads(encode_json(good)))
    short["joints"] = short["joints"][:7]
    payloads = [
        lambda: rng.bytes(int(rng.integers(1, 600))),
        lambda: bad_json,
        lambda: json.dumps(short).encode(),
        lambda: b"VRH1" + rng.bytes(40),
        lambda: encode_json(hand.frame(START + [0, 0, 7.0], QUAT, 0.0, seq=10**6)),
        lambda: b"\x00" * 9000,
        lambda: encode_json(hand.frame(START, QUAT, 0.0, seq=1)),  # stale for the live stream's seqs soon
    ]
    while not stop.is_set():
        for make in payloads:
            try:
                s.sendto(make(), address)
                counts["sent"] += 1
            except OSError:
                counts["errors"] += 1
        time.sleep(0.002)
    s.close()


def test_garbage_flood_is_counted_and_the_arm_keeps_tracking() -> None:
    path = WaypointPath([Waypoint(tuple(START), duration_s=0.0, hold_s=0.6),
                         Waypoint(tuple(FORWARD_10CM), duration_s=1.5, hold_s=1.0)], start_pos_m=START)
    stop, counts = threading.Event(), {"sent": 0, "errors": 0}
    with make_engine() as engine, sender_for(engine.receiver.address, path, fmt="json"):
        flood = threading.Thread(target=_garbage_flood, args=(engine.receiver.address, stop, counts))
        flood.start()
        trace = TcpTrace(engine)
        try:
            engine.run(duration_s=3.4, between_ticks=trace)
        finally:
            stop.set()
            flood.join()
        summary = engine.summary()
    tcp, _, engaged = trace.arrays()
    first = int(np.argmax(engaged))
    assert (tcp[-1] - tcp[first])[0] == pytest.approx(0.10, abs=0.015)
    dropped = summary["packets"]["dropped"]
    assert counts["sent"] > 500
    for reason in ("malformed", "non_finite", "joint_count", "out_of_range"):
        assert dropped[reason] > 0, f"no drops counted as {reason}: {dropped}"
    assert summary["packets"]["accepted"] > 150  # the valid 90 Hz stream got through
    assert summary["ik_faults"] == 0


def test_engine_process_serves_snapshots_and_commands() -> None:
    config = replace(EngineConfig(), receiver=ReceiverConfig(port=0))
    with EngineProcess(config) as proc:
        assert proc.address is not None
        path = WaypointPath([Waypoint(tuple(START), duration_s=0.0, hold_s=30.0)], start_pos_m=START)
        with sender_for(proc.address, path):
            deadline = time.monotonic() + 10.0
            snap = proc.snapshot()
            while not (snap.engaged and snap.tracked) and time.monotonic() < deadline:
                time.sleep(0.05)
                snap = proc.snapshot()
            assert snap.engaged and snap.tracked and snap.running
            first_tick = snap.tick
            proc.command("release")
            time.sleep(0.2)
            later = proc.snapshot()
            assert not later.engaged
            assert later.tick > first_tick
            assert later.received > 0 and math.isfinite(later.packet_rate_hz)
            assert later.stage_us["sim"].size > 0
            summary = proc.command("summary")
            assert summary["engage_count"] >= 1
    assert not proc.alive


def _vrimit(*args: str, timeout: float = 60.0) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "vrimit_tui", *args], capture_output=True, text=True,
                          timeout=timeout)


def test_headless_cli_prints_one_json_summary() -> None:
    out = _vrimit("engine", "--headless", "--duration", "3", "--synthetic", "line", "--json",
                  "--listen", "127.0.0.1:0")
    assert out.returncode == 0, out.stderr
    summary = json.loads(out.stdout)  # stdout holds exactly one JSON object
    assert summary["engaged"] and summary["engage_count"] >= 1
    assert summary["packets"]["accepted"] > 100
    assert len(summary["q_final_rad"]) == 6
    moved = np.linalg.norm(np.subtract(summary["tcp_final_m"], summary["tcp_at_engage_m"]))
    assert moved > 0.01
    assert summary["loop"]["latency_ms"]["p50"] > 0


@pytest.mark.parametrize(("args", "message"), [
    (["--rate", "0"], "rate"),
    (["--listen", "nonsense"], "HOST:PORT"),
    (["--listen", "0.0.0.0:0"], "allow"),
    (["--key-file", "/nonexistent/key"], "key file"),
])
def test_bad_engine_arguments_exit_2_with_a_message(args, message) -> None:
    out = _vrimit("engine", "--headless", "--duration", "0.5", *args)
    assert out.returncode == 2, out.stdout + out.stderr
    assert message in out.stderr
    assert "Traceback" not in out.stderr


def test_engine_process_records_and_saves_a_demo(tmp_path) -> None:
    from vrimit_tui.store.store import DemoStore

    config = replace(EngineConfig(), receiver=ReceiverConfig(port=0))
    store_path = tmp_path / "demos.zarr"
    path = WaypointPath([Waypoint(tuple(START), duration_s=0.0, hold_s=0.5),
                         Waypoint(tuple(FORWARD_10CM), duration_s=1.5, hold_s=30.0)], start_pos_m=START)
    with EngineProcess(config) as proc, sender_for(proc.address, path):
        deadline = time.monotonic() + 10.0
        while not proc.snapshot().engaged and time.monotonic() < deadline:
            time.sleep(0.05)
        proc.command("record_start", operator="tester")
        time.sleep(2.5)
        snap = proc.snapshot()
        assert snap.recording and snap.pair_count >= 15
        pairs = proc.command("record_stop")
        episode_id = proc.saved(proc.command("save", store=str(store_path), label="first"))
    with DemoStore.open(store_path) as store:
        (info,) = store.episodes()
        assert info.id == episode_id and info.label == "first" and info.task == "free"
        ep = store.get_episode(episode_id)
        assert ep.state.shape == (pairs, 9) and ep.action.shape == (pairs, 7)
        # The arm moved forward while recording: the recorded joint targets changed.
        assert np.ptp(ep.action[:, 0]) > 0.01 or np.ptp(ep.action[:, 1]) > 0.01
