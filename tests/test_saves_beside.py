"""Saves beside the loop (issue 24): the real engine process hands each episode to its writer process and
keeps ticking; every save ends in one outcome, a failed one keeps its episode, a kill loses nothing saved.

A real synthetic hand streams over UDP, the stores are real zarr stores in temporary folders; the disk
that fills up is a real tmpfs of a few hundred kB, the lock another writer holds is the store's own.
"""

from __future__ import annotations

import contextlib
import json
import os
import signal
import subprocess
import time
from collections.abc import Iterator
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from processes import alive
from test_engine import sender_for
from ui_helpers import app_config, wait_engaged, wait_until

from vrimit_tui.engine import protocol as p
from vrimit_tui.engine.engine import EngineConfig
from vrimit_tui.engine.process import EngineProcess
from vrimit_tui.engine.realtime import RealtimeConfig
from vrimit_tui.engine.telemetry import Telemetry
from vrimit_tui.engine.writer import EpisodeWriter, WriterChild
from vrimit_tui.engine.writer_child import STOP_AFTER_COMMIT_ENV
from vrimit_tui.errors import ConfigError, PortInUseError, StoreError
from vrimit_tui.hand.receiver import ReceiverConfig
from vrimit_tui.hand.synthetic import DEFAULT_CENTER_M, CirclePath
from vrimit_tui.session.session import TeleopSession
from vrimit_tui.store.commit import read_holder
from vrimit_tui.store.errors import EpisodeDamagedError, StoreLockedError
from vrimit_tui.store.recorder import EpisodeRecorder, RecorderConfig
from vrimit_tui.store.store import DemoStore
from vrimit_tui.ui import make_app
from vrimit_tui.ui.keys import press_keys
from vrimit_tui.ui.modals import ChoiceDialog, SaveDialog
from vrimit_tui.ui.widgets.recording import RecordingPanel
from vrimit_tui.waiting import wait_for

TESTS = Path(__file__).resolve().parent
CONFIG = replace(EngineConfig(), rate_hz=500.0, receiver=ReceiverConfig(port=0), realtime=RealtimeConfig(enabled=False))
CIRCLE = CirclePath(center_m=tuple(DEFAULT_CENTER_M["right"]), radius_m=0.05, freq_hz=0.5)


@contextlib.contextmanager
def engine_with_hand() -> Iterator[EngineProcess]:
    with EngineProcess(CONFIG) as proc, sender_for(proc.address, CIRCLE):
        wait_for(lambda: proc.snapshot().engaged, 30, "the engine to engage on the synthetic hand")
        yield proc


def fresh(proc: EngineProcess) -> Telemetry:
    """A snapshot published after the command just answered (the telemetry lags it by a publish)."""
    after = proc.snapshot().tick + 10
    return wait_for(lambda: (t := proc.snapshot()).tick > after and t, 20, "a fresh snapshot")


def record(proc: EngineProcess, store: Path, pairs: int = 4) -> None:
    proc.request(p.RecordStart(operator="tester", store=str(store)))
    fresh(proc)
    wait_for(lambda: proc.snapshot().pair_count >= pairs, 20, f"{pairs} pairs")


def store_ids(path: Path) -> list[str]:
    with DemoStore.open(path) as store:
        assert not store.verify().damaged
        return [i.id for i in store.episodes()]


# -- the recorder's hand-over ------------------------------------------------------------------------
def test_hand_over_moves_the_buffers_and_the_recorder_goes_on_with_spares() -> None:
    rec = EpisodeRecorder(RecorderConfig(demo_rate_hz=100.0, initial_ticks=64))
    names = [f"s{i}" for i in range(9)]
    actions = [*(f"j{i}" for i in range(6)), "gripper"]

    def record_ticks(n: int, value: float) -> None:
        rec.start("free", names, actions)
        for i in range(n):
            rec.on_tick(i * 5_000_000, np.full(6, value), np.full(6, value + i), 0.5, np.full(9, value), False)

    record_ticks(200, 1.0)  # grows past its 64 rows
    buffer = rec._t
    taken = rec.hand_over(success=True, label="first")
    assert taken.fields["_t"] is buffer  # moved, not copied
    assert not rec.has_episode and rec._t is not buffer and len(rec._t) == 64
    record_ticks(30, 2.0)  # the next episode records while the first waits for its save
    episode = taken.episode()
    assert episode.traj_t_ns.shape == (200,) and episode.label == "first" and episode.success is True
    assert np.all(episode.traj_q_rad == 1.0)
    rec.recycle(taken)
    second = rec.hand_over()
    assert rec._t is buffer  # the saved episode's buffers are reused
    assert second.episode().traj_t_ns.shape == (30,)
    rec.take_back(second)  # its save failed: in memory again, as recorded
    assert rec.has_episode and not rec.is_recording and rec.tick_count == 30


# -- the protocol -----------------------------------------------------------------------------------
def test_every_vrimit_error_crosses_the_pipe_as_its_own_class() -> None:
    damaged = EpisodeDamagedError("chunk 3 fails", episode_id="ep-00002", array="data/state")
    back = p.decode_error(*p.encode_error(damaged))
    assert type(back) is EpisodeDamagedError and (back.episode_id, back.array, back.message) == (
        "ep-00002", "data/state", "chunk 3 fails")
    locked = p.decode_error(*p.encode_error(StoreLockedError("held by pid 7")))
    assert type(locked) is StoreLockedError and isinstance(locked, StoreError)
    assert type(p.decode_error("os:system", "no")) is not type(locked)  # only vrimit errors are rebuilt
    with pytest.raises(ConfigError, match="unknown engine command 'jump'"):
        p.command_named("jump")
    with pytest.raises(ConfigError, match="takes seed, not height"):
        p.command_named("reset_episode", height=3)


def test_a_port_in_use_fails_the_start_as_port_in_use_error() -> None:
    with EngineProcess(CONFIG) as first:
        taken = replace(CONFIG, receiver=ReceiverConfig(port=first.address[1]))
        with pytest.raises(PortInUseError, match="already in use"):
            EngineProcess(taken).start()


# -- saves beside the loop ----------------------------------------------------------------------------
def test_quick_saves_and_a_save_while_the_next_episode_records_are_each_reported_once(tmp_path: Path) -> None:
    store = tmp_path / "demos.zarr"
    with engine_with_hand() as proc:
        tickets, pairs = [], []
        for _ in range(3):  # each save is handed over while the one before may still be in flight
            record(proc, store, pairs=3)
            pairs.append(proc.request(p.RecordStop()))
            tickets.append(proc.request(p.Save(store=str(store), label=f"quick {len(tickets)}")))
        record(proc, store, pairs=3)  # the next episode records while those saves run
        ticks_before = proc.snapshot().tick
        outcomes = []
        deadline = time.monotonic() + 180
        while len(outcomes) < 3 and time.monotonic() < deadline:
            outcomes += proc.save_outcomes()
            time.sleep(0.05)
        t = proc.snapshot()
        assert t.recording and t.pair_count >= 3 and t.tick > ticks_before  # it never stopped
        assert proc.save_outcomes() == []  # nothing is reported twice
        proc.request(p.Discard())
    assert sorted(o.ticket for o in outcomes) == tickets and all(o.saved for o in outcomes)
    ids = [o.episode_id for o in sorted(outcomes, key=lambda o: o.ticket)]
    assert store_ids(store) == ids and len(set(ids)) == 3
    with DemoStore.open(store) as s:
        assert [s.info(i).label for i in ids] == ["quick 0", "quick 1", "quick 2"]
        assert [s.info(i).n_pairs for i in ids] == pairs


def test_a_save_into_a_locked_store_fails_as_store_locked_and_keeps_the_episode(tmp_path: Path) -> None:
    store = tmp_path / "demos.zarr"
    with engine_with_hand() as proc:
        record(proc, store)
        pairs = proc.request(p.RecordStop())
        with DemoStore.open(store, writable=True, create=True):  # another tool holds the writer lock
            ticket = proc.request(p.Save(store=str(store), label="kept"))
            with pytest.raises(StoreLockedError):
                proc.saved(ticket)
            t = proc.snapshot()
            assert t.has_episode and t.pair_count == pairs and not t.recording  # back in memory, unsaved
        episode_id = proc.saved(proc.request(p.Save(store=str(store), label="kept")))
        assert not proc.snapshot().has_episode
    with DemoStore.open(store) as s:
        assert s.info(episode_id).n_pairs == pairs and [i.id for i in s.episodes()] == [episode_id]


@pytest.fixture
def small_disk(tmp_path: Path) -> Iterator[Path]:
    """A real 1 MiB tmpfs (the test runs as root in CI, as ``.ci/run`` does)."""
    mount = tmp_path / "small"
    mount.mkdir()
    done = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=1m", "tmpfs", str(mount)], capture_output=True)
    assert done.returncode == 0, f"cannot mount a tmpfs (needs root): {done.stderr.decode()}"
    try:
        yield mount
    finally:
        subprocess.run(["umount", "-l", str(mount)], check=False)


def test_a_save_onto_a_full_disk_fails_keeps_the_episode_and_saves_once_there_is_room(small_disk: Path,
                                                                                       tmp_path: Path) -> None:
    store = small_disk / "demos.zarr"
    with DemoStore.open(store, writable=True, create=True):
        pass
    filler = small_disk / "filler"
    with open(filler, "wb", buffering=0) as f, contextlib.suppress(OSError):  # fill the disk to its last few kB
        while True:
            f.write(b"\0" * 4096)
    with engine_with_hand() as proc:
        record(proc, store, pairs=10)
        pairs = proc.request(p.RecordStop())
        with pytest.raises(StoreError) as failed:
            proc.saved(proc.request(p.Save(store=str(store), label="full")))
        assert "space" in failed.value.message.lower()
        assert proc.snapshot().has_episode  # kept in memory
        filler.unlink()
        episode_id = proc.saved(proc.request(p.Save(store=str(store), label="full")))
    assert store_ids(store) == [episode_id]
    with DemoStore.open(store) as s:
        assert s.info(episode_id).n_pairs == pairs


def _record_ticks(rec: EpisodeRecorder, n: int, value: float, operator: str = "") -> None:
    rec.start("free", [f"s{i}" for i in range(9)], [*(f"j{i}" for i in range(6)), "gripper"], operator=operator)
    for i in range(n):
        rec.on_tick(i * 5_000_000, np.full(6, value), np.full(6, value + 1e-3 * i), 0.5, np.full(9, value), False)
    rec.on_packets([(1_000, b"datagram")])


def _state(pid: int) -> str:
    with open(f"/proc/{pid}/stat") as f:
        return f.read().split(") ")[1][0]


def test_a_writer_killed_between_its_commit_and_its_answer_reports_the_save_once_and_never_saves_twice(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    store = tmp_path / "demos.zarr"
    rec = EpisodeRecorder(RecorderConfig(demo_rate_hz=100.0, initial_ticks=64))
    writer = EpisodeWriter(rec)
    monkeypatch.setenv(STOP_AFTER_COMMIT_ENV, "1")  # the writer stops itself after its commit, unanswered
    try:
        _record_ticks(rec, 120, 1.0, operator="tester")
        ticket = writer.submit(rec.hand_over(label="first"), store)
        child = wait_for(lambda: writer.child_pid, 60, "the writer process")
        wait_for(lambda: _state(child) == "T", 120, "the writer to stop between its commit and its answer")
        committed = store_ids(store)
        assert len(committed) == 1  # on disk, and the engine has not been told
        monkeypatch.delenv(STOP_AFTER_COMMIT_ENV)
        os.kill(child, signal.SIGKILL)
        assert writer.drain(120)
        (outcome,) = writer.outcomes()
        # Reported saved, under the id the dead writer committed: nothing is held to be saved again.
        assert (outcome.ticket, outcome.episode_id, outcome.error) == (ticket, committed[0], None)
        assert writer.held == 0 and writer.child_pid not in (None, child)
        _record_ticks(rec, 80, 2.0, operator="tester")  # the next recording is a new episode
        writer.submit(rec.hand_over(label="second"), store)
        assert writer.drain(120)
        assert [o.saved for o in writer.outcomes()] == [True]
    finally:
        writer.close(30)
    with DemoStore.open(store) as s:
        assert [(i.label, i.n_ticks) for i in s.episodes()] == [("first", 120), ("second", 80)]


def test_a_save_retried_after_an_unanswered_commit_finds_the_first_and_writes_nothing(tmp_path: Path) -> None:
    """The retry paths (a save again after a failure report, the stopping engine's rescue) save through
    ``append_once``: a recording the store already holds is not stored twice; another one is."""
    store = tmp_path / "demos.zarr"
    rec = EpisodeRecorder(RecorderConfig(demo_rate_hz=100.0, initial_ticks=64))
    _record_ticks(rec, 100, 1.0)
    taken = rec.hand_over(label="once")
    child = WriterChild()
    try:
        first = child.save(taken, store)
        assert child.find(taken, store) == first
        assert child.save(taken, store) == first  # the writer's retry
    finally:
        child.close()
    with DemoStore.open(store, writable=True) as s:
        assert s.append_once(taken.episode()) == first  # the rescue's
        _record_ticks(rec, 100, 1.0)  # the same lengths, a later start: another recording
        other = rec.hand_over(label="twice")
        assert s.saved_as(other.key()) is None
        second = s.append_once(other.episode())
        assert second != first and [i.id for i in s.episodes()] == [first, second]


def test_sigkill_during_a_save_leaves_the_store_whole_and_writable_at_once(tmp_path: Path) -> None:
    store = tmp_path / "demos.zarr"
    with DemoStore.open(store, writable=True, create=True):
        pass  # the store exists, last held by this test
    proc = EngineProcess(CONFIG)
    proc.start()
    try:
        with sender_for(proc.address, CIRCLE):
            wait_for(lambda: proc.snapshot().engaged, 30, "the engine to engage")
            record(proc, store, pairs=20)
            pairs = proc.request(p.RecordStop())
            (writer,) = _children(proc.pid)
            proc.request(p.Save(store=str(store), label="killed"))
            # Kill the engine while its writer process holds the store's lock (it is saving).
            wait_for(lambda: _holder_pid(store) == writer or _episodes(store), 120,
                     "the writer process to take the store's lock")
            os.kill(proc.pid, signal.SIGKILL)
            wait_for(lambda: not proc.alive, 10, "the engine to die")
            wait_for(lambda: not alive(writer), 10, "the writer process to die with it")
    finally:
        proc.stop(timeout_s=1.0)
    # The store opens for writing at once (no orphan holds it), whole: the cut save is not in it, or all of it is.
    with DemoStore.open(store, writable=True) as s:
        assert not s.verify().damaged
        infos = s.episodes()
    assert [(i.label, i.n_pairs) for i in infos] in ([], [("killed", pairs)])


def _episodes(store: Path) -> int:
    with DemoStore.open(store) as s:
        return len(s.episodes())


def _holder_pid(store: Path) -> int | None:
    holder = read_holder(store)
    return holder.pid if holder is not None else None


def _children(pid: int | None) -> list[int]:
    assert pid is not None
    out = []
    for task in os.listdir(f"/proc/{pid}/task"):
        with open(f"/proc/{pid}/task/{task}/children") as f:
            out += [int(c) for c in f.read().split()]
    assert out, "the engine's writer process runs from the start"
    return out


# -- the session and the app -------------------------------------------------------------------------
def test_the_session_reports_each_save_once_and_waits_for_saves_in_flight_when_it_stops(tmp_path: Path) -> None:
    config = app_config(tmp_path / "demos.zarr").session
    session = TeleopSession(replace(config, engine=CONFIG))
    session.start()
    try:
        wait_for(lambda: session.snapshot().engaged, 30, "the synthetic hand to engage")
        tickets = []
        for label in ("a", "b"):
            session.toggle_recording()
            wait_for(lambda: session.snapshot().pair_count >= 3, 20, "three pairs")
            tickets.append(session.save(label))
        assert session.saves_pending <= set(tickets)
    finally:
        outcomes = session.stop()  # waits for both saves before the engine stops
    reported = session.saved_ids
    assert len(reported) == 2 and len(set(reported)) == 2 and not session.saves_pending
    assert store_ids(session.store_path) == reported
    assert {o.ticket for o in outcomes} <= set(tickets)


def test_the_recording_panel_says_saving_while_a_save_is_in_flight_and_names_a_held_one() -> None:
    recorded = Telemetry.from_json(json.loads((TESTS / "fixtures" / "telemetry-reach-recording.json").read_text()))
    panel = RecordingPanel("reach")
    assert "saving" not in panel.compose_text(recorded).plain
    assert "saving…" in panel.compose_text(replace(recorded, saves_in_flight=1)).plain
    held = panel.compose_text(replace(recorded, saves_held=1)).plain
    assert "1 unsaved (its save failed)" in held


async def test_the_app_names_each_save_once_the_writer_reports_and_quitting_mid_save_loses_nothing(
        tmp_path: Path) -> None:
    store = tmp_path / "demos.zarr"
    app = make_app(app_config(store, first_seed=3))
    async with app.run_test(size=(80, 24)) as pilot:
        await wait_engaged(pilot)
        await press_keys(pilot, "r")
        await wait_until(pilot, lambda: app.telemetry.pair_count >= 20, 30, "twenty pairs")
        await press_keys(pilot, "s")
        await wait_until(pilot, lambda: isinstance(app.screen, SaveDialog), 5, "the label prompt")
        await press_keys(pilot, *"first", "enter")
        panel = app.screen.query_one(RecordingPanel)
        await wait_until(pilot, lambda: "ep-00001" in panel.text, 30, "the panel to name the saved episode")
        await press_keys(pilot, "r")
        await wait_until(pilot, lambda: app.telemetry.pair_count >= 20, 30, "twenty pairs of the second")
        await press_keys(pilot, "q")  # quit with the demo in memory: save it, then quit (the save is in flight)
        await wait_until(pilot, lambda: isinstance(app.screen, ChoiceDialog), 5, "the quit question")
        await press_keys(pilot, "s")
        await wait_until(pilot, lambda: not app.is_running, 60, "the app to exit")
    ids = store_ids(store)
    assert app.session.saved_ids == ids and len(ids) == 2  # each saved episode reported once, none lost
