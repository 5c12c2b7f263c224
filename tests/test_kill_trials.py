"""SIGTERM and SIGKILL at random moments, of the engine process while it records and saves, and of
the operator app: afterwards every store opens, every episode reported saved is there and verifies,
and the store's lock is free.

The moments come from a seeded generator, spread over the first seconds after the engine is
engaged, half of them aimed inside a save (a save takes tens of ms, a random moment rarely hits
one). Trials run four at a time, each worker with a store of its own that it reuses for its trials.
"""

from __future__ import annotations

import os
import random
import shutil
import signal
import subprocess
import sys
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field, replace
from pathlib import Path

import pytest
from processes import alive, descendants

from vrimit_tui.engine.engine import EngineConfig
from vrimit_tui.engine.process import EngineProcess
from vrimit_tui.engine.realtime import RealtimeConfig
from vrimit_tui.errors import VrimitError
from vrimit_tui.hand.receiver import ReceiverConfig
from vrimit_tui.hand.sender import HandSender, SenderConfig
from vrimit_tui.hand.synthetic import DEFAULT_CENTER_M, CirclePath
from vrimit_tui.store.errors import StoreLockedError
from vrimit_tui.store.store import DemoStore
from vrimit_tui.waiting import wait_for

REPO = Path(__file__).resolve().parents[1]
SEED = 1207
ENGINE_TRIALS = 20
APP_TRIALS = 20
WORKERS = 4
SIGNALS = (signal.SIGTERM, signal.SIGKILL)


@dataclass
class Trial:
    index: int
    signal: signal.Signals
    kill_after_s: float
    in_save: bool
    aim: int = 1
    """With ``in_save``: the save (1st, 2nd, 3rd) the kill is aimed into."""
    saved: list[str] = field(default_factory=list)
    """Episode ids the engine (or the store, read by the test) reported saved before the kill."""
    note: str = ""


def plan(n: int, seed: int, spread_s: float) -> list[Trial]:
    rng = random.Random(seed)
    return [Trial(i, SIGNALS[i % 2], rng.uniform(0.3, spread_s), in_save=i % 4 >= 2, aim=rng.randint(1, 3))
            for i in range(n)]


def check_store(path: Path, saved: list[str]) -> dict[str, int]:
    """The store opens writable at once (its lock is free), holds every reported episode, verifies clean.
    An uncommitted complete save a kill left is recovered, as `vrimit demos recover` does."""
    if not path.exists():
        assert not saved, f"{path} is gone but held {saved}"
        return {"episodes": 0, "recovered": 0}
    recovered = 0
    with DemoStore.open(path, writable=True) as store:
        if store.unfinished is not None:
            recovered = 1
    if recovered:
        DemoStore.open(path, writable=True, unfinished="recover").close()
    with DemoStore.open(path, writable=True) as store:
        ids = [i.id for i in store.episodes()]
        missing = [i for i in saved if i not in ids]
        assert not missing, f"episodes reported saved are gone: {missing} (the store holds {ids})"
        report = store.verify()
        assert not report.damaged, report.to_json()
    return {"episodes": len(ids), "recovered": recovered}


# -- the engine process ------------------------------------------------------------------------------
ENGINE_CONFIG = replace(EngineConfig(), rate_hz=250.0, receiver=ReceiverConfig(port=0),
                        realtime=RealtimeConfig(enabled=False))


def engine_trial(trial: Trial, store: Path, logs: Path) -> Trial:
    proc = EngineProcess(ENGINE_CONFIG, log_path=logs / f"engine-{trial.index}.log")
    proc.start()
    path = CirclePath(center_m=tuple(DEFAULT_CENTER_M["right"]), radius_m=0.05, freq_hz=0.5)
    hand = HandSender(SenderConfig(target=proc.address, fmt="binary", rate_hz=90.0, seed=trial.index), path)
    pid = proc.pid
    assert pid is not None
    try:
        hand.start()
        wait_for(lambda: proc.snapshot().engaged, 20, "the engine to engage on the synthetic hand")
        fired = threading.Event()

        def kill() -> None:
            os.kill(pid, trial.signal)
            fired.set()

        timer = None if trial.in_save else threading.Timer(trial.kill_after_s, kill)
        if timer is not None:
            timer.start()
        rng = random.Random(SEED + trial.index)
        try:
            while not fired.is_set():
                proc.command("record_start", operator="trial", store=str(store))
                time.sleep(rng.uniform(0.25, 0.4))
                aimed = trial.in_save and len(trial.saved) + 1 >= trial.aim
                if aimed:  # into the save: it runs in the engine once the command is read
                    threading.Timer(rng.uniform(0.0, 0.06), kill).start()
                try:
                    trial.saved.append(proc.saved(proc.command("save", store=str(store), label=f"t{trial.index}")))
                except StoreLockedError:
                    proc.command("discard")
                if aimed:
                    fired.wait(1.0)
        except (VrimitError, EOFError, OSError) as exc:  # the engine died under the command
            trial.note = type(exc).__name__
        finally:
            if timer is not None:
                timer.cancel()
        wait_for(lambda: not alive(pid), 20, f"engine {pid} to exit after {trial.signal.name}")
    finally:
        hand.close()
        proc.stop(timeout_s=1.0)
    return trial


def run_trials(trials: list[Trial], one, tmp_path: Path) -> tuple[list[dict[str, int]], list[int]]:
    """Run ``trials`` WORKERS at a time, worker k on store k; check each store after each of its trials.
    Returns every check, and the episodes each store holds at the end."""
    logs = tmp_path / "logs"
    logs.mkdir()
    stores = [tmp_path / f"store-{k}.zarr" for k in range(WORKERS)]
    saved: list[list[str]] = [[] for _ in range(WORKERS)]

    def worker(k: int) -> list[dict[str, int]]:
        out = []
        for trial in trials[k::WORKERS]:
            one(trial, stores[k], logs)
            saved[k] += trial.saved
            out.append(check_store(stores[k], saved[k]))
        return out

    with ThreadPoolExecutor(WORKERS) as pool:
        per_worker = list(pool.map(worker, range(WORKERS)))
    return [r for rs in per_worker for r in rs], [rs[-1]["episodes"] for rs in per_worker if rs]


def test_engine_process_killed_at_random_moments_loses_nothing_saved(tmp_path: Path) -> None:
    trials = plan(ENGINE_TRIALS, SEED, spread_s=2.0)
    checks, held = run_trials(trials, engine_trial, tmp_path)
    assert len(checks) == ENGINE_TRIALS
    by_signal = {s: sum(1 for t in trials if t.signal == s) for s in SIGNALS}
    assert by_signal == {signal.SIGTERM: ENGINE_TRIALS // 2, signal.SIGKILL: ENGINE_TRIALS // 2}
    saves = sum(len(t.saved) for t in trials)
    # Most kills must meet a store with episodes in it (saved, or rescued by a SIGTERMed engine).
    assert saves >= 3 and sum(held) >= ENGINE_TRIALS // 2, f"{saves} saves reported, stores hold {held}"
    cut = sum(1 for t in trials if t.note)
    print(f"\nengine kill trials: {ENGINE_TRIALS}, reported saves {saves}, commands cut by the kill {cut}, "
          f"recovered uncommitted saves {sum(c['recovered'] for c in checks)}, "
          f"episodes in the stores at the end {held}")


# -- the operator app --------------------------------------------------------------------------------
APP_TRIALS_CI = int(os.environ.get("VRIMIT_APP_KILL_TRIALS", str(APP_TRIALS)))
"""App trials run: all 20 planned moments (about a minute: each starts the whole app, Textual and its
engine process); ``VRIMIT_APP_KILL_TRIALS=N`` runs the first N, for a quicker look."""


def tmux(socket_name: str, *args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(["tmux", "-L", socket_name, *args], capture_output=True, text=True)


def app_trial(trial: Trial, store: Path, logs: Path) -> Trial:
    name = f"vrimit-kill-{os.getpid()}-{trial.index}"
    command = (f"cd {REPO} && exec env VRIMIT_RUNS={logs} TERM=xterm-256color {sys.executable} -m vrimit_tui "
               f"--synthetic --listen 127.0.0.1:0 --no-realtime --rate 250 --no-viewer --store {store}")
    tmux(name, "new-session", "-d", "-s", "op", "-x", "80", "-y", "24", command)
    try:
        app_pid = int(tmux(name, "display", "-p", "-t", "op", "#{pane_pid}").stdout)

        def screen() -> str:
            return tmux(name, "capture-pane", "-p", "-t", "op").stdout

        wait_for(lambda: "Guide" in screen(), 90, "the teleop screen (its side panel opens on the guide at 80×24)")
        tmux(name, "send-keys", "-t", "op", "l")  # the hand panel, which shows the clutch
        wait_for(lambda: "ENGAGED" in screen(), 90, "the app to engage on its synthetic hand")
        children = descendants(app_pid)  # the forkserver, the engine it forked, the writer, the hand sender
        kill_at = time.monotonic() + trial.kill_after_s
        rng = random.Random(SEED + trial.index)
        keys = [("r", 0.3), ("s", 0.2), ("Enter", 0.2)]  # record, save, accept the empty label (docs/app.md)
        while time.monotonic() < kill_at:
            key, pause_s = keys[0]
            keys = keys[1:] + keys[:1]
            tmux(name, "send-keys", "-t", "op", key)
            time.sleep(min(max(0.0, kill_at - time.monotonic()), pause_s + rng.uniform(0.0, 0.2)))
            if store.exists():  # what the store shows as saved, read without its lock as the demos screen does
                with DemoStore.open(store) as s:
                    trial.saved = [i.id for i in s.episodes()]
        os.kill(app_pid, trial.signal)
        for pid in [app_pid, *children]:
            wait_for(lambda pid=pid: not alive(pid), 30, f"process {pid} to exit after {trial.signal.name}")
    finally:
        tmux(name, "kill-server")
    return trial


@pytest.mark.skipif(shutil.which("tmux") is None, reason="tmux is not installed (.ci/run installs it)")
def test_app_killed_at_random_moments_loses_nothing_saved(tmp_path: Path) -> None:
    trials = plan(APP_TRIALS, SEED + 1, spread_s=4.0)[:APP_TRIALS_CI]
    for t in trials:
        t.in_save = False
    checks, held = run_trials(trials, app_trial, tmp_path)
    assert len(checks) == len(trials)
    seen = {(t.index % WORKERS, i) for t in trials for i in t.saved}
    print(f"\napp kill trials: {len(trials)} of {APP_TRIALS}, episodes seen saved before a kill {len(seen)}, "
          f"episodes in the stores at the end {held}")
