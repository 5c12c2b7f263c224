"""A damaged store says so, and says where: chunks of a real store are emptied, truncated, bit-flipped
and removed; `vrimit demos verify` names every damaged episode and array, and every command that
reads episode data ends with one line naming the episode and the array instead of a traceback."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numcodecs
import numpy as np
import pytest
from store_helpers.episodes import make_episode

from vrimit_tui.cli.main import main
from vrimit_tui.learning.data import load_demos
from vrimit_tui.store.arrays import RowsUnreadable, open_arrays, read_rows, zsync
from vrimit_tui.store.errors import EpisodeDamagedError
from vrimit_tui.store.layout import ARRAYS, COMMIT_KEY
from vrimit_tui.store.options import StoreOptions
from vrimit_tui.store.store import DemoStore

# Small chunks, so that one chunk holds the rows of two episodes and damage stays local.
OPTIONS = StoreOptions(data_chunk_rows=24, traj_chunk_rows=520, raw_chunk_packets=30, raw_chunk_bytes=1024)
N_EPISODES = 8


def vrimit(capsys: pytest.CaptureFixture[str], *argv: str) -> tuple[int, str, str]:
    code = main(list(argv))
    out, err = capsys.readouterr()
    return code, out, err


def one_line_error(code: int, err: str) -> str:
    assert code == 1 and "Traceback" not in err and err.count("\n") == 1, err
    return err


@pytest.fixture(scope="module")
def pristine(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("damage") / "demos.zarr"
    with DemoStore.create(path, options=OPTIONS) as store:
        for seed in range(1, N_EPISODES + 1):
            store.append_episode(make_episode(seed))
    return path


def flip_that_still_decodes(chunk: Path, width: int) -> set[int]:
    """Flip one byte of a compressed float32 chunk such that it still decodes, into other values; returns
    the chunk rows that changed."""
    data = chunk.read_bytes()
    codec = numcodecs.Blosc()
    plain = np.frombuffer(codec.decode(data), np.float32).reshape(-1, width)
    for pos in range(len(data) - 1, 16, -1):
        bad = bytearray(data)
        bad[pos] ^= 0x10
        try:
            got = np.frombuffer(codec.decode(bytes(bad)), np.float32).reshape(-1, width)
        except RuntimeError:
            continue
        changed = set(np.flatnonzero(np.any(got != plain, axis=1)).tolist())
        if changed:
            chunk.write_bytes(bytes(bad))
            return changed
    raise AssertionError(f"no single flipped byte of {chunk} decodes")


def damage(path: Path) -> dict[str, set[str]]:
    """Damage four chunks, one per kind; returns the ids of the episodes each kind hits (from their spans)."""
    chunks = {"emptied": ("data/state", "1.0"), "truncated": ("traj/q_rad", "2.0"),
              "flipped": ("data/action", "0.0"), "removed": ("raw/bytes", "3")}
    (path / "data/state/1.0").write_bytes(b"")
    q = path / "traj/q_rad/2.0"
    q.write_bytes(q.read_bytes()[: q.stat().st_size // 2])
    flipped_rows = flip_that_still_decodes(path / "data/action/0.0", 7)
    (path / "raw/bytes/3").unlink()
    hit: dict[str, set[str]] = {}
    with DemoStore.open(path) as store:
        hit["flipped"] = {i.id for i in store.episodes() if any(i.spans.data[0] <= r < i.spans.data[1]
                                                                 for r in flipped_rows)}
        for kind, (key, chunk) in chunks.items():
            if kind == "flipped":
                continue
            spec = next(s for s in ARRAYS if s.key == key)
            rows = OPTIONS.chunk_rows(spec.space)
            lo = int(chunk.split(".")[0]) * rows
            hit[kind] = {i.id for i in store.episodes()
                         if getattr(i.spans, spec.space)[0] < lo + rows and getattr(i.spans, spec.space)[1] > lo}
    return hit


@pytest.fixture()
def damaged(pristine: Path, tmp_path: Path) -> tuple[Path, dict[str, set[str]]]:
    path = tmp_path / "demos.zarr"
    shutil.copytree(pristine, path)
    return path, damage(path)


def test_verify_lists_every_damaged_episode_with_what_is_wrong(
        damaged: tuple[Path, dict[str, set[str]]], pristine: Path, capsys: pytest.CaptureFixture[str]) -> None:
    path, hit = damaged
    assert vrimit(capsys, "demos", "verify", "--store", str(pristine))[0] == 0
    code, out, _ = vrimit(capsys, "demos", "verify", "--store", str(path), "--json")
    report = json.loads(out)
    assert code == 1 and report["episodes"] == N_EPISODES and report["by_checksum"] == N_EPISODES
    found = {e["id"]: {d["array"]: d["problem"] for d in e["damage"]} for e in report["damaged"]}
    assert set(found) == set().union(*hit.values())
    for kind, array, words in (("emptied", "data/state", "1.0 holds 0 bytes"), ("truncated", "traj/q_rad", "truncated"),
                               ("flipped", "data/action", "CRC-32 mismatch"), ("removed", "raw/bytes", "3 is missing")):
        assert hit[kind] and all(words in found[i][array] for i in hit[kind]), (kind, found)
    code, out, _ = vrimit(capsys, "demos", "verify", "--store", str(path))
    assert code == 1 and f"{len(found)} of {N_EPISODES} episodes damaged" in out
    assert {line.split()[0] for line in out.splitlines()[:-2]} == set(found)


def test_stores_saved_without_checksums_are_verified_by_decoding(
        damaged: tuple[Path, dict[str, set[str]]], capsys: pytest.CaptureFixture[str]) -> None:
    path, hit = damaged
    meta = path / "meta" / ".zattrs"
    attrs = json.loads(meta.read_text())
    for rec in attrs[COMMIT_KEY]["episodes"]:
        del rec["crc32"]
    meta.write_text(json.dumps(attrs))
    code, out, _ = vrimit(capsys, "demos", "verify", "--store", str(path), "--json")
    report = json.loads(out)
    assert code == 1 and report["by_checksum"] == 0 and report["by_decoding_only"] == N_EPISODES
    # A flipped byte that still decodes needs the checksum; the rest shows without one.
    assert {e["id"] for e in report["damaged"]} == hit["emptied"] | hit["truncated"] | hit["removed"]


def test_every_command_that_reads_episode_data_names_the_episode_and_the_array(
        damaged: tuple[Path, dict[str, set[str]]], tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    path, hit = damaged
    s = str(path)
    for kind, array in (("emptied", "data/state"), ("truncated", "traj/q_rad"), ("flipped", "data/action"),
                        ("removed", "raw/bytes")):
        (episode_id,) = sorted(hit[kind] - set().union(*(v for k, v in hit.items() if k != kind)))[:1]
        # show and replay read the pairs and the trajectory; export copies everything, the raw stream too.
        commands = [["export", "--ids", episode_id, "--to", str(tmp_path / "out")]]
        if array != "raw/bytes":
            commands += [["show", episode_id], ["replay", episode_id]]
        for argv in commands:
            err = one_line_error(*vrimit(capsys, "demos", argv[0], "--store", s, *argv[1:])[::2])
            assert f"episode {episode_id} is damaged: {array}" in err and "demos verify" in err and \
                f"demos discard --store {s} {episode_id}" in err, argv
    assert not (tmp_path / "out").exists() and [p.name for p in tmp_path.iterdir()] == ["demos.zarr"], \
        "export leaves no half copy"
    assert vrimit(capsys, "demos", "show", "--store", s, min(hit["emptied"]), "--no-plot")[0] == 0
    assert vrimit(capsys, "demos", "list", "--store", s)[0] == 0
    with pytest.raises(EpisodeDamagedError, match="--skip-damaged") as exc:
        load_demos(path, "reach")
    assert exc.value.episode_id in set().union(*hit.values())


def test_train_and_augment_refuse_unless_told_to_skip_damaged_episodes(
        damaged: tuple[Path, dict[str, set[str]]], tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    path, hit = damaged
    # Only the demo-rate pairs train; damage in the trajectory or the raw stream does not stop it.
    bad = sorted(hit["emptied"] | hit["flipped"])
    demos = load_demos(path, "reach", skip_damaged=True, include_failed=True)
    assert list(demos.skipped_damaged) == bad and len(demos.episode_ids) == N_EPISODES - len(bad)
    train = ["train", "--store", str(path), "--task", "reach", "--include-failed", "--epochs", "2",
             "--eval-every", "0", "--out", str(tmp_path / "run")]
    err = one_line_error(*vrimit(capsys, *train)[::2])
    assert f"episode {bad[0]} is damaged" in err and "--skip-damaged" in err
    code, out, err = vrimit(capsys, *train, "--skip-damaged", "--json")
    summary = json.loads(out.strip().splitlines()[-1])
    assert code == 0 and summary["left_out"]["damaged"] == bad and summary["demos"] == N_EPISODES - len(bad)
    assert f"{len(bad)} damaged, skipped (--skip-damaged)" in err
    assert json.loads((tmp_path / "run" / "run.json").read_text())["left_out"]["damaged"] == bad
    augment = ["augment", "--store", str(path), "--task", "reach", "--include-failed", "--epochs", "2",
               "--per-state", "1", "--out", str(tmp_path / "aug")]
    one_line_error(*vrimit(capsys, *augment)[::2])
    code, out, err = vrimit(capsys, *augment, "--skip-damaged", "--json")
    assert code == 0 and json.loads(out.strip().splitlines()[-1])["skipped_damaged"] == bad
    assert f"skipped {len(bad)} damaged episode(s)" in err


def test_discarding_the_damaged_episodes_and_compacting_leaves_a_clean_store(
        damaged: tuple[Path, dict[str, set[str]]], capsys: pytest.CaptureFixture[str]) -> None:
    path, hit = damaged
    s = str(path)
    bad = sorted(set().union(*hit.values()))
    (good, *_) = sorted({f"ep-{k:05d}" for k in range(1, N_EPISODES + 1)} - set(bad))
    assert vrimit(capsys, "demos", "discard", "--store", s, good)[0] == 0
    err = one_line_error(*vrimit(capsys, "demos", "compact", "--store", s)[::2])
    assert f"episode {bad[0]} is damaged" in err, "a copy never carries damage on silently"
    assert vrimit(capsys, "demos", "discard", "--store", s, *bad)[0] == 0
    code, out, _ = vrimit(capsys, "demos", "compact", "--store", s, "--json")
    assert code == 0 and json.loads(out)["dropped_ids"] == sorted([good, *bad])
    code, out, _ = vrimit(capsys, "demos", "verify", "--store", s, "--json")
    assert code == 0 and json.loads(out)["damaged"] == [] and json.loads(out)["episodes"] == N_EPISODES - 1 - len(bad)


def test_a_torn_chunk_is_never_handed_to_blosc(damaged: tuple[Path, dict[str, set[str]]]) -> None:
    """blosc copies as many bytes as a chunk's header states, past the end of a truncated file: every read
    checks the size first."""
    path, _hit = damaged
    arrays = zsync(open_arrays(path, ["data/state", "traj/q_rad"], read_only=True))
    d, t = OPTIONS.data_chunk_rows, OPTIONS.traj_chunk_rows
    for key, rows, words in (("data/state", (d, 2 * d), "data/state/1.0 holds 0 bytes"),
                             ("traj/q_rad", (2 * t, 3 * t), "traj/q_rad/2.0 is truncated or overwritten")):
        for _ in range(20):  # decoding a torn chunk fails only most of the time
            with pytest.raises(RowsUnreadable, match=words):
                zsync(read_rows(arrays, [(key, *rows)]))


def reached(path: Path, key: str, chunk: int, before: bytes, after: bytes | None, kind: str) -> set[str]:
    """The episodes whose rows of ``key`` a damaged chunk changes, judged by decoding it with numcodecs: a
    chunk that is gone reads as zeros, a torn one (emptied, truncated) or one that no longer decodes
    reaches every episode with rows in it."""
    spec = next(s for s in ARRAYS if s.key == key)
    c = OPTIONS.chunk_rows(spec.space)
    plain = np.frombuffer(numcodecs.Blosc().decode(before), np.dtype(spec.dtype)).reshape(c, -1)
    rows = set(range(chunk * c, (chunk + 1) * c))
    if kind == "removed" or "flipped" in kind:
        try:
            got = np.zeros_like(plain) if after is None else \
                np.frombuffer(numcodecs.Blosc().decode(after), plain.dtype).reshape(plain.shape)
            rows = set((np.flatnonzero((plain != got).any(axis=1)) + chunk * c).tolist())
        except (RuntimeError, ValueError):
            pass
    with DemoStore.open(path) as store:
        return {i.id for i in store.episodes() if any(getattr(i.spans, spec.space)[0] <= r
                                                      < getattr(i.spans, spec.space)[1] for r in rows)}


def test_every_array_and_every_kind_of_damage_is_found_exactly(pristine: Path, tmp_path: Path) -> None:
    """12 arrays x 5 kinds of damage to a chunk: verify names exactly the episodes it reaches, and the array."""
    path = tmp_path / "demos.zarr"
    shutil.copytree(pristine, path)
    cases, chunk = 0, 1
    for spec in ARRAYS:
        file = next((path / spec.key).glob(f"{chunk}*"))
        before = file.read_bytes()
        for kind in ("emptied", "truncated", "flipped", "header flipped", "removed"):
            after: bytes | None = None
            if kind == "removed":
                file.unlink()
            else:
                after = {"emptied": b"", "truncated": before[: len(before) // 2]}.get(kind)
                if after is None:
                    bad = bytearray(before)
                    bad[3 if kind == "header flipped" else len(bad) // 2] ^= 0x5A
                    after = bytes(bad)
                file.write_bytes(after)
            with DemoStore.open(path) as store:  # verify changes nothing: the chunk is put back after each case
                report = store.verify()
            file.write_bytes(before)
            expected = reached(path, spec.key, chunk, before, after, kind)
            assert {e.id for e in report.damaged} == expected, (spec.key, kind)
            assert {d.array for e in report.damaged for d in e.damage} <= {spec.key}, (spec.key, kind)
            cases += bool(expected)
    assert cases >= 50, "most kinds of damage reach some episode"
