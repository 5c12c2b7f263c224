"""``vrimit augment``: the paper's two-stage demo augmentation into a store of its own."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from vrimit_tui.cli.args import float_in, int_in
from vrimit_tui.cli.commands.train import (
    add_progress_file_argument,
    add_skip_damaged_argument,
    add_training_arguments,
    training_config,
)
from vrimit_tui.tasks.registry import TASK_NAMES

NAME = "augment"
HELP = "train BC and IBC on the demos of a task, then draw new state-action pairs into an augmented store"


def note_skipped(skipped: list[str]) -> None:
    """Say on stderr how many damaged demos were left out, and which."""
    if skipped:
        print(f"vrimit: note: skipped {len(skipped)} damaged episode(s): {', '.join(skipped)} "
              "(`vrimit demos verify` says what is wrong with them)", file=sys.stderr)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--store", required=True, type=Path, help="demo store to augment")
    parser.add_argument("--task", required=True, choices=TASK_NAMES, help="task of the demos")
    parser.add_argument("--per-state", type=int_in(1, 1000, "per state"), default=4, metavar="K",
                        help="new pairs drawn per demo state (4)")
    parser.add_argument("--std-scale", type=float_in(0.0, 10.0, "std scale"), default=1.0,
                        help="scale of the IBC std when sampling new states (1)")
    parser.add_argument("--out", type=Path, default=None,
                        help="store of the augmented pairs (default: STEM-augmented.zarr beside the demo "
                             "store STEM.zarr)")
    parser.add_argument("--checkpoint", type=Path, default=None,
                        help="stage-1 checkpoint of BC and IBC (default: OUT's stem + -stage1.pt, beside it)")
    parser.add_argument("--demos", type=int_in(1, 1_000_000, "demos"), default=None,
                        help="use the first N kept demos (default: all)")
    parser.add_argument("--include-failed", action="store_true", help="also use demos marked failed")
    add_skip_damaged_argument(parser)
    add_training_arguments(parser, epochs_default=10_000, epochs_help="; with --resume: the stage-1 run's own")
    parser.add_argument("--checkpoint-every", type=int_in(1, 10_000_000, "checkpoint every"), default=500,
                        metavar="K", help="write the stage-1 checkpoint every K epochs (500)")
    parser.add_argument("--resume", action="store_true", help="continue stage 1 from --checkpoint")
    parser.add_argument("--replace", action="store_true",
                        help="discard augmented pairs already drawn from these demos in --out")
    parser.add_argument("--json", action="store_true", help="print one JSON report on stdout")
    add_progress_file_argument(parser)


def run(args: argparse.Namespace) -> int:
    from rich.console import Console
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

    from vrimit_tui.jobs.progress import ProgressLog
    from vrimit_tui.learning.augment import AugmentConfig, AugmentJob, AugmentJobConfig
    from vrimit_tui.learning.train import deferred_interrupt

    out = args.out or args.store.with_name(f"{args.store.stem}-augmented.zarr")
    checkpoint = args.checkpoint or out.with_name(f"{out.stem}-stage1.pt")
    config = AugmentJobConfig(
        store=args.store, task=args.task, out=out, checkpoint=checkpoint, demos=args.demos,
        include_failed=args.include_failed, train=training_config(args),
        augment=AugmentConfig(per_state=args.per_state, std_scale=args.std_scale, seed=args.seed),
        checkpoint_every=args.checkpoint_every, replace=args.replace, skip_damaged=args.skip_damaged,
    )
    job = AugmentJob(config, resume=args.resume, epochs=args.epochs)
    note_skipped(list(job.demos.skipped_damaged))
    columns = (TextColumn("[bold]{task.description}"), BarColumn(), MofNCompleteColumn(),
               TextColumn("BC {task.fields[bc]}  IBC {task.fields[ibc]}"), TimeElapsedColumn())
    log = ProgressLog(args.progress_file)
    with Progress(*columns, console=Console(stderr=True)) as progress, deferred_interrupt() as stop, log:
        bar = progress.add_task("stage 1: BC + IBC", total=job.epochs, completed=job.bc.epoch, bc="–", ibc="–")

        def on_epoch(epoch: int, bc_loss: float, ibc_loss: float) -> None:
            progress.update(bar, completed=epoch, bc=f"{bc_loss:.5f}", ibc=f"{ibc_loss:.3f}")
            log("stage1", epoch, job.epochs, loss=bc_loss, ibc_loss=ibc_loss)

        finished = job.run_stage1(stop, on_epoch)
        if finished:
            log("augment", 0, 1)
    if not finished:
        print(f"stopped at stage-1 epoch {job.bc.epoch}/{job.epochs}; continue with --resume "
              f"(checkpoint {checkpoint})")
        return 130
    print(f"stage 2: drawing {args.per_state} pairs per demo state into {out}", file=sys.stderr, flush=True)
    report = job.augment()
    with ProgressLog(args.progress_file) as done:
        done("augment", 1, 1, augmented_pairs=report["augmented_pairs"])
    if args.json:
        print(json.dumps(report))
    else:
        joint = report["joint_deviation_l2_rad"]
        print(f"{report['augmented_pairs']} augmented pairs from {report['demo_pairs']} demo pairs of "
              f"{report['demos']} demos → {out}; new states lie {joint.get('p50', 0):.4f} rad (median, "
              f"p95 {joint.get('p95', 0):.4f}) from their demo state in joint space, all within the limits: "
              f"{report['within_bounds']}")
    return 0
