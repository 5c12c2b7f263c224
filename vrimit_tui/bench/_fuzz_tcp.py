"""``vrimit bench fuzz --transport tcp``: clients that attack a TCP listener beside a real headset stream.

A real ``Engine`` (PyBullet, placo) listens on TCP and ticks at ``--engine-rate`` in this process. A sender
process opens the attackers first: ``--blank-attackers`` connections writing nothing but blank lines (64 KiB
of ``\\n`` every 10 ms each) and ``--slow-attackers`` connections writing one byte every 0.5 s (they never
send a valid sample, so they must not hold a slot), together more than ``max_connections``; an attacker the
engine closes reconnects at once. Then the headset connects and streams Hand Tracking Streamer's two-line
samples at 90 Hz along the known motion, reconnecting if it is refused. The same engine and headset
stream without attackers, just before, is the clean reference: the bench reports both runs' on-time
fraction, the headset's samples accepted, the drop counts, and the TCP against the reference at the same
phase of the motion. Each run reports the CPU seconds of the engine's process and of the sender's (the
attackers and the headset).

``--control`` adds a third run that separates the receiver's cost from the attackers' own: the same
attackers send to a listener of the sender's that never reads (the kernel takes their bytes until its
buffers fill, as flow control does to a throttled attacker), while the headset streams to the engine.
"""

from __future__ import annotations

import argparse
import contextlib
import resource
import socket
import time
from dataclasses import replace
from multiprocessing.connection import Connection
from typing import Final

import numpy as np

from vrimit_tui.bench import _reliability as rel
from vrimit_tui.hand.tcp import READ_CAP_BYTES, UNEARNED_READ_BYTES

BLANK_BURST: Final = b"\n" * 65536
BLANK_EVERY_S: Final = 0.01
SLOW_EVERY_S: Final = 0.5
HEADSET_DELAY_S: Final = 0.3
"""The headset connects this long after the attackers (all slots are taken by then)."""
SETTLE_S: Final = 1.0
DRAIN_QUIET: Final = 20
"""Drains in a row that take nothing before the end-of-run counts are read: more than UDP's, as a throttled
connection is read only once per ``UNEARNED_READ_EVERY_S``."""
TCP_EVERY_TICKS: Final = 5


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from vrimit_tui.cli.args import float_in, int_in

    parser.add_argument("--seconds", type=float_in(3, 600, "seconds"), default=8.0,
                        help="with --transport tcp: how long the headset streams [s] (8)")
    parser.add_argument("--blank-attackers", type=int_in(0, 64, "blank attackers"), default=2,
                        help="with --transport tcp: connections sending only blank lines (2)")
    parser.add_argument("--slow-attackers", type=int_in(0, 64, "slow attackers"), default=8,
                        help="with --transport tcp: connections sending one byte every 0.5 s (8)")
    parser.add_argument("--control", action="store_true",
                        help="with --transport tcp: a third run, the attackers sending to a listener that never "
                             "reads, beside the headset's stream to the engine (the attackers' own CPU)")


class _Attacker:
    """One attacking connection that reconnects whenever the engine closes it."""

    def __init__(self, target: tuple[str, int], payload: bytes, every_s: float) -> None:
        self.target, self.payload, self.every_s = target, payload, every_s
        self.sock: socket.socket | None = None
        self.next_s = 0.0
        self.bytes_sent = self.reconnects = 0

    def step(self, now_s: float) -> None:
        if now_s < self.next_s:
            return
        self.next_s = now_s + self.every_s
        if self.sock is None:
            self.sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
            self.sock.setblocking(False)
            with contextlib.suppress(BlockingIOError, OSError):
                self.sock.connect(self.target)
            self.reconnects += 1
            return
        try:
            self.bytes_sent += self.sock.send(self.payload)
        except BlockingIOError:
            pass
        except OSError:  # closed by the engine (evicted, refused): connect again next time
            self.sock.close()
            self.sock = None

    def close(self) -> None:
        if self.sock is not None:
            self.sock.close()


def _sender(conn: Connection, target: tuple[str, int], blank: int, slow: int, duration_s: float,
            elsewhere: bool = False) -> None:
    """The child: the attackers, then the headset's HTS stream; reports what it sent and its CPU time.
    ``elsewhere``: the attackers send to a listener of the child's own that never accepts nor reads."""
    sink = socket.create_server(("127.0.0.1", 0), backlog=64) if elsewhere else None
    aim = sink.getsockname()[:2] if sink is not None else target
    attackers = [_Attacker(aim, BLANK_BURST, BLANK_EVERY_S) for _ in range(blank)]
    attackers += [_Attacker(aim, b"x", SLOW_EVERY_S) for _ in range(slow)]
    t_start = time.perf_counter()
    for a in attackers:
        a.step(0.0)  # connect
    t0_wall = time.time() + HEADSET_DELAY_S
    conn.send(("start", t0_wall))
    t0 = t_start + HEADSET_DELAY_S
    stream = rel.ValidStream("hts", t0_wall)
    headset: socket.socket | None = None
    sent = reconnects = send_errors = k = 0
    while True:
        now = time.perf_counter()
        for a in attackers:
            a.step(now - t_start)
        t_valid = t0 + k / rel.STREAM_RATE_HZ
        if t_valid - t0 > duration_s:
            break
        if now >= t_valid:
            if headset is None:
                headset = socket.create_connection(target, timeout=1.0)
                reconnects += 1
            try:
                headset.sendall(stream.packet(k) + b"\n")
                sent += 1
            except OSError:
                send_errors += 1
                headset.close()
                headset = None
            k += 1
        # Sleep to the next thing due, so the sender costs the engine (on the same cores) little CPU.
        due = min([t0 + k / rel.STREAM_RATE_HZ, *(t_start + a.next_s for a in attackers)])
        rel.sleep_until(due)
    if headset is not None:
        headset.close()
    for a in attackers:
        a.close()
    if sink is not None:
        sink.close()
    usage = resource.getrusage(resource.RUSAGE_SELF)
    conn.send(("done", {"valid_sent": sent, "headset_connects": reconnects, "send_errors": send_errors,
                        "attacker_bytes": sum(a.bytes_sent for a in attackers),
                        "attacker_connects": sum(a.reconnects for a in attackers),
                        "stream_s": round(duration_s, 3),
                        "cpu_s": round(usage.ru_utime + usage.ru_stime, 3)}))


def _run(args: argparse.Namespace, blank: int, slow: int, elsewhere: bool = False) -> dict:
    from vrimit_tui.engine.engine import Engine
    from vrimit_tui.engine.runlog import RunLog
    from vrimit_tui.hand.receiver import ReceiverConfig

    config = replace(rel.engine_config(args.engine_rate), receiver=ReceiverConfig(port=0, transport="tcp"))
    with Engine(config) as engine:
        proc, conn = rel.start_child(_sender, engine.receiver.address, blank, slow, args.seconds, elsewhere)
        try:
            _, t0_wall = conn.recv()
            cpu0_s = time.process_time()
            engine.log = RunLog()
            samples: list[tuple[float, float, float, float]] = []
            state: dict = {"k": 0, "done": None, "work": 0, "bytes": 0}

            def between_ticks() -> bool:
                state["k"] += 1
                state["work"] = max(state["work"], engine.receiver.last_drain_work)
                state["bytes"] = max(state["bytes"], engine.receiver.last_drain_bytes)
                if state["k"] % TCP_EVERY_TICKS == 0:
                    samples.append((time.time(), *engine.sim.tcp_pose()[0]))
                if state["k"] % 100 == 0 and conn.poll():
                    state["done"] = conn.recv()[1]
                    return True
                return False

            error = None
            try:
                engine.run(duration_s=args.seconds + 60.0, between_ticks=between_ticks)
            except Exception as exc:  # the figure this bench exists for: report it, never hide it
                error = f"{type(exc).__name__}: {exc}"
            cpu_s = time.process_time() - cpu0_s
            rel.drain_until_quiet(engine, DRAIN_QUIET)
            stats = engine.receiver.stats
        finally:
            rel.stop_child(proc, conn)
        return {"t0_wall": t0_wall, "samples": np.asarray(samples, dtype=np.float64), "sent": state["done"],
                "error": error, "stats": stats, "max_drain_work": state["work"], "cpu_s": cpu_s,
                "max_drain_bytes": state["bytes"],
                "loop": engine.log.summary(round(1e9 / args.engine_rate))}


def run(args: argparse.Namespace) -> dict:
    load_before = rel.loadavg()
    reference = _run(args, 0, 0)
    attacked = _run(args, args.blank_attackers, args.slow_attackers)
    control = _run(args, args.blank_attackers, args.slow_attackers, elsewhere=True) if args.control else None
    if any(r is not None and r["sent"] is None for r in (reference, attacked, control)):
        raise RuntimeError("the bench's sender did not report: did it run?")
    t_ref, tcp_ref = rel.path_time(reference, SETTLE_S)
    t_att, tcp_att = rel.path_time(attacked, SETTLE_S)
    if t_ref.size < 10 or t_att.size < 10:
        raise RuntimeError("the bench collected too few TCP samples")
    expected = rel.periodic_reference(t_ref, tcp_ref, rel.CIRCLE_PERIOD_S)
    err_m = np.linalg.norm(tcp_att - expected(t_att), axis=1)

    def figures(r: dict) -> dict:
        st = r["stats"]
        whole = st.accepted - st.partial["landmarks_only"]  # a sample handed over as two halves counts once
        return {"error": r["error"], "on_time_fraction": r["loop"].get("on_time_fraction"), "loop": r["loop"],
                "headset_sent": r["sent"]["valid_sent"], "headset_accepted": whole,
                "headset_connects": r["sent"]["headset_connects"], "headset_send_errors": r["sent"]["send_errors"],
                "received": st.received, "accepted": st.accepted,
                "dropped": {k: v for k, v in sorted(st.dropped.items()) if v},
                "max_lines_per_drain": r["max_drain_work"], "max_bytes_per_drain": r["max_drain_bytes"],
                "engine_cpu_s": round(r["cpu_s"], 3), "sender_cpu_s": r["sent"]["cpu_s"],
                "attacker_bytes_sent": r["sent"]["attacker_bytes"]}

    att, ref = figures(attacked), figures(reference)
    receiver = rel.engine_config(args.engine_rate).receiver
    limit = receiver.max_datagrams_per_drain
    # Only the headset earns its slot: every other connection is read a sample's worth per drain.
    byte_bound = READ_CAP_BYTES + (receiver.max_connections - 1) * UNEARNED_READ_BYTES
    per_connection = ("connection_limit", "evicted", "source_not_allowed")  # counted per connection, not line
    stats = attacked["stats"]
    return {
        "transport": "tcp",
        "attackers": {"blank_lines": args.blank_attackers, "slow_senders": args.slow_attackers,
                      "bytes_sent": attacked["sent"]["attacker_bytes"],
                      "connects": attacked["sent"]["attacker_connects"]},
        "attacked": att, "reference": ref,
        **({"control": figures(control) | {"method": "the same attackers sending to a listener that never reads, "
                                                     "beside the headset's stream to the engine"}}
           if control is not None else {}),
        "tcp": {"method": ("TCP of the attacked run against the TCP of an attacker-free reference run (same engine, "
                           "headset stream and machine, just before) at the same phase of the motion, from "
                           f"{SETTLE_S:g} s after the circle starts"),
                "samples": int(err_m.size),
                "error_mm": {"p50": round(float(np.percentile(err_m, 50)) * 1e3, 3),
                             "p99": round(float(np.percentile(err_m, 99)) * 1e3, 3),
                             "max": round(float(err_m.max()) * 1e3, 3)}},
        "loadavg_before": load_before, "loadavg_after": rel.loadavg(),
        "targets": {
            "engine_never_stopped": att["error"] is None,
            "headset_served": att["headset_accepted"] >= 0.9 * att["headset_sent"],
            "blank_lines_counted": args.blank_attackers == 0 or att["dropped"].get("blank_line", 0) > 0,
            "drain_work_within_limit": att["max_lines_per_drain"] <= limit,
            "drain_bytes_within_bound": att["max_bytes_per_drain"] <= byte_bound,
            "received_equals_accepted_plus_line_drops": stats.received == stats.accepted
            + sum(v for k, v in stats.dropped.items() if k not in per_connection),
        },
    }
