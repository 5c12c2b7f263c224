"""``vrimit bench loop``: the engine's fixed-rate loop against a bare reference loop, side by side.

The machine loses the CPU for tens of ms at a time, so an absolute on-time figure says little.
The engine (with a synthetic hand streaming over loopback) and a bare loop at the same rate
alternate in windows, so both see the same machine, and the bench reports both on-time fractions.
Each window is run once per scheduling mode (``--modes default,realtime``: normal scheduling and
what ``RealtimeConfig`` asks for), optionally beside ``--load N`` CPU-bound processes, so the
modes are compared in one run on the same machine.
"""

from __future__ import annotations

import argparse
import gc
import os
import re
import resource
import subprocess
import sys
import time
from dataclasses import dataclass, field, replace

import numpy as np

from vrimit_tui.cli.args import float_in, int_in
from vrimit_tui.engine.realtime import RealtimeConfig, lower_priority, realtime
from vrimit_tui.engine.runlog import RunLog, percentiles
from vrimit_tui.errors import ConfigError
from vrimit_tui.hand.protocol import FORMAT_NAMES

NAME = "loop"
HELP = "engine loop rate, jitter, per-stage compute and receive→command latency vs a bare reference loop"

_MODE = re.compile(r"^(default|nice|realtime)((?:[+-](?:pin|mlock|gc)|\+spin\d+)*)$")
_LOAD = "while True: pass"


def parse_mode(text: str) -> RealtimeConfig:
    """A scheduling mode: ``default`` (none), ``nice`` or ``realtime`` (SCHED_FIFO), then optional
    ``+mlock``/``-pin``/``-gc``/``+spin50`` switches on ``RealtimeConfig``'s defaults; argparse type."""
    m = _MODE.match(text)
    if m is None:
        raise argparse.ArgumentTypeError(
            f"a mode is default, nice or realtime, then +/-pin, +/-mlock, +/-gc, +spinUS; got {text!r}")
    base, switches = m.groups()
    if base == "default":
        if switches:
            raise argparse.ArgumentTypeError(f"default scheduling takes no switches, got {text!r}")
        return RealtimeConfig(enabled=False)
    kw: dict[str, object] = {"policy": "fifo" if base == "realtime" else "nice"}
    for sign, what in re.findall(r"([+-])([a-z]+\d*)", switches):
        if what.startswith("spin"):
            kw["spin_us"] = int(what[4:])
        else:
            kw[{"gc": "gc_freeze"}.get(what, what)] = sign == "+"
    try:
        return RealtimeConfig(**kw)
    except ConfigError as exc:  # a spin out of range
        raise argparse.ArgumentTypeError(exc.message) from None


def _modes(text: str) -> list[tuple[str, RealtimeConfig]]:
    names = [t.strip() for t in text.split(",") if t.strip()]
    if not names or len(set(names)) != len(names):
        raise argparse.ArgumentTypeError(f"expected distinct comma-separated modes, got {text!r}")
    return [(n, parse_mode(n)) for n in names]


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--rate", type=float_in(10, 2000, "rate"), default=1000.0, help="loop rate [Hz] (1000)")
    parser.add_argument("--seconds", type=float_in(0.4, 3600, "seconds"), default=10.0,
                        help="engine time per mode, the same again for the reference (10)")
    parser.add_argument("--window", type=float_in(0.2, 60, "window"), default=1.0, help="window length [s] (1)")
    parser.add_argument("--sender-rate", type=float_in(30, 120, "sender rate"), default=90.0,
                        help="samples per second of the synthetic hand beside the loop [Hz] (90)")
    parser.add_argument("--format", choices=FORMAT_NAMES, default="binary",
                        help="wire format of that hand (binary)")
    parser.add_argument("--load", type=int_in(0, 64, "load"), default=0,
                        help="run N CPU-bound processes beside the bench (0)")
    parser.add_argument("--load-priority", choices=("normal", "low"), default="normal",
                        help="the load at normal priority, or lowered as the app lowers its jobs (normal)")
    parser.add_argument("--modes", type=_modes, default=_modes("default,realtime"),
                        help="scheduling modes compared window by window (default,realtime); "
                             "e.g. default,nice,realtime,realtime-pin,realtime+mlock,realtime+spin50")


@dataclass
class _Mode:
    """What one scheduling mode's windows collected."""

    name: str
    config: RealtimeConfig
    scheduling: dict[str, object] = field(default_factory=dict)
    engine: list = field(default_factory=list)
    reference: list[tuple[np.ndarray, np.ndarray, int]] = field(default_factory=list)
    minor_faults: int = 0
    major_faults: int = 0
    involuntary_switches: int = 0
    gc_pauses_ns: list[int] = field(default_factory=list)


class _GcTimer:
    """Times every garbage collection while ``into`` is set (``gc.callbacks``)."""

    def __init__(self) -> None:
        self.into: list[int] | None = None
        self._t0 = 0

    def __call__(self, phase: str, info: dict) -> None:
        if self.into is None:
            return
        if phase == "start":
            self._t0 = time.perf_counter_ns()
        else:
            self.into.append(time.perf_counter_ns() - self._t0)


def reference_window(rate_hz: float, seconds: float, spin_ns: int) -> tuple[np.ndarray, np.ndarray, int]:
    """A bare loop on the engine's schedule (spin included): each tick's lateness and start [ns], and the
    slots it skipped; the reference that ``loop`` and ``soak`` measure the engine's on-time against."""
    from vrimit_tui.engine.rate import RateSchedule

    schedule = RateSchedule(rate_hz, spin_ns=spin_ns)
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


def _start_load(n: int, low: bool) -> list[subprocess.Popen]:
    return [subprocess.Popen([sys.executable, "-c", _LOAD], preexec_fn=lower_priority if low else None)
            for _ in range(n)]


def _stop_load(procs: list[subprocess.Popen]) -> None:
    for p in procs:
        p.kill()
    for p in procs:
        p.wait()


def run(args: argparse.Namespace) -> dict:
    from vrimit_tui.engine.engine import Engine, EngineConfig
    from vrimit_tui.engine.source import SyntheticSource
    from vrimit_tui.hand.receiver import ReceiverConfig

    base = EngineConfig()
    config = replace(base, rate_hz=args.rate, receiver=ReceiverConfig(port=0), realtime=RealtimeConfig(enabled=False))
    n_windows = max(2, round(args.seconds / args.window))
    modes = [_Mode(name, cfg) for name, cfg in args.modes]
    timer = _GcTimer()
    gc.callbacks.append(timer)
    load_before = os.getloadavg()
    load = _start_load(args.load, args.load_priority == "low")
    try:
        with Engine(config) as engine:
            sender = SyntheticSource(
                engine.receiver.address,
                ["--path", "circle", "--rate", str(args.sender_rate), "--format", args.format, "--noise-mm", "2"],
            )
            with sender:
                engine.run(duration_s=1.5)  # sender start-up, first engagement, warm caches
                for _ in range(n_windows):
                    for mode in modes:
                        engine.config = replace(config, realtime=mode.config)  # its schedule spins as the mode says
                        with realtime(mode.config) as scheduling:
                            mode.scheduling = scheduling.to_json()
                            _engine_window(engine, mode, args, timer)
                            mode.reference.append(reference_window(args.rate, args.window, mode.config.spin_us * 1000))
                sender_error = sender.check()
            summary = engine.summary()
    finally:
        _stop_load(load)
        gc.callbacks.remove(timer)
    period_ns = round(1e9 / args.rate)
    results = {m.name: _mode_result(m, period_ns) for m in modes}
    return {
        "rate_hz": args.rate,
        "windows": n_windows,
        "window_s": args.window,
        "load": {"processes": args.load, "priority": args.load_priority, "cpus": os.cpu_count(),
                 "loadavg_1m_before": round(load_before[0], 2), "loadavg_1m_after": round(os.getloadavg()[0], 2)},
        "table": [_row(name, r) for name, r in results.items()],
        "modes": results,
        "packets": summary["packets"],
        "sender_error": sender_error,
    }


def _engine_window(engine, mode: _Mode, args: argparse.Namespace, timer: _GcTimer) -> None:
    """One engine window under ``mode``: its RunLog, page faults, preemptions and GC pauses."""
    engine.receiver.flush()  # the backlog of the other windows is not this window's latency
    engine.log = RunLog()
    before = resource.getrusage(resource.RUSAGE_THREAD)
    timer.into = mode.gc_pauses_ns
    try:
        engine.run(duration_s=args.window)
    finally:
        timer.into = None
    after = resource.getrusage(resource.RUSAGE_THREAD)
    mode.minor_faults += after.ru_minflt - before.ru_minflt
    mode.major_faults += after.ru_majflt - before.ru_majflt
    mode.involuntary_switches += after.ru_nivcsw - before.ru_nivcsw
    mode.engine.append(engine.log)


def _mode_result(mode: _Mode, period_ns: int) -> dict:
    logs = mode.engine
    merged = RunLog()
    for lg in logs:
        merged.merge(lg)
    eng = merged.summary(period_ns)
    ref_late = np.concatenate([r[0] for r in mode.reference])
    ref_skipped = sum(r[2] for r in mode.reference)
    ref_periods = np.concatenate([np.diff(r[1]) for r in mode.reference])

    eng_on = round(merged.on_time / max(1, merged.n + merged.skipped), 4)
    ref_on = round(_on_time(ref_late, ref_skipped), 4)
    # A window too short for two ticks has no figures: its targets fail.
    compute = eng.get("compute_us", {"total": {}})
    overrun = eng.get("overrun_fraction")
    lat_ms = eng.get("latency_ms", {})
    gc_pauses = np.asarray(mode.gc_pauses_ns, dtype=np.int64)
    return {
        "scheduling": mode.scheduling,
        "engine": {
            "ticks": merged.n,
            "skipped_slots": merged.skipped,
            "on_time_fraction": eng_on,
            "on_time_per_window": [round(lg.on_time / max(1, lg.n + lg.skipped), 4) for lg in logs],
            "overrun_fraction": overrun,
            "period_ms": eng.get("period_ms", {}),
            "compute_us": compute,
            "latency_ms": lat_ms,
            "latency_samples": merged.n_latency,
            "page_faults": {"minor": mode.minor_faults, "major": mode.major_faults},
            "involuntary_switches": mode.involuntary_switches,
            "gc": {"collections": int(gc_pauses.size), **percentiles(gc_pauses, (50,), 1e3, with_max=True)},
        },
        "reference": {
            "ticks": int(ref_late.size),
            "skipped_slots": int(ref_skipped),
            "on_time_fraction": ref_on,
            "on_time_per_window": [round(_on_time(r[0], r[2]), 4) for r in mode.reference],
            "period_ms": percentiles(ref_periods, (50, 99), 1e6, with_max=True),
        },
        "targets": {
            "on_time_at_least_99.5_percent": eng_on >= 0.995,
            "on_time_at_least_reference": eng_on >= ref_on,
            "overrun_below_0.1_percent": overrun is not None and overrun < 0.001,
            "latency_p99_below_2_ms": lat_ms.get("p99", 1e9) < 2.0,
            "compute_p50_below_0.4_ms": compute["total"].get("p50", 1e9) < 400,
            "compute_p99_below_1_ms": compute["total"].get("p99", 1e9) < 1000,
        },
    }


def _row(name: str, r: dict) -> dict:
    """One line of the comparison table the issue asks for."""
    s = r["scheduling"]
    return {
        "mode": name, "policy": s["policy"], "priority": s["priority"], "nice": s["nice"], "cpu": s["cpu"],
        "engine_on_time": r["engine"]["on_time_fraction"], "reference_on_time": r["reference"]["on_time_fraction"],
        "overrun_fraction": r["engine"]["overrun_fraction"], "latency_p99_ms": r["engine"]["latency_ms"].get("p99"),
    }
