"""Telemetry segments are named as vrimit's with their owner; a start removes those of owners gone."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
from pathlib import Path

import pytest

from vrimit_tui.engine import segments
from vrimit_tui.engine.engine import EngineConfig
from vrimit_tui.engine.process import EngineProcess
from vrimit_tui.hand.receiver import ReceiverConfig

_OWNER = """
import sys, time
from vrimit_tui.engine.segments import create_segment
shm = create_segment(4096)
print(shm.name, flush=True)
time.sleep(60)
"""


@pytest.mark.skipif(not segments.SHM_DIR.is_dir() or not Path("/proc").is_dir(), reason="needs /dev/shm and /proc")
def test_a_segment_whose_owner_was_killed_is_removed_by_the_next_engine_start() -> None:
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(sys.path))
    owner = subprocess.Popen([sys.executable, "-c", _OWNER], stdout=subprocess.PIPE, text=True, env=env,
                             start_new_session=True)
    assert owner.stdout is not None
    orphan = owner.stdout.readline().strip()
    assert orphan.startswith(f"vrimit-tel-{owner.pid}-")
    os.killpg(owner.pid, signal.SIGKILL)  # as SIGHUP or SIGKILL leaves it: nobody unlinks it
    owner.wait()
    assert (segments.SHM_DIR / orphan).exists()
    live = segments.create_segment(4096)  # a live owner's (ours) is never removed
    try:
        with EngineProcess(EngineConfig(receiver=ReceiverConfig(port=0))) as engine:
            assert not (segments.SHM_DIR / orphan).exists()
            assert (segments.SHM_DIR / live.name).exists()
            mine = engine._shm
            assert mine is not None and mine.name.startswith(f"vrimit-tel-{os.getpid()}-")
            assert engine.snapshot() is not None
        assert not (segments.SHM_DIR / mine.name).exists()  # a clean stop unlinks its own
    finally:
        live.close()
        live.unlink()
