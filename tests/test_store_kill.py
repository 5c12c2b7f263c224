"""Nothing saved is ever lost: real writer processes are SIGKILLed mid-save and mid-compact.

Each run reopens the store afterwards and checks every episode it holds against the seed it was
generated from, that every episode the writer reported as saved is there, and that a plain zarr
reader sees a consistent ReplayBuffer layout again.
"""

from __future__ import annotations

import json
import os
import random
import shutil
import signal
import subprocess
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import zarr
from store_helpers.episodes import make_episode, same_data
from store_helpers.replay_buffer import open_replay_buffer

from vrimit_tui.errors import StoreError
from vrimit_tui.store.episode import Episode
from vrimit_tui.store.errors import StoreLockedError, UnfinishedSaveError
from vrimit_tui.store.store import DemoStore

TESTS = Path(__file__).resolve().parent


def spawn(mode: str, path: Path) -> subprocess.Popen[str]:
    return subprocess.Popen(
        [sys.executable, "-m", "store_helpers.writer", mode, str(path)], cwd=TESTS, stdout=subprocess.PIPE,
        stderr=subprocess.PIPE, text=True,
    )


def expect_line(proc: subprocess.Popen[str], word: str) -> str:
    line = proc.stdout.readline() if proc.stdout else ""
    if not line.startswith(word):
        proc.kill()
        raise AssertionError(f"writer said {line!r}, expected {word!r}; stderr: {proc.communicate()[1][-2000:]}")
    return line


def check_intact(store: DemoStore) -> list[str]:
    """Every episode matches its seed, and a plain zarr reader sees consistent ends; returns the ids."""
    for info in store.episodes():
        assert same_data(store.get_episode(info.id), make_episode(info.seed)) == [], info.id
    ids = [i.id for i in store.episodes()]
    root = zarr.open_group(str(store.path), mode="r")
    ends = root["meta/episode_ends"][:]
    assert len(ends) == len(ids)
    if len(ids):
        for key in ("state", "action", "t_s", "lost"):
            assert root["data"][key].shape[0] == ends[-1]
        assert root["traj/t_ns"].shape[0] == root["traj/episode_ends"][-1]
    assert not [p for p in store.path.parent.iterdir() if p.name.startswith(f".{store.path.name}.")]
    return ids


def kept_rows(path: Path, notice: str, episode: Episode) -> dict[str, Any]:
    """The folder ``notice`` names holds the rows of ``episode``, as cut; returns its ``info.json``."""
    folder = Path(notice.rsplit(" kept in ", 1)[1])
    assert folder.parent == path.parent / f"{path.name}.recovered" and folder.is_dir()
    for name, field in (("data-state", "state"), ("traj-q_rad", "traj_q_rad"), ("raw-bytes", "raw_bytes")):
        np.testing.assert_array_equal(np.load(folder / f"{name}.npy"), getattr(episode, field))
    info = json.loads((folder / "info.json").read_text())
    info.setdefault("unfinished_save", None)
    return info


def test_kill_at_every_step_of_a_save_and_of_a_compact(tmp_path: Path) -> None:
    template = tmp_path / "template.zarr"
    with DemoStore.create(template) as store:
        for seed in (1, 2, 3):
            store.append_episode(make_episode(seed))
        store.discard("ep-00002")
    points = {p: p for p in ("after-rows", "after-pending", "after-commit", "after-switch", "mid-publish",
                             "compact-before-swap",
                             "compact-after-swap", "compact-fallback-between", "compact-fallback-ok")}
    points["after-pending-2"] = "after-pending"
    points["first-save-after-rows"] = "after-rows"
    points["first-save-mid-publish"] = "mid-publish"
    points["first-save-after-switch"] = "after-switch"
    empty = tmp_path / "empty.zarr"
    DemoStore.create(empty).close()
    runs = {}
    for name, point in points.items():
        path = tmp_path / "runs" / f"{name}.zarr"
        path.parent.mkdir(exist_ok=True)
        shutil.copytree(empty if name.startswith("first-save") else template, path)
        runs[name] = (path, spawn(f"crash-{point}", path))
    for point, (_path, proc) in runs.items():
        out, err = proc.communicate(timeout=60)
        expected = 0 if point == "compact-fallback-ok" else -signal.SIGKILL
        assert proc.returncode == expected, f"{point}: rc {proc.returncode}\n{out}\n{err[-2000:]}"
        assert out.startswith("ready")

    def reopen(point: str, **kwargs: object) -> DemoStore:
        return DemoStore.open(runs[point][0], writable=True, **kwargs)

    # Diffusion Policy's ReplayBuffer opens the store as the kill left it, before any vrimit writer repaired
    # it, at every point; only where the file system has no symlinks, a kill inside the renames that publish
    # the new shapes one by one leaves them out of step (docs/store.md).
    dp_lengths = {"after-rows": 36, "after-pending": 36, "after-pending-2": 36, "after-commit": 36,
                  "after-switch": 48, "first-save-after-rows": None, "first-save-after-switch": 12}
    for point, length in dp_lengths.items():
        assert set(open_replay_buffer(runs[point][0]).values()) <= {length}, point
    for point in ("mid-publish", "first-save-mid-publish"):
        with pytest.raises((AssertionError, IndexError)):
            open_replay_buffer(runs[point][0])

    # Killed after the rows were written beyond the arrays' shapes, before they were marked complete: no reader
    # ever saw them, and the next save writes over them.
    with DemoStore.open(runs["after-rows"][0]) as reader:
        assert [i.seed for i in reader.episodes(status=None)] == [1, 2, 3], "readers see committed episodes only"
    with reopen("after-rows") as store:
        assert store.notices == []
        assert check_intact(store) == ["ep-00001", "ep-00002", "ep-00003"]
        assert store.append_episode(make_episode(9)) == "ep-00004"
        assert check_intact(store)[-1] == "ep-00004"
    with reopen("first-save-after-rows") as store:
        assert check_intact(store) == [] and store.append_episode(make_episode(9)) == "ep-00001"
        assert check_intact(store) == ["ep-00001"]

    # Killed with the rows complete but not committed: offered for recovery, or discarded.
    with DemoStore.open(runs["after-pending"][0]) as reader:
        assert reader.unfinished is not None and len(reader.episodes()) == 3
    with reopen("after-pending") as store:
        assert store.unfinished is not None and store.unfinished.id == "ep-00004"
        with pytest.raises(UnfinishedSaveError, match="recover it"):
            store.append_episode(make_episode(9))
        assert store.recover_unfinished() == "ep-00004"
        assert check_intact(store)[-1] == "ep-00004"
    with reopen("after-pending-2", unfinished="discard") as store:
        assert store.unfinished is None
        (notice,) = [n for n in store.notices if "discarded the unfinished save" in n]
        assert check_intact(store) == ["ep-00001", "ep-00002", "ep-00003"]
        assert store.append_episode(make_episode(9)) == "ep-00004"
    assert kept_rows(runs["after-pending-2"][0], notice, make_episode(4))["unfinished_save"]["record"]["id"] == \
        "ep-00004"

    # Killed after the commit, before its shapes were published: the episode is saved; the next writer, having
    # checked its rows against the commit's checksums, publishes the shapes and the episode_ends.
    for point in ("after-commit", "mid-publish"):
        with reopen(point) as store:
            assert any("before publishing its arrays' new lengths" in n for n in store.notices), point
            assert check_intact(store) == ["ep-00001", "ep-00002", "ep-00003", "ep-00004"]
        assert set(open_replay_buffer(runs[point][0]).values()) == {48}
    with reopen("first-save-mid-publish") as store:
        assert check_intact(store) == ["ep-00001"]
    assert set(open_replay_buffer(runs["first-save-mid-publish"][0]).values()) == {12}
    # Killed right after the one rename that published the shapes: saved, nothing to repair.
    with reopen("after-switch") as store:
        assert store.notices == [] and check_intact(store)[-1] == "ep-00004"
    with reopen("first-save-after-switch") as store:
        assert store.notices == [] and check_intact(store) == ["ep-00001"]

    # Compaction killed before the swap: the old store is untouched, the half copy removed.
    with reopen("compact-before-swap") as store:
        assert check_intact(store) == ["ep-00001", "ep-00002", "ep-00003"] and store.generation == 0
    # ... right after the atomic swap: the new store is in place, the old one removed on open.
    with reopen("compact-after-swap") as store:
        assert check_intact(store) == ["ep-00001", "ep-00003"] and store.generation == 1
    # Without an atomic exchange, killed between the two renames: the next writer finishes the swap.
    with pytest.raises(StoreError, match="mid-compaction"):
        DemoStore.open(runs["compact-fallback-between"][0])
    with reopen("compact-fallback-between") as store:
        assert any("finished a compaction" in n for n in store.notices)
        assert check_intact(store) == ["ep-00001", "ep-00003"] and store.generation == 1
    with reopen("compact-fallback-ok") as store:
        assert check_intact(store) == ["ep-00001", "ep-00003"] and store.notices == []


def _save_kills(path: Path, rng: random.Random, rounds: int) -> int:
    """Kill a save loop at random moments; returns how many episodes the store ends with."""
    reported: set[str] = set()
    for _ in range(rounds):
        proc = spawn("save-loop", path)
        expect_line(proc, "ready")
        expect_line(proc, "saving")
        reported.add(expect_line(proc, "saved").split()[1])  # one save per round, however slow the machine is
        time.sleep(rng.uniform(0.05, 0.35))
        proc.send_signal(signal.SIGKILL)
        out, _err = proc.communicate(timeout=30)
        reported |= {line.split()[1] for line in out.splitlines() if line.startswith("saved")}
        with DemoStore.open(path, writable=True, unfinished="recover") as store:
            ids = check_intact(store)
        assert reported <= set(ids), f"lost saved episodes {reported - set(ids)}"
    return len(ids)


def _compact_kills(path: Path, rng: random.Random, rounds: int) -> int:
    """Kill a compact loop at random moments inside ``compact``; returns how many kills hit one."""
    survivors: set[str] = set()
    hits = 0
    duration = 0.3
    for k in range(rounds):
        proc = spawn("compact-loop", path)
        expect_line(proc, "ready")
        if k == 0:
            # Let one compaction finish, to learn how long one takes on this machine.
            expect_line(proc, "discarded")
            expect_line(proc, "compact-start")
            started = time.monotonic()
            expect_line(proc, "compacted")
            duration = time.monotonic() - started
        expect_line(proc, "discarded")
        expect_line(proc, "compact-start")
        time.sleep(rng.uniform(0.0, 0.9 * duration))
        proc.send_signal(signal.SIGKILL)
        out, _err = proc.communicate(timeout=30)
        hits += "compacted" not in out
        with DemoStore.open(path, writable=True, unfinished="recover") as store:
            ids = check_intact(store)
            kept = {i.id for i in store.episodes(status="kept")}
        assert survivors <= set(ids), f"lost kept episodes {survivors - set(ids)}"
        survivors = kept
    return hits


def test_sigkill_at_random_moments_never_loses_a_saved_episode(tmp_path: Path) -> None:
    rng = random.Random(20240607)
    with ThreadPoolExecutor(max_workers=2) as pool:
        saves = pool.submit(_save_kills, tmp_path / "saves.zarr", random.Random(rng.random()), 3)
        compacts = pool.submit(_compact_kills, tmp_path / "compacts.zarr", random.Random(rng.random()), 3)
        assert saves.result() > 0
        assert compacts.result() >= 1, "no kill landed inside a compaction"


def test_the_lock_names_the_writer_process_and_dies_with_it(tmp_path: Path) -> None:
    path = tmp_path / "s.zarr"
    proc = spawn("save-loop", path)
    try:
        expect_line(proc, "ready")
        with pytest.raises(StoreLockedError, match=rf"pid {proc.pid} on .*writer.py save-loop"):
            DemoStore.open(path, writable=True)
        with DemoStore.open(path) as reader:
            assert reader.writer() is not None and reader.writer().pid == proc.pid
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.communicate(timeout=30)
    # kill -9 released the flock: no stale lock file to clean up by hand.
    with DemoStore.open(path, writable=True, unfinished="recover") as store:
        assert store.writer().pid == os.getpid()
        check_intact(store)


DP_KILLS = 20


def test_diffusion_policy_opens_the_store_after_every_kill_inside_a_save(tmp_path: Path) -> None:
    """SIGKILL a saving writer at seeded moments inside its saves; after each kill, before any vrimit writer
    has touched the store, open it as Diffusion Policy's ReplayBuffer does (its length assertion included)."""
    path = tmp_path / "dp.zarr"
    rng = random.Random(20261224)
    proc = spawn("save-loop", path)
    expect_line(proc, "ready")
    durations = []
    for _ in range(4):  # how long a save takes on this machine, right now
        expect_line(proc, "saving")
        started = time.monotonic()
        expect_line(proc, "saved")
        durations.append(time.monotonic() - started)
    proc.kill()
    proc.communicate(timeout=30)
    save_s = sorted(durations)[len(durations) // 2]
    reported: set[str] = set()
    opened, inside, refusals = 0, 0, []
    for k in range(DP_KILLS):
        proc = spawn("save-loop", path)
        expect_line(proc, "ready")
        expect_line(proc, "saving")
        time.sleep(rng.uniform(0.0, save_s))
        proc.send_signal(signal.SIGKILL)
        out, _err = proc.communicate(timeout=30)
        lines = out.splitlines()
        inside += not lines or lines[-1].startswith("saving")  # no "saved" after the last "saving": killed mid-save
        reported |= {line.split()[1] for line in lines if line.startswith("saved")}
        try:
            open_replay_buffer(path)
            opened += 1
        except (AssertionError, IndexError) as exc:
            refusals.append(f"kill {k}: {exc}")
        with DemoStore.open(path, writable=True, unfinished="recover") as store:
            ids = check_intact(store)
        assert reported <= set(ids), f"lost saved episodes {reported - set(ids)}"
        open_replay_buffer(path)
    print(f"Diffusion Policy opened the store after {opened}/{DP_KILLS} SIGKILLs ({inside} inside a save; "
          f"median save {save_s * 1000:.1f} ms)")
    assert inside >= DP_KILLS // 2, f"only {inside} of {DP_KILLS} kills landed inside a save"
    assert opened == DP_KILLS, refusals
