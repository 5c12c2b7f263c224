"""A store holds one task: the check every recorder runs before recording, and the default per-task store."""

from __future__ import annotations

from pathlib import Path

import pytest
from store_helpers.episodes import STATE_NAMES, make_episode

from vrimit_tui.paths import default_store_path
from vrimit_tui.store.errors import ForeignDirectoryError, SchemaMismatchError
from vrimit_tui.store.fit import check_store_fits, store_task
from vrimit_tui.store.store import DemoStore
from vrimit_tui.tasks.registry import make_task


def test_absent_and_empty_stores_fit_any_task(tmp_path: Path) -> None:
    assert store_task(tmp_path / "none.zarr") == (None, None)
    check_store_fits(tmp_path / "none.zarr", "pick_place", make_task("pick_place").state_names)
    DemoStore.create(tmp_path / "empty.zarr").close()
    check_store_fits(tmp_path / "empty.zarr", "pick_place", make_task("pick_place").state_names)


def test_a_store_of_another_task_is_refused_in_one_line(tmp_path: Path) -> None:
    path = tmp_path / "reach.zarr"
    with DemoStore.open(path, writable=True, create=True) as store:
        store.append_episode(make_episode(1))
    assert store_task(path) == ("reach", STATE_NAMES)
    check_store_fits(path, "reach", make_task("reach").state_names)
    with pytest.raises(SchemaMismatchError) as err:
        check_store_fits(path, "pick_place", make_task("pick_place").state_names)
    assert err.value.message == f"{path} holds reach demos; use another --store for pick_place"


def test_same_task_with_another_layout_names_both_layouts(tmp_path: Path) -> None:
    path = tmp_path / "reach.zarr"
    with DemoStore.open(path, writable=True, create=True) as store:
        store.append_episode(make_episode(1))
    with pytest.raises(SchemaMismatchError, match=r"target_z.*a reach episode has q1, q2"):
        check_store_fits(path, "reach", ("q1", "q2"))


def test_a_foreign_directory_is_not_taken_for_a_store(tmp_path: Path) -> None:
    (tmp_path / "photos").mkdir()
    (tmp_path / "photos" / "a.jpg").write_bytes(b"x")
    with pytest.raises(ForeignDirectoryError):
        check_store_fits(tmp_path / "photos", "reach", make_task("reach").state_names)


def test_default_store_is_per_task_under_the_runs_root(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("VRIMIT_RUNS", str(tmp_path))
    assert default_store_path("reach") == tmp_path / "demos-reach.zarr"
    assert default_store_path("pick_place") != default_store_path("reach")
