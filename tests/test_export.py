"""Exports for the tools people train with: a LeRobot v3.0 dataset (checked against the layout LeRobot's
code defines, read with pyarrow), a robomimic hdf5 file (its documented structure, read with h5py),
and the zarr export read the way Diffusion Policy's ReplayBuffer and SequenceSampler read it."""

from __future__ import annotations

import json
from pathlib import Path

import h5py
import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
import zarr
from store_helpers.episodes import ACTION_NAMES, STATE_NAMES, make_episode

from vrimit_tui.cli.main import main
from vrimit_tui.errors import ConfigError
from vrimit_tui.store.errors import ForeignDirectoryError, UnknownEpisodeError
from vrimit_tui.store.export import export_demos
from vrimit_tui.store.export_lerobot import features
from vrimit_tui.store.export_robomimic import unscale_actions
from vrimit_tui.store.store import DemoStore

# What lerobot/datasets/utils.py (lerobot 0.4.4) defines for codebase version v3.0.
LEROBOT_DEFAULT_FEATURES = {"timestamp": "float32", "frame_index": "int64", "episode_index": "int64",
                            "index": "int64", "task_index": "int64"}
LEROBOT_EPISODE_COLUMNS = {"episode_index", "tasks", "length", "data/chunk_index", "data/file_index",
                           "dataset_from_index", "dataset_to_index", "meta/episodes/chunk_index",
                           "meta/episodes/file_index"}
LEROBOT_STATS = {"min", "max", "mean", "std", "count", "q01", "q10", "q50", "q90", "q99"}
ORDER = ["ep-00004", "ep-00001", "ep-00003"]  # not store order


def lerobot_policy_features(feats: dict) -> dict[str, str]:
    """LeRobot's ``dataset_to_policy_features`` (lerobot 0.7.1, ``datasets/utils.py``): each feature's type."""
    kinds = {}
    for key, ft in feats.items():
        if ft["dtype"] in ("image", "video"):
            kinds[key] = "VISUAL"
        elif key == "observation.environment_state":
            kinds[key] = "ENV"
        elif key.startswith("observation"):
            kinds[key] = "STATE"
        elif key.startswith("action"):
            kinds[key] = "ACTION"
    return kinds


def lerobot_policies_accept(feats: dict) -> bool:
    """ACT's and Diffusion's ``validate_features``: "You must provide at least one image or the environment
    state among the inputs"."""
    kinds = set(lerobot_policy_features(feats).values())
    return "VISUAL" in kinds or "ENV" in kinds


@pytest.fixture
def store_path(tmp_path: Path) -> Path:
    path = tmp_path / "demos.zarr"
    with DemoStore.open(path, writable=True, create=True) as store:
        for seed in range(1, 6):
            episode = make_episode(seed, n_pairs=10 + seed, task="reach" if seed != 3 else "pick_place")
            if seed == 5:
                episode.status = "discarded"
            store.append_episode(episode)
        store.discard("ep-00005")
    return path


def episodes(path: Path, ids: list[str]) -> list:
    with DemoStore.open(path) as store:
        return [store.get_episode(i, with_traj=False, with_raw=False) for i in ids]


def test_lerobot_export_has_the_v3_layout_in_the_order_given(store_path: Path, tmp_path: Path) -> None:
    dest = tmp_path / "lerobot"
    with DemoStore.open(store_path) as store:
        assert export_demos(store, dest, "lerobot", ids=ORDER) == ORDER
    eps = episodes(store_path, ORDER)
    lengths = [e.n_pairs for e in eps]
    info = json.loads((dest / "meta" / "info.json").read_text())
    assert info["codebase_version"] == "v3.0" and info["fps"] == 10 and info["robot_type"] == "xarm6"
    assert (info["total_episodes"], info["total_frames"], info["total_tasks"]) == (3, sum(lengths), 2)
    assert info["data_path"] == "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
    assert info["video_path"] is None and info["splits"] == {"train": "0:3"}
    feats = info["features"]
    assert feats["observation.state"] == {"dtype": "float32", "shape": [6], "names": list(STATE_NAMES[:6])}
    assert feats["observation.environment_state"] == {"dtype": "float32", "shape": [3], "names": list(STATE_NAMES[6:])}
    assert lerobot_policies_accept(feats)
    assert feats["action"] == {"dtype": "float32", "shape": [7], "names": list(ACTION_NAMES)}
    assert {k: feats[k]["dtype"] for k in LEROBOT_DEFAULT_FEATURES} == LEROBOT_DEFAULT_FEATURES
    assert all("/" not in name for name in feats)  # LeRobot refuses feature names with '/'

    data = pq.read_table(dest / "data" / "chunk-000" / "file-000.parquet")
    assert set(data.column_names) == set(feats)
    for name, width in (("observation.state", 6), ("observation.environment_state", 3)):
        kind = data.schema.field(name).type  # datasets.Sequence(length=width, Value("float32"))
        assert pa.types.is_fixed_size_list(kind) and kind.list_size == width and kind.value_type == pa.float32()
    state = np.array(data.column("observation.state").to_pylist(), dtype=np.float32)
    scene = np.array(data.column("observation.environment_state").to_pylist(), dtype=np.float32)
    np.testing.assert_array_equal(np.hstack([state, scene]), np.concatenate([e.state for e in eps]))
    np.testing.assert_array_equal(np.array(data.column("action").to_pylist()), np.concatenate([e.action for e in eps]))
    assert data.column("lost").to_pylist() == np.concatenate([e.lost for e in eps]).tolist()
    assert data.column("index").to_pylist() == list(range(sum(lengths)))
    assert data.column("episode_index").to_pylist() == np.repeat([0, 1, 2], lengths).tolist()
    assert data.column("frame_index").to_pylist() == [k for n in lengths for k in range(n)]
    done = data.column("next.done").to_pylist()
    assert [i for i, d in enumerate(done) if d] == (np.cumsum(lengths) - 1).tolist()

    tasks = pq.read_table(dest / "meta" / "tasks.parquet")
    assert tasks.column("__index_level_0__").to_pylist() == ["reach", "pick_place"]
    assert json.loads(tasks.schema.metadata[b"pandas"])["index_columns"] == ["__index_level_0__"]
    assert data.column("task_index").to_pylist() == np.repeat([0, 0, 1], lengths).tolist()

    meta = pq.read_table(dest / "meta" / "episodes" / "chunk-000" / "file-000.parquet").to_pydict()
    assert set(meta) >= LEROBOT_EPISODE_COLUMNS
    assert meta["vrimit/id"] == ORDER and meta["tasks"] == [["reach"], ["reach"], ["pick_place"]]
    assert meta["dataset_to_index"] == np.cumsum(lengths).tolist() and meta["length"] == lengths
    assert meta["vrimit/success"] == [e.success for e in eps] and meta["vrimit/label"] == [e.label for e in eps]
    assert {c.split("/")[-1] for c in meta if c.startswith("stats/action/")} == LEROBOT_STATS
    np.testing.assert_allclose(meta["stats/observation.state/mean"][1], eps[1].state[:, :6].mean(axis=0), rtol=1e-6)
    np.testing.assert_allclose(meta["stats/observation.environment_state/max"][1], eps[1].state[:, 6:].max(axis=0))
    stats = json.loads((dest / "meta" / "stats.json").read_text())
    assert set(stats["action"]) == LEROBOT_STATS and stats["action"]["count"] == [sum(lengths)]


def test_lerobot_features_keep_the_robot_in_the_state_and_the_task_in_the_environment_state() -> None:
    from vrimit_tui.tasks.registry import TASKS

    for name, task in TASKS.items():
        feats = features(task.state_names, ACTION_NAMES)
        names = [*feats["observation.state"]["names"], *feats["observation.environment_state"]["names"]]
        assert sorted(names) == sorted(task.state_names), name
        assert feats["observation.state"]["names"][:6] == ["q1", "q2", "q3", "q4", "q5", "q6"], name
        assert not {"target_x", "cube_x"} & set(feats["observation.state"]["names"]), name
        assert lerobot_policies_accept(feats), name
    feats = features(("q1", "q2", "q3", "q4", "q5", "q6", "target_x", "target_y", "target_z", "gripper_open",
                      "cube_x", "cube_y", "cube_z"), ACTION_NAMES)
    assert feats["observation.state"]["names"] == ["q1", "q2", "q3", "q4", "q5", "q6", "gripper_open"]
    assert feats["observation.environment_state"]["names"] == ["target_x", "target_y", "target_z", "cube_x",
                                                               "cube_y", "cube_z"]
    # Joints alone: no scene state to give, and LeRobot's policies refuse such a dataset (as they would).
    assert not lerobot_policies_accept(features(STATE_NAMES[:6], ACTION_NAMES))


def test_robomimic_export_has_its_documented_structure(store_path: Path, tmp_path: Path) -> None:
    dest = tmp_path / "demos.hdf5"
    wide = make_episode(6)
    wide.action[:, :6] *= 2.5  # joint targets beyond ±1 rad, as reach's demos have
    with DemoStore.open(store_path, writable=True) as store:
        order = [*ORDER, store.append_episode(wide)]
        export_demos(store, dest, "robomimic", ids=order)
    eps = episodes(store_path, order)
    with h5py.File(dest, "r") as f:
        data = f["data"]
        assert data.attrs["total"] == sum(e.n_pairs for e in eps)
        env_args = json.loads(data.attrs["env_args"])
        assert set(env_args) == {"env_name", "type", "env_kwargs"}
        assert sorted(data.keys()) == ["demo_0", "demo_1", "demo_2", "demo_3"]
        scale, offset = data.attrs["action_scale"], data.attrs["action_offset"]
        assert scale.shape == offset.shape == (len(ACTION_NAMES),) and (scale > 0).all()
        every = []
        for i, e in enumerate(eps):
            demo = data[f"demo_{i}"]
            n = e.n_pairs
            assert demo.attrs["num_samples"] == n and demo.attrs["vrimit_id"] == order[i]
            scaled = demo["actions"][:]
            assert scaled.min() >= -1.0 and scaled.max() <= 1.0  # robomimic's get_dataset_info bound check
            np.testing.assert_array_equal(unscale_actions(scaled, scale, offset), e.action)  # bit for bit
            every.append(scaled)
            np.testing.assert_array_equal(demo["states"][:], e.state)
            np.testing.assert_array_equal(demo["obs/q"][:], e.state[:, :6])
            np.testing.assert_array_equal(demo["obs/target"][:], e.state[:, 6:9])
            np.testing.assert_array_equal(demo["next_obs/state"][:-1], e.state[1:])
            assert demo["dones"][:].tolist() == [0] * (n - 1) + [1]
            assert demo["rewards"][:].tolist() == [0.0] * (n - 1) + [1.0 if e.success else 0.0]
        masks = {k: sorted(v.decode() for v in f["mask"][k][:]) for k in f["mask"]}
    # The store's actions run outside [-1, 1] (joint angles in radians); scaled, each column spans at least half.
    assert np.abs(np.concatenate([e.action for e in eps])).max() > 1.0
    spread = np.concatenate(every).max(axis=0) - np.concatenate(every).min(axis=0)
    assert (spread[np.ptp(np.concatenate([e.action for e in eps]), axis=0) > 0] >= 1.0).all()
    want_success = sorted(f"demo_{i}" for i, e in enumerate(eps) if e.success)
    assert masks["success"] == want_success
    assert masks["failure"] == sorted(f"demo_{i}" for i, e in enumerate(eps) if e.success is False)
    assert masks[f"label_{eps[0].label}"] == ["demo_0"]


def create_indices(episode_ends: np.ndarray, sequence_length: int, pad_before: int, pad_after: int) -> np.ndarray:
    """Diffusion Policy's ``common/sampler.py`` ``create_indices`` (without its episode mask), as it reads a buffer."""
    indices = []
    for i in range(len(episode_ends)):
        start_idx = 0 if i == 0 else episode_ends[i - 1]
        end_idx = episode_ends[i]
        episode_length = end_idx - start_idx
        for idx in range(-pad_before, episode_length - sequence_length + pad_after + 1):
            buffer_start_idx = max(idx, 0) + start_idx
            buffer_end_idx = min(idx + sequence_length, episode_length) + start_idx
            start_offset = buffer_start_idx - (idx + start_idx)
            end_offset = (idx + sequence_length + start_idx) - buffer_end_idx
            indices.append([buffer_start_idx, buffer_end_idx, start_offset, sequence_length - end_offset])
    return np.array(indices)


def test_the_zarr_export_reads_as_diffusion_policy_reads_it_in_the_order_given(store_path: Path,
                                                                               tmp_path: Path) -> None:
    dest = tmp_path / "dp.zarr"
    with DemoStore.open(store_path) as store:
        assert export_demos(store, dest, ids=ORDER) == ORDER
    eps = episodes(store_path, ORDER)
    # ReplayBuffer.copy_from_path: open the group read-only, take data/* and meta/episode_ends.
    root = zarr.open(str(dest), mode="r")
    assert root["meta"]["episode_ends"].metadata.zarr_format == 2
    episode_ends = root["meta"]["episode_ends"][:]
    data = {key: root["data"][key][:] for key in root["data"].array_keys()}
    assert episode_ends.tolist() == np.cumsum([e.n_pairs for e in eps]).tolist()
    assert all(len(v) == episode_ends[-1] for v in data.values())
    # SequenceSampler: every horizon-4 window (padded by repeating the edge rows) stays inside one episode.
    horizon = 4
    indices = create_indices(episode_ends, horizon, pad_before=1, pad_after=3)
    starts = np.concatenate([[0], episode_ends[:-1]])
    for buffer_start, buffer_end, sample_start, sample_end in indices:
        window = np.empty((horizon, data["action"].shape[1]), np.float32)
        window[sample_start:sample_end] = data["action"][buffer_start:buffer_end]
        window[:sample_start] = window[sample_start]
        window[sample_end:] = window[sample_end - 1]
        k = int(np.searchsorted(episode_ends, buffer_start, side="right"))
        assert buffer_end <= episode_ends[k]
        local = slice(buffer_start - starts[k], buffer_end - starts[k])
        np.testing.assert_array_equal(window[sample_start:sample_end], eps[k].action[local])


@pytest.mark.slow
def test_existing_destinations_are_refused_unless_overwriting_an_export_of_that_format(
    store_path: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str],
) -> None:
    s = str(store_path)
    for fmt, dest in (("zarr", tmp_path / "out.zarr"), ("lerobot", tmp_path / "lr"), ("robomimic", tmp_path / "r.h5")):
        assert main(["demos", "export", "--store", s, "--to", str(dest), "--format", fmt, "--ids", "ep-00001"]) == 0
        capsys.readouterr()
        assert main(["demos", "export", "--store", s, "--to", str(dest), "--format", fmt]) == 1
        assert "--overwrite" in capsys.readouterr().err
        code = main(["demos", "export", "--store", s, "--to", str(dest), "--format", fmt, "--overwrite", "--json"])
        assert code == 0 and json.loads(capsys.readouterr().out)["exported"] == ["ep-00001", "ep-00002",
                                                                                 "ep-00003", "ep-00004"]
        assert sorted(p.name for p in tmp_path.iterdir() if p.name.startswith(".")) == []  # nothing left aside
    foreign = tmp_path / "notes"
    foreign.mkdir()
    (foreign / "todo.txt").write_text("keep me")
    for fmt in ("zarr", "lerobot", "robomimic"):
        with DemoStore.open(store_path) as store, pytest.raises(ForeignDirectoryError, match="not a"):
            export_demos(store, foreign, fmt, overwrite=True)
    assert (foreign / "todo.txt").read_text() == "keep me"


def test_a_failed_export_leaves_nothing_behind(store_path: Path, tmp_path: Path) -> None:
    with DemoStore.open(store_path, writable=True) as store:
        odd = make_episode(9)
        odd.demo_rate_hz = 15.0
        store.append_episode(odd)
    dest = tmp_path / "lerobot"
    with DemoStore.open(store_path) as store:
        with pytest.raises(ConfigError, match="one integer fps"):
            export_demos(store, dest, "lerobot")
        with pytest.raises(UnknownEpisodeError, match="ep-00005"):  # discarded: not in the kept selection
            export_demos(store, dest, "robomimic", ids=["ep-00001", "ep-00005"])
    assert list(tmp_path.iterdir()) == [store_path]
