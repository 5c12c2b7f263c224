"""``vrimit bench soak``: the engine for minutes under a faulty hand stream, recording and saving episodes.

A real ``Engine`` ticks at 1 kHz in this process; a sender process streams the right hand at 90 Hz
and injects a random fault every 1–3 s (``FAULT_KINDS``: a burst of held-back samples, reordered
samples, duplicates, silence, the sender restarting on a new port with fresh sequence numbers, a
second sender appearing for a while and leaving, garbage). The engine records an episode, hands it
to its writer, whose process saves it into a real zarr store while the loop keeps ticking (as in the
engine process, with its switch interval), runs on, then a bare ``RateSchedule`` loop runs a window
on the same machine, and so on. It reports the resident memory every ``--rss-every`` s, the largest
gap between two ticks during each save, the on-time fraction per minute of the engine (over all
slots, during its saves and outside them) and of the bare loop (both under normal scheduling, or
with ``--realtime`` both under what the engine process asks for), and finally reopens the store,
verifies every chunk of every episode against its checksums and reads each saved episode back.
"""

from __future__ import annotations

import argparse
import random
import shutil
import socket
import sys
import tempfile
import time
from collections import Counter
from multiprocessing.connection import Connection
from pathlib import Path

import numpy as np

from vrimit_tui.bench import _reliability as rel
from vrimit_tui.cli.args import float_in
from vrimit_tui.engine.writer import SWITCH_INTERVAL_S, SaveOutcome
from vrimit_tui.errors import VrimitError

NAME = "soak"
HELP = "the engine for minutes under a faulty stream while episodes are saved: memory, on-time, store checks (JSON)"

FAULT_KINDS = ("burst", "reorder", "duplicate", "silence", "sender_restart", "second_sender", "garbage")
FAULT_EVERY_S = (1.0, 3.0)
"""A fault starts every 1–3 s (uniform); the kinds come in shuffled rounds of all seven, so every kind
is injected within the first seven faults (21 s at most)."""
AFTER_SAVE_S = 0.5
"""The engine runs on this long after each save, so the ticks a save cost show in its figures."""
RSS_GROWTH_BOUND_MB = 32.0
"""Most the resident memory may grow after warm-up: a leak of a few kB per episode or per fault stays
well below it in 10 minutes; a leak per tick or per datagram does not."""
_GARBAGE = (20, 200)
SAVE_GAP_BOUND_MS = 5.0
"""Largest gap between two tick starts during a save that issue 24 allows at 1 kHz [ms]."""
WITH_SAVES_POINTS = 0.5
"""Most the engine's on-time over all slots, saves included, may trail its own outside the saves [points]."""


def _duration(text: str) -> float:
    return float_in(0.1, 24 * 60, "minutes")(text) * 60.0


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--minutes", type=_duration, default=None, dest="duration_s",
                        help="how long to soak [min], fractions allowed (10)")
    parser.add_argument("--seconds", type=float_in(10, 24 * 3600, "seconds"), default=None,
                        help="how long to soak [s] instead of --minutes (CI runs 30)")
    parser.add_argument("--rate", type=float_in(100, 2000, "rate"), default=1000.0, help="engine rate [Hz] (1000)")
    parser.add_argument("--episode-s", type=float_in(0.5, 60, "episode length"), default=3.0,
                        help="length of each recorded episode [s] (3)")
    parser.add_argument("--bare-s", type=float_in(0.1, 60, "bare window"), default=1.0,
                        help="bare reference loop after each episode [s] (1)")
    parser.add_argument("--rss-every", type=float_in(0.5, 600, "RSS period"), default=5.0,
                        help="sample the resident memory every N s (5)")
    parser.add_argument("--stream-format", choices=rel.STREAM_FORMATS, default="binary",
                        help="wire format of the valid stream (binary)")
    parser.add_argument("--store", type=Path, default=None,
                        help="save the episodes into this store (default: a temporary one, removed at the end)")
    parser.add_argument("--realtime", action="store_true",
                        help="run the engine and the bare loop under the real-time scheduling the engine process "
                             "asks for (SCHED_FIFO where permitted; default: normal scheduling, as `bench loop`'s "
                             "default mode)")
    parser.add_argument("--seed", type=int, default=12, help="seed of the faults (12)")
    parser.add_argument("--saves", choices=("beside", "inline"), default="beside",
                        help="beside: hand each episode to the engine's writer (as the engine process does); "
                             "inline: save it on the loop's thread between two ticks, as before issue 24 (beside)")


class _Faults:
    """The sender's side: the 90 Hz stream with a random fault every 1–3 s; counts what it did."""

    def __init__(self, target: tuple[str, int], fmt: str, seed: int, t0_wall: float) -> None:
        from vrimit_tui.bench._mutations import Fuzzer, Predictor

        self.target = target
        self.rng = random.Random(seed)
        self.fuzzer, self.predict = Fuzzer(seed + 1), Predictor()
        self.stream = rel.ValidStream(fmt, t0_wall)
        self.left = rel.ValidStream(fmt, t0_wall, hand="left")
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.second: socket.socket | None = None
        self.faults: Counter[str] = Counter()
        self.sent: Counter[str] = Counter()
        self.seq_base = 0
        self.silence_until = self.second_until = 0.0
        self.held: list[bytes] = []
        self.hold_left = self.shuffle_left = self.duplicates = 0
        self.send_errors = 0
        self.ports: set[int] = set()
        self._deck: list[str] = []

    def next_kind(self) -> str:
        """The next fault's kind: a fresh shuffled round of ``FAULT_KINDS`` whenever one is used up."""
        if not self._deck:
            self._deck = self.rng.sample(FAULT_KINDS, len(FAULT_KINDS))
        return self._deck.pop()

    def send(self, payload: bytes, what: str, sock: socket.socket | None = None) -> None:
        s = sock or self.sock
        try:
            s.sendto(payload, self.target)
        except OSError:
            self.send_errors += 1
            return
        self.ports.add(s.getsockname()[1])
        self.sent[what] += 1

    def start(self, kind: str, t_s: float, k: int) -> None:
        """Begin a fault of ``kind`` at stream time ``t_s`` (sample ``k`` is next)."""
        rng = self.rng
        self.faults[kind] += 1
        if kind == "burst":
            self.hold_left = rng.randint(5, 30)  # held back, then sent at once, as after a stalled link
        elif kind == "reorder":
            self.shuffle_left = rng.randint(2, 6)
        elif kind == "duplicate":
            self.duplicates = rng.randint(1, 3)
        elif kind == "silence":
            self.silence_until = t_s + rng.uniform(0.2, 1.5)
        elif kind == "sender_restart":  # the headset app restarted: a new port, sequence numbers from 0
            self.sock.close()
            self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            self.seq_base = k
        elif kind == "second_sender":
            if self.second is None:
                self.second = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            self.second_until = t_s + rng.uniform(0.5, 3.0)
        elif kind == "garbage":
            for _ in range(rng.randint(*_GARBAGE)):
                d = self.fuzzer.draw(time.time())
                if self.predict(d.payload) != ("accepted", "right"):  # a valid right-hand mutant is no garbage
                    self.send(d.payload, "garbage")

    def sample(self, k: int, t_s: float) -> None:
        """Stream sample ``k`` through whatever fault is in progress."""
        if self.second is not None:
            if t_s < self.second_until:
                self.send(self.left.packet(k), "second_sender", self.second)
            else:
                self.second.close()
                self.second = None
        packet = self.stream.packet(k, seq=k - self.seq_base)
        if t_s < self.silence_until:
            self.sent["silenced"] += 1  # not sent: counted so the report says how much was withheld
            return
        if self.hold_left:
            self.held.append(packet)
            self.hold_left -= 1
            if not self.hold_left:
                for p in self.held:
                    self.send(p, "burst")
                self.held.clear()
            return
        if self.shuffle_left:
            self.held.append(packet)
            self.shuffle_left -= 1
            if not self.shuffle_left:
                self.rng.shuffle(self.held)
                for p in self.held:
                    self.send(p, "reordered")
                self.held.clear()
            return
        self.send(packet, "valid")
        for _ in range(self.duplicates):
            self.send(packet, "duplicate")
        self.duplicates = 0

    def close(self) -> None:
        self.sock.close()
        if self.second is not None:
            self.second.close()


def _sender(conn: Connection, target: tuple[str, int], duration_s: float, fmt: str, seed: int) -> None:
    """The child: the stream with faults until ``duration_s`` or until the parent says stop."""
    t0_wall, t0 = time.time(), time.perf_counter()
    faults = _Faults(target, fmt, seed, t0_wall)
    conn.send(("start", t0_wall))
    next_fault_s = faults.rng.uniform(*FAULT_EVERY_S)
    k = 0
    while True:
        t_s = k / rel.STREAM_RATE_HZ
        if t_s > duration_s or (k % 9 == 0 and conn.poll()):
            break
        rel.sleep_until(t0 + t_s)
        if t_s >= next_fault_s:
            faults.start(faults.next_kind(), t_s, k)
            next_fault_s = t_s + faults.rng.uniform(*FAULT_EVERY_S)
        faults.sample(k, t_s)
        k += 1
    faults.close()
    conn.send(("done", {"faults": dict(faults.faults), "datagrams": dict(faults.sent), "samples": k,
                        "send_errors": faults.send_errors, "source_ports": len(faults.ports)}))


class _Soak:
    """The parent's side: engine windows with an episode each, bare windows, memory samples."""

    def __init__(self, engine, args: argparse.Namespace, store_path: Path, t0: float) -> None:
        self.engine, self.args, self.store_path, self.t0 = engine, args, store_path, t0
        self.rss: list[tuple[float, float]] = [(0.0, rel.rss_mb())]
        self.next_rss = args.rss_every
        self.saved: list[dict] = []
        self.save_errors: list[str] = []
        self.save_ms: list[float] = []
        self.save_gap_ms: list[float] = []
        """Per save: the largest gap between two tick starts from the hand-over until the save reported."""
        self.other_gap_ms: list[float] = []
        """Per engine window: the largest gap between two tick starts outside its save (the reference)."""
        self.windows: list[tuple[float, str, int, int, int, int, int]] = []
        """(t, engine|bare, ticks, on-time ticks, skipped slots, slots during the window's save, of them on time)."""
        self.errors: list[str] = []

    def _sample_rss(self) -> None:
        t = time.perf_counter() - self.t0
        if t >= self.next_rss:
            self.rss.append((t, rel.rss_mb()))
            self.next_rss += self.args.rss_every

    def episode(self) -> None:
        """One engine window: record ``episode_s``, hand the episode to the engine's writer (as the engine
        process does: the loop keeps ticking while it saves), run on until the save ended and at least
        ``AFTER_SAVE_S`` after the hand-over."""
        from vrimit_tui.engine.runlog import RunLog

        engine, args = self.engine, self.args
        engine.receiver.flush()  # what queued during the bare window is history, not input
        engine.log = log = RunLog()
        engine.start_recording(operator="soak", source="synthetic")
        start = time.perf_counter()
        phase: dict = {"saved_at": None, "ended": False, "k": 0, "figures": None, "at_save": None, "in_save": None,
                       "inline": []}
        gap = {"prev_ns": 0, "max_ns": 0, "watch": False, "other_ns": 0}

        def counters() -> tuple[int, int, int]:
            schedule = engine._schedule
            return (schedule.slots_total, schedule.slots_skipped, engine.late_ticks) if schedule else (0, 0, 0)

        def save_ended(now: float) -> None:
            inline, phase["inline"] = phase["inline"], []
            for outcome in inline or engine.writer.outcomes():
                pairs, ticks = phase["figures"]
                if outcome.episode_id is not None:
                    self.saved.append({"id": outcome.episode_id, "pairs": pairs, "ticks": ticks})
                else:  # a failed save is a finding, reported; the soak goes on
                    self.save_errors.append(f"{type(outcome.error).__name__}: {outcome.error}")
                self.save_ms.append((now - phase["saved_at"]) * 1e3)
                self.save_gap_ms.append(gap["max_ns"] / 1e6)
                gap["watch"], phase["ended"] = False, True
                slots, skipped, late = counters()
                s0, k0, l0 = phase["at_save"]
                # Slots of the save, and those of them that ran on time (neither skipped nor late).
                phase["in_save"] = (slots - s0, (slots - s0) - (skipped - k0) - (late - l0))

        def between_ticks() -> bool:
            phase["k"] += 1
            if phase["k"] % 100 == 0:
                self._sample_rss()
            now_ns = time.perf_counter_ns()
            if gap["watch"]:
                gap["max_ns"] = max(gap["max_ns"], now_ns - gap["prev_ns"])
            elif phase["k"] > 1:
                gap["other_ns"] = max(gap["other_ns"], now_ns - gap["prev_ns"])
            gap["prev_ns"] = now_ns
            now = time.perf_counter()
            if phase["saved_at"] is None and now - start >= args.episode_s:
                phase["figures"] = (engine.recorder.pair_count, engine.recorder.tick_count)
                phase["at_save"] = counters()
                phase["saved_at"] = now
                gap["watch"] = True
                try:
                    if args.saves == "inline":
                        phase["inline"] = [self._save_inline()]
                    else:
                        engine.save_beside(self.store_path, label="soak")
                except Exception as exc:  # the hand-over itself failed: reported, the soak goes on
                    self.save_errors.append(f"{type(exc).__name__}: {exc}")
                    engine.discard_recording()
                    phase["ended"], gap["watch"] = True, False
            elif gap["watch"] and (phase["inline"] or engine.writer.ready):
                save_ended(now)
            if engine.writer.held:  # a failed save's episode: reported above, not kept
                engine.take_back_failed()
                engine.discard_recording()
            return phase["ended"] and now - phase["saved_at"] >= AFTER_SAVE_S

        t_window = time.perf_counter() - self.t0
        try:
            engine.run(duration_s=args.episode_s + 60.0, between_ticks=between_ticks)
        except Exception as exc:  # the figure this bench exists for: report it, never hide it
            self.errors.append(f"{type(exc).__name__}: {exc}")
            if engine.recorder.has_episode:
                engine.discard_recording()
        log.flush()
        self.other_gap_ms.append(gap["other_ns"] / 1e6)
        save_slots, save_on = phase["in_save"] or (0, 0)
        self.windows.append((t_window, "engine", log.n, log.on_time, log.skipped, save_slots, save_on))

    def _save_inline(self) -> SaveOutcome:
        """The save as the loop did it before issue 24: on its own thread, between two ticks."""
        from vrimit_tui.store.store import DemoStore

        try:
            with DemoStore.open(self.store_path, writable=True, create=True) as store:
                return SaveOutcome(0, self.engine.save_recording(store, label="soak"))
        except VrimitError as exc:
            self.engine.discard_recording()
            return SaveOutcome(0, None, exc)

    def bare(self) -> None:
        """One bare-loop window, counted in the minute of the engine window it follows (its cycle)."""
        from vrimit_tui.bench.loop import reference_window
        from vrimit_tui.engine.rate import ON_TIME_NS

        t_window = self.windows[-1][0] if self.windows else time.perf_counter() - self.t0
        late_ns, _starts, skipped = reference_window(self.args.rate, self.args.bare_s,
                                                     self.engine.config.realtime.spin_us * 1000)
        ticks, on_time = late_ns.size, int(np.count_nonzero(late_ns < ON_TIME_NS))
        self.windows.append((t_window, "bare", ticks, on_time, skipped, 0, 0))
        self._sample_rss()


def _per_minute(windows: list[tuple[float, str, int, int, int, int, int]]) -> list[dict]:
    """On-time fractions per minute of the run: the engine's over all its slots, over its slots during
    the saves (from the hand-over until the writer reported) and outside them, and the bare loop's."""
    rows: dict[int, dict[str, list[int]]] = {}
    for t, kind, *figures in windows:
        row = rows.setdefault(int(t // 60), {"engine": [0] * 5, "bare": [0] * 5})
        row[kind] = [a + b for a, b in zip(row[kind], figures, strict=True)]
    out = []
    for minute, row in sorted(rows.items()):
        (n, on, skipped, save, save_on), (bn, bon, bskipped, _, _) = row["engine"], row["bare"]
        bare = round(bon / max(1, bn + bskipped), 4)
        all_slots = round(on / max(1, n + skipped), 4)
        out.append({"minute": minute, "engine_on_time": all_slots,
                    "engine_on_time_outside_saves": round((on - save_on) / max(1, n + skipped - save), 4),
                    "engine_on_time_during_saves": round(save_on / save, 4) if save else None,
                    "bare_on_time": bare, "engine_minus_bare_points": round(100 * (all_slots - bare), 2),
                    "engine_ticks": n, "engine_skipped_slots": skipped, "slots_in_saves": save,
                    "bare_ticks": bn, "bare_skipped_slots": bskipped})
    return out


def _check_store(path: Path, saved: list[dict]) -> dict:
    """Reopen the store, verify every chunk of every episode, and read each saved one back."""
    from vrimit_tui.store.store import DemoStore

    problems: list[str] = []
    with DemoStore.open(path) as store:
        report = store.verify()
        ids = {info.id for info in store.episodes()}
        for s in saved:
            if s["id"] not in ids:
                problems.append(f"{s['id']}: missing from the store")
                continue
            info = store.info(s["id"])
            ep = store.get_episode(s["id"])
            if (info.n_pairs, info.n_ticks) != (s["pairs"], s["ticks"]) or len(ep.traj_t_ns) != s["ticks"]:
                problems.append(f"{s['id']}: saved {s['pairs']} pairs / {s['ticks']} ticks, reads back "
                                f"{info.n_pairs} / {info.n_ticks} (trajectory {len(ep.traj_t_ns)})")
    return {"episodes_in_store": report.episodes, "verified_by_checksum": report.by_checksum,
            "damaged": [d.to_json() for d in report.damaged], "read_back_problems": problems,
            "bytes_decoded": report.bytes_decoded, "verify_s": round(report.wall_s, 3)}


def _rss_figures(rss: list[tuple[float, float]], duration_s: float) -> dict:
    warmup_s = min(60.0, duration_s / 3)
    after = [(t, m) for t, m in rss if t >= warmup_s]
    base = after[0][1] if after else rss[-1][1]
    growth = max(m for _, m in after) - base if after else 0.0
    slope = float(np.polyfit([t for t, _ in after], [m for _, m in after], 1)[0]) * 60 if len(after) >= 3 else None
    return {"warmup_s": round(warmup_s, 1), "start_mb": round(rss[0][1], 1), "after_warmup_mb": round(base, 1),
            "end_mb": round(rss[-1][1], 1), "max_growth_after_warmup_mb": round(growth, 2),
            "slope_after_warmup_mb_per_min": None if slope is None else round(slope, 3),
            "bound_mb": RSS_GROWTH_BOUND_MB, "samples": [[round(t, 1), round(m, 1)] for t, m in rss]}


def _save_figures(save_ms: list[float]) -> dict:
    """Median and max save time, and the medians of the first and last tenth of the saves: a save that
    slows down as the store grows shows as the second above the first."""
    if not save_ms:
        return {"median": None, "max": None, "median_first_tenth": None, "median_last_tenth": None}
    tenth = max(1, len(save_ms) // 10)
    return {"median": round(float(np.median(save_ms)), 1), "max": round(max(save_ms), 1),
            "median_first_tenth": round(float(np.median(save_ms[:tenth])), 1),
            "median_last_tenth": round(float(np.median(save_ms[-tenth:])), 1)}


def run(args: argparse.Namespace) -> dict:
    from vrimit_tui.engine.engine import Engine
    from vrimit_tui.engine.realtime import RealtimeConfig, demotions, realtime

    duration_s = args.seconds if args.seconds is not None else (args.duration_s or 600.0)
    tmp = None
    store_path = args.store
    if store_path is None:
        tmp = Path(tempfile.mkdtemp(prefix="vrimit-soak-"))
        store_path = tmp / "soak.zarr"
    load_before = rel.loadavg()
    switch_interval = sys.getswitchinterval()
    sys.setswitchinterval(SWITCH_INTERVAL_S)  # as the engine process runs its loop beside the writer
    try:
        with Engine(rel.engine_config(args.rate)) as engine:
            import vrimit_tui.store.store  # noqa: F401  (imported now, not inside the first save)
            engine.writer.start()  # its thread and process keep normal scheduling, as in the engine process

            proc, conn = rel.start_child(_sender, engine.receiver.address, duration_s + 30.0,
                                         args.stream_format, args.seed)
            try:
                conn.recv()
                t0 = time.perf_counter()
                soak = _Soak(engine, args, store_path, t0)
                with realtime(RealtimeConfig(enabled=args.realtime)) as granted:  # the sender keeps its own
                    scheduling = granted.to_json()
                    while time.perf_counter() - t0 < duration_s:
                        soak.episode()
                        soak.bare()
                    scheduling["watchdog_demotions"] = demotions()
                conn.send("stop")
                sent = conn.recv()[1] if conn.poll(10.0) else None
            finally:
                rel.stop_child(proc, conn)
            stats = engine.receiver.stats
            ticks = engine.tick_count
        elapsed_s = time.perf_counter() - t0
        store = _check_store(store_path, soak.saved)
    finally:
        sys.setswitchinterval(switch_interval)
        if tmp is not None:
            shutil.rmtree(tmp, ignore_errors=True)
    minutes = _per_minute(soak.windows)
    rss = _rss_figures(soak.rss, elapsed_s)
    faults = sent["faults"] if sent else {}
    drops = {r: n for r, n in stats.dropped.items() if n}
    return {
        "seconds": round(elapsed_s, 1), "rate_hz": args.rate, "episode_s": args.episode_s, "bare_s": args.bare_s,
        "stream_format": args.stream_format, "saves": args.saves, "scheduling": scheduling,
        "faults": {"injected": dict(sorted(faults.items())), "total": sum(faults.values()),
                   "datagrams": sent["datagrams"] if sent else None,
                   "source_ports": sent["source_ports"] if sent else None},
        "receiver": {"received": stats.received, "accepted": stats.accepted, "dropped": dict(sorted(drops.items()))},
        "engine": {"ticks": ticks, "errors": soak.errors, "engage_count": len(engine.engage_events)},
        "episodes": {"saved": len(soak.saved), "save_errors": soak.save_errors,
                     "save_ms": _save_figures(soak.save_ms),
                     "largest_tick_gap_during_save_ms": _save_figures(soak.save_gap_ms),
                     "largest_tick_gap_outside_saves_ms": _save_figures(soak.other_gap_ms),
                     "store": store},
        "on_time_per_minute": minutes,
        "rss": rss,
        "loadavg_before": load_before, "loadavg_after": rel.loadavg(),
        "targets": {
            "engine_never_stopped": not soak.errors,
            "received_equals_accepted_plus_drops": stats.received == stats.accepted + stats.dropped_total,
            "every_fault_kind_injected": set(faults) == set(FAULT_KINDS),
            "every_episode_saved": not soak.save_errors and len(soak.saved) >= 2,
            "every_episode_verified": (not store["damaged"] and not store["read_back_problems"]
                                       and store["episodes_in_store"] >= len(soak.saved)
                                       and store["verified_by_checksum"] >= len(soak.saved)),
            "rss_flat_after_warmup": rss["max_growth_after_warmup_mb"] <= RSS_GROWTH_BOUND_MB,
            "engine_on_time_outside_saves_within_1_point_of_bare_every_minute": all(
                m["engine_on_time_outside_saves"] >= m["bare_on_time"] - 0.01 for m in minutes),
            "engine_on_time_with_saves_within_half_a_point_of_outside_saves_every_minute": all(
                m["engine_on_time"] >= m["engine_on_time_outside_saves"] - WITH_SAVES_POINTS / 100 for m in minutes),
            f"largest_tick_gap_during_saves_at_most_{SAVE_GAP_BOUND_MS:g}_ms": bool(soak.save_gap_ms) and max(
                soak.save_gap_ms) <= SAVE_GAP_BOUND_MS,
        },
    }
