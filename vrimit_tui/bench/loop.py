"""``vrimit bench loop``: the engine's fixed-rate loop against a bare reference loop, side by side.

The machine loses the CPU for tens of ms at a time, so an absolute on-time figure says little.
The engine (with a synthetic hand streaming over loopback) and a bare loop at the same rate
alternate in windows, so both see the same machine, and the bench reports both on-time fractions.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from vrimit_tui.cli.args import float_in

NAME = "loop"
HELP = "engine loop rate, jitter, per-stage compute and receive→command latency vs a bare reference loop"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--rate", type=float_in(10, 2000, "rate"), default=1000.0, help="loop rate [Hz] (1000)")
    parser.add_argument("--seconds", type=float_in(2, 3600, "seconds"), default=10.0,
                        help="engine time, the same again for the reference (10)")
    parser.add_argument("--window", type=float_in(0.2, 60, "window"), default=1.0, help="window length [s] (1)")
    parser.add_argument("--sender-rate", type=float_in(30, 120, "sender rate"), default=90.0)
    parser.add_argument("--format", choices=("json", "binary", "hts"), default="binary")


def _reference_window(rate_hz: float, seconds: float) -> tuple[np.ndarray, np.ndarray, int]:
    """A bare loop on the same schedule: each tick's lateness and start [ns], and the slots it skipped."""
    from vrimit_tui.engine.rate import RateSchedule

    schedule = RateSchedule(rate_hz)
    end = time.perf_counter_ns() + int(seconds * 1e9)
    late, start = [], []
    while True:
        tick = schedule.wait()
        if tick.start_ns >= end:
            break
        late.append(tick.late_ns)
        start.append(tick.start_ns)
    return np.asarray(late, dtype=np.int64), np.asarray(start, dtype=np.int64), schedule.slots_skipped


def _on_time(late_ns: np.ndarray, skipped: int) -> float:
    return float(np.sum(late_ns < 500_000)) / max(1, late_ns.size + skipped)


def run(args: argparse.Namespace) -> dict:
    from dataclasses import replace

    from vrimit_tui.engine.engine import Engine, EngineConfig
    from vrimit_tui.engine.runlog import RunLog, percentiles
    from vrimit_tui.engine.source import SyntheticSource
    from vrimit_tui.engine.telemetry import STAGES
    from vrimit_tui.hand.receiver import ReceiverConfig

    base = EngineConfig()
    config = replace(base, rate_hz=args.rate, receiver=ReceiverConfig(port=0))
    n_windows = max(2, round(args.seconds / args.window))
    period_ns = round(1e9 / args.rate)
    eng_logs: list[RunLog] = []
    ref: list[tuple[np.ndarray, np.ndarray, int]] = []
    with Engine(config) as engine:
        sender = SyntheticSource(
            engine.receiver.address,
            ["--path", "circle", "--rate", str(args.sender_rate), "--format", args.format, "--noise-mm", "2"],
        )
        with sender:
            engine.run(duration_s=1.5)  # sender start-up, first engagement, warm caches
            for _ in range(n_windows):
                engine.receiver.flush()  # the backlog of the reference window is not the engine's latency
                engine.log = RunLog(capacity=int(args.window * args.rate * 1.2) + 16)
                engine.run(duration_s=args.window)
                eng_logs.append(engine.log)
                ref.append(_reference_window(args.rate, args.window))
            sender_error = sender.check()
        summary = engine.summary()

    late = np.concatenate([lg.late_ns[: lg.n] for lg in eng_logs])
    skipped = int(sum(int(lg.skipped[1 : lg.n].sum()) for lg in eng_logs))
    total = np.concatenate([lg.total_ns[: lg.n] for lg in eng_logs])
    stages = np.concatenate([lg.stage_ns[: lg.n] for lg in eng_logs])
    latency = np.concatenate([lg.latency_ns[: lg.n_latency] for lg in eng_logs])
    periods = np.concatenate([np.diff(lg.due_ns[: lg.n] + lg.late_ns[: lg.n]) for lg in eng_logs])
    ref_late = np.concatenate([r[0] for r in ref])
    ref_skipped = sum(r[2] for r in ref)
    ref_periods = np.concatenate([np.diff(r[1]) for r in ref])

    eng_on = _on_time(late, skipped)
    ref_on = _on_time(ref_late, ref_skipped)
    compute = {"total": percentiles(total, (50, 99), 1e3)} | {
        name: percentiles(stages[:, k], (50, 99), 1e3) for k, name in enumerate(STAGES)
    }
    overrun = float(np.mean(total > period_ns))
    lat_ms = percentiles(latency, (50, 90, 99), 1e6, with_max=True)
    result = {
        "rate_hz": args.rate,
        "windows": n_windows,
        "window_s": args.window,
        "engine": {
            "ticks": int(late.size),
            "skipped_slots": skipped,
            "on_time_fraction": round(eng_on, 4),
            "on_time_per_window": [round(_on_time(lg.late_ns[: lg.n], int(lg.skipped[1 : lg.n].sum())), 4)
                                   for lg in eng_logs],
            "overrun_fraction": round(overrun, 6),
            "period_ms": percentiles(periods, (50, 99), 1e6, with_max=True),
            "compute_us": compute,
            "latency_ms": lat_ms,
            "latency_samples": int(latency.size),
        },
        "reference": {
            "ticks": int(ref_late.size),
            "skipped_slots": int(ref_skipped),
            "on_time_fraction": round(ref_on, 4),
            "on_time_per_window": [round(_on_time(r[0], r[2]), 4) for r in ref],
            "period_ms": percentiles(ref_periods, (50, 99), 1e6, with_max=True),
        },
        "packets": summary["packets"],
        "sender_error": sender_error,
    }
    result["targets"] = {
        "on_time_within_2_points_of_reference": eng_on >= ref_on - 0.02,
        "overrun_below_0.1_percent": overrun < 0.001,
        "compute_p50_below_0.4_ms": compute["total"].get("p50", 1e9) < 400,
        "compute_p99_below_1_ms": compute["total"].get("p99", 1e9) < 1000,
        "latency_p50_below_1.2_ms": lat_ms.get("p50", 1e9) < 1.2,
    }
    return result
