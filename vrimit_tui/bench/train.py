"""``vrimit bench train``: BC epochs/s of the training core against two torch loops of the same model, side by side.

All three train the same 2×256 MLP with Adam (lr 1e-3) on the same ~550 normalised pairs (toy
reach demos, the size of 10 demos) in minibatches of 64: the training core; a plain idiomatic
torch loop that gets every trick torch offers (the fair reference); and the ``DataLoader`` loop
many users write. The machine is shared, so the three alternate in rounds and the bench reports
the median of the per-round rates as well as the totals; the training core runs the full 10^4
epochs the target speaks of, each baseline a tenth of them by default.
"""

from __future__ import annotations

import argparse
import itertools
import statistics
import time

from vrimit_tui.cli.args import int_in

NAME = "train"
HELP = "BC training speed: the training core vs a fair torch loop and a DataLoader loop of the same model (epochs/s)"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--epochs", type=int_in(1, 1_000_000, "epochs"), default=10_000,
                        help="epochs of the training core (10000)")
    parser.add_argument("--baseline-epochs", type=int_in(1, 1_000_000, "baseline epochs"), default=1_000,
                        help="epochs of each baseline loop (1000; their rates are what counts)")
    parser.add_argument("--pairs", type=int_in(16, 1_000_000, "pairs"), default=550, help="training pairs (550)")
    parser.add_argument("--batch-size", type=int_in(1, 100_000, "batch size"), default=64,
                        help="minibatch size of the plain loops measured as references (64)")
    parser.add_argument("--threads", type=int_in(1, 64, "threads"), default=1, help="torch threads for both (1)")
    parser.add_argument("--members", type=int_in(1, 64, "members"), default=1,
                        help="ensemble members of the training core (1; epochs/s is per whole ensemble)")
    parser.add_argument("--rounds", type=int_in(1, 1000, "rounds"), default=5, help="alternating rounds (5)")


def _mlp(n_in: int, hidden: tuple[int, ...], n_out: int, seed: int):
    """The model both baselines train: ``nn.Sequential`` of Linear + ReLU, seeded."""
    import torch

    torch.manual_seed(seed)
    sizes = (n_in, *hidden, n_out)
    layers: list[torch.nn.Module] = []
    for k, (a, b) in enumerate(itertools.pairwise(sizes)):
        layers.append(torch.nn.Linear(a, b))
        if k < len(sizes) - 2:
            layers.append(torch.nn.ReLU())
    return torch.nn.Sequential(*layers)


def _dataloader_loop(x, t, hidden: tuple[int, ...], batch_size: int, seed: int):
    """What many users write: DataLoader(shuffle=True), Adam, autograd, ``loss.item()`` every step."""
    import torch
    from torch.utils.data import DataLoader, TensorDataset

    model = _mlp(x.shape[1], hidden, t.shape[1], seed)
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


def _torch_loop(x, t, hidden: tuple[int, ...], batch_size: int, seed: int):
    """The fair reference: the same model in plain idiomatic torch with what the training core gets for free
    from torch itself: one ``randperm`` per epoch and slices of it, no per-step ``.item()``, denormals flushed
    while training, ``Adam(fused=True)``. Only the hand-written backward pass and the flat Adam differ."""
    import torch

    from vrimit_tui.learning.train import flushed_denormals

    model = _mlp(x.shape[1], hidden, t.shape[1], seed)
    opt = torch.optim.Adam(model.parameters(), lr=1e-3, fused=True)
    generator = torch.Generator().manual_seed(seed)
    n = x.shape[0]

    def run(epochs: int) -> float:
        total = torch.zeros(())
        with flushed_denormals():
            for _ in range(epochs):
                order = torch.randperm(n, generator=generator)
                xs, ts = x[order], t[order]
                total = torch.zeros(())
                for start in range(0, n, batch_size):
                    xb, tb = xs[start : start + batch_size], ts[start : start + batch_size]
                    opt.zero_grad(set_to_none=True)
                    loss = ((model(xb) - tb) ** 2).sum(dim=1).mean()
                    loss.backward()
                    opt.step()
                    total += loss.detach() * xb.shape[0]
        return float(total) / n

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
    x, t = fast.fitter.inputs, fast.fitter.targets
    loops = {
        "fast": (lambda n: float(fast.train(n).mean()), _split(args.epochs, args.rounds)),
        "baseline_torch": (_torch_loop(x, t, config.hidden, args.batch_size, config.seed),
                           _split(args.baseline_epochs, args.rounds)),
        "baseline_dataloader": (_dataloader_loop(x, t, config.hidden, args.batch_size, config.seed),
                                _split(args.baseline_epochs, args.rounds)),
    }
    wall = {name: [] for name in loops}
    cpu = dict.fromkeys(loops, 0.0)
    loss = dict.fromkeys(loops, float("nan"))
    for k in range(args.rounds):  # alternating, so every loop sees the same machine
        for name, (train, chunks) in loops.items():
            t0, c0 = time.perf_counter(), time.process_time()
            loss[name] = train(chunks[k]) if chunks[k] else loss[name]
            wall[name].append(time.perf_counter() - t0)
            cpu[name] += time.process_time() - c0

    def report(name: str) -> dict:
        chunks = loops[name][1]
        rates = [n / s for n, s in zip(chunks, wall[name], strict=True) if n]
        median = statistics.median(rates)
        return {"epochs": sum(chunks), "seconds": round(sum(wall[name]), 2), "cpu_seconds": round(cpu[name], 2),
                "epochs_per_s_median": round(median, 1), "epochs_per_s_per_round": [round(r, 1) for r in rates],
                "seconds_per_10k_epochs": round(1e4 / median, 1),
                "cpu_ms_per_epoch": round(cpu[name] / sum(chunks) * 1e3, 3), "final_train_loss": round(loss[name], 6)}

    reports = {name: report(name) for name in loops}
    fast_report = reports["fast"]

    def speedup(baseline: str) -> dict:
        base = reports[baseline]
        return {"median": round(fast_report["epochs_per_s_median"] / base["epochs_per_s_median"], 2),
                "cpu_time": round(base["cpu_ms_per_epoch"] / fast_report["cpu_ms_per_epoch"], 2)}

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
        **reports,
        "speedup": {"vs_torch_loop": speedup("baseline_torch"), "vs_dataloader": speedup("baseline_dataloader")},
        "notes": {
            "baseline_torch": "the fair reference: the same nn.Sequential, randperm slicing, no per-step .item(), "
                              "denormals flushed, Adam(fused=True)",
            "baseline_dataloader": "what many users write: DataLoader(shuffle=True), Adam, loss.item() every step",
        },
        "targets": {
            "10k_epochs_within_60_s": fast_report["seconds_per_10k_epochs"] <= 60.0,
        },
    }
