"""A foreign writer for the tests: appends an episode the way Diffusion Policy's ``ReplayBuffer.add_episode``
does on a zarr store opened with ``mode='a'`` (``diffusion_policy/common/replay_buffer.py``).

It knows nothing of vrimit: for every key it is given it grows ``data/<key>`` along time to the new
length (creating the array if it is new) and writes the episode's rows at the end, then appends
the new length to ``meta/episode_ends``. Diffusion Policy runs zarr-python 2, which writes every
chunk; zarr-python 3 is told to do the same.
"""

from __future__ import annotations

from pathlib import Path

import numcodecs
import numpy as np
import zarr


def add_episode(path: Path, data: dict[str, np.ndarray]) -> int:
    """Append one episode (``key -> (T, ...) array``, all of one length T); returns the new episode count."""
    root = zarr.open_group(str(path), mode="a")
    group = root.require_group("data")
    ends = root["meta"]["episode_ends"]
    current = int(ends[-1]) if ends.shape[0] else 0
    lengths = {len(v) for v in data.values()}
    if len(lengths) != 1:
        raise ValueError(f"every key needs the same number of rows, got {sorted(lengths)}")
    new_len = current + lengths.pop()
    for key, value in data.items():
        shape = (new_len, *value.shape[1:])
        if key in group:
            arr = group[key]
            arr.resize(shape)
        else:
            blosc = numcodecs.Blosc(cname="lz4", clevel=5, shuffle=numcodecs.Blosc.NOSHUFFLE)
            arr = group.create_array(key, shape=shape, chunks=(1024, *value.shape[1:]), dtype=value.dtype,
                                     compressors=blosc)
        arr.with_config({"write_empty_chunks": True})[-len(value):] = value
    ends.resize((ends.shape[0] + 1,))
    ends[-1] = new_len
    return int(ends.shape[0])


def read_episode(path: Path, index: int) -> dict[str, np.ndarray]:
    """Episode ``index`` as Diffusion Policy's ``get_episode`` returns it: every ``data/`` array sliced by the ends."""
    root = zarr.open_group(str(path), mode="r")
    ends = root["meta"]["episode_ends"][:]
    start = int(ends[index - 1]) if index > 0 else 0
    return {key: arr[start:int(ends[index])] for key, arr in root["data"].arrays()}


def open_replay_buffer(path: Path) -> dict[str, int]:
    """Open ``path`` as ``ReplayBuffer.create_from_path(path, mode='r')`` does, its ``__init__`` assertions
    included: every ``data/`` array as long as ``meta/episode_ends[-1]``. Returns each array's length."""
    root = zarr.open_group(str(path), mode="r")
    assert "data" in root
    assert "meta" in root
    assert "episode_ends" in root["meta"]
    lengths = {}
    for key, value in root["data"].arrays():
        ends = root["meta"]["episode_ends"]
        assert value.shape[0] == ends[-1], f"data/{key} has {value.shape[0]} rows, episode_ends[-1] is {ends[-1]}"
        lengths[key] = value.shape[0]
    return lengths


def copy_from_path(path: Path) -> dict[str, dict[str, np.ndarray]]:
    """``ReplayBuffer.copy_from_path(path)`` into memory: every ``meta/`` and ``data/`` array read whole, then the
    ``__init__`` assertions on the copy."""
    root = zarr.open_group(str(path), mode="r")
    copy = {"meta": {k: v[:] for k, v in root["meta"].arrays()}, "data": {k: v[:] for k, v in root["data"].arrays()}}
    for key, value in copy["data"].items():
        assert value.shape[0] == copy["meta"]["episode_ends"][-1], \
            f"data/{key} has {value.shape[0]} rows, episode_ends[-1] is {copy['meta']['episode_ends'][-1]}"
    return copy
