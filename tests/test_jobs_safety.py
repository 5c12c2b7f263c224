"""A job record that cannot prove the process is its own is never shown as running, nor signalled."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from vrimit_tui.jobs.process import cancel, is_running, process_start_ticks
from vrimit_tui.jobs.record import JobError, JobRecord, read_record, write_record
from vrimit_tui.jobs.status import JobWatcher


@pytest.mark.parametrize("force", [False, True])
def test_a_record_with_no_start_time_never_signals_the_live_process_its_pid_names(tmp_path: Path,
                                                                                  force: bool) -> None:
    other = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"], start_new_session=True)
    try:
        assert process_start_ticks(other.pid) is not None
        record = JobRecord(id="train-x", kind="train", task="reach", argv=("train",), folder=tmp_path / "j",
                           created_unix_s=time.time() - 60, pid=other.pid, pid_start_ticks=None)
        write_record(record)
        raw = json.loads((record.folder / "job.json").read_text())
        assert raw["pid_start_ticks"] is None  # what an edited or foreign job.json holds
        record = read_record(record.folder)
        assert not is_running(record)
        assert JobWatcher(record).status().state != "running"
        with pytest.raises(JobError, match="not running"):
            cancel(record, force=force)
        time.sleep(0.2)
        assert other.poll() is None  # never signalled
    finally:
        other.send_signal(signal.SIGKILL)
        other.wait()
