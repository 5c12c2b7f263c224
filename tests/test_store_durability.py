"""The order of a durable save on disk, read from its system calls: rows and the pending marker are
flushed before the commit that points at them, and the commit is flushed before the save returns.

A SIGKILL test cannot see a missing flush (the page cache survives the process), so this one traces
a real save with strace and checks the order of its renames, fsyncs and syncfs.
"""

from __future__ import annotations

import re
import shutil
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

import pytest
from store_helpers.episodes import make_episode

from vrimit_tui.store.store import DemoStore

TESTS = Path(__file__).resolve().parent
STRACE = shutil.which("strace")
pytestmark = pytest.mark.skipif(STRACE is None, reason="needs strace to trace the save's system calls")

SAVE = """
import sys
from store_helpers.episodes import make_episode
from vrimit_tui.store import fsio
from vrimit_tui.store.store import DemoStore
if sys.argv[2] == "no-syncfs":  # a system without syncfs: the save fsyncs every file it wrote instead
    fsio.sync_filesystem = lambda path: False
with DemoStore.open(sys.argv[1], writable=True) as store:
    store.append_episode(make_episode(2))
"""
_LINE = re.compile(r"^(\d+)\s+(.*)$")
_RESUMED = re.compile(r"^<\.\.\. (\w+) resumed>")
_CALL = re.compile(r"^(\w+)\((.*)")


@dataclass
class Call:
    """One traced system call: from the line where it started to the one where it returned."""

    name: str
    args: str
    start: int
    end: int

    @property
    def paths(self) -> list[str]:
        """The quoted path arguments, or the paths strace -y shows for descriptors (``3</a/b>``)."""
        return re.findall(r'"([^"]*)"', self.args) or re.findall(r"<([^>]*)>", self.args)


def _trace(store: Path, out: Path, flush: str) -> list[Call]:
    log = out / "strace.txt"
    cmd = [STRACE, "-f", "-y", "-qq", "--seccomp-bpf", "-o", str(log),
           "-e", "trace=fsync,fdatasync,syncfs,rename,renameat,renameat2",
           sys.executable, "-c", SAVE, str(store), flush]
    done = subprocess.run(cmd, cwd=TESTS, capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    calls: list[Call] = []
    open_calls: dict[str, Call] = {}
    for index, line in enumerate(log.read_text().splitlines()):
        match = _LINE.match(line)
        if match is None:
            continue
        pid, rest = match.groups()
        if _RESUMED.match(rest):
            call = open_calls.pop(pid)
            call.end = index
            call.args += rest
            continue
        call_match = _CALL.match(rest)
        if call_match is None:
            continue
        call = Call(call_match.group(1), call_match.group(2), index, index)
        calls.append(call)
        if "<unfinished ...>" in rest:
            open_calls[pid] = call
    return calls


def durability_violations(calls: list[Call], store: Path) -> list[str]:
    """What breaks the promise, in words (empty: the save kept it)."""
    root = str(store)
    renames = [c for c in calls if c.name.startswith("rename") and len(c.paths) == 2]
    commit_path = f"{root}/meta/.zattrs"
    commits = [c for c in renames if c.paths[1] == commit_path]
    if not commits:
        return ["no commit (rename onto meta/.zattrs) was traced"]
    commit = commits[-1]
    mirrors = tuple(f"{root}/{g}/episode_ends/" for g in ("meta", "traj", "raw"))
    rows = [c for c in renames if c.end < commit.start and c.paths[1].startswith(tuple(f"{root}/{g}/" for g in (
        "data", "traj", "raw"))) and not c.paths[1].startswith(mirrors)]
    written = {c.paths[1] for c in rows}
    problems = []
    for group in ("data", "traj", "raw"):
        if not any(p.startswith(f"{root}/{group}/") and not p.endswith((".zarray", ".zattrs")) for p in written):
            problems.append(f"the save wrote no {group} chunk before its commit")
    marker = f"{root}/data/.zattrs"
    if marker not in written:
        problems.append("the pending marker (data/.zattrs) was not written before the commit")
    last_row = max((c.end for c in rows), default=-1)
    between = [c for c in calls if c.start > last_row and c.end < commit.start]
    synced = any(c.name == "syncfs" and c.paths and c.paths[0] == root for c in between)
    fsynced = {c.paths[0] for c in between if c.name in ("fsync", "fdatasync") and c.paths}
    # Without syncfs, docs/store.md promises every row file and its folder; the marker rides on the next flush.
    files = written - {marker}
    unflushed = sorted((files | {str(Path(p).parent) for p in files}) - fsynced)
    if not synced and unflushed:
        problems.append(f"the commit's rename came before the rows' flush (no syncfs of the store, and "
                        f"{len(unflushed)} written files or folders, e.g. {unflushed[:2]}, not fsynced between the "
                        "last row write and the commit)")
    temp = commit.paths[0]
    if not any(c.name in ("fsync", "fdatasync") and c.paths == [temp] and c.end < commit.start for c in calls):
        problems.append("the commit's file was not flushed before it was renamed into place")
    if not any(c.name in ("fsync", "fdatasync") and c.paths == [f"{root}/meta"] and c.start > commit.end
               for c in calls):
        problems.append("the meta directory was not flushed after the commit's rename")
    return problems


@pytest.mark.parametrize("flush", ["syncfs", "no-syncfs"])
def test_a_durable_save_flushes_rows_and_marker_before_the_commit_and_the_commit_before_returning(
        tmp_path: Path, flush: str) -> None:
    store = tmp_path / "demos.zarr"
    with DemoStore.open(store, writable=True, create=True) as s:
        s.append_episode(make_episode(1))  # arrays exist: the traced save is a plain append
    calls = _trace(store, tmp_path, flush)
    assert any(c.name == "syncfs" for c in calls) == (flush == "syncfs")
    assert durability_violations(calls, store) == []
    with DemoStore.open(store) as s:
        assert [i.seed for i in s.episodes()] == [1, 2]


def test_the_order_check_reports_a_commit_renamed_before_the_rows_flush(tmp_path: Path) -> None:
    store = tmp_path / "s"
    root = str(store)
    row = Call("rename", f'"{root}/data/state/0.x.partial", "{root}/data/state/0.0"', 0, 0)
    marker = Call("rename", f'"{root}/data/.zattrs.1.vrimit-tmp", "{root}/data/.zattrs"', 1, 1)
    more = [Call("rename", f'"{root}/{g}/t/0.p", "{root}/{g}/t/0"', 2, 2) for g in ("traj", "raw")]
    commit_fsync = Call("fsync", f"7<{root}/meta/.zattrs.1.vrimit-tmp>", 4, 4)
    commit = Call("rename", f'"{root}/meta/.zattrs.1.vrimit-tmp", "{root}/meta/.zattrs"', 5, 5)
    dir_fsync = Call("fsync", f"7<{root}/meta>", 6, 6)
    flush_before = Call("syncfs", f"7<{root}>", 3, 3)
    flush_after = Call("syncfs", f"7<{root}>", 7, 7)
    assert durability_violations([row, marker, *more, flush_before, commit_fsync, commit, dir_fsync], store) == []
    (problem,) = durability_violations([row, marker, *more, commit_fsync, commit, dir_fsync, flush_after], store)
    assert "the commit's rename came before the rows' flush" in problem
