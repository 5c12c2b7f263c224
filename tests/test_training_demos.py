"""What training takes of a store, said before it starts: the train and augment forms count the kept demos
that succeeded, failed and were interrupted, follow the 'include failed' field, and refuse with the reason."""

from __future__ import annotations

from pathlib import Path

import pytest
from store_helpers.toy import toy_demo_store
from ui_helpers import wait_until
from ui_screens_helpers import open_screen, replay_app, type_into

from vrimit_tui.learning.data import DemoCounts, load_demos
from vrimit_tui.learning.errors import DataError
from vrimit_tui.store.episode import INTERRUPTED_LABEL
from vrimit_tui.store.store import DemoStore
from vrimit_tui.ui.keys import press_keys
from vrimit_tui.ui.screens.job_forms import AugmentForm, TrainForm
from vrimit_tui.ui.screens.jobs import JobsScreen


@pytest.fixture(autouse=True)
def runs(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    monkeypatch.setenv("VRIMIT_RUNS", str(tmp_path / "runs"))
    return tmp_path / "runs"


def _store(path: Path, n: int, failed: set[int], interrupted: set[int] = frozenset()) -> Path:
    toy_demo_store(path, n, seed=3, failed=failed)
    with DemoStore.open(path, writable=True) as store:
        for k, info in enumerate(store.episodes()):
            if k in interrupted:
                store.label(info.id, INTERRUPTED_LABEL)
    return path


def _counts(path: Path) -> DemoCounts:
    with DemoStore.open(path) as store:
        return DemoCounts.of(store.episodes(), "reach")


def test_the_counts_say_what_training_takes_and_leaves_out(tmp_path: Path) -> None:
    counts = _counts(_store(tmp_path / "d.zarr", 6, failed={1, 2}, interrupted={3}))
    assert (counts.kept, counts.succeeded, counts.failed, counts.interrupted) == (6, 3, 2, 1)
    assert counts.describe() == "6 kept: 3 succeeded, 2 failed (left out), 1 interrupted (left out until relabelled)"
    assert "2 failed (included)" in counts.describe(include_failed=True)
    assert (counts.usable(), counts.usable(True), counts.refusal("reach")) == (3, 5, None)


def test_interrupted_demos_stay_out_of_training_until_relabelled(tmp_path: Path) -> None:
    store = _store(tmp_path / "d.zarr", 4, failed=set(), interrupted={0})
    demos = load_demos(store, "reach")
    assert len(demos.episode_ids) == 3 and len(demos.left_out["interrupted"]) == 1
    with DemoStore.open(store, writable=True) as s:
        s.label(demos.left_out["interrupted"][0], "reviewed")
    assert len(load_demos(store, "reach").episode_ids) == 4


def test_training_with_no_usable_demo_names_the_reason(tmp_path: Path) -> None:
    store = _store(tmp_path / "d.zarr", 4, failed={0, 1, 2, 3})
    assert _counts(store).refusal("reach").startswith("no kept 'reach' demo succeeded; 4 failed")
    with pytest.raises(DataError, match=r"no kept 'reach' demo succeeded; 4 failed \(--include-failed"):
        load_demos(store, "reach")
    assert len(load_demos(store, "reach", include_failed=True).episode_ids) == 4


@pytest.mark.parametrize(("key", "form_type"), [("t", TrainForm), ("a", AugmentForm)])
async def test_the_form_counts_the_demos_refuses_and_follows_include_failed(tmp_path: Path, key: str,
                                                                          form_type: type) -> None:
    store = _store(tmp_path / "d.zarr", 4, failed={0, 1, 2, 3})
    app = replay_app(store)
    async with app.run_test(size=(80, 24)) as pilot:
        await open_screen(pilot, "j", JobsScreen)
        await wait_until(pilot, lambda: app.store_summary is not None and app.store_summary.counts, 10, "counts")
        await press_keys(pilot, key)
        form = await wait_until(pilot, lambda: isinstance(app.screen, form_type) and app.screen, 10, "the form")
        hint = form.query_one("#demos-hint")
        assert "4 kept: 0 succeeded, 4 failed (left out" in str(hint.render())
        await press_keys(pilot, "enter")
        await pilot.pause(0.2)
        assert isinstance(app.screen, form_type)  # refused, not started
        assert "no kept 'reach' demo succeeded; 4 failed" in str(form.query_one("#error").render())
        await type_into(pilot, form.query_one("#include_failed"), "yes")
        await pilot.pause(0.2)
        assert "4 failed (included)" in str(hint.render())
        spec = form.build(form.values())
        assert spec.include_failed and "--include-failed" in spec.command(tmp_path / "run")
        await press_keys(pilot, "escape")


async def test_interrupted_demos_are_announced_when_the_app_starts(tmp_path: Path) -> None:
    store = _store(tmp_path / "d.zarr", 3, failed=set(), interrupted={1, 2})
    app = replay_app(store)
    async with app.run_test(size=(80, 24)) as pilot:
        await wait_until(pilot, lambda: any("2 demos" in str(n.message) and "interrupted" in str(n.message)
                                            for n in app.notices), 15, "the notice of the interrupted demos")
