"""The arm's limits hold whatever the hand does: teleports of metres, absurd (NaN-free) poses and a 1 kHz
jitter, through the real engine on a real UDP socket, checked every tick.

Per tick: every joint command inside its joint range; each joint's command moving at most its speed
limit × the period, times the start-up ramp's fraction after an engage; the engaged TCP target inside
the workspace box; the simulated joints inside their range.
"""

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
TELEPORT_S, ABSURD_S, JITTER_S = 1.2, 1.0, 1.0


def extreme_hand(address, stop: threading.Event, sent: dict[str, int]) -> None:
    """Teleports of up to 2.5 m every 0.15 s (90 Hz), then absurd poses (every joint anywhere within the
    ±3 m the decoder accepts, fingers included), then a 1 kHz stream jittering ±5 cm (σ) around the centre."""
    rng = np.random.default_rng(12)
    hand = SyntheticHand()
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    t0 = time.monotonic()
    seq = 0
    target = CENTER
    next_jump = 0.0
    try:
        while not stop.is_set():
            t = time.monotonic() - t0
            if t < TELEPORT_S:
                if t >= next_jump:
                    target = np.clip(CENTER + rng.uniform(-2.5, 2.5, 3), -2.9, 2.9)
                    next_jump += 0.15
                frame, period = hand.frame(target, QUAT, 0.0, seq=seq), 1 / 90
                if sent["n"] == 0:
                    frame = hand.frame(CENTER, QUAT, 0.0, seq=seq)  # engage at the centre, then teleport
            elif t < TELEPORT_S + ABSURD_S:
                frame = hand.frame(CENTER, QUAT, float(rng.uniform()), seq=seq)
                frame.joints_m = rng.uniform(-2.9, 2.9, frame.joints_m.shape)
                period = 1 / 90
            elif t < TELEPORT_S + ABSURD_S + JITTER_S:
                # 1 kHz on average: whatever is due since the phase began (the engine shares this GIL).
                due = int((t - TELEPORT_S - ABSURD_S) * 1000) - sent["jitter"]
                for _ in range(max(due, 0)):
                    frame = hand.frame(CENTER + rng.normal(0.0, 0.05, 3), QUAT, 0.0, seq=seq)
                    sock.sendto(encode_binary(frame), address)
                    sent["n"] += 1
                    sent["jitter"] += 1
                    seq += 1
                time.sleep(0.001)
                continue
            else:
                return
            sock.sendto(encode_binary(frame), address)
            sent["n"] += 1
            seq += 1
            time.sleep(period)
    finally:
        sock.close()


def test_joint_limits_speed_clamp_workspace_box_and_ramp_hold_under_extreme_hand_input() -> None:
    config = replace(EngineConfig(), receiver=ReceiverConfig(port=0))
    stop, sent = threading.Event(), {"n": 0, "jitter": 0}
    with Engine(config) as engine:
        lo_box = np.array(config.retarget.workspace_min_m)
        hi_box = np.array(config.retarget.workspace_max_m)
        q_lo, q_hi = engine.ik.limits.lower_rad, engine.ik.limits.upper_rad
        step_max = engine.joint_step_max_rad
        # Row 0: before the first tick; row k + 1: after tick k (so row k → k + 1 is tick k's step).
        rows = [(engine.q_cmd_rad.copy(), engine.q_rad.copy(), np.array(engine._target_pos_m), False,
                 engine.speed_scale)]

        def tick() -> bool:
            rows.append((engine.q_cmd_rad.copy(), engine.q_rad.copy(), np.array(engine._target_pos_m),
                         engine.engaged, engine.speed_scale))
            return False

        sender = threading.Thread(target=extreme_hand, args=(engine.receiver.address, stop, sent))
        sender.start()
        try:
            engine.run(duration_s=TELEPORT_S + ABSURD_S + JITTER_S + 0.3, between_ticks=tick)
        finally:
            stop.set()
            sender.join()
        engages = [k for k, _ in engine.engage_events]
        summary = engine.summary()
    q_cmd = np.array([r[0] for r in rows])
    q = np.array([r[1] for r in rows])
    target = np.array([r[2] for r in rows])
    engaged = np.array([r[3] for r in rows])
    scale = np.array([r[4] for r in rows])
    assert sent["jitter"] > 0.8 * JITTER_S * 1000 and summary["packets"]["accepted"] > 500
    assert engaged.sum() > 0.5 * len(rows), "the extreme hand never drove the arm: the limits were not exercised"
    dq = np.abs(np.diff(q_cmd, axis=0))  # dq[k]: tick k's step

    # Joint range, every tick: the command exactly, the simulated joint within a little physics slack.
    assert (q_cmd >= q_lo - 1e-9).all() and (q_cmd <= q_hi + 1e-9).all()
    assert (q >= q_lo - 0.02).all() and (q <= q_hi + 0.02).all()
    # Speed: each joint's command moves at most its limit × dt a tick, times the ramp after an engage.
    # (The speed scale recorded on a tick is the one the next tick's IK step uses.)
    allowed = step_max * np.maximum(scale[:-1], scale[1:])[:, None] * (1 + 1e-9)
    assert (dq <= allowed + 1e-9).all(), f"joint step {dq.max():.5f} rad over the limit {step_max.max():.5f}"
    # The box: every engaged target lies inside it (the hand went metres outside).
    inside = (target[engaged] >= lo_box - 1e-9).all() and (target[engaged] <= hi_box + 1e-9).all()
    assert inside, f"target left the workspace box: {target[engaged].min(0)} .. {target[engaged].max(0)}"
    assert np.isclose(target[engaged], lo_box).any() or np.isclose(target[engaged], hi_box).any(), \
        "no target reached the box's walls: the teleports did not push against it"

    # The start-up ramp: from the first engage (tick ``first``) the speed limit grows linearly from zero
    # to full over engage_ramp_s: the j-th engaged tick moves each joint at most (j+1)/(N+1) of its limit.
    ramp_ticks = round(config.engage_ramp_s * config.rate_hz)
    first = engages[0]
    ramp_dq = (dq[first:first + ramp_ticks] / step_max).max(axis=1)
    envelope = np.arange(1, ramp_ticks + 1) / (ramp_ticks + 1)
    assert (ramp_dq <= envelope + 1e-9).all(), "the arm moved faster than the ramp allows"
    fifth = ramp_ticks // 5
    assert ramp_dq[:fifth].max() <= 0.2 and ramp_dq[-fifth:].max() > 0.5, ramp_dq[::fifth]
    # and the limit is really what binds: after the ramp the teleports drive some joint at full speed.
    full = (dq[first + ramp_ticks:] / step_max).max()
    assert full > 0.9, f"after the ramp the arm never reached its speed limit ({full:.2f} of it)"
    print(f"\nsafety: {len(rows)} ticks, {sent['n']} datagrams, {len(engages)} engages, "
          f"max joint step {dq.max():.5f} rad (limit {step_max.max():.5f}), first-fifth ramp peak "
          f"{ramp_dq[:fifth].max():.3f}, target box {target[engaged].min(0).round(3)}.."
          f"{target[engaged].max(0).round(3)}, "
          f"ik faults {summary['ik_faults']}, limit clamps {engine.limit_clamps}")
