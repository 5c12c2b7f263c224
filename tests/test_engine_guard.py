"""docs/reliability.md's safety limits name two layers: the IK keeps the joint range and the speed limit, and
the engine's guard (``Engine._limited``) "holds whatever a solver returns". The extreme-hand test never makes
the guard act (the IK already keeps both limits: ``limit_clamps`` stays 0), so here a solver breaks them:
the real IK's answer pushed 3 rad off on every joint, every tick. Only the guard stands between that and the
command, through the real engine fed by a real UDP hand."""

from __future__ import annotations

import socket
import threading
import time
from dataclasses import replace

import numpy as np

from vrimit_tui.engine.engine import Engine, EngineConfig
from vrimit_tui.hand.protocol import encode_binary
from vrimit_tui.hand.receiver import ReceiverConfig
from vrimit_tui.hand.synthetic import DEFAULT_CENTER_M, NATURAL_WRIST_QUAT_XYZW, SyntheticHand

CENTER = np.array(DEFAULT_CENTER_M["right"])
QUAT = np.array(NATURAL_WRIST_QUAT_XYZW["right"])
RUN_S = 3.0
OFF_RAD = np.array([3.0, -3.0, 3.0, -3.0, 3.0, -3.0])


def circling_hand(address, stop: threading.Event) -> None:
    hand, seq, t0 = SyntheticHand(), 0, time.monotonic()
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        while not stop.is_set():
            t = time.monotonic() - t0
            pos = CENTER + 0.05 * np.array([np.cos(2 * t), np.sin(2 * t), 0.0])
            sock.sendto(encode_binary(hand.frame(pos, QUAT, 0.0, seq=seq)), address)
            seq += 1
            time.sleep(1 / 90)


def test_the_engine_guard_holds_the_range_and_the_ramped_speed_against_a_solver_that_breaks_both() -> None:
    config = replace(EngineConfig(), receiver=ReceiverConfig(port=0))
    stop = threading.Event()
    with Engine(config) as engine:
        real_solve = engine.ik.solve
        engine.ik.solve = lambda pos, quat, dt: real_solve(pos, quat, dt) + OFF_RAD
        q_lo, q_hi = engine.ik.limits.lower_rad, engine.ik.limits.upper_rad
        step_max = engine.joint_step_max_rad
        rows = [(engine.q_cmd_rad.copy(), False, engine.speed_scale)]

        def tick() -> bool:
            rows.append((engine.q_cmd_rad.copy(), engine.engaged, engine.speed_scale))
            return False

        sender = threading.Thread(target=circling_hand, args=(engine.receiver.address, stop))
        sender.start()
        try:
            engine.run(duration_s=RUN_S, between_ticks=tick)
        finally:
            stop.set()
            sender.join()
        clamps = engine.limit_clamps
    q_cmd = np.array([r[0] for r in rows])
    engaged = np.array([r[1] for r in rows])
    scale = np.array([r[2] for r in rows])
    assert engaged.sum() >= 20, "the hand hardly engaged: the solver was hardly asked"
    assert clamps >= engaged.sum() - 1, f"the guard acted on {clamps} of {engaged.sum()} engaged ticks"
    assert (q_cmd >= q_lo - 1e-9).all() and (q_cmd <= q_hi + 1e-9).all(), "a command left the joint range"
    dq = np.abs(np.diff(q_cmd, axis=0))
    allowed = step_max * np.maximum(scale[:-1], scale[1:])[:, None] * (1 + 1e-9)
    assert (dq <= allowed + 1e-9).all(), f"joint step {dq.max():.5f} rad over the limit {step_max.max():.5f}"
