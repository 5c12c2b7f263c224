"""``vrimit demos``: list, show, label, discard, restore, compact, export, replay, recover, verify and adopt demos.

Read-only actions (list, show, replay, verify) take no lock and run beside a recording engine;
the others take the store's writer lock and say who holds it when they cannot.
"""

from __future__ import annotations

import argparse
import contextlib
import ctypes
import json
import os
import sys
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from vrimit_tui.cli.args import float_in, int_in
from vrimit_tui.errors import ConfigError
from vrimit_tui.paths import DEFAULT_STORE_PATH
from vrimit_tui.store.episode import SOURCES

NAME = "demos"
HELP = "list, show, label, discard, restore, compact, export, replay, verify or adopt recorded demos"

_SUCCESS = ("yes", "no", "unknown")


def _store_arg(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--store", type=Path, default=None, metavar="PATH",
                        help="demo store directory (default: the one demos-TASK.zarr under $VRIMIT_RUNS or runs/, "
                             f"where the app and collect record; else {DEFAULT_STORE_PATH})")


def _filter_args(parser: argparse.ArgumentParser, status_default: str | None) -> None:
    parser.add_argument("--task", help="only episodes of this task")
    parser.add_argument("--status", choices=("kept", "discarded", "all"), default=status_default or "all",
                        help=f"only kept or discarded episodes (default {status_default or 'all'})")
    parser.add_argument("--label", help="only episodes with exactly this label")
    parser.add_argument("--success", choices=_SUCCESS, help="only successful / failed / unjudged episodes")
    parser.add_argument("--source", choices=SOURCES, help="only this source")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    sub = parser.add_subparsers(dest="action", metavar="ACTION", required=True)

    p = sub.add_parser("list", help="a table of the episodes", description="List the episodes of a demo store.")
    _store_arg(p)
    _filter_args(p, None)
    p.add_argument("--json", action="store_true", help="print one JSON object")

    p = sub.add_parser("show", help="metadata and a plot of one episode",
                       description="Show an episode's metadata and a terminal plot of its joint trajectories.")
    _store_arg(p)
    p.add_argument("id", help="episode id, e.g. ep-00012")
    p.add_argument("--no-plot", action="store_true", help="metadata only")
    p.add_argument("--width", type=int_in(40, 400, "width"), default=100, help="plot width [characters] (100)")
    p.add_argument("--height", type=int_in(8, 100, "height"), default=22, help="plot height [lines] (22)")
    p.add_argument("--json", action="store_true", help="print the metadata as one JSON object")

    p = sub.add_parser("label", help="set an episode's label (and success)",
                       description="Set the operator label of an episode, optionally its success.")
    _store_arg(p)
    p.add_argument("id")
    p.add_argument("text", metavar="LABEL", help='the label ("" clears it)')
    p.add_argument("--success", choices=_SUCCESS, help="also record whether the demo succeeded")
    p.add_argument("--json", action="store_true", help="print one JSON object")

    for action, what in (("discard", "mark episodes discarded (compact drops them)"),
                         ("restore", "mark discarded episodes kept again")):
        p = sub.add_parser(action, help=what, description=what[0].upper() + what[1:] + ".")
        _store_arg(p)
        p.add_argument("ids", nargs="+", metavar="ID")
        p.add_argument("--json", action="store_true", help="print one JSON object")

    p = sub.add_parser("compact", help="drop discarded episodes for good",
                       description="Rewrite the store without its discarded episodes (atomic swap).")
    _store_arg(p)
    p.add_argument("--json", action="store_true", help="print one JSON object")

    p = sub.add_parser("export", help="write a selection as a new store, a LeRobot dataset or a robomimic file",
                       description="Write the selected episodes as a new zarr store (Diffusion Policy's layout), "
                                   "a LeRobot v3.0 dataset or a robomimic hdf5 file (docs/export.md).")
    _store_arg(p)
    p.add_argument("--to", type=Path, required=True, metavar="DEST",
                   help="the new store or dataset directory, or the .hdf5 file for robomimic")
    p.add_argument("--format", choices=("zarr", "lerobot", "robomimic"), default="zarr",
                   help="what to write (default zarr)")
    p.add_argument("--overwrite", action="store_true",
                   help="replace DEST if it holds an earlier export of the same format (never anything else)")
    p.add_argument("--ids", nargs="+", metavar="ID", help="only these episodes, in this order")
    _filter_args(p, "kept")
    p.add_argument("--json", action="store_true", help="print one JSON object")

    p = sub.add_parser("replay", help="drive a saved episode through the simulator",
                       description="Replay an episode's commanded joints in PyBullet, in its task's scene rebuilt from "
                                   "its seed; report the TCP path and whether the task counts it a success.")
    _store_arg(p)
    p.add_argument("id")
    p.add_argument("--sim-rate", type=float_in(50, 10_000, "sim rate"), default=500.0, metavar="HZ",
                   help="physics rate [Hz] (500)")
    p.add_argument("--json", action="store_true", help="print one JSON object")

    p = sub.add_parser("view", help="play a saved episode in the 3D viewer, with a time slider",
                       description="Replay an episode's full-rate trajectory in its task's scene and serve it in the "
                                   "3D viewer (a browser page with a time slider) until Ctrl-C.")
    _store_arg(p)
    p.add_argument("id")
    p.add_argument("--viewer", default="127.0.0.1:8080", metavar="HOST:PORT",
                   help="where to serve the page (127.0.0.1:8080; loopback only)")

    p = sub.add_parser("recover", help="recover (or discard) a save a crashed writer left unfinished",
                       description="Commit the complete save a killed writer left, or drop it with --discard.")
    _store_arg(p)
    p.add_argument("--discard", action="store_true", help="drop the unfinished save instead")
    p.add_argument("--json", action="store_true", help="print one JSON object")

    p = sub.add_parser("verify", help="read every chunk of every episode; list the damaged ones",
                       description="Read every chunk of every episode, compare its rows with the checksums saved "
                                   "with it, and list the damaged episodes (exit status 1 if there is one).")
    _store_arg(p)
    p.add_argument("--json", action="store_true", help="print one JSON object")

    p = sub.add_parser("adopt", help="take in episodes another tool appended (Diffusion Policy's add_episode)",
                       description="Commit the whole episodes another tool appended to data/ and "
                                   "meta/episode_ends as episodes of source external (no trajectory, no raw stream).")
    _store_arg(p)
    p.add_argument("--task", help="their task (default: the store's; a store with no episode of its own takes "
                                  "the state and action fields of this task)")
    p.add_argument("--demo-rate", type=float_in(0.1, 10_000, "demo rate"), default=None, metavar="HZ",
                   help="rate of their state-action pairs [Hz] (default: the store's, else 10)")
    p.add_argument("--operator", default="", help="who recorded them (default: none)")
    p.add_argument("--set-aside", action="store_true",
                   help="instead of taking them in, copy their rows into <store>.recovered/ and cut them from the "
                        "store (the way out when they cannot be taken in)")
    p.add_argument("--json", action="store_true", help="print one JSON object")


def _status(value: str) -> str | None:
    return None if value == "all" else value


def _emit(args: argparse.Namespace, obj: dict[str, Any], text: str) -> None:
    print(json.dumps(obj) if args.json else text)


def _notices(store: Any) -> None:
    for notice in store.notices:
        print(f"vrimit: note: {notice}", file=sys.stderr)


def _row(info: Any, medians: dict[str, float | None]) -> list[str]:
    from vrimit_tui.store.quality import jerk_ratio

    q = info.quality
    ok = {True: "yes", False: "no", None: "-"}[info.success]
    ratio = jerk_ratio(q.jerk_rms_rad_s3, medians.get(info.task))
    jerk = "-" if ratio is None else f"{ratio:.1f}x"
    return [info.id, info.task, info.status, ok, info.label or "-", info.source, info.created[:19].replace("T", " "),
            f"{info.duration_s:.1f}", str(info.n_pairs), f"{q.path_length_rad:.2f}", jerk,
            f"{100 * q.idle_fraction:.0f}%", f"{q.lost_s:.2f}"]


_HEADER = ["ID", "TASK", "STATUS", "OK", "LABEL", "SOURCE", "CREATED (UTC)", "DUR_S", "PAIRS", "PATH_RAD",
           "JERK_X_MEDIAN", "IDLE", "LOST_S"]


def _table(rows: list[list[str]]) -> str:
    widths = [max(len(r[i]) for r in [_HEADER, *rows]) for i in range(len(_HEADER))]
    return "\n".join("  ".join(c.ljust(w) for c, w in zip(r, widths, strict=True)).rstrip() for r in [_HEADER, *rows])


def _list(args: argparse.Namespace) -> int:
    from vrimit_tui.store.quality import median_jerk
    from vrimit_tui.store.store import DemoStore

    with DemoStore.open(args.store) as store:
        _notices(store)
        infos = store.episodes(task=args.task, status=_status(args.status), label=args.label, success=args.success,
                               source=args.source)
        every = store.episodes()
        writer = store.writer()
    kept = sum(1 for i in every if i.status == "kept")
    summary = f"{len(infos)} of {len(every)} episodes shown ({kept} kept, {len(every) - kept} discarded)"
    if writer is not None:
        summary += f"; being written by {writer.describe()}"
    if args.json:
        print(json.dumps({"store": str(args.store), "episodes": [i.to_json() for i in infos], "total": len(every),
                          "kept": kept, "writer": writer.to_json() if writer else None}))
    else:
        medians = {task: median_jerk(every, task) for task in {i.task for i in every}}
        print(_table([_row(i, medians) for i in infos]) if infos else "no episodes match")
        print(summary)
    return 0


def _describe(info: Any, schema: Any, median: float | None = None) -> str:
    from vrimit_tui.store.quality import jerk_text

    q = info.quality
    lines = [
        f"episode   {info.id} (index {info.index})", f"task      {info.task}", f"status    {info.status}",
        f"success   {info.success}", f"label     {info.label or '-'}", f"operator  {info.operator or '-'}",
        f"source    {info.source}", f"created   {info.created}", f"seed      {info.seed}",
        f"duration  {info.duration_s:.3f} s", f"pairs     {info.n_pairs} at {info.demo_rate_hz:g} Hz",
        f"ticks     {info.n_ticks} (full-rate trajectory)",
        f"raw       {info.n_packets} datagrams, {info.n_raw_bytes} bytes",
        f"state     {', '.join(schema.state_names)}", f"action    {', '.join(schema.action_names)}",
        f"quality   path {q.path_length_rad:.3f} rad, jerk "
        + ("-" if q.jerk_rms_rad_s3 is None else f"{jerk_text(q.jerk_rms_rad_s3, median)} of the store "
           f"({q.jerk_rms_rad_s3:.3g} rad/s³ RMS)")
        + f", idle {100 * q.idle_fraction:.1f}%, hand lost {q.lost_s:.2f} s ({q.lost_pairs} pairs flagged)",
    ]
    return "\n".join(lines)


def _show(args: argparse.Namespace) -> int:
    from vrimit_tui.store.plot import plot_joints
    from vrimit_tui.store.quality import median_jerk
    from vrimit_tui.store.store import DemoStore

    with DemoStore.open(args.store) as store:
        _notices(store)
        info = store.info(args.id)
        schema = store.schema
        if args.json:
            print(json.dumps({**info.to_json(), **schema.to_json()}))
            return 0
        print(_describe(info, schema, median_jerk(store.episodes(), info.task)))
        if not args.no_plot:
            episode = store.get_episode(args.id, with_raw=False)
            print()
            print(plot_joints(episode, width=args.width, height=args.height, color=sys.stdout.isatty()))
    return 0


def _parse_success(value: str | None) -> bool | None:
    return {"yes": True, "no": False, "unknown": None}[value] if value is not None else None


def _label(args: argparse.Namespace) -> int:
    from vrimit_tui.store.store import DemoStore

    with DemoStore.open(args.store, writable=True) as store:
        _notices(store)
        info = store.label(args.id, args.text)
        if args.success is not None:
            info = store.set_success(args.id, _parse_success(args.success))
    _emit(args, info.to_json(), f"{info.id}: label {info.label!r}, success {info.success}")
    return 0


def _mark(args: argparse.Namespace) -> int:
    from vrimit_tui.store.store import DemoStore

    target = "discarded" if args.action == "discard" else "kept"
    with DemoStore.open(args.store, writable=True) as store:
        _notices(store)
        already = [i for i in args.ids if store.info(i).status == target]
        changed = [(store.discard(i) if args.action == "discard" else store.restore(i)).id
                   for i in args.ids if i not in already]
    done = "discarded" if args.action == "discard" else "restored"
    lines = [f"{i} was already {target}" if i in already else f"{done} {i}" for i in args.ids]
    if args.action == "discard":
        lines.append(f"note: {_DISCARD_NOTE}")
    _emit(args, {done: changed, f"already_{target}": already}, "\n".join(lines))
    return 0


_DISCARD_NOTE = ("vrimit leaves discarded episodes out, but their rows stay in data/ until `vrimit demos compact`: "
                 "a plain zarr reader (Diffusion Policy's ReplayBuffer) still sees them. To hand a training set to "
                 "another tool, `vrimit demos export` it (kept episodes only; --format lerobot|robomimic for "
                 "those tools)")


def _compact(args: argparse.Namespace) -> int:
    from vrimit_tui.store.store import DemoStore

    with DemoStore.open(args.store, writable=True) as store:
        _notices(store)
        report = store.compact()
    text = (f"dropped {len(report.dropped_ids)} discarded episode(s), kept {report.kept}; "
            f"{report.bytes_before / 1e6:.1f} MB → {report.bytes_after / 1e6:.1f} MB")
    _emit(args, report.to_json(), text if report.dropped_ids else f"nothing to drop ({report.kept} kept)")
    return 0


def _export(args: argparse.Namespace) -> int:
    from vrimit_tui.store.export import export_demos
    from vrimit_tui.store.store import DemoStore

    with DemoStore.open(args.store) as store:
        _notices(store)
        ids = export_demos(store, args.to, args.format, ids=args.ids, overwrite=args.overwrite, task=args.task,
                           status=_status(args.status), label=args.label, success=args.success, source=args.source)
    _emit(args, {"dest": str(args.to), "format": args.format, "exported": ids},
          f"exported {len(ids)} episode(s) to {args.to} ({args.format})")
    return 0


@contextlib.contextmanager
def _stdout_to_stderr() -> Iterator[None]:
    """Send what C libraries print on stdout (PyBullet's banner) to stderr, so --json stays clean."""
    sys.stdout.flush()
    libc = ctypes.CDLL(None)
    saved = os.dup(1)
    os.dup2(2, 1)
    try:
        yield
    finally:
        libc.fflush(None)
        os.dup2(saved, 1)
        os.close(saved)


def _replay(args: argparse.Namespace) -> int:
    from vrimit_tui.robot.sim import SimConfig
    from vrimit_tui.store.replay import replay_episode
    from vrimit_tui.store.store import DemoStore

    with DemoStore.open(args.store) as store:
        _notices(store)
        episode = store.get_episode(args.id, with_raw=False)
    with _stdout_to_stderr():
        result = replay_episode(episode, SimConfig(rate_hz=args.sim_rate))
    out = {"id": args.id, **result.to_json(), "recorded_ticks": episode.n_ticks}
    tracking = "" if result.tracking_max_rad is None else (
        f"\ntracking vs recorded q: max {result.tracking_max_rad:.4f} rad, rms {result.tracking_rms_rad:.4f} rad")
    # The replay steps through the recording's span of time at --sim-rate; the recorded ticks (what
    # `demos show` counts) came at the engine's rate, less the slots it skipped when it fell behind.
    span = ""
    if result.source == "trajectory" and result.steps != episode.n_ticks:
        span = (f" ({episode.n_ticks} ticks recorded over that time: the engine's rate, less the slots it "
                "skipped when it fell behind)")
    text = (f"{args.id}: replayed {result.duration_s:.2f} s of its {result.source} in {result.steps} physics steps "
            f"at {args.sim_rate:g} Hz{span}\n"
            f"TCP {_fmt(result.tcp_start_m)} → {_fmt(result.tcp_final_m)} m, path {result.tcp_path_m:.3f} m\n"
            f"final q {_fmt(result.q_final_rad)} rad, gripper {result.gripper_final:.2f}" + tracking
            + ("\nscene not rebuilt (no seed or an unknown task): the robot alone" if result.scene is None else
               f"\nin the {result.scene} scene of seed {result.seed}: success {'yes' if result.success else 'no'}"))
    _emit(args, out, text)
    return 0


def _view(args: argparse.Namespace) -> int:
    from vrimit_tui.store.replay import replay_frames
    from vrimit_tui.store.store import DemoStore
    from vrimit_tui.teleop.retarget import RetargetConfig
    from vrimit_tui.viewer.config import ViewerConfig, parse_viewer_address
    from vrimit_tui.viewer.replay import ReplayViewer

    host, port = parse_viewer_address(args.viewer)
    config = ViewerConfig(host=host, port=port)  # beyond loopback it asks for an allow-list: refused here
    with DemoStore.open(args.store) as store:
        _notices(store)
        episode = store.get_episode(args.id, with_raw=False)
    print(f"{args.id}: replaying {episode.duration_s:.1f} s in its scene…", file=sys.stderr, flush=True)
    with _stdout_to_stderr():
        _result, frames = replay_frames(episode)
    r = RetargetConfig()
    title = f"{args.id} ({episode.task}, seed {episode.seed})"
    viewer = ReplayViewer(frames, config, episode.task, episode.seed, title, (r.workspace_min_m, r.workspace_max_m))
    try:
        url = viewer.start()
    except OSError as exc:
        print(f"vrimit: error: {exc}", file=sys.stderr)
        return 1
    print(f"{args.id}: open {url} (Ctrl-C ends)", file=sys.stderr, flush=True)
    try:
        viewer.wait()
    except KeyboardInterrupt:
        pass
    finally:
        viewer.stop()
    return 0


def _fmt(values: tuple[float, ...]) -> str:
    return "(" + ", ".join(f"{v:.3f}" for v in values) + ")"


def _recover(args: argparse.Namespace) -> int:
    from vrimit_tui.store.store import DemoStore

    with DemoStore.open(args.store, writable=True) as store:
        _notices(store)
        if store.unfinished is None:
            _emit(args, {"recovered": None, "discarded": None}, "no unfinished save: nothing to do")
            return 0
        what = store.unfinished.describe()
        if args.discard:
            unfinished_id = store.unfinished.id
            store.discard_unfinished()
            _emit(args, {"recovered": None, "discarded": unfinished_id}, f"discarded the unfinished save of {what}")
        else:
            episode_id = store.recover_unfinished()
            _emit(args, {"recovered": episode_id, "discarded": None}, f"recovered {what}")
    return 0


def _verify(args: argparse.Namespace) -> int:
    from rich.console import Console
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn

    from vrimit_tui.store.store import DemoStore

    with DemoStore.open(args.store) as store:
        _notices(store)
        with Progress(TextColumn("verify"), BarColumn(), MofNCompleteColumn(), console=Console(stderr=True),
                      transient=True) as progress:
            bar = progress.add_task("verify", total=None)
            report = store.verify(lambda done, total: progress.update(bar, completed=done, total=total))
    if args.json:
        print(json.dumps({"store": str(args.store), **report.to_json()}))
    else:
        for episode in report.damaged:
            for damage in episode.damage:
                print(f"{episode.id}  {episode.status:<9}  {damage.describe()}")
        old = report.episodes - report.by_checksum
        checked = f"{report.by_checksum} compared with the checksums saved with them" + (
            f", {old} saved before checksums by decoding only" if old else "")
        print(f"{len(report.damaged)} of {report.episodes} episodes damaged; every chunk read ({checked}; "
              f"{report.bytes_decoded / 1e6:.1f} MB in {report.wall_s:.2f} s)")
        if report.damaged:
            ids = " ".join(e.id for e in report.damaged if e.status == "kept")
            if ids:
                print(f"leave them out of training and export with `vrimit demos discard --store {args.store} {ids}`"
                      "; `vrimit train --skip-damaged` skips them without discarding")
        for problem in report.mirrors:
            print(f"episode ends: {problem}")
        if report.mirrors:
            print("the episode_ends arrays other tools read (Diffusion Policy's ReplayBuffer) are wrong; vrimit does "
                  f"not use them. Any writable open rebuilds them from the commit: `vrimit demos recover --store "
                  f"{args.store}`")
    return 1 if report.damaged or report.mirrors else 0


def _adopt(args: argparse.Namespace) -> int:
    from vrimit_tui.store.commit import Schema
    from vrimit_tui.store.store import DemoStore

    if args.set_aside:
        with DemoStore.open(args.store, writable=True, foreign="set-aside") as store:
            set_aside = [n for n in store.notices if ": set aside " in n]
            _notices(store)
        _emit(args, {"adopted": [], "set_aside": bool(set_aside)},
              "set aside the episodes another tool appended" if set_aside
              else "no episodes another tool appended: nothing to set aside")
        return 0
    with DemoStore.open(args.store, writable=True, foreign="keep") as store:
        found = store.foreign
        if found is None:
            _notices(store)
            _emit(args, {"adopted": [], "found": None}, "no episodes another tool appended: nothing to take in")
            return 0
        schema = None
        if store.schema is None and args.task is not None:
            from vrimit_tui.tasks.registry import make_task

            task = make_task(args.task)
            schema = Schema(tuple(task.state_names), tuple(task.action_names))
        ids = store.adopt_foreign(task=args.task, schema=schema, demo_rate_hz=args.demo_rate, operator=args.operator)
        _notices(store)
    _emit(args, {"adopted": ids, "found": found.to_json()}, f"took in {len(ids)} episode(s): {', '.join(ids)}")
    return 0


_ACTIONS = {"list": _list, "show": _show, "label": _label, "discard": _mark, "restore": _mark,
            "compact": _compact, "export": _export, "replay": _replay, "view": _view, "recover": _recover,
            "verify": _verify, "adopt": _adopt}


def default_store() -> Path:
    """The store ``vrimit demos`` works on without ``--store``: the one per-task store the app and ``collect``
    record into (``RUNS/demos-TASK.zarr``), else the old single default; ConfigError naming them when several
    exist or none does."""
    from vrimit_tui.paths import default_store_path
    from vrimit_tui.tasks.registry import TASK_NAMES

    stores = [p for p in (default_store_path(t) for t in TASK_NAMES) if p.exists()]
    if len(stores) == 1:
        return stores[0]
    if stores:
        raise ConfigError(f"several demo stores: {', '.join(map(str, stores))}; choose one with --store")
    if DEFAULT_STORE_PATH.exists():
        return DEFAULT_STORE_PATH
    raise ConfigError(f"no demo store at {default_store_path('TASK')} yet: record demos with vrimit or vrimit "
                      "collect first, or name one with --store")


def run(args: argparse.Namespace) -> int:
    if getattr(args, "store", ...) is None:
        args.store = default_store()
    return _ACTIONS[args.action](args)
