"""Demos as a LeRobot dataset, codebase version v3.0 (the layout ``lerobot.datasets.lerobot_dataset``
reads from a local root), written with pyarrow alone: LeRobot itself needs another Python and torch.

One frame per state-action pair: ``observation.state`` holds the robot's own state (the joint
angles, and the gripper opening a task measures), ``observation.environment_state`` the task's
fields (target, cube, goal: LeRobot's key for low-dimensional scene state, which its policies need
when there is no image), ``action`` the action; each named by the store's column names, ``lost``
and ``next.done`` per frame, ``fps`` the demo rate. Episode-level metadata (vrimit id,
success, label, operator, source, seed) sits in extra ``vrimit/…`` columns of the episodes table.
"""

from __future__ import annotations

import itertools
import json
from pathlib import Path
from typing import Any, Final

import numpy as np

from vrimit_tui.errors import ConfigError
from vrimit_tui.store.episode import Episode

CODEBASE_VERSION: Final = "v3.0"
ROBOT_TYPE: Final = "xarm6"
QUANTILES: Final[tuple[float, ...]] = (0.01, 0.10, 0.50, 0.90, 0.99)
"""The quantiles LeRobot's stats carry (``DEFAULT_QUANTILES``), keys q01 … q99."""
DATA_PATH: Final = "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
EPISODES_PATH: Final = "meta/episodes/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
_SCALARS: Final[dict[str, str]] = {
    "lost": "bool", "next.done": "bool", "timestamp": "float32", "frame_index": "int64", "episode_index": "int64",
    "index": "int64", "task_index": "int64",
}


ROBOT_STATE_PREFIX: Final = "gripper"
"""State fields after the joints that are the robot's own (``gripper_open``): they stay in ``observation.state``."""


def split_state(state_names: tuple[str, ...], n_joints: int) -> tuple[list[int], list[int]]:
    """The state columns of ``observation.state`` (the joints, a measured gripper opening) and those of
    ``observation.environment_state`` (every other field: target, cube, goal)."""
    robot = [i for i, name in enumerate(state_names) if i < n_joints or name.startswith(ROBOT_STATE_PREFIX)]
    return robot, [i for i in range(len(state_names)) if i not in robot]


def features(state_names: tuple[str, ...], action_names: tuple[str, ...]) -> dict[str, dict[str, Any]]:
    """LeRobot's feature dictionary (``info.json["features"]``) for a store's schema."""
    robot, scene = split_state(state_names, len(action_names) - 1)
    out: dict[str, dict[str, Any]] = {
        "observation.state": {"dtype": "float32", "shape": [len(robot)], "names": [state_names[i] for i in robot]},
    }
    if scene:
        out["observation.environment_state"] = {"dtype": "float32", "shape": [len(scene)],
                                                "names": [state_names[i] for i in scene]}
    out["action"] = {"dtype": "float32", "shape": [len(action_names)], "names": list(action_names)}
    out.update({name: {"dtype": dtype, "shape": [1], "names": None} for name, dtype in _SCALARS.items()})
    return out


def _fps(episodes: list[Episode]) -> int:
    rates = sorted({e.demo_rate_hz for e in episodes})
    if len(rates) != 1 or rates[0] != round(rates[0]):
        raise ConfigError(f"a LeRobot dataset has one integer fps; these demos were recorded at {rates} Hz "
                          "(export them in groups of one rate)")
    return int(rates[0])


def _stats(values: np.ndarray) -> dict[str, list[float] | list[int]]:
    """min, max, mean, std, count and quantiles over axis 0, as LeRobot's ``compute_episode_stats`` keeps them."""
    x = values.astype(np.float64).reshape(len(values), -1)
    out: dict[str, list[float] | list[int]] = {
        "min": x.min(axis=0).tolist(), "max": x.max(axis=0).tolist(), "mean": x.mean(axis=0).tolist(),
        "std": x.std(axis=0).tolist(), "count": [len(x)],
    }
    for q in QUANTILES:
        out[f"q{round(q * 100):02d}"] = np.quantile(x, q, axis=0).tolist()
    return out


def _frame_columns(episodes: list[Episode], task_index: dict[str, int]) -> dict[str, np.ndarray]:
    lengths = [e.n_pairs for e in episodes]
    ends = np.cumsum(lengths)
    done = np.zeros(int(ends[-1]), dtype=bool)
    done[ends - 1] = True
    state = np.concatenate([e.state for e in episodes]).astype(np.float32)
    robot, scene = split_state(episodes[0].state_names, len(episodes[0].action_names) - 1)
    observations = {"observation.state": state[:, robot]}
    if scene:
        observations["observation.environment_state"] = state[:, scene]
    return {
        **observations,
        "action": np.concatenate([e.action for e in episodes]).astype(np.float32),
        "lost": np.concatenate([e.lost for e in episodes]).astype(bool),
        "next.done": done,
        "timestamp": np.concatenate([e.t_s for e in episodes]).astype(np.float32),
        "frame_index": np.concatenate([np.arange(n, dtype=np.int64) for n in lengths]),
        "episode_index": np.repeat(np.arange(len(episodes), dtype=np.int64), lengths),
        "index": np.arange(int(ends[-1]), dtype=np.int64),
        "task_index": np.repeat(np.array([task_index[e.task] for e in episodes], dtype=np.int64), lengths),
    }


def _arrow_column(values: np.ndarray) -> Any:
    import pyarrow as pa

    if values.ndim == 2:  # datasets.Sequence(length=N): a fixed-size list per frame, as datasets writes it
        kind = pa.list_(pa.from_numpy_dtype(values.dtype), values.shape[1])
        return pa.FixedSizeListArray.from_arrays(pa.array(values.ravel()), type=kind)
    return pa.array(values)


def _tasks_table(tasks: list[str]) -> Any:
    """``meta/tasks.parquet`` as pandas writes LeRobot's DataFrame (task text as the index), without pandas."""
    import pyarrow as pa

    table = pa.table({"task_index": pa.array(range(len(tasks)), pa.int64()), "__index_level_0__": tasks})
    pandas_meta = {
        "index_columns": ["__index_level_0__"],
        "column_indexes": [{"name": None, "field_name": None, "pandas_type": "unicode", "numpy_type": "object",
                            "metadata": {"encoding": "UTF-8"}}],
        "columns": [
            {"name": "task_index", "field_name": "task_index", "pandas_type": "int64", "numpy_type": "int64",
             "metadata": None},
            {"name": None, "field_name": "__index_level_0__", "pandas_type": "unicode", "numpy_type": "object",
             "metadata": None},
        ],
        "attributes": {}, "creator": {"library": "pyarrow", "version": pa.__version__}, "pandas_version": "2.2.0",
    }
    return table.replace_schema_metadata({"pandas": json.dumps(pandas_meta)})


def write_lerobot(episodes: list[Episode], root: Path) -> None:
    """Write ``episodes`` (one schema, one demo rate) as a LeRobot v3.0 dataset at the new directory ``root``."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    first = episodes[0]
    fps = _fps(episodes)
    feats = features(first.state_names, first.action_names)
    tasks = list(dict.fromkeys(e.task for e in episodes))
    task_index = {t: i for i, t in enumerate(tasks)}
    columns = _frame_columns(episodes, task_index)
    (root / "meta").mkdir(parents=True)
    data_path = root / DATA_PATH.format(chunk_index=0, file_index=0)
    data_path.parent.mkdir(parents=True)
    pq.write_table(pa.table({k: _arrow_column(v) for k, v in columns.items()}), data_path, compression="snappy")
    pq.write_table(_tasks_table(tasks), root / "meta" / "tasks.parquet")

    starts = np.concatenate([[0], np.cumsum([e.n_pairs for e in episodes])])
    rows: dict[str, list[Any]] = {
        "episode_index": list(range(len(episodes))), "tasks": [[e.task] for e in episodes],
        "length": [e.n_pairs for e in episodes], "data/chunk_index": [0] * len(episodes),
        "data/file_index": [0] * len(episodes), "dataset_from_index": starts[:-1].tolist(),
        "dataset_to_index": starts[1:].tolist(), "meta/episodes/chunk_index": [0] * len(episodes),
        "meta/episodes/file_index": [0] * len(episodes),
    }
    for name in feats:
        per_episode = [_stats(columns[name][a:b]) for a, b in itertools.pairwise(starts)]
        for stat in per_episode[0]:
            rows[f"stats/{name}/{stat}"] = [s[stat] for s in per_episode]
    rows.update({
        "vrimit/id": [e.id for e in episodes], "vrimit/success": [e.success for e in episodes],
        "vrimit/label": [e.label for e in episodes], "vrimit/operator": [e.operator for e in episodes],
        "vrimit/source": [e.source for e in episodes], "vrimit/seed": [e.seed for e in episodes],
        "vrimit/demo_rate_hz": [e.demo_rate_hz for e in episodes],
    })
    episodes_path = root / EPISODES_PATH.format(chunk_index=0, file_index=0)
    episodes_path.parent.mkdir(parents=True)
    pq.write_table(pa.table({k: pa.array(v) for k, v in rows.items()}), episodes_path)

    n_frames = int(starts[-1])
    info = {
        "codebase_version": CODEBASE_VERSION, "robot_type": ROBOT_TYPE, "total_episodes": len(episodes),
        "total_frames": n_frames, "total_tasks": len(tasks), "chunks_size": 1000, "data_files_size_in_mb": 100,
        "video_files_size_in_mb": 200, "fps": fps, "splits": {"train": f"0:{len(episodes)}"},
        "data_path": DATA_PATH, "video_path": None, "features": feats,
    }
    (root / "meta" / "info.json").write_text(json.dumps(info, indent=4))
    (root / "meta" / "stats.json").write_text(json.dumps({k: _stats(v) for k, v in columns.items()}, indent=4))
