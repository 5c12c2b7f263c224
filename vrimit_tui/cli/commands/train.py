"""``vrimit train``: BC on the kept demos of a task (+ augmented pairs), evaluated every K epochs."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from vrimit_tui.cli.args import float_in, int_in, int_list_in
from vrimit_tui.tasks.registry import TASK_NAMES

NAME = "train"
HELP = "train a BC policy on the demos of a task (optionally + augmented pairs), evaluating every K epochs"


def add_training_arguments(parser: argparse.ArgumentParser, epochs_default: int, epochs_help: str = "") -> None:
    """The network and optimiser options ``train``, ``augment`` and ``bench fig4`` share.

    ``--preset`` picks a starting point; every option given explicitly overrides it.
    """
    parser.add_argument("--preset", choices=("paper", "strong"), default="paper",
                        help="paper: the paper's BC (delta joints); strong: + TCP and IK features, state noise, "
                             "action chunks, sampled gripper, 5-member ensemble (paper)")
    parser.add_argument("--epochs", type=int_in(1, 10_000_000, "epochs"), default=None,
                        help=f"training epochs ({epochs_default}{epochs_help})")
    parser.set_defaults(_epochs_default=epochs_default)
    parser.add_argument("--batch-size", type=int_in(1, 1_000_000, "batch size"), default=None, help="minibatch (64)")
    parser.add_argument("--lr", type=float_in(1e-7, 1.0, "learning rate"), default=None, help="Adam lr (1e-3)")
    parser.add_argument("--hidden", type=int_list_in(1, 8192, "hidden layer widths"), default=None, metavar="W,W",
                        help="hidden layer widths (256,256)")
    parser.add_argument("--members", type=int_in(1, 64, "members"), default=None,
                        help="ensemble members; the policy acts on their mean (paper 1, strong 5)")
    parser.add_argument("--parametrisation", choices=("delta", "absolute"), default=None,
                        help="predict joints as the change from the current ones (delta, the default) or as they are")
    parser.add_argument("--features", choices=("none", "tcp", "ik"), default=None,
                        help="tcp: the network also sees the TCP position and each target relative to it; "
                             "ik: and the joint steps toward each target from the TCP Jacobian (paper none, "
                             "strong ik)")
    parser.add_argument("--state-noise", type=float_in(0.0, 1.0, "state noise"), default=None, metavar="RAD",
                        help="std of noise on the current joints with the demo's target kept [rad] "
                             "(paper 0, strong 0.02)")
    parser.add_argument("--chunk", type=int_in(1, 50, "chunk"), default=None,
                        help="actions predicted ahead per state (paper 1, strong 5; >1 needs demos only)")
    parser.add_argument("--chunk-exec", type=int_in(0, 50, "chunk exec"), default=None,
                        help="actions of a chunk executed before predicting again, 0 = all (strong 3)")
    parser.add_argument("--gripper", choices=("mean", "sample"), default=None,
                        help="command the regressed gripper opening (mean) or draw open/closed (sample)")
    parser.add_argument("--hindsight", type=int_in(0, 100, "hindsight"), default=None, metavar="K",
                        help="hindsight episodes per demo: reach prefixes relabelled to a TCP point they reached, "
                             "pick-and-place to where the cube came to rest (0)")
    parser.add_argument("--yaw-copies", type=int_in(0, 100, "yaw copies"), default=None, metavar="K",
                        help="copies of every episode turned about the base z axis, joint 1 and points alike (0)")
    parser.add_argument("--yaw-range", type=float_in(0.0, 3.14159, "yaw range"), default=None, metavar="RAD",
                        help="the turn of a yaw copy is uniform in ± this (0.7 rad)")
    parser.add_argument("--seed", type=int_in(0, None, "seed"), default=0, help="training seed (0)")
    parser.add_argument("--threads", type=int_in(1, 64, "threads"), default=1, help="torch threads (1)")


def add_skip_damaged_argument(parser: argparse.ArgumentParser) -> None:
    """``--skip-damaged``, which ``train`` and ``augment`` share."""
    parser.add_argument("--skip-damaged", action="store_true",
                        help="leave out episodes that do not read back as saved (see `vrimit demos verify`) "
                             "instead of refusing to start")


_OVERRIDES = {"batch_size": "batch_size", "lr": "lr", "hidden": "hidden", "members": "members",
              "parametrisation": "parametrisation", "features": "features", "state_noise": "state_noise_rad",
              "chunk": "chunk", "chunk_exec": "chunk_exec", "gripper": "gripper", "hindsight": "hindsight",
              "yaw_copies": "yaw_copies", "yaw_range": "yaw_range_rad"}


def training_config(args: argparse.Namespace):
    """The ``TrainConfig`` the shared options describe: the preset, then every option given. A ``--chunk``
    shorter than the preset's executed steps executes the whole chunk (``--preset strong --chunk 1``)."""
    from vrimit_tui.learning.train import PRESETS, preset_config

    given = {field: getattr(args, arg) for arg, field in _OVERRIDES.items() if getattr(args, arg) is not None}
    if "chunk" in given and "chunk_exec" not in given:
        given["chunk_exec"] = min(PRESETS.get(args.preset, {}).get("chunk_exec", 0), given["chunk"])
    epochs = args._epochs_default if args.epochs is None else args.epochs
    return preset_config(args.preset, epochs=epochs, seed=args.seed, threads=args.threads, **given)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--store", required=True, type=Path, help="demo store to train on")
    parser.add_argument("--task", required=True, choices=TASK_NAMES, help="task of the demos")
    parser.add_argument("--augmented", type=Path, default=None, metavar="STORE",
                        help="store of augmented pairs (`vrimit augment`) to train on as well")
    parser.add_argument("--demos", type=int_in(1, 1_000_000, "demos"), default=None,
                        help="use the first N kept demos (default: all)")
    parser.add_argument("--include-failed", action="store_true", help="also train on demos marked failed")
    add_skip_damaged_argument(parser)
    add_training_arguments(parser, epochs_default=10_000, epochs_help="; with --resume: the run's own; "
                                                                      "to evaluate without training: vrimit eval")
    parser.add_argument("--eval-every", type=int_in(0, 10_000_000, "eval every"), default=500, metavar="K",
                        help="evaluate every K epochs, 0 = never (500)")
    parser.add_argument("--episodes", type=int_in(1, 100_000, "episodes"), default=100,
                        help="evaluation rollouts per evaluation (100)")
    parser.add_argument("--eval-seed", type=int_in(0, None, "eval seed"), default=0,
                        help="evaluation seeds start at 1000000 + this, held-out test seeds at 2000000 + this (0)")
    parser.add_argument("--test-episodes", type=int_in(0, 100_000, "test episodes"), default=0, metavar="N",
                        help="after the last epoch, roll out best.pt N times on held-out seeds no evaluation used: "
                             "its evaluation score picked it, so that score flatters it (0 = no test)")
    parser.add_argument("--workers", type=int_in(1, 64, "workers"), default=None,
                        help="evaluation worker processes (default: one per core)")
    parser.add_argument("--checkpoint-every", type=int_in(0, 10_000_000, "checkpoint every"), default=500,
                        metavar="K", help="write the checkpoint every K epochs (500; also at every evaluation)")
    parser.add_argument("--out", type=Path, default=None,
                        help="run folder: checkpoint.pt, best.pt, metrics.jsonl, run.json "
                             "(default $VRIMIT_RUNS or runs/, then train-TASK-TIME)")
    parser.add_argument("--resume", action="store_true",
                        help="continue the run in --out from its checkpoint (same demos, network and training "
                             "settings; --epochs may extend it)")
    parser.add_argument("--json", action="store_true", help="print one JSON summary on stdout")
    add_progress_file_argument(parser)


def add_progress_file_argument(parser: argparse.ArgumentParser) -> None:
    """``--progress-file``: the option of every job the operator app starts (``vrimit_tui.jobs.progress``)."""
    parser.add_argument("--progress-file", type=Path, default=None, metavar="PATH",
                        help="also append each progress step as a JSON line to PATH (for the operator app)")


def run(args: argparse.Namespace) -> int:
    import time

    from rich.console import Console
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

    from vrimit_tui.errors import ConfigError
    from vrimit_tui.evaluation.parallel import default_workers
    from vrimit_tui.jobs.progress import ProgressLog
    from vrimit_tui.learning.run import RunConfig, TrainRun
    from vrimit_tui.learning.train import deferred_interrupt
    from vrimit_tui.paths import runs_root

    if args.resume and args.out is None:
        raise ConfigError("--resume needs --out, the folder of the run to continue")
    out = args.out or runs_root() / f"train-{args.task}-{time.strftime('%Y%m%d-%H%M%S')}"
    config = RunConfig(
        store=args.store, task=args.task, out=out, augmented=args.augmented, demos=args.demos,
        include_failed=args.include_failed, skip_damaged=args.skip_damaged, eval_every=args.eval_every,
        eval_episodes=args.episodes,
        eval_seed=args.eval_seed, test_episodes=args.test_episodes, workers=args.workers or default_workers(),
        checkpoint_every=args.checkpoint_every, train=training_config(args), preset=args.preset,
    )
    session = TrainRun(config, resume=args.resume, epochs=args.epochs)
    console = Console(stderr=True)
    console.print(describe_data(session.data(), resumed=args.resume), highlight=False, markup=False, soft_wrap=True)
    columns = (TextColumn("[bold]{task.description}"), BarColumn(), MofNCompleteColumn(),
               TextColumn("loss {task.fields[loss]}  success {task.fields[success]}"), TimeElapsedColumn())
    with Progress(*columns, console=console, transient=False) as progress, deferred_interrupt() as stop, \
            ProgressLog(args.progress_file) as log:
        bar = progress.add_task(f"train {args.task}", total=session.epochs, completed=session.trainer.epoch,
                                loss="–", success="–")
        evaluating = progress.add_task("evaluate", total=args.episodes, visible=False, loss="", success="")
        log("train", session.trainer.epoch, session.epochs, eval_every=args.eval_every, episodes=args.episodes,
            test_episodes=args.test_episodes)  # where the ETA starts counting, and the evaluations it adds

        def on_event(record: dict) -> None:
            if record["event"] == "train":
                progress.update(bar, completed=record["epoch"], loss=f"{record['loss']:.5f}")
                log("train", record["epoch"], session.epochs, loss=record["loss"])
            else:
                label = "held-out test " if record["event"] == "test" else ""
                progress.update(bar, success=f"{label}{record['success_rate']:.2f} @ {record['epoch']}")
                progress.update(evaluating, visible=False)

        def on_eval(done: int, total: int) -> None:
            progress.update(evaluating, completed=done, total=total, visible=True)
            epoch = session.trainer.epoch
            final_eval_due = bool(args.eval_every) and epoch % args.eval_every == 0 and session.last_eval_epoch != epoch
            log("test" if epoch >= session.epochs and not final_eval_due else "eval", done, total, epoch=epoch)

        summary = session.run(stop, on_event, on_eval)
    if args.json:
        print(json.dumps(summary))
    else:
        best = summary["best"]
        best_text = (f", best success {best['success_rate']:.2f} at epoch {best['epoch']} (selection-biased: "
                     "the evaluations that picked it)") if best else ""
        if summary["test"]:
            t = summary["test"]
            best_text += (f" (held-out test: {t['success_rate']:.2f}, 95% Wilson {t['wilson_95'][0]:.2f}–"
                          f"{t['wilson_95'][1]:.2f})")
        state = "stopped" if summary["interrupted"] else "done"
        loss = "-" if summary["final_loss"] is None else summary["final_loss"]
        print(f"{state}: epoch {summary['epoch']}/{summary['epochs']}, loss {loss}{best_text}; "
              f"checkpoint {summary['checkpoint']}", file=sys.stdout)
        if summary["cut_short"]:
            print(describe_cut_short(summary["cut_short"]))
    return 130 if summary["interrupted"] else 0


def _ids(ids: list[str], most: int = 6) -> str:
    return ", ".join(ids) if len(ids) <= most else f"{', '.join(ids[:most - 1])}, … {ids[-1]}"


def describe_data(data: dict, resumed: bool = False) -> str:
    """One line: the demos and pairs a run trains on, and the episodes it left out and why."""
    text = (f"{'resuming on' if resumed else 'training on'} {data['demos']} demos ({data['demo_pairs']} pairs) "
            f"of {data['store']}: {_ids(data['demo_ids'])}")
    if data["augmented"]:
        text += f"; + {data['augmented_pairs']} augmented pairs of {data['augmented']}"
    reasons = {"failed": "failed (--include-failed takes them)", "discarded": "discarded",
               "beyond_demos": "beyond --demos", "damaged": "damaged, skipped (--skip-damaged)",
               "damaged_augmented": "damaged augmented, skipped (--skip-damaged)"}
    left = [f"{len(ids)} {reasons.get(reason, reason)} ({_ids(ids)})" for reason, ids in data["left_out"].items()]
    return text + ("; left out: " + "; ".join(left) if left else "; nothing left out")


def describe_cut_short(record: dict) -> str:
    """The finished part of an evaluation Ctrl-C stopped (not logged: no curve point rests on it)."""
    what = "held-out test" if record["event"] == "test" else "evaluation"
    if not record["episodes"]:
        return f"the {what} at epoch {record['epoch']} was stopped before any episode finished"
    lo, hi = record["wilson_95"]
    return (f"the {what} at epoch {record['epoch']} was stopped after {record['episodes']} of {record['planned']} "
            f"episodes: {record['successes']} succeeded ({record['success_rate']:.2f}, 95% Wilson {lo:.2f}–{hi:.2f}); "
            "not logged")
