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
