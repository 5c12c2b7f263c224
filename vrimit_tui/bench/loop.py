"""``vrimit bench loop``: the engine's fixed-rate loop against a bare reference loop, side by side.

The machine loses the CPU for tens of ms at a time, so an absolute on-time figure says little.
The engine (with a synthetic hand streaming over loopback) and a bare loop at the same rate
alternate in windows, so both see the same machine, and the bench reports both on-time fractions.
Each window is run once per scheduling mode (``--modes default,realtime``: normal scheduling and
what ``RealtimeConfig`` asks for), optionally beside ``--load N`` CPU-bound processes, so the
modes are compared in one run on the same machine.

With ``--save-every S`` the engine records all along and, every S seconds of each mode's engine
time, hands the episode to its writer (the save runs beside the loop, in the writer process, as in
the app) and records the next one; an engine window runs on until its save ended, so a bare window
never runs beside a save. Each mode then reports its on-time over all slots, during its saves and
outside them, and the largest gap between two ticks during each save.
"""

from __future__ import annotations

import argparse
import gc
import os
import re
import resource
import shutil
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, field, replace
from pathlib import Path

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
    parser.add_argument("--save-every", type=float_in(0.5, 600, "save period"), default=None, metavar="S",
                        help="record all along and save the episode beside the loop every S s of each mode's "
                             "engine time, into a temporary store (default: no saves)")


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
    saves: _Saves | None = None


@dataclass
class _Saves:
    """What one mode's saves beside the loop (``--save-every``) cost the loop."""

    every_s: float
    since_s: float = 0.0
    """Engine time of this mode since its last save started [s]."""
    save_ms: list[float] = field(default_factory=list)
    gap_during_ms: list[float] = field(default_factory=list)
    """Per save: the largest gap between two tick starts from the hand-over until the writer reported."""
    gap_outside_ms: list[float] = field(default_factory=list)
    """Per engine window: the largest gap between two tick starts outside its saves."""
    slots: int = 0
    """Slots from a hand-over until its save was reported, over all saves."""
    on_time: int = 0
    """Of them, those whose tick ran on time (neither skipped nor late)."""
    saved: list[str] = field(default_factory=list)
    errors: list[str] = field(default_factory=list)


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
    save_every = getattr(args, "save_every", None)
    modes = [_Mode(name, cfg, saves=None if save_every is None else _Saves(save_every)) for name, cfg in args.modes]
    timer = _GcTimer()
    gc.callbacks.append(timer)
    load_before = os.getloadavg()
    load = _start_load(args.load, args.load_priority == "low")
    tmp = Path(tempfile.mkdtemp(prefix="vrimit-bench-loop-")) if save_every is not None else None
    switch_interval = sys.getswitchinterval()
    store_check = None
    try:
        with Engine(config) as engine:
            if tmp is not None:
                _start_saving(engine)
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
                            _engine_window(engine, mode, args, timer, tmp)
                            mode.reference.append(reference_window(args.rate, args.window, mode.config.spin_us * 1000))
                sender_error = sender.check()
            summary = engine.summary()
            if tmp is not None:
                if engine.recorder.has_episode:
                    engine.discard_recording()
                store_check = _check_store(tmp / "bench.zarr", [i for m in modes if m.saves for i in m.saves.saved])
    finally:
        _stop_load(load)
        gc.callbacks.remove(timer)
        sys.setswitchinterval(switch_interval)
        if tmp is not None:
            shutil.rmtree(tmp, ignore_errors=True)
    period_ns = round(1e9 / args.rate)
    results = {m.name: _mode_result(m, period_ns) for m in modes}
    extra = {} if store_check is None else {"save_every_s": save_every, "store": store_check}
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
        **extra,
    }


def _start_saving(engine) -> None:
    """As the engine process does before its loop: the store imported, the writer's thread and process
    started with normal scheduling (before any mode asks for more), the loop's GIL switch interval."""
    import importlib

    from vrimit_tui.engine.writer import SWITCH_INTERVAL_S

    importlib.import_module("vrimit_tui.store.store")
    engine.writer.start()
    sys.setswitchinterval(SWITCH_INTERVAL_S)


def _check_store(path: Path, saved: list[str]) -> dict:
    """The store the saves went into, reopened: every saved episode there once, every chunk verified."""
    from vrimit_tui.store.store import DemoStore

    if not saved:
        return {"episodes": 0, "saved_reported": 0, "damaged": [], "each_saved_episode_once": True}
    with DemoStore.open(path) as store:
        ids = [i.id for i in store.episodes()]
        damaged = [d.episode_id for d in store.verify().damaged]
    return {"episodes": len(ids), "saved_reported": len(saved), "damaged": damaged,
            "each_saved_episode_once": sorted(ids) == sorted(saved)}


def _engine_window(engine, mode: _Mode, args: argparse.Namespace, timer: _GcTimer, store: Path | None) -> None:
    """One engine window under ``mode``: its RunLog, page faults, preemptions and GC pauses (and its saves)."""
    engine.receiver.flush()  # the backlog of the other windows is not this window's latency
    engine.log = RunLog()
    before = resource.getrusage(resource.RUSAGE_THREAD)
    timer.into = mode.gc_pauses_ns
    try:
        if mode.saves is None or store is None:
            engine.run(duration_s=args.window)
        else:
            engine.run(between_ticks=_SavingWindow(engine, mode.saves, args.window, store / "bench.zarr"))
    finally:
        timer.into = None
    after = resource.getrusage(resource.RUSAGE_THREAD)
    mode.minor_faults += after.ru_minflt - before.ru_minflt
    mode.major_faults += after.ru_majflt - before.ru_majflt
    mode.involuntary_switches += after.ru_nivcsw - before.ru_nivcsw
    mode.engine.append(engine.log)


class _SavingWindow:
    """``between_ticks`` of an engine window with saves: records all along, hands the episode to the
    writer every ``every_s`` of this mode's engine time, times the gaps between ticks, and ends the
    window after ``window_s`` once no save is in flight."""

    def __init__(self, engine, saves: _Saves, window_s: float, store: Path) -> None:
        self.engine, self.saves, self.store = engine, saves, store
        self.start_ns = self.prev_ns = 0
        self.window_ns = int(window_s * 1e9)
        self.saving_since_ns = 0
        self.at_save: tuple[int, int, int] = (0, 0, 0)
        self.gap_ns = self.other_ns = self.others = 0
        if not engine.recorder.has_episode:
            engine.start_recording(operator="bench", source="synthetic")

    def _counters(self) -> tuple[int, int, int]:
        schedule = self.engine._schedule
        return schedule.slots_total, schedule.slots_skipped, self.engine.late_ticks

    def __call__(self) -> bool:
        engine, saves = self.engine, self.saves
        now_ns = time.perf_counter_ns()
        if not self.start_ns:
            self.start_ns = now_ns
        elif self.saving_since_ns:
            self.gap_ns = max(self.gap_ns, now_ns - self.prev_ns)
        else:
            self.other_ns = max(self.other_ns, now_ns - self.prev_ns)
            self.others += 1
        dt_ns = now_ns - self.prev_ns if self.prev_ns else 0
        self.prev_ns = now_ns
        saves.since_s += dt_ns * 1e-9
        if self.saving_since_ns and (engine.writer.ready or not engine.writer.in_flight):
            self._ended(now_ns)
        elif not self.saving_since_ns and saves.since_s >= saves.every_s and engine.recorder.pair_count >= 1:
            self._hand_over(now_ns)
        if engine.writer.held:  # a failed save's episode: reported, not kept
            engine.take_back_failed()
            engine.discard_recording()
        if not engine.recorder.has_episode:
            engine.start_recording(operator="bench", source="synthetic")
        done = now_ns - self.start_ns >= self.window_ns and not self.saving_since_ns
        if done and self.others:
            saves.gap_outside_ms.append(self.other_ns / 1e6)
        return done

    def _hand_over(self, now_ns: int) -> None:
        self.saves.since_s = 0.0
        self.at_save = self._counters()
        self.gap_ns = 0
        try:
            self.engine.save_beside(self.store, label="bench")
        except Exception as exc:  # the hand-over itself failed: reported, the bench goes on
            self.saves.errors.append(f"{type(exc).__name__}: {exc}")
            self.engine.discard_recording()
            return
        self.saving_since_ns = now_ns

    def _ended(self, now_ns: int) -> None:
        saves = self.saves
        for outcome in self.engine.writer.outcomes():
            if outcome.episode_id is not None:
                saves.saved.append(outcome.episode_id)
            else:
                saves.errors.append(f"{type(outcome.error).__name__}: {outcome.error}")
        saves.save_ms.append((now_ns - self.saving_since_ns) / 1e6)
        saves.gap_during_ms.append(self.gap_ns / 1e6)
        slots, skipped, late = self._counters()
        s0, k0, l0 = self.at_save
        saves.slots += slots - s0
        saves.on_time += (slots - s0) - (skipped - k0) - (late - l0)
        self.saving_since_ns = 0


def _saves_result(saves: _Saves, all_slots: int, all_on_time: int) -> dict:
    """On-time over all slots, during the saves and outside them, and the gaps; the issue's two goals."""
    outside_slots, outside_on = all_slots - saves.slots, all_on_time - saves.on_time
    on_all = round(all_on_time / max(1, all_slots), 5)
    on_during = round(saves.on_time / saves.slots, 5) if saves.slots else None
    on_outside = round(outside_on / outside_slots, 5) if outside_slots else None
    gap_during = percentiles(np.asarray(saves.gap_during_ms), (50,), with_max=True)
    points = None if on_outside is None else round(100 * (on_all - on_outside), 3)
    return {
        "every_s": saves.every_s, "saved": len(saves.saved), "errors": saves.errors,
        "save_ms": percentiles(np.asarray(saves.save_ms), (50,), with_max=True),
        "slots_during_saves": saves.slots, "slots_outside_saves": outside_slots,
        "on_time_all_slots": on_all, "on_time_during_saves": on_during, "on_time_outside_saves": on_outside,
        "all_minus_outside_points": points,
        "largest_tick_gap_during_save_ms": gap_during,
        "largest_tick_gap_outside_saves_ms": percentiles(np.asarray(saves.gap_outside_ms), (50,), with_max=True),
        "targets": {
            "on_time_with_saves_within_half_a_point_of_outside_saves": points is not None and abs(points) <= 0.5,
            "largest_tick_gap_during_saves_at_most_5_ms": bool(saves.gap_during_ms) and gap_during["max"] <= 5.0,
        },
    }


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
    saves = {} if mode.saves is None else {
        "saves": _saves_result(mode.saves, merged.n + merged.skipped, merged.on_time)}
    return {
        **saves,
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
