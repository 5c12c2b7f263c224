"""Stores met by accident: reached through a symbolic link, created by two processes at once, on a
read-only file system, or with metadata that claims far more rows than the disk holds."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import pytest
from store_helpers.episodes import make_episode

from vrimit_tui.cli.main import main
from vrimit_tui.errors import StoreError
from vrimit_tui.store import fsio
from vrimit_tui.store.commit import read_holder
from vrimit_tui.store.errors import StoreGoneError, StoreLockedError
from vrimit_tui.store.store import DemoStore


def _store(path: Path, n: int = 3) -> Path:
    with DemoStore.open(path, writable=True, create=True) as store:
        for seed in range(1, n + 1):
            store.append_episode(make_episode(seed, n_pairs=12))
    return path


def _hidden(folder: Path) -> list[str]:
    return sorted(p.name for p in folder.iterdir() if p.name.startswith("."))


def test_every_writing_command_through_a_linked_store_works_on_the_real_store(
    tmp_path: Path, capsys: pytest.CaptureFixture[str],
) -> None:
    real = _store(tmp_path / "real" / "demos.zarr")
    link = tmp_path / "link.zarr"
    link.symlink_to(real)
    s = str(link)
    assert main(["demos", "label", "--store", s, "ep-00001", "good"]) == 0
    assert main(["demos", "discard", "--store", s, "ep-00002"]) == 0
    assert main(["demos", "compact", "--store", s]) == 0
    assert main(["demos", "compact", "--store", s]) == 0  # again: nothing stray makes it fail
    capsys.readouterr()
    assert link.is_symlink() and link.resolve() == real
    with DemoStore.open(link, writable=True) as store:
        assert store.notices == []  # nothing left for a writable open to "remove"
        assert [i.id for i in store.episodes(status=None)] == ["ep-00001", "ep-00003"]
        assert store.info("ep-00001").label == "good"
        store.append_episode(make_episode(9, n_pairs=12))
    with DemoStore.open(real) as store:
        assert len(store) == 3 and store.verify().damaged == ()
    assert _hidden(tmp_path) == [] and _hidden(real.parent) == []


def test_a_store_created_through_a_link_to_an_empty_directory_lies_where_the_link_points(tmp_path: Path) -> None:
    (tmp_path / "disk").mkdir()
    link = tmp_path / "demos.zarr"
    link.symlink_to(tmp_path / "disk")
    with DemoStore.open(link, writable=True, create=True) as store:
        store.append_episode(make_episode(1, n_pairs=12))
    assert link.is_symlink() and (tmp_path / "disk" / ".zattrs").is_file()


_CREATE_RACE = """
import sys, time
from vrimit_tui.store.store import DemoStore
from vrimit_tui.errors import VrimitError
print("ready", flush=True)
go = float(sys.stdin.readline())
while time.time() < go:
    pass
try:
    with DemoStore.open(sys.argv[1], writable=True, create=True) as store:
        print("opened", flush=True)
        time.sleep(6.0)  # long beside the other's start, even on a loaded machine
except VrimitError as exc:
    print("refused", exc, flush=True)
"""


def test_two_writers_creating_one_store_at_once_get_it_and_a_clear_lock_error(tmp_path: Path) -> None:
    import time

    env = dict(os.environ, PYTHONPATH=os.pathsep.join(sys.path))
    for trial in range(2):
        path = tmp_path / f"new{trial}.zarr"
        procs = [subprocess.Popen([sys.executable, "-c", _CREATE_RACE, str(path)], stdin=subprocess.PIPE,
                                  stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
                 for _ in range(2)]
        for p in procs:
            assert p.stdout is not None and p.stdout.readline().strip() == "ready"
        go = f"{time.time() + 0.2}\n"
        for p in procs:
            assert p.stdin is not None
            p.stdin.write(go)
            p.stdin.flush()
        outs = [p.communicate(timeout=60) for p in procs]
        assert all(err == "" for _out, err in outs), outs
        words = sorted(out.split()[0] for out, _err in outs)
        assert words == ["opened", "refused"], outs
        refused = next(out for out, _err in outs if out.startswith("refused"))
        assert "open for writing by pid" in refused and "Directory not empty" not in refused
        with DemoStore.open(path) as store:
            assert len(store) == 0


@pytest.fixture
def read_only(tmp_path: Path) -> Iterator[Path]:
    """``tmp_path/ro``: a read-only bind mount of ``tmp_path/rw`` (needs root)."""
    if os.geteuid() != 0 or shutil.which("mount") is None:
        pytest.skip("a read-only bind mount needs root and mount(8)")
    rw, ro = tmp_path / "rw", tmp_path / "ro"
    rw.mkdir()
    ro.mkdir()
    _store(rw / "demos.zarr", 2)
    for args in (["--bind", str(rw), str(ro)], ["-o", "remount,bind,ro", str(ro)]):
        out = subprocess.run(["mount", *args], capture_output=True, text=True)
        if out.returncode != 0:
            subprocess.run(["umount", "-l", str(ro)], check=False)
            pytest.skip(f"cannot bind-mount here: {out.stderr.strip()}")
    try:
        yield ro
    finally:
        subprocess.run(["umount", "-l", str(ro)], check=False)


def test_a_store_on_a_read_only_file_system_gets_a_clear_error_from_every_writing_command(
    read_only: Path, capsys: pytest.CaptureFixture[str],
) -> None:
    s = str(read_only / "demos.zarr")
    for argv in (["demos", "label", "--store", s, "ep-00001", "x"], ["demos", "compact", "--store", s],
                 ["demos", "discard", "--store", s, "ep-00001"]):
        assert main(argv) == 1
        err = capsys.readouterr().err
        assert "read-only file system" in err and "Traceback" not in err and "Errno" not in err, err
    assert main(["demos", "list", "--store", s]) == 0
    with pytest.raises(StoreError, match="read-only file system"):
        DemoStore.open(s, writable=True)


@pytest.mark.parametrize("key", ["data/state", "meta/episode_ends", "raw/bytes", "traj/q_rad"])
def test_a_zarray_claiming_a_trillion_rows_is_bounded_by_the_chunks_on_disk(tmp_path: Path, key: str) -> None:
    path = _store(tmp_path / "demos.zarr", 2)
    zarray = path / key / ".zarray"
    meta = json.loads(zarray.read_text())
    meta["shape"][0] = 10**12
    zarray.write_text(json.dumps(meta))
    with DemoStore.open(path, writable=True) as store:  # today: salvages 10^12 rows and never finishes
        assert store.notices
        store.append_episode(make_episode(5, n_pairs=12))
    assert json.loads(zarray.read_text())["shape"][0] < 10**6
    with DemoStore.open(path) as store:
        assert len(store) == 3 and store.verify().damaged == ()
    assert sum(f.stat().st_size for f in tmp_path.rglob("*") if f.is_file()) < 50 * 2**20


def test_the_lock_error_names_the_process_that_holds_the_lock_not_an_earlier_writer(tmp_path: Path) -> None:
    path = tmp_path / "demos.zarr"
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(sys.path))
    code = "import sys; from vrimit_tui.store.store import DemoStore; DemoStore.open(sys.argv[1], writable=True, " \
           "create=True).close()"
    earlier = subprocess.run([sys.executable, "-c", code, str(path)], env=env, timeout=60)
    assert earlier.returncode == 0
    recorded = read_holder(path)
    assert recorded is not None and recorded.pid != os.getpid()
    lock = fsio.DirLock.try_acquire(path)  # a writer that has the lock but has not recorded itself yet
    assert lock is not None
    try:
        with pytest.raises(StoreLockedError) as err:
            DemoStore.open(path, writable=True)
    finally:
        lock.release()
    assert f"pid {os.getpid()} " in str(err.value) and f"pid {recorded.pid} " not in str(err.value)


def test_verify_checks_the_episode_ends_mirrors_and_a_writable_open_repairs_them(
    tmp_path: Path, capsys: pytest.CaptureFixture[str],
) -> None:
    import numpy as np
    import zarr

    path = _store(tmp_path / "demos.zarr", 3)
    with DemoStore.open(path) as store:
        assert store.verify().mirrors == ()
        ends = [i.spans.data[1] for i in store.episodes(status=None)]
    mirror = zarr.open_array(str(path / "meta" / "episode_ends"), mode="r+", zarr_format=2)
    mirror[:] = np.array([7, 3, 99], dtype=np.int64)  # garbage other tools would read
    with DemoStore.open(path) as store:
        report = store.verify()
    assert report.damaged == () and len(report.mirrors) == 1 and "meta/episode_ends" in report.mirrors[0]
    assert main(["demos", "verify", "--store", str(path)]) == 1
    assert "demos recover" in capsys.readouterr().out
    assert main(["demos", "recover", "--store", str(path)]) == 0
    assert "rebuilt the episode_ends" in capsys.readouterr().err
    assert list(zarr.open_array(str(path / "meta" / "episode_ends"), mode="r", zarr_format=2)[:]) == ends
    with DemoStore.open(path) as store:
        assert store.verify().mirrors == ()


def test_a_store_deleted_under_its_writer_says_so_and_no_half_store_is_made(tmp_path: Path) -> None:
    path = _store(tmp_path / "demos.zarr", 1)
    with DemoStore.open(path, writable=True) as store:
        shutil.rmtree(path)
        for write in (lambda: store.append_episode(make_episode(2, n_pairs=12)), lambda: store.label("ep-00001", "x"),
                      store.compact):
            with pytest.raises(StoreGoneError, match="deleted or moved away") as err:
                write()
            assert "damaged" not in str(err.value) and "keeps its previous" not in str(err.value)
    assert not path.exists()  # nothing half-made for later commands to refuse
    with DemoStore.open(path, writable=True, create=True) as store:  # the path is free for a new store
        store.append_episode(make_episode(3, n_pairs=12))
