"""Writing beside a recording engine: a writer waits out another's brief hold on the lock instead of failing,
and the compaction confirmation's estimate of the bytes that go is of the right size."""

from __future__ import annotations

import time
from pathlib import Path

import pytest
from store_helpers.episodes import make_episode
from store_helpers.writer import hold_lock

from vrimit_tui.store.errors import StoreLockedError
from vrimit_tui.store.maintenance import reclaimable_bytes, writing
from vrimit_tui.store.store import DemoStore


@pytest.fixture()
def store(tmp_path: Path) -> Path:
    path = tmp_path / "demos.zarr"
    with DemoStore.create(path) as s:
        for seed in range(4):
            s.append_episode(make_episode(seed))
    return path


def test_a_write_waits_for_a_save_in_progress_then_lands(store: Path) -> None:
    holder = hold_lock(store, 0.6)
    t0 = time.monotonic()
    with writing(store) as s:
        s.label("ep-00002", "waited")
    waited_s = time.monotonic() - t0
    holder.wait(10)
    assert waited_s > 0.2, "it did wait for the other writer"
    with DemoStore.open(store) as s:
        assert s.info("ep-00002").label == "waited"


def test_a_long_hold_is_still_refused_with_the_holder_named(store: Path) -> None:
    holder = hold_lock(store, 3.0)
    try:
        with pytest.raises(StoreLockedError, match="open for writing by pid"), writing(store, wait_s=0.3):
            pass
    finally:
        holder.kill()
        holder.wait(10)


def test_the_bytes_a_compaction_frees_are_estimated_from_the_discarded_rows(store: Path) -> None:
    with writing(store) as s:
        assert reclaimable_bytes(s) == 0
        s.discard("ep-00001")
        s.discard("ep-00003")
        estimate = reclaimable_bytes(s)
        report = s.compact()
    freed = report.bytes_before - report.bytes_after
    assert estimate > 0 and 0.5 * freed < estimate < 2.0 * freed, (estimate, freed)
