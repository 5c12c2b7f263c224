"""An export replaces nothing it did not write itself: a recorded store, an export written to since, a
store a writer holds, or a directory behind a link; and a killed export leaves nothing behind."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from store_helpers.episodes import make_episode

from vrimit_tui.cli.main import main
from vrimit_tui.store import fsio
from vrimit_tui.store.errors import ForeignDirectoryError, StoreLockedError
from vrimit_tui.store.export import export_demos
from vrimit_tui.store.store import DemoStore

FORMATS = ("zarr", "lerobot", "robomimic")


def _store(path: Path, n: int, *, pairs: int = 12) -> Path:
    with DemoStore.open(path, writable=True, create=True) as store:
        for seed in range(1, n + 1):
            store.append_episode(make_episode(seed, n_pairs=pairs))
    return path


def _ids(path: Path) -> list[str]:
    with DemoStore.open(path) as store:
        return [i.id for i in store.episodes(status=None)]


def _dead_pid() -> int:
    proc = subprocess.Popen([sys.executable, "-c", "pass"])
    proc.wait()
    return proc.pid


@pytest.fixture
def src(tmp_path: Path) -> Path:
    return _store(tmp_path / "src.zarr", 3)


def test_overwrite_refuses_a_recorded_store_and_deletes_none_of_its_demos(
    src: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str],
) -> None:
    recorded = _store(tmp_path / "recorded.zarr", 2, pairs=20)
    before = _ids(recorded)
    code = main(["demos", "export", "--store", str(src), "--to", str(recorded), "--overwrite"])
    err = capsys.readouterr().err
    assert code == 1 and "recorded demos" in err and "Traceback" not in err
    assert _ids(recorded) == before
    with DemoStore.open(recorded) as store:
        assert store.verify().damaged == ()
    assert not (tmp_path / "recorded.zarr.recovered").exists()


def test_overwrite_refuses_an_export_that_was_written_to_since(src: Path, tmp_path: Path) -> None:
    dest = tmp_path / "out.zarr"
    with DemoStore.open(src) as store:
        export_demos(store, dest, "zarr", ids=["ep-00001"])
        export_demos(store, dest, "zarr", ids=["ep-00002"], overwrite=True)  # ours, untouched: replaced
    assert _ids(dest) == ["ep-00002"]
    with DemoStore.open(dest, writable=True) as store:
        store.append_episode(make_episode(7))
    with DemoStore.open(src) as store, pytest.raises(ForeignDirectoryError, match="written to since"):
        export_demos(store, dest, "zarr", overwrite=True)
    assert len(_ids(dest)) == 2


def test_overwrite_honours_the_writer_lock_of_the_destination(src: Path, tmp_path: Path) -> None:
    dest = tmp_path / "out.zarr"
    with DemoStore.open(src) as store:
        export_demos(store, dest, "zarr", ids=["ep-00001"])
    lock = fsio.DirLock.try_acquire(dest)  # a writer holding it, before it has changed anything
    assert lock is not None
    try:
        with DemoStore.open(src) as store, pytest.raises(StoreLockedError):
            export_demos(store, dest, "zarr", overwrite=True)
    finally:
        lock.release()
    assert _ids(dest) == ["ep-00001"]


@pytest.mark.parametrize("fmt", FORMATS)
def test_overwrite_replaces_only_what_an_export_marked_as_its_own(src: Path, tmp_path: Path, fmt: str) -> None:
    dest = tmp_path / ("out.h5" if fmt == "robomimic" else "out")
    with DemoStore.open(src) as store:
        export_demos(store, dest, fmt, ids=["ep-00001"])
        export_demos(store, dest, fmt, overwrite=True)
    if fmt == "robomimic":
        import h5py

        with h5py.File(dest, "a") as f:
            del f.attrs["vrimit_export"]  # an HDF5 file some other tool wrote
    else:
        (dest / ".vrimit-export").unlink()
    with DemoStore.open(src) as store, pytest.raises(ForeignDirectoryError, match="vrimit"):
        export_demos(store, dest, fmt, overwrite=True)
    assert dest.exists()


def test_an_export_through_a_link_replaces_the_target_and_keeps_the_link(src: Path, tmp_path: Path) -> None:
    real = tmp_path / "real.zarr"
    link = tmp_path / "link.zarr"
    with DemoStore.open(src) as store:
        export_demos(store, real, "zarr", ids=["ep-00001"])
        link.symlink_to(real)
        export_demos(store, link, "zarr", overwrite=True)
    assert link.is_symlink() and _ids(link) == _ids(real) == ["ep-00001", "ep-00002", "ep-00003"]


def test_the_next_export_removes_what_killed_exports_left_beside_their_destination(
    src: Path, tmp_path: Path,
) -> None:
    dead = _dead_pid()
    names = [f".out.zarr.vrimit-new-zarr-{dead}", f"..out.zarr.vrimit-new-zarr-{dead}.vrimit-new-{dead}",
             f".other.vrimit-new-lerobot-{dead}", f".x.h5.vrimit-replaced-{dead}"]
    left = [tmp_path / n for n in names]
    for p in left:
        (p / "data").mkdir(parents=True)
    alive = tmp_path / f".busy.vrimit-new-zarr-{os.getppid()}"  # an export still running elsewhere
    alive.mkdir()
    with DemoStore.open(src) as store:
        export_demos(store, tmp_path / "out.zarr", "zarr")
    assert not any(p.exists() for p in left)
    assert alive.is_dir()


_EXPORT_LOOP = """
import sys
from vrimit_tui.store.export import export_demos
from vrimit_tui.store.store import DemoStore
with DemoStore.open(sys.argv[1]) as store:
    while True:
        print("start", flush=True)
        export_demos(store, sys.argv[2], sys.argv[3], overwrite=True)
        print("done", flush=True)
"""


@pytest.mark.parametrize("fmt", FORMATS)
def test_sigkill_at_random_moments_of_an_export_leaves_nothing_behind(tmp_path: Path, fmt: str) -> None:
    import random

    src = _store(tmp_path / "big.zarr", 6, pairs=200)
    out = tmp_path / "out"
    out.mkdir()
    dest = out / ("d.h5" if fmt == "robomimic" else "d")
    rng = random.Random(28)
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(sys.path))
    hits = 0
    for _ in range(4):
        proc = subprocess.Popen([sys.executable, "-c", _EXPORT_LOOP, str(src), str(dest), fmt],
                                stdout=subprocess.PIPE, text=True, env=env)
        assert proc.stdout is not None
        assert proc.stdout.readline().strip() == "start"
        t0 = time.monotonic()
        assert proc.stdout.readline().strip() == "done"
        one = time.monotonic() - t0
        assert proc.stdout.readline().strip() == "start"
        time.sleep(rng.uniform(0.0, one))
        proc.send_signal(signal.SIGKILL)
        rest = proc.communicate()[0]
        hits += "done" not in rest
        assert proc.returncode == -signal.SIGKILL
    with DemoStore.open(src) as store:
        export_demos(store, dest, fmt, overwrite=True)  # the next export: replaces ours, removes the partials
    assert sorted(p.name for p in out.iterdir()) == [dest.name]
    if fmt == "zarr":
        assert len(_ids(dest)) == 6
    assert hits >= 1, "no kill landed inside an export"
