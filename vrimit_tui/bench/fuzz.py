"""``vrimit bench fuzz``: bad datagrams of every kind at a live engine, between the samples of a valid stream.

A sender process streams the right hand at 90 Hz along a known motion (held still, then a 5 cm
circle) and, between those samples, ``--datagrams`` bad ones at ``--rate`` per second: mutations of
valid packets of all three wire formats (``bench/_mutations.py``) and random bytes, half from the valid
stream's own socket, half from a second one. A real ``Engine`` (PyBullet, placo) ticks at 1 kHz in
this process. The bench checks that the loop runs to the end, that every datagram the engine received
is accepted or counted under a reason (and under the reason the decoder gives it alone), and that the
TCP follows the valid stream: it is compared, at the same phase of the motion, with the TCP of a
fuzz-free reference run of the same engine and stream just before (clean run: same code, same
machine, no fuzz), after ``SETTLE_S`` of circling.

A mutation that still decodes as a valid right-hand sample is a valid sample, not a bad one: the
engine rightly follows it, so it is not sent (``withheld_valid_right``), else the TCP check would
measure the fuzzer's poses. Valid left-hand mutants are sent and accepted (the engine follows the
right hand).

``--transport tcp`` attacks a TCP listener instead: blank-line and slow-sender clients beside a headset's
stream (``bench/_fuzz_tcp.py``).
"""

from __future__ import annotations

import argparse
import math
import socket
import time
from collections import Counter
from multiprocessing.connection import Connection

import numpy as np

from vrimit_tui.bench import _fuzz_tcp as fuzz_tcp
from vrimit_tui.bench import _reliability as rel
from vrimit_tui.cli.args import float_in, int_in
from vrimit_tui.hand.protocol import DECODE_REASONS

NAME = "fuzz"
HELP = "random and mutated datagrams of every format at a live engine beside a valid 90 Hz stream (JSON)"

FUZZ_START_S = 0.5
"""Bad datagrams start this long after the valid stream (the engine engages under fuzz)."""
TAIL_S = 1.0
"""The valid stream goes on this long after the last bad datagram (its datagrams carry the kernel's
overflow count of the last burst)."""
SETTLE_S = 1.0
"""TCP errors are measured from this long after the circle starts (the arm has caught up)."""
DRAIN_QUIET = 5
"""Drains in a row that take nothing before the end-of-run counts are read (datagrams queue whole)."""
REFERENCE_PERIODS = 1
"""Periods of the motion the clean reference run records (the TCP is compared at the same phase)."""
TCP_EVERY_TICKS = 5
TCP_BOUND_M = 0.01
_STATE_DEPENDENT = ("no_wrist_pose",)
"""A decode reason that depends on the receiver's state (the wrist pose it remembers), not on the datagram."""


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--datagrams", type=int_in(10, 1_000_000, "datagrams"), default=100_000,
                        help="bad datagrams sent to the engine (100000)")
    parser.add_argument("--rate", type=float_in(10, 20_000, "rate"), default=2000.0,
                        help="bad datagrams per second (2000)")
    parser.add_argument("--engine-rate", type=float_in(100, 2000, "engine rate"), default=1000.0,
                        help="engine loop rate [Hz] (1000)")
    parser.add_argument("--stream-format", choices=rel.STREAM_FORMATS, default="binary",
                        help="wire format of the valid stream (binary)")
    parser.add_argument("--seed", type=int, default=12, help="seed of the fuzzer (12)")
    parser.add_argument("--transport", choices=("udp", "tcp"), default="udp",
                        help="udp: bad datagrams beside a valid stream; tcp: blank-line and slow-sender clients "
                             "beside a headset's HTS stream (bench/_fuzz_tcp.py)")
    fuzz_tcp.add_arguments(parser)


def _sender(conn: Connection, target: tuple[str, int], n_bad: int, rate: float, fmt: str, seed: int,
            duration_s: float) -> None:
    """The child: the valid stream and the bad datagrams on one schedule; reports what it sent."""
    from vrimit_tui.bench._mutations import Fuzzer, Predictor

    fuzzer, predict = Fuzzer(seed), Predictor()
    # Drawn before the clock starts (drawing and predicting cost ~0.1 ms of CPU each, which the engine
    # would lose on two cores): (format/kind, payload, what the decoder alone makes of it).
    bad: list[tuple[str, bytes, str]] = []
    withheld = 0
    while len(bad) < n_bad:
        d = fuzzer.draw(time.time())
        outcome, what = predict(d.payload)
        if (outcome, what) == ("accepted", "right"):
            withheld += 1
        else:
            bad.append((f"{d.fmt}/{d.kind}", d.payload, what if outcome == "dropped" else "accepted_left"))
    own, other = socket.socket(socket.AF_INET, socket.SOCK_DGRAM), socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    t0_wall, t0 = time.time(), time.perf_counter()
    stream = rel.ValidStream(fmt, t0_wall)
    conn.send(("start", t0_wall))
    end_s = max(duration_s, FUZZ_START_S + n_bad / rate + TAIL_S if n_bad else 0.0)
    tried: Counter[str] = Counter()
    predicted: Counter[str] = Counter()
    valid_sent = bad_sent = send_errors = k = j = 0
    while True:
        t_valid = k / rel.STREAM_RATE_HZ
        t_bad = FUZZ_START_S + j / rate if j < n_bad else math.inf
        t = min(t_valid, t_bad)
        if t > end_s:
            break
        rel.sleep_until(t0 + t)
        is_valid = t_valid <= t_bad
        if is_valid:
            payload, sock = stream.packet(k), own
            k += 1
        else:
            what, payload, outcome = bad[j]
            tried[what] += 1
            predicted[outcome] += 1
            sock = own if j % 2 == 0 else other
            j += 1
        try:
            sock.sendto(payload, target)
        except OSError:
            send_errors += 1
            continue
        valid_sent += is_valid
        bad_sent += not is_valid
    own.close()
    other.close()
    conn.send(("done", {"valid_sent": valid_sent, "bad_sent": bad_sent, "send_errors": send_errors,
                        "withheld_valid_right": withheld, "tried": dict(tried), "predicted": dict(predicted),
                        "stream_s": round(end_s, 3)}))


def _run(args: argparse.Namespace, n_bad: int, duration_s: float) -> dict:
    """One engine run with the sender; returns the run's figures and its TCP samples."""
    from vrimit_tui.engine.engine import Engine
    from vrimit_tui.engine.runlog import RunLog

    with Engine(rel.engine_config(args.engine_rate)) as engine:
        proc, conn = rel.start_child(_sender, engine.receiver.address, n_bad, args.rate, args.stream_format,
                                     args.seed, duration_s, timeout_s=60.0 + n_bad * 2e-4)
        try:
            _, t0_wall = conn.recv()
            engine.log = RunLog()
            samples: list[tuple[float, float, float, float]] = []
            state = {"k": 0, "done": None, "last_ns": time.perf_counter_ns(), "max_gap_ns": 0}

            def between_ticks() -> bool:
                state["k"] += 1
                now = time.perf_counter_ns()
                state["max_gap_ns"] = max(state["max_gap_ns"], now - state["last_ns"])
                state["last_ns"] = now
                if state["k"] % TCP_EVERY_TICKS == 0:
                    samples.append((time.time(), *engine.sim.tcp_pose()[0]))
                if state["k"] % 100 == 0 and conn.poll():
                    state["done"] = conn.recv()[1]
                    return True
                return False

            error = None
            limit_s = duration_s + n_bad / args.rate + 60.0
            try:
                engine.run(duration_s=limit_s, between_ticks=between_ticks)
            except Exception as exc:  # the figure this bench exists for: report it, never hide it
                error = f"{type(exc).__name__}: {exc}"
            ticks_at_end = engine.tick_count
            try:
                engine.run(duration_s=0.2)  # still ticking after everything was thrown at it
            except Exception as exc:
                error = error or f"{type(exc).__name__}: {exc}"
            rel.drain_until_quiet(engine, DRAIN_QUIET)
            stats = engine.receiver.stats
        finally:
            rel.stop_child(proc, conn)
        return {
            "t0_wall": t0_wall, "samples": np.asarray(samples, dtype=np.float64), "sent": state["done"],
            "error": error, "ticks": ticks_at_end, "ticked_after": engine.tick_count > ticks_at_end,
            "max_tick_gap_ms": round(state["max_gap_ns"] / 1e6, 2), "stats": stats,
            "loop": engine.log.summary(round(1e9 / args.engine_rate)), "engage_count": len(engine.engage_events),
        }


def run(args: argparse.Namespace) -> dict:
    if args.transport == "tcp":
        return fuzz_tcp.run(args)
    ref_s = rel.HOLD_S + SETTLE_S + REFERENCE_PERIODS * rel.CIRCLE_PERIOD_S
    load_before = rel.loadavg()
    reference = _run(args, 0, ref_s)
    fuzzed = _run(args, args.datagrams, 0.0)
    t_ref, tcp_ref = rel.path_time(reference, SETTLE_S)
    t_fuz, tcp_fuz = rel.path_time(fuzzed, SETTLE_S)
    if t_ref.size < 10 or t_fuz.size < 10 or reference["sent"] is None or fuzzed["sent"] is None:
        raise RuntimeError("the bench collected too few TCP samples: did the sender run?")
    expected = rel.periodic_reference(t_ref, tcp_ref, rel.CIRCLE_PERIOD_S)
    err_m = np.linalg.norm(tcp_fuz - expected(t_fuz), axis=1)
    fuzz_end_s = FUZZ_START_S + args.datagrams / args.rate - rel.HOLD_S
    during = int(np.count_nonzero(t_fuz <= fuzz_end_s))
    span_m = float(np.max(np.ptp(tcp_ref, axis=0)))

    stats, sent = fuzzed["stats"], fuzzed["sent"]
    drops = {r: n for r, n in stats.dropped.items() if n}
    predicted = sent["predicted"]
    decoder_gap = {r: predicted.get(r, 0) - drops.get(r, 0) for r in DECODE_REASONS if r not in _STATE_DEPENDENT}
    delivered = sent["valid_sent"] + sent["bad_sent"]
    balance = stats.received == stats.accepted + stats.dropped_total
    by_format: Counter[str] = Counter()
    by_kind: Counter[str] = Counter()
    for key, n in sent["tried"].items():
        fmt, kind = key.split("/")
        by_format[fmt] += n
        by_kind[kind] += n
    on_time = fuzzed["loop"].get("on_time_fraction")
    ref_on_time = reference["loop"].get("on_time_fraction")
    return {
        "datagrams": {
            "bad_sent": sent["bad_sent"], "valid_sent": sent["valid_sent"], "send_errors": sent["send_errors"],
            "withheld_valid_right": sent["withheld_valid_right"], "by_format": dict(by_format),
            "by_kind": dict(sorted(by_kind.items())), "by_format_and_kind": dict(sorted(sent["tried"].items())),
            "bad_per_s": args.rate, "stream_format": args.stream_format, "stream_hz": rel.STREAM_RATE_HZ,
        },
        "receiver": {
            "received": stats.received, "accepted": stats.accepted, "dropped_total": stats.dropped_total,
            "dropped": dict(sorted(drops.items())), "predicted_by_decoder": dict(sorted(predicted.items())),
            "decoder_minus_counted": dict(sorted((r, n) for r, n in decoder_gap.items() if n)),
        },
        "engine": {
            "error": fuzzed["error"], "ticks": fuzzed["ticks"], "ticked_after_the_fuzz": fuzzed["ticked_after"],
            "max_tick_gap_ms": fuzzed["max_tick_gap_ms"], "engage_count": fuzzed["engage_count"],
            "on_time_fraction": on_time,
            "reference_on_time_fraction": ref_on_time, "loop": fuzzed["loop"],
        },
        "tcp": {
            "method": ("TCP of the fuzzed run against the TCP of a fuzz-free reference run (same engine, stream "
                       "and machine, just before) at the same phase of the motion, from "
                       f"{SETTLE_S:g} s after the circle starts; TCP sampled every {TCP_EVERY_TICKS} ticks"),
            "samples": int(err_m.size), "samples_during_fuzz": during, "reference_samples": int(t_ref.size),
            "reference_span_m": round(span_m, 4),
            "error_mm": {"p50": round(float(np.percentile(err_m, 50)) * 1e3, 3),
                         "p99": round(float(np.percentile(err_m, 99)) * 1e3, 3),
                         "max": round(float(err_m.max()) * 1e3, 3)},
        },
        "loadavg_before": load_before, "loadavg_after": rel.loadavg(),
        "targets": {
            "engine_never_stopped": fuzzed["error"] is None and fuzzed["ticked_after"],
            "received_equals_accepted_plus_drops": balance,
            "every_datagram_sent_was_received_or_counted": stats.received == delivered,
            "drops_match_the_decoder": all(n >= 0 for n in decoder_gap.values())
                                       and sum(decoder_gap.values()) <= stats.dropped.get("overflow", 0),
            "tcp_within_1_cm": float(err_m.max()) <= TCP_BOUND_M,
            "arm_moved_in_reference": span_m >= 2 * rel.CIRCLE_RADIUS_M * 0.5,
        },
    }
