"""Never delete what vrimit did not write: episodes another tool appended (Diffusion Policy's
``ReplayBuffer.add_episode`` on a zarr store opened with ``mode='a'``) are refused, then adopted;
rows a recovery does cut are copied beside the store first."""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import numpy as np
import pytest
import zarr
from store_helpers.episodes import ACTION_NAMES, STATE_NAMES, make_episode
from store_helpers.replay_buffer import add_episode, copy_from_path, open_replay_buffer, read_episode

from vrimit_tui.cli.main import main
from vrimit_tui.store.episode import Episode
from vrimit_tui.store.errors import ForeignEpisodesError
from vrimit_tui.store.quality import compute_quality
from vrimit_tui.store.store import DemoStore


def tree_digest(path: Path) -> str:
    """Every file of the store but the root attributes, where a writer records who it is."""
    h = hashlib.sha256()
    for p in sorted(path.rglob("*")):
        h.update(str(p.relative_to(path)).encode())
        if p.is_file() and p != path / ".zattrs":
            h.update(p.read_bytes())
    return h.hexdigest()


def vrimit(capsys: pytest.CaptureFixture[str], *argv: str) -> tuple[int, str, str]:
    code = main(list(argv))
    out, err = capsys.readouterr()
    return code, out, err


def foreign_rows(k: int, seed: int, *, full: bool = False, gripper: float = 0.5) -> dict[str, np.ndarray]:
    """A Diffusion Policy user's episode: state and action (and, if ``full``, t_s and lost too)."""
    rng = np.random.default_rng(seed)
    joints = np.cumsum(rng.normal(0, 0.02, (k + 1, 6)), axis=0)
    rows = {"state": np.hstack([joints[:-1], np.tile(rng.uniform(-0.3, 0.3, 3), (k, 1))]).astype(np.float32),
            "action": np.hstack([joints[1:], np.full((k, 1), gripper)]).astype(np.float32)}
    if full:
        rows["t_s"] = np.arange(k) * 0.05
        rows["lost"] = np.arange(k) % 5 == 0
    return rows


@pytest.fixture()
def appended(tmp_path: Path) -> tuple[Path, list[dict[str, np.ndarray]]]:
    """Three vrimit episodes, then two appended by the Diffusion Policy writer."""
    path = tmp_path / "demos.zarr"
    with DemoStore.create(path) as store:
        for seed in (1, 2, 3):
            store.append_episode(make_episode(seed))
    extra = [foreign_rows(15, 7), foreign_rows(9, 8, full=True)]
    for rows in extra:
        add_episode(path, rows)
    return path, extra


def test_a_writable_open_never_cuts_episodes_another_tool_appended(
        appended: tuple[Path, list[dict[str, np.ndarray]]], capsys: pytest.CaptureFixture[str]) -> None:
    path, extra = appended
    before = tree_digest(path)
    with pytest.raises(ForeignEpisodesError, match=r"lists 2 episodes \(rows 36–59 of data/\).*Nothing was changed"
                                                   r".*vrimit demos adopt --store"):
        DemoStore.open(path, writable=True)
    code, _, err = vrimit(capsys, "demos", "label", "--store", str(path), "ep-00001", "x")
    assert code == 1 and "another tool appended them" in err and "Nothing was changed" in err and "Traceback" not in err
    assert tree_digest(path) == before, "the refusal changes nothing"
    code, out, err = vrimit(capsys, "demos", "list", "--store", str(path))
    assert code == 0 and "3 of 3 episodes" in out and "2 episode(s) more than vrimit saved" in err
    for index, rows in zip((3, 4), extra, strict=True):
        got = read_episode(path, index)
        np.testing.assert_array_equal(got["state"], rows["state"])
        np.testing.assert_array_equal(got["action"], rows["action"])


def test_adopt_takes_them_in_as_external_episodes(
        appended: tuple[Path, list[dict[str, np.ndarray]]], capsys: pytest.CaptureFixture[str]) -> None:
    path, extra = appended
    code, out, err = vrimit(capsys, "demos", "adopt", "--store", str(path), "--json")
    result = json.loads(out)
    assert code == 0 and result["adopted"] == ["ep-00004", "ep-00005"]
    # The second episode brought t_s and lost, which grew under the first as zeros: not a time base.
    assert result["found"]["ends"] == [51, 60] and "wrote data/t_s (demo-rate times" in err
    with DemoStore.open(path) as store:
        first, second = store.info("ep-00004"), store.info("ep-00005")
        assert (first.source, first.task, first.n_pairs, first.n_ticks, first.n_packets) == ("external", "reach",
                                                                                          15, 0, 0)
        expected = Episode(task="reach", state_names=STATE_NAMES, action_names=ACTION_NAMES,
                           state=extra[0]["state"], action=extra[0]["action"], t_s=np.arange(15) / 10.0,
                           lost=np.zeros(15, bool))
        assert first.quality == compute_quality(expected) and first.quality.path_length_rad > 0
        ep = store.get_episode("ep-00004")
        np.testing.assert_array_equal(ep.state, extra[0]["state"])
        np.testing.assert_array_equal(ep.t_s, np.arange(15) / 10.0)  # t_s filled in at the store's demo rate
        ep = store.get_episode("ep-00005")
        np.testing.assert_array_equal(ep.t_s, extra[1]["t_s"])  # ... or taken as the other tool wrote it
        np.testing.assert_array_equal(ep.lost, extra[1]["lost"])
        assert second.quality.lost_pairs == 2 and store.verify().damaged == ()
    with DemoStore.open(path, writable=True) as store:
        assert store.notices == [] and store.append_episode(make_episode(9)) == "ep-00006"
    root = zarr.open_group(str(path), mode="r")
    assert root["meta/episode_ends"][:].tolist() == [12, 24, 36, 51, 60, 72]
    assert root["traj/episode_ends"].shape == (6,) and root["data/t_s"].shape == (72,)
    np.testing.assert_array_equal(read_episode(path, 3)["action"], extra[0]["action"])
    add_episode(path, foreign_rows(4, 9))
    with pytest.raises(ForeignEpisodesError, match="1 episode "):
        DemoStore.open(path, writable=True)


def test_foreign_rows_that_do_not_fit_are_refused_and_left_alone(tmp_path: Path,
                                                                  capsys: pytest.CaptureFixture[str]) -> None:
    path = tmp_path / "demos.zarr"
    with DemoStore.create(path) as store:
        store.append_episode(make_episode(1))
    add_episode(path, foreign_rows(6, 3, gripper=1.5))
    before = tree_digest(path)
    code, _, err = vrimit(capsys, "demos", "adopt", "--store", str(path))
    assert code == 1 and "rows 12–17 of data/ cannot be taken in: action gripper opening must lie in [0, 1]" in err
    assert tree_digest(path) == before


def test_an_empty_store_another_tool_wrote_first(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    path = tmp_path / "demos.zarr"
    DemoStore.create(path).close()
    rows = foreign_rows(10, 4, full=True)
    add_episode(path, rows)
    before = tree_digest(path)
    with pytest.raises(ForeignEpisodesError, match="1 episode"):
        DemoStore.open(path, writable=True)
    code, _, err = vrimit(capsys, "demos", "adopt", "--store", str(path))
    assert code == 2 and "--task" in err
    assert tree_digest(path) == before, "the arrays the other tool made are still there"
    assert vrimit(capsys, "demos", "adopt", "--store", str(path), "--task", "reach")[0] == 0
    with DemoStore.open(path, writable=True) as store:
        assert store.schema is not None and store.schema.state_names == STATE_NAMES
        assert store.append_episode(make_episode(2)) == "ep-00002"
        np.testing.assert_array_equal(store.get_episode("ep-00001").state, rows["state"])
        assert [e.id for e in store.verify().damaged] == []

    other = tmp_path / "f64.zarr"
    DemoStore.create(other).close()
    add_episode(other, {k: v.astype(np.float64) for k, v in foreign_rows(5, 5).items()})
    code, _, err = vrimit(capsys, "demos", "adopt", "--store", str(other), "--task", "reach")
    assert code == 1 and "data/state holds float64 rows" in err


def test_ends_that_are_not_whole_episodes_are_refused_even_by_adopt(tmp_path: Path,
                                                                    capsys: pytest.CaptureFixture[str]) -> None:
    path = tmp_path / "demos.zarr"
    with DemoStore.create(path) as store:
        store.append_episode(make_episode(1))
        store.append_episode(make_episode(2))
    add_episode(path, {"action": foreign_rows(5, 1)["action"]})  # no state: not an episode vrimit can hold
    before = tree_digest(path)
    for argv in (("label", "--store", str(path), "ep-00001", "x"), ("adopt", "--store", str(path))):
        code, _, err = vrimit(capsys, "demos", *argv)
        assert code == 1 and "Nothing was changed" in err and \
            "cannot take it in: data/state holds 24 rows, short of the 29 they end at" in err
    assert tree_digest(path) == before

    ends = zarr.open_group(str(path), mode="a")["meta/episode_ends"]
    ends[0] = 10  # the other tool rewrote rows vrimit saved
    code, _, err = vrimit(capsys, "demos", "adopt", "--store", str(path))
    assert code == 1 and "disagree with the episodes vrimit saved" in err


def test_an_array_another_tool_added_grows_with_every_save(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    path = tmp_path / "demos.zarr"
    with DemoStore.create(path) as store:
        for seed in (1, 2):
            store.append_episode(make_episode(seed))
    rows = foreign_rows(13, 5, full=True)
    reward = np.linspace(0, 1, 13, dtype=np.float32)
    add_episode(path, {**rows, "reward": reward})  # Diffusion Policy's add_episode with a key vrimit does not know
    code, _, err = vrimit(capsys, "demos", "adopt", "--store", str(path))
    assert code == 0 and "data/reward kept as the other tool wrote it" in err and "fill value" in err
    code, _, err = vrimit(capsys, "demos", "adopt", "--store", str(path))  # nothing left to take in
    assert code == 0
    with DemoStore.open(path, writable=True) as store:
        assert store.append_episode(make_episode(3)) == "ep-00004"
        assert store.append_episode(make_episode(4)) == "ep-00005"
    # ReplayBuffer.copy_from_path: every data/ array as long as the episodes, reward included.
    copy = copy_from_path(path)
    assert copy["meta"]["episode_ends"].tolist() == [12, 24, 37, 49, 61]
    keys = ["action", "lost", "reward", "state", "t_s"]
    assert {k: len(v) for k, v in copy["data"].items()} == dict.fromkeys(keys, 61)
    fill = zarr.open_group(str(path), mode="r")["data/reward"].fill_value
    np.testing.assert_array_equal(copy["data"]["reward"][24:37], reward)  # the other tool's rows as written
    assert (copy["data"]["reward"][37:] == fill).all() and fill == 0  # vrimit's rows: the array's fill value
    assert open_replay_buffer(path)["reward"] == 61


def test_a_store_an_earlier_vrimit_left_with_a_short_foreign_array_is_brought_level(tmp_path: Path) -> None:
    path = tmp_path / "demos.zarr"
    with DemoStore.create(path) as store:
        store.append_episode(make_episode(1))
    add_episode(path, {**foreign_rows(8, 2, full=True), "reward": np.ones(8, np.float32)})
    with DemoStore.open(path, writable=True, foreign="keep") as store:
        store.adopt_foreign()
    # What a vrimit before this one left: the saves after the adoption did not extend data/reward.
    reward = zarr.open_group(str(path), mode="a")["data/reward"]
    with DemoStore.open(path, writable=True) as store:
        store.append_episode(make_episode(3))
    reward.resize((20,))
    with pytest.raises(AssertionError, match="data/reward has 20 rows"):
        open_replay_buffer(path)
    with DemoStore.open(path, writable=True) as store:
        assert any("extended data/reward by 12 rows" in n for n in store.notices)
    assert open_replay_buffer(path)["reward"] == 32


def test_a_refused_foreign_episode_names_its_bad_rows_and_can_be_set_aside(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    path = tmp_path / "demos.zarr"
    with DemoStore.create(path) as store:
        store.append_episode(make_episode(1))
    bad = foreign_rows(10, 3)
    bad["action"][[3, 4, 5, 8], -1] = 1.7  # gripper openings beyond [0, 1]
    add_episode(path, {**bad, "reward": np.ones(10, np.float32)})
    before = tree_digest(path)
    code, _, err = vrimit(capsys, "demos", "adopt", "--store", str(path))
    assert code == 1 and "rows 12–21 of data/ cannot be taken in" in err
    assert "data/action rows 15–17, 20 have a gripper opening outside [0, 1] (1.7 … 1.7)" in err
    assert f"vrimit demos adopt --store {path} --set-aside" in err and "drop_episode()" in err
    assert tree_digest(path) == before
    code, _, err = vrimit(capsys, "demos", "label", "--store", str(path), "ep-00001", "x")
    assert code == 1 and "another tool appended" in err  # still unwritable: the way out is the set-aside

    code, _, err = vrimit(capsys, "demos", "adopt", "--store", str(path), "--set-aside", "--json")
    assert code == 0 and "set aside 1 episode (rows 12–21 of data/)" in err
    folder = Path(err.split(" are kept in ", 1)[1].split(" (", 1)[0])
    assert folder.parent == tmp_path / "demos.zarr.recovered"
    np.testing.assert_array_equal(np.load(folder / "data-action.npy"), bad["action"])
    np.testing.assert_array_equal(np.load(folder / "data-reward.npy"), np.ones(10, np.float32))
    assert np.load(folder / "meta-episode_ends.npy").tolist() == [22]
    assert "set aside" in json.loads((folder / "info.json").read_text())["reason"]
    assert open_replay_buffer(path) == dict.fromkeys(["action", "lost", "reward", "state", "t_s"], 12)
    with DemoStore.open(path, writable=True) as store:
        assert store.notices == [] and store.append_episode(make_episode(2)) == "ep-00002"
    assert open_replay_buffer(path)["reward"] == 24
