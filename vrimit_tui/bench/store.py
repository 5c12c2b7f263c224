"""``vrimit bench store``: recorder tick cost, save time, open+list time and memory of the demo store.

Episodes are recorded through the real ``EpisodeRecorder`` (500 Hz ticks, 78 pairs at 10 Hz,
a JSON hand datagram at 72 Hz, the paper's longest demo) and appended to a fresh store in a
temporary directory, which is removed afterwards unless ``--keep``.
"""

from __future__ import annotations

import argparse
import copy
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

from vrimit_tui.cli.args import float_in, int_in

SAVE_BUDGET_MS = 50.0
"""A save of the paper's longest demo, with its raw stream, must take less than this [ms]."""
LIST_BUDGET_MS = 1000.0
"""Opening a store and listing its episodes must take less than this [ms]."""

NAME = "store"
HELP = "demo store: recorder on_tick µs, save ms of a 78-pair demo, open+list of 1000 demos, verify, memory"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--episodes", type=int_in(10, 100_000, "episodes"), default=1000,
                        help="episodes appended to the store (1000)")
    parser.add_argument("--pairs", type=int_in(2, 10_000, "pairs"), default=78, help="pairs per episode (78)")
    parser.add_argument("--tick-hz", type=float_in(50, 2000, "tick rate"), default=500.0,
                        help="control rate of the recorded trajectory [Hz] (500)")
    parser.add_argument("--packet-hz", type=float_in(0, 200, "packet rate"), default=72.0,
                        help="hand datagrams per second in the raw stream (72)")
    parser.add_argument("--no-durable", action="store_true", help="skip the fsyncs of each save")
    parser.add_argument("--no-compact", action="store_true", help="skip timing a compaction of the full store")
    parser.add_argument("--no-verify", action="store_true", help="skip timing `verify` of the full store")
    parser.add_argument("--dir", type=Path, default=None, help="where to build the store (a temporary directory)")
    parser.add_argument("--keep", action="store_true", help="keep the store afterwards")


def _rss_mb() -> float:
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 1e6


def _stats_ms(values_s: list[float]) -> dict[str, float]:
    a = np.asarray(values_s) * 1e3
    return {"median": round(float(np.median(a)), 2), "p95": round(float(np.percentile(a, 95)), 2),
            "max": round(float(a.max()), 2)}


def _record(pairs: int, tick_hz: float, packet_hz: float, seed: int) -> tuple[Any, list[int]]:
    """One demo through the recorder, and the per-call cost of its ``on_tick`` [ns]."""
    from vrimit_tui.store.recorder import EpisodeRecorder

    rng = np.random.default_rng(seed)
    state_names = (*(f"q{i}" for i in range(1, 7)), "target_x", "target_y", "target_z")
    action_names = (*(f"q{i}_next" for i in range(1, 7)), "gripper")
    rec = EpisodeRecorder()
    rec.start("reach", state_names, action_names, operator="bench", seed=seed)
    ticks = round(pairs / 10.0 * tick_hz) + 2
    dt_ns = round(1e9 / tick_hz)
    t0 = time.time_ns()
    phase = rng.uniform(0, 6.3, 6)
    q_all = 0.4 * np.sin(np.arange(ticks)[:, None] / tick_hz * 0.7 + phase)
    states = np.concatenate([q_all, np.tile(rng.uniform(-0.3, 0.3, 3), (ticks, 1))], axis=1)
    every = max(1, round(tick_hz / packet_hz)) if packet_hz > 0 else 0
    joints = rng.normal(0, 0.05, (26, 3))
    cost: list[int] = []
    perf = time.perf_counter_ns
    for i in range(ticks):
        if every and i % every == 0:
            sample = {"v": 1, "seq": i, "t": i / tick_hz, "hand": "right", "layout": "openxr26",
                      "joints": np.round(joints + rng.normal(0, 1e-3, joints.shape), 5).tolist()}
            rec.on_packets([(t0 + i * dt_ns, json.dumps(sample).encode())])
        q = q_all[i]
        start = perf()
        rec.on_tick(t0 + i * dt_ns, q, q, 0.8, states[i], False)
        cost.append(perf() - start)
    return rec.episode(success=True), cost


def _verify(reader: Any) -> dict[str, Any]:
    """``verify`` of the whole store, beside the reference it is judged by: ``get_episode`` of every episode."""
    start = time.perf_counter()
    report = reader.verify()
    verify_s = time.perf_counter() - start
    start = time.perf_counter()
    for info in reader.episodes():
        reader.get_episode(info.id)
    get_all_s = time.perf_counter() - start
    return {"episodes": report.episodes, "damaged": len(report.damaged), "by_checksum": report.by_checksum,
            "mb_decoded": round(report.bytes_decoded / 1e6, 1), "ms": round(verify_s * 1e3, 1),
            "per_episode_ms": round(verify_s * 1e3 / max(1, report.episodes), 2),
            "get_every_episode_ms": round(get_all_s * 1e3, 1), "ratio_to_get_every_episode":
            round(verify_s / get_all_s, 2) if get_all_s > 0 else None}


def run(args: argparse.Namespace) -> dict[str, Any]:
    from vrimit_tui.store.store import DemoStore, StoreOptions

    base = Path(tempfile.mkdtemp(prefix="vrimit-bench-store-", dir=args.dir))
    path = base / "demos.zarr"
    try:
        recorded = [_record(args.pairs, args.tick_hz, args.packet_hz, seed) for seed in range(4)]
        tick_ns = np.concatenate([c for _e, c in recorded])
        templates = [e for e, _c in recorded]
        ep0 = templates[0]
        options = StoreOptions(durable=not args.no_durable)
        saves: list[float] = []
        publishes: list[float] = []
        rss: dict[int, float] = {}
        with DemoStore.create(path, options=options) as store:
            for k in range(args.episodes):
                episode = copy.copy(templates[k % len(templates)])
                episode.seed = k
                start = time.perf_counter()
                store.append_episode(episode)
                saves.append(time.perf_counter() - start)
                if store.last_publish_s is not None:
                    publishes.append(store.last_publish_s)
                if (k + 1) % max(1, args.episodes // 10) == 0:
                    rss[k + 1] = round(_rss_mb(), 1)
            start = time.perf_counter()
            store.label(f"ep-{args.episodes // 2:05d}", "checked")
            label_s = time.perf_counter() - start
        disk = DemoStore.open(path).disk_bytes()

        start = time.perf_counter()
        with DemoStore.open(path) as reader:
            listed = reader.episodes()
            open_list_s = time.perf_counter() - start
            get_s = []
            for episode_id in (listed[0].id, listed[len(listed) // 2].id, listed[-1].id):
                start = time.perf_counter()
                reader.get_episode(episode_id)
                get_s.append(time.perf_counter() - start)
            verify = _verify(reader) if not args.no_verify else None
        start = time.perf_counter()
        cli = subprocess.run([sys.executable, "-m", "vrimit_tui", "demos", "list", "--store", str(path), "--json"],
                             capture_output=True, text=True, check=False)
        cli_s = time.perf_counter() - start
        cli_ok = cli.returncode == 0 and len(json.loads(cli.stdout)["episodes"]) == args.episodes

        compact: dict[str, Any] | None = None
        if not args.no_compact:
            with DemoStore.open(path, writable=True, options=options) as store:
                for info in store.episodes()[::10]:
                    store.discard(info.id)
                start = time.perf_counter()
                report = store.compact()
                compact = {"ms": round((time.perf_counter() - start) * 1e3, 1), "dropped": len(report.dropped_ids),
                           "kept": report.kept, "bytes_before": report.bytes_before,
                           "bytes_after": report.bytes_after, "atomic_swap": report.atomic_swap}

        first = min(100, len(saves) // 2)
        counts = sorted(rss)
        save_ms = {"all": _stats_ms(saves), f"first_{first}": _stats_ms(saves[:first]),
                   f"last_{first}": _stats_ms(saves[-first:]), "budget_ms": SAVE_BUDGET_MS}
        listing = {"episodes": len(listed), "in_process_ms": round(open_list_s * 1e3, 2),
                   "cli_subprocess_ms": round(cli_s * 1e3, 1), "cli_ok": cli_ok, "budget_ms": LIST_BUDGET_MS}
        return {
            "episode": {"pairs": ep0.n_pairs, "ticks": ep0.n_ticks, "tick_hz": args.tick_hz, "packets": ep0.n_packets,
                        "raw_bytes": int(ep0.raw_bytes.shape[0]), "durable": options.durable},
            "on_tick_us": {"median": round(float(np.median(tick_ns)) / 1e3, 3),
                           "p99": round(float(np.percentile(tick_ns, 99)) / 1e3, 3),
                           "note": "per call, including ~0.1 µs of perf_counter_ns around it"},
            "save_ms": save_ms,
            "publish_us": {**_stats_ms([p * 1e3 for p in publishes]),
                           "note": "the one rename that publishes all of a save's shapes at once"}
            if publishes else None,
            "open_and_list": listing,
            "get_episode_ms": _stats_ms(get_s),
            "verify": verify,
            "label_ms": round(label_s * 1e3, 2),
            "rss_mb": {"after_episodes": rss,
                       "growth_mb": round(rss[counts[-1]] - rss[counts[0]], 1) if counts else None,
                       "from_to": [counts[0], counts[-1]] if counts else None},
            "store_bytes": disk,
            "bytes_per_episode": round(disk / args.episodes),
            "compact": compact,
            "store": str(path) if args.keep else None,
            "targets": {
                "save_median_within_50_ms": save_ms["all"]["median"] < SAVE_BUDGET_MS,
                "open_and_list_within_1_s": listing["in_process_ms"] < LIST_BUDGET_MS,
                "cli_list_within_1_s": cli_ok and listing["cli_subprocess_ms"] < LIST_BUDGET_MS,
            },
        }
    finally:
        if not args.keep:
            shutil.rmtree(base, ignore_errors=True)
