"""A job's process: started detached from the app, low in priority, signalled only while it is the job's.

The job runs ``python -m vrimit_tui.jobs.child FOLDER``, which runs the ``vrimit`` command of the
folder's record in-process (the CLI's own code) and writes the exit record. It starts in a session
of its own (``start_new_session``), so neither a dropped SSH link (SIGHUP to the terminal's
session) nor the app's exit reaches it, with stdin closed and stdout/stderr in its folder.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

from vrimit_tui.jobs.record import STDERR_NAME, STDOUT_NAME, JobError, JobRecord, write_cancel, write_record


def process_start_ticks(pid: int) -> int | None:
    """When process ``pid`` started (clock ticks since boot, ``/proc/PID/stat`` field 22); None when there
    is no such process, it is a zombie (it has exited), or the system has no ``/proc``."""
    try:
        text = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return None
    # The command name (field 2) is in parentheses and may hold spaces: split after its last ')'.
    fields = text[text.rindex(")") + 2:].split()
    if fields[0] in ("Z", "X"):
        return None
    return int(fields[19])


def is_running(record: JobRecord) -> bool:
    """True while the job's process runs: its pid exists and started when the job's did. Where the system
    tells start times, a record without one (edited, or from elsewhere) cannot prove the process is its
    own, and so is never taken for running (nor signalled)."""
    if record.pid is None:
        return False
    ticks = process_start_ticks(record.pid)
    if ticks is not None:
        return record.pid_start_ticks is not None and ticks == record.pid_start_ticks
    if Path("/proc").is_dir():
        return False
    try:  # no /proc: all we can ask is whether the pid exists
        os.kill(record.pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def spawn(record: JobRecord) -> tuple[JobRecord, subprocess.Popen[bytes]]:
    """Start the job of ``record`` (already written to its folder) and record its process."""
    folder = record.folder
    try:
        with open(folder / STDOUT_NAME, "wb") as out, open(folder / STDERR_NAME, "wb") as err:
            proc = subprocess.Popen(
                [sys.executable, "-m", "vrimit_tui.jobs.child", str(folder)], stdin=subprocess.DEVNULL,
                stdout=out, stderr=err, start_new_session=True, close_fds=True,
            )
    except OSError as exc:
        raise JobError(f"cannot start the {record.kind} job: {exc}") from None
    started = record.with_process(proc.pid, process_start_ticks(proc.pid))
    write_record(started)
    return started, proc


def cancel(record: JobRecord, *, force: bool = False) -> None:
    """Ask the job to stop: SIGINT to its command, which stops as Ctrl-C does (training after the current
    chunk of epochs, an evaluation at once, with its checkpoint saved); ``force``
    sends SIGTERM to its whole process group (evaluation workers included) at once. Refused unless the
    job's own process still runs, so a pid the system gave to another process is never signalled."""
    if not is_running(record):
        raise JobError(f"job {record.id} is not running")
    assert record.pid is not None  # is_running checked it
    write_cancel(record.folder, force)
    try:
        if force:
            if os.getpgid(record.pid) != record.pid:  # a job leads its own process group (start_new_session)
                raise JobError(f"job {record.id} (pid {record.pid}) does not lead a process group of its own; "
                               "not signalling that group")
            os.killpg(record.pid, signal.SIGTERM)
        else:
            os.kill(record.pid, signal.SIGINT)
    except ProcessLookupError:
        return  # it ended meanwhile
    except PermissionError as exc:
        raise JobError(f"cannot signal job {record.id} (pid {record.pid}): {exc}") from None


def wait_gone(record: JobRecord, timeout_s: float) -> bool:
    """Wait until the job's process has ended; True if it did within ``timeout_s``."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if not is_running(record):
            return True
        time.sleep(0.05)
    return not is_running(record)


def quiet_background_worker() -> None:
    """Initializer of a worker process the app starts for a moment (a replay): low priority, and its
    stdout and stderr on /dev/null, so nothing it prints lands on the operator's screen."""
    from vrimit_tui.engine.realtime import lower_priority

    lower_priority()
    devnull = os.open(os.devnull, os.O_WRONLY)
    os.dup2(devnull, 1)
    os.dup2(devnull, 2)
    os.close(devnull)
