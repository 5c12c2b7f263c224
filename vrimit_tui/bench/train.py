"""``vrimit bench train``: BC epochs/s of the training core against a plain ``DataLoader`` loop, side by side.

Both train the same 2×256 MLP with Adam (lr 1e-3) on the same ~550 normalised pairs (toy reach
demos, the size of 10 demos) in minibatches of 64. The machine is shared, so the two alternate in
rounds and the bench reports the median of the per-round rates as well as the totals; the fast
loop runs the full 10^4 epochs the target speaks of, the plain one a tenth of them by default.
"""

from __future__ import annotations

import argparse
import itertools
import statistics
import time

from vrimit_tui.cli.args import int_in

NAME = "train"
HELP = "BC training speed: the training core vs a plain DataLoader loop of the same model (epochs/s, ratio)"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--epochs", type=int_in(1, 1_000_000, "epochs"), default=10_000,
                        help="epochs of the training core (10000)")
    parser.add_argument("--baseline-epochs", type=int_in(1, 1_000_000, "baseline epochs"), default=1_000,
                        help="epochs of the plain DataLoader loop (1000; its rate is what counts)")
    parser.add_argument("--pairs", type=int_in(16, 1_000_000, "pairs"), default=550, help="training pairs (550)")
    parser.add_argument("--batch-size", type=int_in(1, 100_000, "batch size"), default=64)
    parser.add_argument("--threads", type=int_in(1, 64, "threads"), default=1, help="torch threads for both (1)")
    parser.add_argument("--members", type=int_in(1, 64, "members"), default=1,
                        help="ensemble members of the training core (1; epochs/s is per whole ensemble)")
    parser.add_argument("--rounds", type=int_in(1, 1000, "rounds"), default=5, help="alternating rounds (5)")


def _baseline(x, t, hidden: tuple[int, ...], batch_size: int, seed: int):
    """A plain loop: nn.Sequential, DataLoader(shuffle=True), Adam, autograd."""
    import torch
    from torch.utils.data import DataLoader, TensorDataset

    torch.manual_seed(seed)
    sizes = (x.shape[1], *hidden, t.shape[1])
    layers: list[torch.nn.Module] = []
    for k, (a, b) in enumerate(itertools.pairwise(sizes)):
        layers.append(torch.nn.Linear(a, b))
        if k < len(sizes) - 2:
            layers.append(torch.nn.ReLU())
    model = torch.nn.Sequential(*layers)
    opt = torch.optim.Adam(model.parameters(), lr=1e-3)
    loader = DataLoader(TensorDataset(x, t), batch_size=batch_size, shuffle=True)

    def run(epochs: int) -> float:
        total = 0.0
        for _ in range(epochs):
            total = 0.0
            for xb, tb in loader:
                opt.zero_grad()
                loss = ((model(xb) - tb) ** 2).sum(dim=1).mean()
                loss.backward()
                opt.step()
                total += loss.item() * xb.shape[0]
        return total / x.shape[0]

    return run


def _split(total: int, rounds: int) -> list[int]:
    base, extra = divmod(total, rounds)
    return [base + (1 if k < extra else 0) for k in range(rounds)]


def run(args: argparse.Namespace) -> dict:
    import numpy as np
    import torch

    from vrimit_tui.learning.toy import ToyReach
    from vrimit_tui.learning.train import ModelTrainer, TrainConfig, configure_torch

    toy = ToyReach()
    demos = toy.demos(args.pairs // 30 + 1, seed=0)  # a toy demo holds at least 32 pairs
    ends = np.cumsum([len(s) for s, _ in demos])
    n_demos = int(np.searchsorted(ends, args.pairs) + 1)
    s_all = np.vstack([s for s, _ in demos])[: args.pairs]
    a_all = np.vstack([a for _, a in demos])[: args.pairs]
    config = TrainConfig(epochs=args.epochs, batch_size=args.batch_size, threads=args.threads, members=args.members)
    lo, hi = toy.action_bounds
    fast = ModelTrainer.create("bc", s_all, a_all, toy.state_names, toy.action_names, config, lo, hi)
    configure_torch(args.threads)
    plain = _baseline(fast.fitter.inputs, fast.fitter.targets, config.hidden, args.batch_size, config.seed)

    fast_s, base_s, fast_cpu, base_cpu = [], [], 0.0, 0.0
    fast_chunks, base_chunks = _split(args.epochs, args.rounds), _split(args.baseline_epochs, args.rounds)
    fast_loss = base_loss = float("nan")
    for n_fast, n_base in zip(fast_chunks, base_chunks, strict=True):
        t0, c0 = time.perf_counter(), time.process_time()
        fast_loss = float(fast.train(n_fast).mean())
        t1, c1 = time.perf_counter(), time.process_time()
        base_loss = plain(n_base)
        t2, c2 = time.perf_counter(), time.process_time()
        fast_s.append(t1 - t0)
        base_s.append(t2 - t1)
        fast_cpu += c1 - c0
        base_cpu += c2 - c1

    fast_rates = [n / s for n, s in zip(fast_chunks, fast_s, strict=True) if n]
    base_rates = [n / s for n, s in zip(base_chunks, base_s, strict=True) if n]
    fast_eps, base_eps = statistics.median(fast_rates), statistics.median(base_rates)
    fast_total = sum(fast_s)
    return {
        "pairs": int(s_all.shape[0]),
        "demos": n_demos,
        "batch_size": args.batch_size,
        "steps_per_epoch": fast.fitter.steps_per_epoch,
        "hidden": list(config.hidden),
        "members": args.members,
        "threads": args.threads,
        "torch": torch.__version__,
        "rounds": args.rounds,
        "fast": {
            "epochs": args.epochs,
            "seconds": round(fast_total, 2),
            "cpu_seconds": round(fast_cpu, 2),
            "epochs_per_s_median": round(fast_eps, 1),
            "epochs_per_s_per_round": [round(r, 1) for r in fast_rates],
            "seconds_per_10k_epochs": round(1e4 / fast_eps, 1),
            "final_train_loss": round(fast_loss, 6),
        },
        "baseline_dataloader": {
            "epochs": args.baseline_epochs,
            "seconds": round(sum(base_s), 2),
            "cpu_seconds": round(base_cpu, 2),
            "epochs_per_s_median": round(base_eps, 1),
            "epochs_per_s_per_round": [round(r, 1) for r in base_rates],
            "seconds_per_10k_epochs": round(1e4 / base_eps, 1),
            "final_train_loss": round(base_loss, 6),
        },
        "speedup_median": round(fast_eps / base_eps, 2),
        "speedup_cpu_time": round((base_cpu / args.baseline_epochs) / (fast_cpu / args.epochs), 2),
        "targets": {
            "10k_epochs_within_60_s": bool(1e4 / fast_eps <= 60.0),
        },
    }
