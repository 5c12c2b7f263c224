"""Which task a demo store holds, checked before anything is recorded into it.

One store holds one task's layout (its state fields). A recorder that learns this only at save
time loses a whole episode, so every command that records (the app, ``collect``) asks here first.
Reading takes no lock and touches JSON only.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path

from vrimit_tui.store.errors import SchemaMismatchError


def store_task(path: str | os.PathLike[str]) -> tuple[str | None, tuple[str, ...] | None]:
    """(task of the store's episodes, its state names); (None, None) for an absent or empty store.

    Raises StoreError when ``path`` is not a readable demo store.
    """
    from vrimit_tui.store.store import DemoStore

    path = Path(path)
    if not path.exists() or (path.is_dir() and not any(path.iterdir())):
        return None, None
    with DemoStore.open(path) as store:
        schema = store.schema
        infos = store.episodes()
    task = infos[0].task if infos else None
    return task, (schema.state_names if schema is not None else None)


def check_store_fits(path: str | os.PathLike[str], task: str, state_names: Sequence[str]) -> None:
    """SchemaMismatchError in one line unless episodes of ``task`` (with ``state_names``) fit ``path``."""
    held, names = store_task(path)
    if names is None or (held == task and tuple(names) == tuple(state_names)):
        return
    if held is None or held == task:
        what = f"{held or 'episodes'} with state {', '.join(names)} (a {task} episode has {', '.join(state_names)})"
    else:
        what = f"{held} demos"
    raise SchemaMismatchError(f"{path} holds {what}; use another --store for {task}")
