"""``vrimit bench fig4``: the paper's Figure 4 — pure BC vs BC + augmentation — with the controls it lacks.

Same demos (default: 10 collected by the scripted operator), same seeds, closed-loop evaluation
every K epochs; plus pure BC at equal gradient steps, several seeds, a sweep over the number of
demos, and a held-out test of each run's chosen checkpoint. Curves go to OUT/fig4.json and
OUT/fig4.png; a killed bench resumes where it stopped. With ``--backend ray`` every cell
(arm x seed x number of demos) is a Ray task.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from vrimit_tui.cli.args import float_in, int_in, int_list_in
from vrimit_tui.cli.backend import add_backend_arguments, backend_from_args
from vrimit_tui.cli.commands.train import add_training_arguments, training_config
from vrimit_tui.tasks.registry import TASK_NAMES

NAME = "fig4"
HELP = "Figure 4: success vs epochs of pure BC and BC + augmentation (+ equal gradient steps, seeds, demo sweep)"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--task", required=True, choices=TASK_NAMES, help="task of the demos")
    parser.add_argument("--store", type=Path, default=None,
                        help="demo store (default: OUT/demos, collected by the scripted operator as needed)")
    parser.add_argument("--demos", type=int_list_in(1, None, "numbers of demos"), default=(10,), metavar="N[,N…]",
                        help="numbers of demos to compare on, e.g. 10,25,50 (10)")
    parser.add_argument("--seeds", type=int_list_in(0, None, "seeds"), default=(0,), metavar="S[,S…]",
                        help="training seeds (0)")
    parser.add_argument("--eval-every", type=int_in(1, 10_000_000, "eval every"), default=250, metavar="K",
                        help="evaluate every K epochs (250)")
    parser.add_argument("--episodes", type=int_in(1, 100_000, "episodes"), default=100,
                        help="rollouts per evaluation (100)")
    parser.add_argument("--test-episodes", type=int_in(0, 100_000, "test episodes"), default=None, metavar="N",
                        help="held-out rollouts of each run's chosen checkpoint (best.pt) once trained, on seeds no "
                             "evaluation uses (default: --episodes; 0 = none)")
    parser.add_argument("--per-state", type=int_in(1, 1000, "per state"), default=4, metavar="K",
                        help="augmented pairs per demo state (4)")
    parser.add_argument("--std-scale", type=float_in(0.0, 10.0, "std scale"), default=1.0,
                        help="scale of the IBC std when sampling new states (1)")
    parser.add_argument("--stage1-epochs", type=int_in(1, 10_000_000, "stage-1 epochs"), default=10_000,
                        help="epochs of BC and IBC in stage 1 (10000, the paper's)")
    parser.add_argument("--no-equal-steps", action="store_true", help="skip pure BC at equal gradient steps")
    parser.add_argument("--arms", type=_arms, default=(), metavar="ARM[,ARM…]",
                        help="arms beside the paper's three, each pure BC at pure BC's gradient steps: "
                             "bc_hindsight, bc_yaw, bc_hindsight_yaw, bc_state_noise (none)")
    parser.add_argument("--eval-seed", type=int_in(0, None, "eval seed"), default=0,
                        help="evaluation seeds start at 1000000 + this, held-out test seeds at 2000000 + this (0)")
    parser.add_argument("--threshold", type=float_in(0.01, 1.0, "threshold"), default=0.9,
                        help="success rate to report the epochs to (0.9)")
    parser.add_argument("--workers", type=int_in(1, 64, "workers"), default=None,
                        help="evaluation worker processes, or the CPUs of a private Ray instance (default: one per "
                             "core)")
    add_backend_arguments(parser)
    parser.add_argument("--out", type=Path, default=None,
                        help="output folder (default $VRIMIT_RUNS or runs/, then fig4-TASK)")
    add_training_arguments(parser, epochs_default=2500)


def _arms(text: str) -> tuple[str, ...]:
    from vrimit_tui.learning.fig4 import EXTRA_ARMS

    names = tuple(n.strip() for n in text.split(",") if n.strip())
    bad = [n for n in names if n not in EXTRA_ARMS]
    if bad:
        raise argparse.ArgumentTypeError(f"unknown arm {bad[0]!r}; choose from {', '.join(EXTRA_ARMS)}")
    return names


def run(args: argparse.Namespace) -> dict:
    from vrimit_tui.evaluation.parallel import default_workers
    from vrimit_tui.learning.fig4 import Fig4Config, run_fig4
    from vrimit_tui.paths import runs_root

    config = Fig4Config(
        task=args.task, out=args.out or runs_root() / f"fig4-{args.task}", store=args.store, demos=args.demos,
        seeds=args.seeds, epochs=args.epochs, eval_every=args.eval_every, episodes=args.episodes,
        per_state=args.per_state, std_scale=args.std_scale, stage1_epochs=args.stage1_epochs,
        equal_steps=not args.no_equal_steps, extra_arms=args.arms, eval_seed=args.eval_seed, threshold=args.threshold,
        workers=args.workers or default_workers(),
        test_episodes=args.episodes if args.test_episodes is None else args.test_episodes, train=training_config(args),
    )
    with backend_from_args(args, config.workers) as backend:
        return run_fig4(config, log=lambda message: print(f"fig4: {message}", file=sys.stderr, flush=True),
                        backend=backend)
