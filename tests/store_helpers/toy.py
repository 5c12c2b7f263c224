"""A real demo store of ToyReach demos: the learning commands' tests train on it in seconds."""

from __future__ import annotations

from collections.abc import Container
from pathlib import Path

import numpy as np

from vrimit_tui.learning.toy import ToyReach
from vrimit_tui.store.episode import Episode
from vrimit_tui.store.store import DemoStore


def toy_demo_store(path: Path, n: int, seed: int, *, failed: Container[int] = (),
                   discarded: Container[int] = ()) -> Path:
    """``n`` reach demos of ToyReach in a new store at ``path``; demo k (0-based) is marked failed
    when k is in ``failed`` and discarded when it is in ``discarded``."""
    toy = ToyReach()
    with DemoStore.open(path, writable=True, create=True) as store:
        for k, (states, actions) in enumerate(toy.demos(n, seed=seed)):
            steps = len(states)
            episode_id = store.append_episode(Episode(
                task="reach", state_names=toy.state_names, action_names=toy.action_names,
                state=states.astype(np.float32), action=actions.astype(np.float32), t_s=np.arange(steps) * 0.1,
                lost=np.zeros(steps, bool), operator="toy", source="synthetic", success=k not in failed, seed=k))
            if k in discarded:
                store.discard(episode_id)
    return path
