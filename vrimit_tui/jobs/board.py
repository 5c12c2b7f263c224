"""Every job under a runs root, for the operator app: start, cancel, resume, and where each one stands.

The board is what a jobs screen is a view of. It finds jobs by their folders (so it lists the
jobs of earlier app instances too, running or not), starts new ones as processes of their own,
and reaps the ones it started itself so an ended job never lingers as a zombie.
"""

from __future__ import annotations

import subprocess
import threading
import time
from dataclasses import replace
from pathlib import Path

from vrimit_tui.errors import ConfigError
from vrimit_tui.jobs.process import cancel, spawn
from vrimit_tui.jobs.record import JobError, JobRecord, jobs_dir, new_job_folder, read_record, write_record
from vrimit_tui.jobs.specs import JobSpec
from vrimit_tui.jobs.status import JobStatus, JobWatcher

PROGRESS_FLAG = "--progress-file"


class JobBoard:
    """The jobs of runs root ``root`` (see the module docstring). Thread-safe: the app reads it on a read thread
    while its session thread starts, cancels and resumes jobs."""

    def __init__(self, root: Path) -> None:
        self.root = Path(root)
        self._lock = threading.RLock()
        self._watchers: dict[str, JobWatcher] = {}
        self._children: dict[str, subprocess.Popen[bytes]] = {}
        self._unreadable: dict[Path, str] = {}

    def start(self, spec: JobSpec) -> JobRecord:
        """Start ``spec`` as a job; returns its record (its process already runs)."""
        with self._lock:
            return self._start(spec)

    def _start(self, spec: JobSpec) -> JobRecord:
        job_id, folder = new_job_folder(self.root, spec.kind, spec.task)
        run_dir = None if spec.kind == "eval" else self.root / job_id
        argv = spec.command(run_dir) if run_dir is not None else spec.command()
        record = JobRecord(id=job_id, kind=spec.kind, task=spec.task, argv=tuple(argv), folder=folder,
                           created_unix_s=time.time(), store=spec.store, run_dir=run_dir, describe=spec.describe())
        return self._launch(record)

    def resume(self, job_id: str) -> JobRecord:
        """Continue the run of a stopped training or augmentation from its checkpoint, as a new job."""
        with self._lock:
            return self._resume(job_id)

    def _resume(self, job_id: str) -> JobRecord:
        old = self.status(job_id)
        if not old.resumable:
            raise ConfigError(f"job {job_id} has nothing to resume ({old.state}, no checkpoint)")
        r = old.record
        busy = [w.record.id for w in self._watchers.values()
                if w.record.run_dir == r.run_dir and w.status().active]
        if busy:
            raise ConfigError(f"job {busy[0]} is already working on {r.run_dir}")
        new_id, folder = new_job_folder(self.root, r.kind, r.task)
        argv = _without_progress(r.argv)
        record = replace(r, id=new_id, folder=folder, argv=(*argv, "--resume"), created_unix_s=time.time(),
                         resumes=r.id, pid=None, pid_start_ticks=None, describe=f"resume {r.id}: {r.describe}")
        return self._launch(record)

    def _launch(self, record: JobRecord) -> JobRecord:
        record = replace(record, argv=(*record.argv, PROGRESS_FLAG, str(record.progress_path)))
        write_record(record)
        record, proc = spawn(record)
        self._children[record.id] = proc
        self._watchers[record.id] = JobWatcher(record)
        return record

    def cancel(self, job_id: str, *, force: bool = False) -> None:
        """Ask a running job to stop (see ``process.cancel``)."""
        with self._lock:
            record = self._watcher(job_id).record
        cancel(record, force=force)

    def status(self, job_id: str, curves: bool = False) -> JobStatus:
        with self._lock:
            self._reap()
            return self._watcher(job_id).status(curves)

    def refresh(self) -> list[JobStatus]:
        """Every job, newest first (new folders are picked up; a folder without a readable record is skipped
        and listed in ``unreadable``)."""
        with self._lock:
            return self._refresh()

    def _refresh(self) -> list[JobStatus]:
        self._reap()
        parent = jobs_dir(self.root)
        try:
            folders = [p for p in parent.iterdir() if p.is_dir()]
        except OSError:
            folders = []
        for folder in folders:
            if folder.name in self._watchers:
                continue
            try:
                self._watchers[folder.name] = JobWatcher(read_record(folder))
                self._unreadable.pop(folder, None)
            except JobError as exc:
                self._unreadable[folder] = exc.message
        now = time.time()
        statuses = [w.status(now_unix_s=now) for w in self._watchers.values()]
        return sorted(statuses, key=lambda s: (-s.record.created_unix_s, s.record.id))

    @property
    def unreadable(self) -> dict[Path, str]:
        """Job folders whose record could not be read, with the reason."""
        with self._lock:
            return dict(self._unreadable)

    def _watcher(self, job_id: str) -> JobWatcher:
        watcher = self._watchers.get(job_id)
        if watcher is None:
            folder = jobs_dir(self.root) / job_id
            watcher = self._watchers[job_id] = JobWatcher(read_record(folder))
        return watcher

    def _reap(self) -> None:
        for job_id, proc in list(self._children.items()):
            if proc.poll() is not None:
                del self._children[job_id]


def _without_progress(argv: tuple[str, ...]) -> list[str]:
    out, skip = [], False
    for arg in argv:
        if skip:
            skip = False
        elif arg == PROGRESS_FLAG:
            skip = True
        elif arg != "--resume":
            out.append(arg)
    return out
