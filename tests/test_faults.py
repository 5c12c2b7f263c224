"""Faults a real session meets, on the real engine with real sockets: the wall clock steps, the sender
vanishes and comes back, the disk fills during a save.

(Kills of the engine process and of the app at random moments: tests/test_kill_trials.py.)
"""

from __future__ import annotations

import os
import shutil
import subprocess
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from vrimit_tui.engine.engine import Engine, EngineConfig
from vrimit_tui.engine.runlog import RunLog
from vrimit_tui.errors import StoreError
from vrimit_tui.hand.noise import NoiseConfig
from vrimit_tui.hand.receiver import ReceiveBatch, ReceiverConfig
from vrimit_tui.hand.sender import HandSender, SenderConfig
from vrimit_tui.hand.synthetic import DEFAULT_CENTER_M, CirclePath
from vrimit_tui.store.store import DemoStore

CENTER = np.array(DEFAULT_CENTER_M["right"])
STEP_MM = 5.0
"""Bound on the TCP's and the engaged target's move between two ticks [mm]: the hand moves < 0.3 m/s
(< 0.6 mm a tick at 500 Hz) and the arm at most 3.14 rad/s per joint (≈ 4 mm a tick); a re-anchoring
gone wrong or a smoother that jumps moves them by centimetres."""


def make_engine(clock=None, **kwargs) -> Engine:
    return Engine(replace(EngineConfig(), receiver=ReceiverConfig(port=0), **kwargs), clock=clock)


def sender(address, center=CENTER, seed: int = 3) -> HandSender:
    path = CirclePath(center_m=tuple(center), radius_m=0.05, freq_hz=0.3)
    return HandSender(SenderConfig(target=address, fmt="binary", rate_hz=90.0,
                                   noise=NoiseConfig(white_std_m=0.001), seed=seed), path)


# -- the wall clock steps ----------------------------------------------------------------------------
class SteppedWall:
    """CLOCK_REALTIME as NTP or an operator steps it: the real wall clock plus the steps made so far.

    The kernel's receive stamps are wall-clock stamps too, so ``StampsOnSteppedWall`` shifts them by
    the same steps (by the step in force when the kernel stamped them): a consistent stepped world."""

    def __init__(self) -> None:
        self.steps: list[tuple[int, int]] = []  # (real wall time of the step, its size) [ns]

    def step(self, delta_ns: int) -> None:
        self.steps.append((time.time_ns(), delta_ns))

    def stepped(self, real_wall_ns: int) -> int:
        return real_wall_ns + sum(d for at, d in self.steps if real_wall_ns >= at)

    def wall_ns(self) -> int:
        return self.stepped(time.time_ns())

    def mono_ns(self) -> int:
        return time.monotonic_ns()


class StampsOnSteppedWall:
    """The engine's real receiver, its kernel stamps read on the stepped wall clock."""

    def __init__(self, receiver, clock: SteppedWall) -> None:
        object.__setattr__(self, "_receiver", receiver)
        object.__setattr__(self, "_clock", clock)

    def drain(self) -> ReceiveBatch:
        batch = self._receiver.drain()
        on = self._clock.stepped
        return ReceiveBatch({h: replace(f, t_recv_ns=on(f.t_recv_ns)) for h, f in batch.latest.items()},
                            [(on(t), data) for t, data in batch.raw])

    def __getattr__(self, name: str):
        return getattr(self._receiver, name)

    def __setattr__(self, name: str, value) -> None:
        setattr(self._receiver, name, value)


def test_wall_clock_steps_of_one_second_move_neither_the_smoother_nor_the_arm(tmp_path: Path) -> None:
    clock = SteppedWall()
    with make_engine(clock=clock) as engine, sender(engine.receiver.address):
        engine.receiver = StampsOnSteppedWall(engine.receiver, clock)
        engine.log = RunLog()
        t0 = time.monotonic()
        events = [(0.6, engine.start_recording), (1.5, lambda: clock.step(1_000_000_000)),
                  (2.5, lambda: clock.step(-1_000_000_000)), (3.6, engine.stop_recording)]
        rec: dict[str, float] = {}
        q_cmd, tracked = [], []

        def tick() -> bool:
            t = time.monotonic() - t0
            while events and t >= events[0][0]:
                _, action = events.pop(0)
                action()
                rec["start" if "start" not in rec else "stop"] = time.monotonic()
            q_cmd.append(engine.q_cmd_rad.copy())
            tracked.append(engine.hand_state.tracked)
            return t > 3.8

        engine.run(duration_s=10.0, between_ticks=tick)
        engine.log.flush()
        latency = engine.log.latency
        episode = engine.recorder.episode()
        with DemoStore.open(tmp_path / "steps.zarr", writable=True, create=True) as store:
            episode_id = engine.save_recording(store)
            saved = store.get_episode(episode_id)
    assert len(clock.steps) == 2 and engine._stamps.steps == 2, "the engine did not see both steps"
    # The hand stayed tracked: one engage, never lost (a +1 s step used to look like a second of silence).
    first = tracked.index(True)
    assert all(tracked[first:]) and len(engine.engage_events) == 1
    assert not episode.traj_lost.any()
    assert engine.tcp_step_max_m * 1000 < STEP_MM and engine.target_step_max_m * 1000 < STEP_MM
    dq = np.abs(np.diff(np.array(q_cmd), axis=0))
    assert (dq <= engine.joint_step_max_rad * (1 + 1e-9)).all()
    # Latency stays a receive-to-command time (no sample of ±1 s; a lost CPU costs ~70 ms on this machine).
    assert latency.n > 200 and latency.min >= 0 and latency.max < 0.3e9, (latency.min, latency.max)
    # The recording's times never step: one demo sample every 100 ms over the monotonic duration.
    assert (np.diff(saved.traj_t_ns) > 0).all() and (np.diff(saved.raw_t_recv_ns) >= 0).all()
    duration_s = (saved.traj_t_ns[-1] - saved.traj_t_ns[0]) * 1e-9
    assert duration_s == pytest.approx(rec["stop"] - rec["start"], abs=0.05)
    # (a stall of the loop past a whole demo period skips that sample and stays on the grid)
    assert int(duration_s / 0.1) - 2 <= saved.n_pairs <= int(duration_s / 0.1), (saved.n_pairs, duration_s)
    gaps = np.diff(saved.t_s)
    assert gaps.min() > 0.02 and gaps.max() < 0.25, (gaps.min(), gaps.max())
    # On disk the times read as the wall clock did at the start of the recording.
    assert abs(saved.traj_t_ns[0] * 1e-9 - saved.created_unix_s) < 0.1
    assert saved.traj_t_ns[0] - 0.2e9 <= saved.raw_t_recv_ns.min() <= saved.raw_t_recv_ns.max() <= saved.traj_t_ns[-1]
    print(f"\nwall steps +1 s/-1 s: tcp step max {engine.tcp_step_max_m * 1000:.2f} mm, target step max "
          f"{engine.target_step_max_m * 1000:.2f} mm, latency {latency.min / 1e6:.2f}..{latency.max / 1e6:.2f} ms "
          f"({latency.n} samples), {saved.n_pairs} pairs over {duration_s:.2f} s")


# -- the sender vanishes and returns -----------------------------------------------------------------
@pytest.mark.parametrize("auto_engage", [True, False], ids=["auto-engage", "engage-command"])
def test_sender_vanishes_the_arm_holds_and_resumes_only_on_reengage_without_a_jump(auto_engage: bool) -> None:
    # The headset stops sending at 1.4 s (its app quit); 1 s later another one starts, from another
    # port, with the hand 6 cm further along: a resume that did not re-anchor would jump 6 cm.
    with make_engine(auto_engage=auto_engage) as engine:
        first = sender(engine.receiver.address)
        second = sender(engine.receiver.address, center=CENTER + [0.06, 0.0, 0.0], seed=4)
        t0 = time.monotonic()
        events = [(1.4, first.stop), (2.4, second.start)]
        if not auto_engage:
            events = [(0.3, engine.engage), *events, (3.4, engine.engage)]
        trace: list[tuple[float, bool, bool, np.ndarray, np.ndarray]] = []

        def tick() -> bool:
            t = time.monotonic() - t0
            while events and t >= events[0][0]:
                events.pop(0)[1]()
            trace.append((t, engine.hand_state.tracked, engine.engaged, engine.q_cmd_rad.copy(),
                          np.array(engine._target_pos_m)))
            return t > 4.4

        first.start()
        try:
            engine.run(duration_s=10.0, between_ticks=tick)
        finally:
            first.stop()
            second.close()
    t = np.array([s[0] for s in trace])
    tracked = np.array([s[1] for s in trace])
    engaged = np.array([s[2] for s in trace])
    q_cmd = np.array([s[3] for s in trace])
    target = np.array([s[4] for s in trace])
    assert engaged[(t > 0.8) & (t < 1.4)].all()
    lost_at = int(np.flatnonzero((t > 1.4) & ~tracked)[0])
    assert t[lost_at] < 1.4 + 0.5, "the hand was not reported lost after the sender vanished"
    back_at = int(np.flatnonzero((t > 2.4) & tracked)[0])
    reengaged = int(np.flatnonzero((t > 2.4) & engaged)[0])
    assert not engaged[lost_at:reengaged].any()
    # Lost and released, the arm holds: the joint command does not move at all until the re-engage.
    assert np.ptp(q_cmd[lost_at:reengaged], axis=0).max() == 0.0
    if auto_engage:
        assert reengaged - back_at <= 2, "auto-engage did not take the hand back as soon as it was tracked"
    else:
        assert tracked[back_at:reengaged].all() and t[reengaged] >= 3.4, "the arm resumed before the engage"
    # Re-engaged, it follows the new hand from where it held, with no jump.
    held_tcp = engine.ik.fk(q_cmd[reengaged - 1])[0]
    assert np.linalg.norm(target[reengaged] - held_tcp) < 0.001
    assert engine.target_step_max_m * 1000 < STEP_MM and engine.tcp_step_max_m * 1000 < STEP_MM
    assert np.ptp(target[reengaged:], axis=0).max() > 0.02, "the arm did not follow the returned hand"
    assert len(engine.engage_events) == 2
    print(f"\nsender gone {t[back_at] - 1.4:.2f} s: lost after {t[lost_at] - 1.4:.3f} s, re-engaged "
          f"{t[reengaged] - t[back_at]:.3f} s after the hand was back, target step max "
          f"{engine.target_step_max_m * 1000:.2f} mm, tcp step max {engine.tcp_step_max_m * 1000:.2f} mm")


# -- the disk fills during a save --------------------------------------------------------------------
@pytest.fixture
def small_disk(tmp_path: Path):
    """A 4 MiB tmpfs of its own, unmounted afterwards (CI runs as root)."""
    where = tmp_path / "disk"
    where.mkdir()
    if shutil.which("mount") is None:
        pytest.skip("no mount command on this machine")
    out = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=4m", "tmpfs", str(where)], capture_output=True, text=True)
    if out.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here (needs root or CAP_SYS_ADMIN): {out.stderr.strip()}")
    try:
        yield where
    finally:
        subprocess.run(["umount", "-l", str(where)], check=False)


def fill(disk: Path, leave_bytes: int) -> Path:
    """Take all the free space of ``disk`` but ``leave_bytes``, as another program writing to it would."""
    filler = disk / "filler"
    st = os.statvfs(disk)
    free = st.f_bavail * st.f_frsize
    with open(filler, "wb") as f:
        f.write(b"\0" * max(0, free - leave_bytes))
    return filler


def record(engine: Engine, seconds: float) -> None:
    engine.start_recording(operator="tester")
    engine.run(duration_s=seconds)
    engine.stop_recording()


def test_disk_full_during_a_save_is_a_clear_error_and_loses_nothing(small_disk: Path, tmp_path: Path) -> None:
    store_path = small_disk / "demos.zarr"
    with make_engine() as engine, sender(engine.receiver.address):
        engine.run(duration_s=0.3)
        earlier = []
        for _ in range(2):
            record(engine, 0.6)
            with DemoStore.open(store_path, writable=True, create=True) as store:
                earlier.append(engine.save_recording(store, label="before"))
        filler = fill(small_disk, leave_bytes=8192)
        record(engine, 1.5)
        pairs = engine.recorder.pair_count
        with DemoStore.open(store_path, writable=True) as store, pytest.raises(StoreError) as failed:
            engine.save_recording(store, label="big")
        message = failed.value.message
        assert "no space left" in message and str(store_path) in message and "previous episodes" in message
        assert "Traceback" not in message and "Errno" not in message
        # The episode is still in memory, and saves into a store on another disk.
        assert engine.recorder.has_episode and engine.recorder.pair_count == pairs >= 10
        with DemoStore.open(tmp_path / "elsewhere.zarr", writable=True, create=True) as other:
            elsewhere = engine.save_recording(other, label="big")
            assert other.get_episode(elsewhere).n_pairs == pairs
        # The full disk's store opens writable (so its lock is free), keeps what it had and verifies clean.
        with DemoStore.open(store_path, writable=True) as store:
            assert [i.id for i in store.episodes()] == earlier
            report = store.verify()
            assert report.episodes == 2 and not report.damaged, report.to_json()
        # With space again, the same store takes the next save.
        filler.unlink()
        record(engine, 0.6)
        with DemoStore.open(store_path, writable=True) as store:
            later = engine.save_recording(store, label="after")
            assert [i.id for i in store.episodes()] == [*earlier, later]
            assert not store.verify().damaged
