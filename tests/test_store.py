"""The zarr demo store: round trip of every field, the ReplayBuffer layout a plain zarr reader
sees, metadata operations that survive reopening, compact/export, and refusing bad directories."""

from __future__ import annotations

import hashlib
import json
import os
import warnings
from pathlib import Path

import numpy as np
import pytest
import zarr
from store_helpers.episodes import ACTION_NAMES, ARRAY_FIELDS, META_FIELDS, STATE_NAMES, make_episode, same_data

from vrimit_tui.errors import ConfigError, StoreError
from vrimit_tui.store.errors import (
    EpisodeError,
    ForeignDirectoryError,
    SchemaMismatchError,
    StoreCorruptError,
    StoreLockedError,
    UnknownEpisodeError,
)
from vrimit_tui.store.layout import COMMIT_KEY
from vrimit_tui.store.quality import compute_quality
from vrimit_tui.store.recorder import EpisodeRecorder
from vrimit_tui.store.store import DemoStore


def fill(path: Path, seeds: list[int], **kwargs: object) -> list[str]:
    with DemoStore.open(path, writable=True, create=True) as store:
        return [store.append_episode(make_episode(s, **kwargs)) for s in seeds]


def recorded_episode() -> object:
    """An episode through the recorder, as the engine makes it: 500 Hz ticks, raw datagrams."""
    rec = EpisodeRecorder()
    rec.start("pick", STATE_NAMES, ACTION_NAMES, operator="bo", seed=42)
    t0 = 1_700_000_000_000_000_000
    for i in range(1200):
        q = 0.3 * np.sin(np.arange(1, 7) * i / 500.0)
        if i % 7 == 0:
            rec.on_packets([(t0 + i * 2_000_000 - 300_000, f'{{"v":1,"seq":{i}}}'.encode())])
        rec.on_tick(t0 + i * 2_000_000, q, q + 0.01, 0.25, np.concatenate([q, [0.4, -0.1, 0.05]]), 400 <= i < 450)
    return rec.episode(success=True, label="clean")


def test_round_trip_of_every_field(tmp_path: Path) -> None:
    recorded = recorded_episode()
    synthetic = make_episode(5, traj=False, raw=False)
    synthetic.source = "synthetic"
    with DemoStore.create(tmp_path / "s.zarr") as store:
        ids = [store.append_episode(recorded), store.append_episode(synthetic)]
    with DemoStore.open(tmp_path / "s.zarr") as reader:
        for episode_id, original in zip(ids, [recorded, synthetic], strict=True):
            back = reader.get_episode(episode_id)
            assert same_data(original, back) == []
            for name in META_FIELDS:
                assert getattr(back, name) == getattr(original, name), name
            assert back.id == episode_id
            info = reader.info(episode_id)
            assert (info.task, info.operator, info.label, info.status, info.success, info.source) == (
                original.task, original.operator, original.label, "kept", original.success, original.source)
            assert (info.n_pairs, info.n_ticks, info.n_packets) == (original.n_pairs, original.n_ticks,
                                                                     original.n_packets)
            assert info.n_raw_bytes == len(original.raw_bytes)
            assert info.duration_s == pytest.approx(original.duration_s())
            assert info.quality == compute_quality(original)
            assert info.created.endswith("Z") and info.demo_rate_hz == 10.0
        assert reader.get_episode(ids[0]).packets() == recorded.packets()
        assert reader.info(ids[1]).n_ticks == 0 and reader.get_episode(ids[1]).traj_q_rad is None
        lean = reader.get_episode(ids[0], with_traj=False, with_raw=False)
        assert lean.n_ticks == 0 and lean.n_packets == 0 and np.array_equal(lean.state, recorded.state)
    assert set(ARRAY_FIELDS) <= {f for f in recorded.__slots__}


def test_a_plain_zarr_reader_sees_the_replay_buffer_layout(tmp_path: Path) -> None:
    path = tmp_path / "s.zarr"
    ids = fill(path, [1, 2, 3])
    with DemoStore.open(path, writable=True) as store:
        store.discard(ids[1])
        episodes = [store.get_episode(i) for i in ids]
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # zarr warns about any file that is not part of the hierarchy
        root = zarr.open_group(str(path), mode="r")
        tree = {name: sorted(root[name].keys()) for name in sorted(root.group_keys())}
        all_members = dict(root.members(max_depth=None))
    assert list(root.array_keys()) == []
    assert tree == {
        "data": ["action", "lost", "state", "t_s"],
        "meta": ["episode_ends"],
        "raw": ["bytes", "episode_ends", "packet_ends", "t_recv_ns"],
        "traj": ["episode_ends", "gripper_cmd", "lost", "q_cmd_rad", "q_rad", "t_ns"],
    }
    assert json.loads((path / ".zgroup").read_text()) == {"zarr_format": 2}
    for member in all_members.values():
        assert member.metadata.zarr_format == 2
    ends = root["meta/episode_ends"][:]
    assert ends.dtype == np.int64 and ends.tolist() == np.cumsum([e.n_pairs for e in episodes]).tolist()
    widths = {"state": len(STATE_NAMES), "action": len(ACTION_NAMES)}
    dtypes = {"state": np.float32, "action": np.float32, "t_s": np.float64, "lost": np.bool_}
    for key, arr in root["data"].arrays():
        # The ReplayBuffer's own check: every data array is exactly episode_ends[-1] long.
        assert arr.shape[0] == ends[-1]
        assert arr.dtype == dtypes[key]
        assert arr.chunks[1:] == arr.shape[1:], "chunked in time only"
        assert arr.shape[1:] == ((widths[key],) if key in widths else ())
    assert root["data/state"].attrs["names"] == list(STATE_NAMES)
    starts = np.concatenate([[0], ends[:-1]])
    for episode, a, b in zip(episodes, starts, ends, strict=True):
        np.testing.assert_array_equal(root["data/state"][a:b], episode.state)
        np.testing.assert_array_equal(root["data/action"][a:b], episode.action)
    traj_ends = root["traj/episode_ends"][:]
    raw_ends = root["raw/episode_ends"][:]
    np.testing.assert_array_equal(root["traj/q_rad"][traj_ends[0]:traj_ends[1]], episodes[1].traj_q_rad)
    packet_ends = root["raw/packet_ends"][:]
    second = root["raw/bytes"][packet_ends[raw_ends[0] - 1]:packet_ends[raw_ends[1] - 1]]
    np.testing.assert_array_equal(second, episodes[1].raw_bytes)
    commit = root["meta"].attrs[COMMIT_KEY]
    assert [e["id"] for e in commit["episodes"]] == ids
    assert [e["status"] for e in commit["episodes"]] == ["kept", "discarded", "kept"]


def test_labels_discards_and_success_survive_reopen(tmp_path: Path) -> None:
    path = tmp_path / "s.zarr"
    ids = fill(path, [1, 2, 3, 4])
    with DemoStore.open(path, writable=True) as store:
        before = (path / "data" / "state").stat().st_mtime_ns
        store.label(ids[0], "wobbly start")
        store.set_success(ids[0], False)
        store.discard(ids[1])
        store.discard(ids[2])
        store.restore(ids[2])
        assert (path / "data" / "state").stat().st_mtime_ns == before, "metadata updates rewrite no data"
    with DemoStore.open(path) as store:
        first = store.info(ids[0])
        assert (first.label, first.success) == ("wobbly start", False)
        assert [i.status for i in store.episodes()] == ["kept", "discarded", "kept", "kept"]
        assert [i.id for i in store.episodes(status="kept")] == [ids[0], ids[2], ids[3]]
        assert [i.id for i in store.episodes(label="wobbly start")] == [ids[0]]
        assert [i.id for i in store.episodes(success="no")] == [ids[0], ids[2]]  # seeds 3 % 3 == 0 → failed
        assert store.episodes(task="pick") == []
        with pytest.raises(ConfigError):
            store.episodes(status="deleted")
        with pytest.raises(UnknownEpisodeError, match="ep-00099"):
            store.info("ep-00099")


@pytest.mark.slow
def test_compact_drops_discarded_episodes_and_keeps_every_other_one(tmp_path: Path) -> None:
    path = tmp_path / "s.zarr"
    ids = fill(path, [1, 2, 3, 4, 5])
    with DemoStore.open(path, writable=True) as store:
        store.discard(ids[1])
        store.discard(ids[3])
        store.label(ids[4], "last")
        report = store.compact()
        assert report.dropped_ids == (ids[1], ids[3]) and report.kept == 3 and report.generation == 1
        assert report.bytes_after < report.bytes_before
        new_id = store.append_episode(make_episode(6))
    assert new_id == "ep-00006", "ids are never reused"
    assert sorted(os.listdir(tmp_path)) == ["s.zarr"], "no copy is left beside the store"
    with DemoStore.open(path) as store:
        assert [i.id for i in store.episodes()] == [ids[0], ids[2], ids[4], new_id]
        assert store.info(ids[4]).label == "last" and store.generation == 1
        for info in store.episodes():
            assert same_data(store.get_episode(info.id), make_episode(info.seed)) == []
    root = zarr.open_group(str(path), mode="r")
    assert root["meta/episode_ends"][:].tolist() == [12, 24, 36, 48]
    assert root["data/state"].shape[0] == 48


@pytest.mark.slow
def test_export_writes_a_new_store_with_the_selection(tmp_path: Path) -> None:
    path = tmp_path / "s.zarr"
    with DemoStore.create(path) as store:
        ids = [store.append_episode(make_episode(s, task="reach" if s < 5 else "pick")) for s in range(1, 8)]
        store.discard(ids[0])
    with DemoStore.open(path) as store:
        exported = store.export(tmp_path / "reach_ok.zarr", task="reach", success="yes")
        assert exported == [ids[1], ids[3]]  # seed 1 is discarded; seeds 2 and 4 succeeded, 3 failed
        with pytest.raises(ForeignDirectoryError, match="never overwrites"):
            store.export(tmp_path / "reach_ok.zarr", task="reach")
        with pytest.raises(StoreError, match="no episode matches"):
            store.export(tmp_path / "none.zarr", task="stack")
        assert store.export(tmp_path / "one.zarr", ids=[ids[6]]) == [ids[6]]
    with DemoStore.open(tmp_path / "reach_ok.zarr", writable=True) as out:
        assert [i.id for i in out.episodes()] == exported
        for info in out.episodes():
            assert same_data(out.get_episode(info.id), make_episode(info.seed, task="reach")) == []
        assert out.append_episode(make_episode(9)) == "ep-00008", "ids continue after the source's"
    assert not any(p.name.startswith(".") for p in tmp_path.iterdir())


def _tree_digest(path: Path) -> str:
    h = hashlib.sha256()
    for p in sorted(path.rglob("*")):
        h.update(str(p.relative_to(path)).encode())
        if p.is_file():
            h.update(p.read_bytes())
    return h.hexdigest()


@pytest.mark.slow
def test_missing_foreign_and_corrupt_directories_are_refused_and_never_touched(tmp_path: Path) -> None:
    with pytest.raises(StoreError, match="does not exist"):
        DemoStore.open(tmp_path / "nope.zarr")
    with pytest.raises(StoreError, match="does not exist"):
        DemoStore.open(tmp_path / "nope.zarr", writable=True)
    (tmp_path / "file.zarr").write_text("hello")
    foreign = tmp_path / "photos"
    foreign.mkdir()
    (foreign / "cat.jpg").write_bytes(b"\xff\xd8 not really")
    other_zarr = tmp_path / "dp.zarr"
    zarr.open_group(str(other_zarr), mode="w", zarr_format=2).create_group("data")
    digests = {p: _tree_digest(p) for p in (foreign, other_zarr)}
    for target, match in ((tmp_path / "file.zarr", "is a file"), (foreign, "not a vrimit demo store"),
                          (other_zarr, "zarr store but not a vrimit")):
        with pytest.raises(ForeignDirectoryError, match=match):
            DemoStore.open(target, writable=True, create=True)
        with pytest.raises(ForeignDirectoryError):
            DemoStore.create(target)
    assert (tmp_path / "file.zarr").read_text() == "hello"
    assert {p: _tree_digest(p) for p in digests} == digests

    path = tmp_path / "s.zarr"
    fill(path, [1, 2])
    with pytest.raises(StoreError, match="already a demo store"):
        DemoStore.create(path)
    commit_file = path / "meta" / ".zattrs"
    good = commit_file.read_bytes()
    commit_file.write_bytes(good[: len(good) // 2])
    with pytest.raises(StoreCorruptError, match="not valid JSON"):
        DemoStore.open(path)
    commit_file.write_bytes(good)
    marker = path / ".zattrs"
    attrs = json.loads(marker.read_text())
    attrs["vrimit_store"]["version"] = 99
    marker.write_text(json.dumps(attrs))
    with pytest.raises(StoreError, match="newer vrimit"):
        DemoStore.open(path)
    attrs["vrimit_store"]["version"] = 1
    marker.write_text(json.dumps(attrs))
    # Rows removed behind the store's back: the writer refuses and changes nothing. (A shape short of the last
    # episode's rows alone, with those rows there as saved, is a save stopped before its publish: see test_store_kill.)
    zarray = path / "traj" / "q_rad" / ".zarray"
    meta = json.loads(zarray.read_text())
    for cut, remove_chunk in ((5, True), (300, False)):  # rows of the last episode gone; rows of the first one
        shorter = dict(meta, shape=[meta["shape"][0] - cut, *meta["shape"][1:]])
        zarray.write_text(json.dumps(shorter))
        chunk = path / "traj" / "q_rad" / "0.0"
        if remove_chunk:
            saved = chunk.read_bytes()
            chunk.unlink()
        before = _tree_digest(path)
        with pytest.raises(StoreCorruptError, match="traj/q_rad holds"):
            DemoStore.open(path, writable=True)
        assert _tree_digest(path) == before
        if remove_chunk:
            chunk.write_bytes(saved)


@pytest.mark.slow
def test_one_writer_at_a_time_and_readers_need_no_lock(tmp_path: Path) -> None:
    path = tmp_path / "s.zarr"
    fill(path, [1])
    with DemoStore.open(path, writable=True) as writer:
        with pytest.raises(StoreLockedError, match=rf"pid {os.getpid()} on "):
            DemoStore.open(path, writable=True)
        with DemoStore.open(path) as reader:
            assert len(reader) == 1
            assert reader.writer() is not None and reader.writer().pid == os.getpid()
            writer.append_episode(make_episode(2))
            assert [i.seed for i in reader.episodes()] == [1, 2], "a reader sees new commits"
    with DemoStore.open(path, writable=True) as again:
        assert again.writer().pid == os.getpid()
    with DemoStore.open(path) as reader, pytest.raises(StoreError, match="read-only"):
        reader.discard("ep-00001")


def test_a_reader_stays_consistent_across_a_compaction(tmp_path: Path) -> None:
    path = tmp_path / "s.zarr"
    ids = fill(path, [1, 2, 3])
    reader = DemoStore.open(path)
    assert same_data(reader.get_episode(ids[2]), make_episode(3)) == []
    with DemoStore.open(path, writable=True) as writer:
        writer.discard(ids[0])
        writer.compact()
    # The reader's arrays and commit predate the swap: it notices the new generation and rereads.
    assert same_data(reader.get_episode(ids[2]), make_episode(3)) == []
    assert [i.id for i in reader.episodes()] == ids[1:]
    reader.close()


def test_schema_and_episode_validation(tmp_path: Path) -> None:
    path = tmp_path / "s.zarr"
    fill(path, [1])
    with DemoStore.open(path, writable=True) as store:
        other = make_episode(2)
        other.state_names = (*STATE_NAMES[:-1], "cube_z")
        with pytest.raises(SchemaMismatchError, match="another store"):
            store.append_episode(other)
        for field, value, match in (
            ("action", np.where(np.arange(7) == 6, 1.5, 0.0) * np.ones((12, 7)), "gripper opening"),
            ("action", np.where(np.arange(7) == 6, 0.5, 7.0) * np.ones((12, 7)), "2π"),
            ("state", np.full((12, 9), np.nan), "NaN"),
            ("t_s", np.arange(12)[::-1] * 0.1, "must not decrease"),
            ("traj_q_rad", np.zeros((3, 6)), "rows"),
            ("raw_ends", np.array([5, 3] + [400] * 13), "raw_ends"),
            ("label", "two\nlines", "label"),
            ("source", "robot", "source"),
        ):
            bad = make_episode(3)
            setattr(bad, field, value)
            with pytest.raises(EpisodeError, match=match):
                store.append_episode(bad)
        assert len(store.episodes()) == 1
        assert [i.seed for i in store.episodes()] == [1]
    with DemoStore.open(path) as store:
        assert len(store) == 1
