"""Record the telemetry fixtures of the UI snapshot tests from a live engine (see fixtures/README.md)."""

from __future__ import annotations

import json
import tempfile
import time
from pathlib import Path

import numpy as np

from vrimit_tui.engine.engine import EngineConfig
from vrimit_tui.hand.receiver import ReceiverConfig
from vrimit_tui.session import SessionConfig, SyntheticConfig, TeleopSession

FIXTURES = Path(__file__).resolve().parent / "fixtures"
KEEP = 600


def trimmed(data: dict) -> dict:
    """The snapshot with every per-tick ring cut to its newest ``KEEP`` entries."""
    for key in ("total_us", "period_us", "late_us", "latency_us"):
        data[key] = data[key][-KEEP:]
    data["stage_us"] = {k: v[-KEEP:] for k, v in data["stage_us"].items()}
    return data


def record(task: str, path: str, recording: bool, out: str) -> None:
    with tempfile.TemporaryDirectory() as tmp:
        config = SessionConfig(engine=EngineConfig(receiver=ReceiverConfig(port=0)), task=task,
                               store=Path(tmp) / "s.zarr", synthetic=SyntheticConfig(path=path), first_seed=3)
        session = TeleopSession(config)
        session.start()
        try:
            while not session.snapshot().engaged:
                time.sleep(0.05)
            time.sleep(2.0)
            if recording:
                session.toggle_recording()
                time.sleep(4.2)
            snapshot = trimmed(session.snapshot().to_json())
            if recording:
                session.discard()
        finally:
            session.stop()
    snapshot["sender"] = "127.0.0.1:50123"  # the sender's port is random; keep the picture stable
    (FIXTURES / out).write_text(json.dumps(snapshot, default=lambda o: np.asarray(o).tolist()))


if __name__ == "__main__":
    record("reach", "circle", True, "telemetry-reach-recording.json")
    record("pick_place", "pick", False, "telemetry-pick-idle.json")
