"""Demos as a robomimic hdf5 file (its documented dataset structure), written with h5py.

``data`` carries ``total`` (state-action pairs), ``env_args`` and the action scaling; ``data/demo_i``
(in export order) carries ``num_samples``, ``actions`` (scaled into [-1, 1]: robomimic 0.3.0 has no
action normalisation and its policies squash their output with tanh), ``states``, ``rewards`` (1 on
the last step of a successful demo), ``dones`` (1 on the last step), ``obs/*`` and ``next_obs/*``;
``mask/*`` lists demos by success, failure and label, as robomimic's filter keys.
"""

from __future__ import annotations

import json
import re
from pathlib import Path
from typing import Final

import numpy as np

from vrimit_tui.errors import ConfigError
from vrimit_tui.store.episode import Episode

GYM_ENV_TYPE: Final = 2
"""robomimic's ``EnvType.GYM_TYPE``: the closest of its kinds; no gym environment of that name exists,
rollouts of vrimit tasks run with ``vrimit eval``."""
_AXIS = re.compile(r"(?:_[xyz]|\d+)$")
_LABEL_KEY = re.compile(r"[^A-Za-z0-9_.-]+")


def obs_groups(state_names: tuple[str, ...]) -> dict[str, list[int]]:
    """State columns grouped into robomimic observation keys: ``q1``…``q6`` → ``q``, ``target_x/y/z`` →
    ``target``, any other field on its own; ``state`` holds them all."""
    groups: dict[str, list[int]] = {}
    for i, name in enumerate(state_names):
        groups.setdefault(_AXIS.sub("", name) or name, []).append(i)
    if "state" in groups:
        raise ConfigError("a state field named 'state' clashes with robomimic's obs/state key")
    return {"state": list(range(len(state_names))), **groups}


def mask_keys(episodes: list[Episode]) -> dict[str, list[str]]:
    """Filter keys → demo names: ``success``, ``failure``, and ``label_<label>`` for each label used."""
    masks: dict[str, list[str]] = {"success": [], "failure": []}
    for i, e in enumerate(episodes):
        name = f"demo_{i}"
        if e.success is not None:
            masks["success" if e.success else "failure"].append(name)
        if e.label:
            masks.setdefault(f"label_{_LABEL_KEY.sub('_', e.label)}", []).append(name)
    return masks


def action_scaling(actions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per-column ``(scale, offset)`` (float64) that map float32 ``actions`` into [-1, 1]: ``(a - offset) / scale``.

    ``offset`` is each column's centre rounded to float32 and ``scale`` the power of two at or above
    its largest distance from it, so every step is exact in float64 and ``scaled * scale + offset``
    gives back the actions bit for bit. A column where that fails (values far smaller than its
    centre) takes offset 0, which always is exact.
    """
    a = actions.astype(np.float64)
    offset = ((a.min(axis=0) + a.max(axis=0)) / 2).astype(np.float32).astype(np.float64)
    for _ in range(2):
        reach = np.abs(a - offset).max(axis=0)
        scale = np.exp2(np.ceil(np.log2(np.where(reach > 0, reach, 1.0))))
        inexact = ((a - offset) / scale * scale + offset != a).any(axis=0)
        if not inexact.any():
            break
        offset = np.where(inexact, 0.0, offset)
    return scale, offset


def unscale_actions(scaled: np.ndarray, scale: np.ndarray, offset: np.ndarray) -> np.ndarray:
    """The store's float32 actions from a file's scaled ones and its ``action_scale``/``action_offset``."""
    return (np.asarray(scaled, np.float64) * scale + offset).astype(np.float32)


def write_robomimic(episodes: list[Episode], path: Path) -> None:
    """Write ``episodes`` (one schema) as a robomimic hdf5 file at the new file ``path``."""
    import h5py

    first = episodes[0]
    groups = obs_groups(first.state_names)
    tasks = sorted({e.task for e in episodes})
    env_args = {"env_name": f"vrimit-{'+'.join(tasks)}", "type": GYM_ENV_TYPE,
                "env_kwargs": {"simulator": "pybullet", "robot": "xarm6", "tasks": tasks}}
    with h5py.File(path, "w-") as f:
        data = f.create_group("data")
        data.attrs["total"] = sum(e.n_pairs for e in episodes)
        data.attrs["env_args"] = json.dumps(env_args)
        data.attrs["state_names"] = json.dumps(list(first.state_names))
        data.attrs["action_names"] = json.dumps(list(first.action_names))
        scale, offset = action_scaling(np.concatenate([e.action for e in episodes]))
        data.attrs["action_scale"] = scale
        data.attrs["action_offset"] = offset
        for i, e in enumerate(episodes):
            demo = data.create_group(f"demo_{i}")
            n = e.n_pairs
            demo.attrs["num_samples"] = n
            for key, value in (("vrimit_id", e.id), ("task", e.task), ("label", e.label), ("operator", e.operator),
                               ("source", e.source), ("success", e.success), ("seed", e.seed)):
                if value is not None:
                    demo.attrs[key] = value
            state = e.state.astype(np.float32)
            next_state = np.concatenate([state[1:], state[-1:]])  # the last pair's next state was not recorded
            demo.create_dataset("states", data=state)
            demo.create_dataset("actions", data=(e.action.astype(np.float64) - offset) / scale)
            rewards = np.zeros(n, dtype=np.float32)
            rewards[-1] = 1.0 if e.success else 0.0
            dones = np.zeros(n, dtype=np.int64)
            dones[-1] = 1
            demo.create_dataset("rewards", data=rewards)
            demo.create_dataset("dones", data=dones)
            demo.create_dataset("lost", data=e.lost.astype(bool))
            for group, source in (("obs", state), ("next_obs", next_state)):
                g = demo.create_group(group)
                for key, cols in groups.items():
                    g.create_dataset(key, data=source[:, cols])
        mask = f.create_group("mask")
        for key, names in mask_keys(episodes).items():
            mask.create_dataset(key, data=np.array(names, dtype="S"))
