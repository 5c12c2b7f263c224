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


def record_grasp(phase: str, out: str, seed: int = 3) -> None:
    """The scripted operator's pick-and-place (``vrimit collect``'s) through a real engine, snapshot at the
    first publish whose guidance reads ``phase``."""
    from vrimit_tui.engine.engine import Engine
    from vrimit_tui.hand.sender import HandSender, SenderConfig
    from vrimit_tui.operators.collect import engine_config_for
    from vrimit_tui.operators.scripted import OperatorConfig, OperatorStream, ScriptedOperator
    from vrimit_tui.tasks import make_task
    from vrimit_tui.tasks.guidance import guidance_from_snapshot

    task = make_task("pick_place")
    op = OperatorConfig()
    scripted, stream = ScriptedOperator(task, op), OperatorStream(op.rest_pos_m, op.hand)
    with Engine(engine_config_for(task), task=task) as engine:
        sender = HandSender(SenderConfig(target=engine.receiver.address, fmt=op.fmt, rate_hz=op.rate_hz,
                                         hand=op.hand, noise=op.noise, seed=0), path=stream)
        with sender:
            engine.reset_episode(seed)
            engine.run(duration_s=10, between_ticks=lambda: engine.engaged)
            stream.play(scripted.hand_path(scripted.tcp_plan(seed)))
            found: list = []

            def reached() -> bool:
                if engine.tick_count % 25 == 0:
                    t = engine.telemetry.snapshot()
                    if guidance_from_snapshot(t, "pick_place").phase == phase:
                        found.append(t)
                return bool(found) or stream.finished

            engine.run(duration_s=20, between_ticks=reached)
    if not found:
        raise SystemExit(f"the pick-and-place never reached {phase!r}")
    snapshot = trimmed(found[0].to_json())
    snapshot["sender"] = "127.0.0.1:50123"
    (FIXTURES / out).write_text(json.dumps(snapshot, default=lambda o: np.asarray(o).tolist()))


if __name__ == "__main__":
    record("reach", "circle", True, "telemetry-reach-recording.json")
    record("pick_place", "pick", False, "telemetry-pick-idle.json")
    record_grasp("between the fingers", "telemetry-pick-between.json")
    record_grasp("lifted", "telemetry-pick-lifted.json")
