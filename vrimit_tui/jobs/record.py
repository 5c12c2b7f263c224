"""A job's folder on disk: what was started (``job.json``), how it ended (``exit.json``), what it printed.

Every job has a folder ``RUNS/jobs/<id>/`` (``RUNS`` is ``paths.runs_root()``), so any
later instance of the app, on any terminal, finds running and finished jobs and reattaches to
them: the record names the process (pid and its start time, which tells a reused pid from the
job's), the command line, and the run folder the job writes as it goes. Every file is replaced
atomically, so a reader never sees half a record.
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

from vrimit_tui.errors import ConfigError, VrimitError
from vrimit_tui.store.fsio import atomic_write_bytes

JOBS_DIR = "jobs"
"""The sub-folder of the runs root that holds one folder per job."""
JOB_JSON = "job.json"
EXIT_JSON = "exit.json"
CANCEL_JSON = "cancel.json"
PROGRESS_JSONL = "progress.jsonl"
STDOUT_NAME = "stdout.txt"
STDERR_NAME = "stderr.log"
"""The files of a job folder: the record, the exit record (written by the job itself), the cancel
request, the progress lines, and the command's stdout (its ``--json`` result) and stderr."""
KINDS: tuple[str, ...] = ("train", "augment", "eval")


class JobError(VrimitError):
    """A job could not be started, found or signalled."""

    title = "Job error"


@dataclass(frozen=True)
class JobRecord:
    """What was started: ``vrimit ARGV`` as a process of its own, and where it writes."""

    id: str
    kind: str
    """``train``, ``augment`` or ``eval``."""
    task: str
    argv: tuple[str, ...]
    """The ``vrimit`` command line, without the program name (``train --store …``)."""
    folder: Path
    """The job's own folder (``RUNS/jobs/<id>``)."""
    created_unix_s: float
    store: Path | None = None
    """The demo store it learns from (None for an evaluation)."""
    run_dir: Path | None = None
    """What it writes as it goes: the training run folder, or the augmentation's folder."""
    describe: str = ""
    """One line of what it does, for a list (``25 demos, paper, 2000 epochs``)."""
    resumes: str | None = None
    """The job whose run this one continues."""
    pid: int | None = None
    pid_start_ticks: int | None = None
    """The process's start time (``/proc/PID/stat``, clock ticks since boot): a pid the system reused
    for another process has another start time."""

    def __post_init__(self) -> None:
        if self.kind not in KINDS:
            raise ConfigError(f"job kind must be one of {', '.join(KINDS)}, got {self.kind!r}")

    def to_json(self) -> dict[str, Any]:
        return {"id": self.id, "kind": self.kind, "task": self.task, "argv": list(self.argv),
                "created_unix_s": self.created_unix_s, "store": _str(self.store), "run_dir": _str(self.run_dir),
                "describe": self.describe, "resumes": self.resumes, "pid": self.pid,
                "pid_start_ticks": self.pid_start_ticks}

    @classmethod
    def from_json(cls, d: Any, folder: Path) -> JobRecord:
        """The record in ``folder``'s ``job.json`` (already parsed); JobError if it is not one."""
        try:
            return cls(id=str(d["id"]), kind=str(d["kind"]), task=str(d["task"]), argv=tuple(str(a) for a in d["argv"]),
                       folder=folder, created_unix_s=float(d["created_unix_s"]), store=_path(d.get("store")),
                       run_dir=_path(d.get("run_dir")), describe=str(d.get("describe", "")),
                       resumes=d.get("resumes"), pid=_int(d.get("pid")), pid_start_ticks=_int(d.get("pid_start_ticks")))
        except (KeyError, TypeError, ValueError, ConfigError) as exc:
            raise JobError(f"{folder / JOB_JSON} is not a job record ({exc})") from None

    def with_process(self, pid: int, start_ticks: int | None) -> JobRecord:
        return replace(self, pid=pid, pid_start_ticks=start_ticks)

    @property
    def progress_path(self) -> Path:
        return self.folder / PROGRESS_JSONL


@dataclass(frozen=True, slots=True)
class ExitRecord:
    """How a job's command ended, written by the job itself (a killed job writes none)."""

    returncode: int
    ended_unix_s: float


def _str(p: Path | None) -> str | None:
    return None if p is None else str(p)


def _path(v: Any) -> Path | None:
    return None if v in (None, "") else Path(str(v))


def _int(v: Any) -> int | None:
    return None if v is None else int(v)


def _write(path: Path, obj: Any) -> None:
    atomic_write_bytes(path, json.dumps(obj, indent=1).encode(), durable=False)


def _read(path: Path) -> Any | None:
    """The JSON in ``path``; None when it is absent or not (yet) readable JSON."""
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError):
        return None


def write_record(record: JobRecord) -> None:
    record.folder.mkdir(parents=True, exist_ok=True)
    _write(record.folder / JOB_JSON, record.to_json())


def read_record(folder: Path) -> JobRecord:
    """The job record in ``folder``; JobError if it has none or a malformed one."""
    data = _read(folder / JOB_JSON)
    if data is None:
        raise JobError(f"{folder} holds no readable {JOB_JSON}")
    return JobRecord.from_json(data, folder)


def write_exit(folder: Path, returncode: int) -> None:
    _write(folder / EXIT_JSON, {"returncode": int(returncode), "ended_unix_s": time.time()})


def read_exit(folder: Path) -> ExitRecord | None:
    data = _read(folder / EXIT_JSON)
    try:
        return None if data is None else ExitRecord(int(data["returncode"]), float(data["ended_unix_s"]))
    except (KeyError, TypeError, ValueError):
        return None


def write_cancel(folder: Path, force: bool) -> None:
    _write(folder / CANCEL_JSON, {"requested_unix_s": time.time(), "force": force})


def cancel_requested(folder: Path) -> bool:
    return (folder / CANCEL_JSON).exists()


def jobs_dir(root: Path) -> Path:
    """Where the jobs of runs root ``root`` keep their folders."""
    return Path(root) / JOBS_DIR


def new_job_folder(root: Path, kind: str, task: str, now: float | None = None) -> tuple[str, Path]:
    """A fresh id ``KIND-TASK-YYYYmmdd-HHMMSS`` (suffixed when taken) and its folder, created."""
    stamp = time.strftime("%Y%m%d-%H%M%S", time.localtime(time.time() if now is None else now))
    base = f"{kind}-{task}-{stamp}"
    parent = jobs_dir(root)
    parent.mkdir(parents=True, exist_ok=True)
    for n in range(1, 1000):
        job_id = base if n == 1 else f"{base}-{n}"
        folder = parent / job_id
        try:
            folder.mkdir()
        except FileExistsError:
            continue
        if not (Path(root) / job_id).exists():
            return job_id, folder
        folder.rmdir()
    raise JobError(f"cannot find a free job name for {base} under {parent}")
