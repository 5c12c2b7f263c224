"""Property-based fuzzing of the files vrimit parses on the store and learning side.

The commit record, the pending-save marker and the root marker of a real store are replaced by
random JSON and by mutations of the real ones: opening, listing and reading the store either work
or raise a StoreError, never anything else. ``learning.results`` reads random and mutated
``run.json``, ``metrics.jsonl`` and ``fig4.json``: ``scan`` never raises, ``load`` raises only
ResultError.
"""

from __future__ import annotations

import contextlib
import json
import os
import shutil
import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from store_helpers.episodes import make_episode

from vrimit_tui.errors import StoreError
from vrimit_tui.learning.results import ResultError, load, scan
from vrimit_tui.store.commit import info_from_record
from vrimit_tui.store.store import DemoStore

SCALE = float(os.environ.get("VRIMIT_FUZZ_SCALE", "1"))
"""Examples per test times this; at 1 (CI) the examples are fixed, so a run never fails by chance. A
longer campaign: ``VRIMIT_FUZZ_SCALE=20 python -m pytest tests/test_fuzz_store_files.py``."""


def fuzz(examples: int) -> settings:
    return settings(max_examples=round(examples * SCALE), derandomize=SCALE == 1, deadline=None,
                    suppress_health_check=[HealthCheck.too_slow])


scalars = (st.none() | st.booleans() | st.integers(-2**70, 2**70) | st.floats(allow_nan=True)
           | st.text(max_size=12))
json_values = st.recursive(scalars, lambda inner: st.lists(inner, max_size=4)
                           | st.dictionaries(st.text(max_size=10), inner, max_size=4), max_leaves=12)


def paths_of(value: Any, prefix: tuple = ()) -> Iterator[tuple]:
    """Every key path into a JSON value (dict keys and list indices)."""
    yield prefix
    if isinstance(value, dict):
        for k, v in value.items():
            yield from paths_of(v, (*prefix, k))
    elif isinstance(value, list):
        for i, v in enumerate(value):
            yield from paths_of(v, (*prefix, i))


@st.composite
def mutated(draw: st.DrawFn, original: Any) -> Any:
    """``original`` with a few values replaced by random JSON, or removed."""
    doc = json.loads(json.dumps(original))
    for _ in range(draw(st.integers(1, 3))):
        path = draw(st.sampled_from(list(paths_of(doc))))
        if not path:
            return draw(json_values)
        parent = doc
        for key in path[:-1]:
            parent = parent[key]
        if draw(st.booleans()) and isinstance(parent, dict):
            del parent[path[-1]]
        else:
            parent[path[-1]] = draw(json_values)
        if not isinstance(doc, dict | list):
            break
    return doc


def encoded(doc: Any) -> bytes:
    return json.dumps(doc).encode()


garbage = st.binary(max_size=64) | st.text(max_size=64).map(str.encode)


@pytest.fixture(scope="module")
def template(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("fuzz") / "demos.zarr"
    with DemoStore.create(path) as store:
        for seed in (1, 2):
            store.append_episode(make_episode(seed, n_pairs=4, ticks_per_pair=5, n_packets=3))
    return path


def read_all(path: Path, *, writable: bool) -> None:
    """What commands do with a store's metadata and rows; only StoreError may escape."""
    with contextlib.suppress(StoreError), DemoStore.open(path, writable=writable, foreign="keep") as store:
        infos = store.episodes()
        for info in infos:
            info.to_json()
        _ = store.schema, store.writer(), store.unfinished, len(store)
        if infos:
            store.get_episode(infos[-1].id)
        if writable and store.unfinished is not None:
            store.recover_unfinished()
            store.episodes()


def with_file(template: Path, relative: str, data: bytes, *, writable: bool) -> None:
    """Open a store whose file ``relative`` holds ``data``: a fresh copy for a writer (it may repair),
    the template itself for a reader (which changes nothing), the file put back afterwards."""
    if not writable:
        original = (template / relative).read_bytes()
        (template / relative).write_bytes(data)
        try:
            read_all(template, writable=False)
        finally:
            (template / relative).write_bytes(original)
        return
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "demos.zarr"
        shutil.copytree(template, path)
        (path / relative).write_bytes(data)
        read_all(path, writable=True)


def commit_of(template: Path) -> dict[str, Any]:
    return json.loads((template / "meta" / ".zattrs").read_text())


@fuzz(400)
@given(data=st.data())
def test_an_episode_record_parses_or_raises_a_store_error(template: Path, data: st.DataObject) -> None:
    first, second = commit_of(template)["vrimit_commit"]["episodes"]
    with contextlib.suppress(StoreError):
        info_from_record(data.draw(mutated(second)), 1, tuple(first["ends"]), template).to_json()


@fuzz(80)
@given(data=st.data())
def test_the_commit_record_parser_raises_only_store_errors(template: Path, data: st.DataObject) -> None:
    doc = data.draw(mutated(commit_of(template)) | json_values.map(lambda v: {"vrimit_commit": v}))
    raw = data.draw(st.just(encoded(doc)) | garbage)
    with_file(template, "meta/.zattrs", raw, writable=False)


@fuzz(25)
@given(data=st.data())
def test_a_writer_opening_a_mutated_commit_raises_only_store_errors(template: Path, data: st.DataObject) -> None:
    with_file(template, "meta/.zattrs", encoded(data.draw(mutated(commit_of(template)))), writable=True)


@fuzz(25)
@given(data=st.data())
def test_a_mutated_pending_save_marker_raises_only_store_errors(template: Path, data: st.DataObject) -> None:
    record = commit_of(template)["vrimit_commit"]["episodes"][-1]
    pending = {"vrimit_unfinished_save": {"record": dict(record, id="ep-00003"), "starts": record["ends"]}}
    with_file(template, "data/.zattrs", encoded(data.draw(mutated(pending))), writable=data.draw(st.booleans()))


@fuzz(25)
@given(data=st.data())
def test_a_mutated_root_marker_raises_only_store_errors(template: Path, data: st.DataObject) -> None:
    attrs = json.loads((template / ".zattrs").read_text())
    with_file(template, ".zattrs", encoded(data.draw(mutated(attrs))), writable=data.draw(st.booleans()))


TRAIN = {"task": "pick_place", "demos": 49, "episodes": 100,
         "train": {"hidden": [256, 256], "members": 5, "parametrisation": "delta", "features": "tcp",
                   "state_noise_rad": 0.02, "chunk": 5, "chunk_exec": 3, "gripper": "sample"}}
METRICS = [{"event": "eval", "epoch": 500, "success_rate": 0.7, "successes": 70, "episodes": 100,
            "wilson_95": [0.6, 0.8]}, {"event": "train", "epoch": 525, "loss": 0.1},
           {"event": "test", "epoch": 500, "success_rate": 0.75, "episodes": 100, "wilson_95": [0.65, 0.83]}]
FIG4 = {"config": {"task": "reach", "demos": [1, 2], "seeds": [0], "epochs": 10, "episodes": 5, "per_state": 4,
                   "threshold": 0.9},
        "summary": {"1": {"bc": {"mean_success": [0.1, 0.2], "epochs": [5, 10]},
                          "bc_aug": {"mean_success": [0.3, 0.4], "epochs": [5, 10], "steps": [50, 100]},
                          "bc_equal_steps": {"mean_success": [0.2, 0.3], "steps": [50, 100]}}},
        "complete": False, "cells_done": 1, "cells_planned": 2}


def check_results(files: dict[str, bytes]) -> None:
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp) / "run"
        folder.mkdir()
        for name, data in files.items():
            (folder / name).write_bytes(data)
        with contextlib.suppress(ResultError):
            load(folder)
        results, problems = scan([Path(tmp)])
        assert len(results) + len(problems) <= 1
        for r in results:
            r.to_dict()


@fuzz(80)
@given(data=st.data())
def test_learning_results_never_raise_on_a_training_run(data: st.DataObject) -> None:
    run = data.draw(st.just(encoded(TRAIN)) | mutated(TRAIN).map(encoded) | garbage)
    lines = [data.draw(mutated(m).map(json.dumps) | st.text(max_size=30)) for m in METRICS]
    check_results({"run.json": run, "metrics.jsonl": "\n".join(lines).encode()})


@fuzz(80)
@given(data=st.data())
def test_learning_results_never_raise_on_a_fig4_bench(data: st.DataObject) -> None:
    check_results({"fig4.json": data.draw(mutated(FIG4).map(encoded) | garbage)})
