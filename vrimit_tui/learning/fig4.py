"""The Figure 4 reproduction: pure BC against BC + the paper's augmentation, on the same demos and seeds.

For each number of demos and each seed, three runs of ``vrimit train`` (``run.TrainRun``), all
evaluated by closed-loop rollouts every K epochs:

- ``bc``: BC on the demos (the paper's pure BC);
- ``bc_aug``: stage 1 and 2 of ``vrimit augment`` (``augment.AugmentJob``) on the same demos, then
  BC on demos + augmented pairs with the same seed (the paper's proposed method);
- ``bc_equal_steps``: pure BC again, run and evaluated at the *gradient steps* of ``bc_aug``'s
  evaluations. An augmented epoch holds (1 + k)× the pairs, hence (1 + k)× the Adam steps, so
  "fewer epochs" alone cannot tell a real effect from a bigger epoch; this run can.

Each arm for one number of demos and one seed is a *cell*, a job of its own on a backend
(``evaluation.backends``: this machine, or a Ray task; the equal-steps arm needs no result of the
other two, since an augmented epoch always holds (1 + k)x the demo pairs). Everything lives in the
output folder: one sub-folder per demos and seed holding the arms' run folders (resumable on this
machine: a killed bench picks up where it stopped) and a record of each finished cell, which a
restarted bench does not run again; ``fig4.json`` (curves and summary, rewritten as each cell
finishes with ``complete`` false until the last) and ``fig4.png`` (the plot, drawn at the end).

Each run's chosen checkpoint (``best.pt``, its highest evaluation) is then rolled out on held-out
seeds: the highest of several evaluations on the same seeds flatters what it picked.
"""

from __future__ import annotations

import json
import math
import subprocess
import sys
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from vrimit_tui.errors import ConfigError
from vrimit_tui.learning.augment import AugmentConfig, AugmentJob, AugmentJobConfig
from vrimit_tui.learning.data import load_demos
from vrimit_tui.learning.errors import DataError
from vrimit_tui.learning.results import FIG4_JSON, FIG4_LABELS, FIG4_PNG, read_metrics
from vrimit_tui.learning.run import CHECKPOINT_NAME, RunConfig, TrainRun
from vrimit_tui.learning.train import TrainConfig, relabelled
from vrimit_tui.store.fsio import atomic_write_bytes

if TYPE_CHECKING:
    from vrimit_tui.evaluation.backends import Backend

CONDITIONS: tuple[str, ...] = ("bc", "bc_aug", "bc_equal_steps")
EXTRA_ARMS: dict[str, dict[str, Any]] = {
    "bc_hindsight": {"hindsight": 4},
    "bc_yaw": {"yaw_copies": 4},
    "bc_hindsight_yaw": {"hindsight": 4, "yaw_copies": 2},
    "bc_state_noise": {"state_noise_rad": 0.02},
}
"""Arms beyond the paper's (``--arms``): pure BC with these training settings on top of the bench's, trained
and evaluated at pure BC's gradient steps (an arm with more pairs per epoch runs proportionally fewer epochs)."""
ARMS: tuple[str, ...] = CONDITIONS + tuple(EXTRA_ARMS)
PAPER_CLAIMS = {
    "reach": "both pure BC and BC + augmentation reach a task-completing policy; augmentation gets there faster",
    "pick_place": "pure BC shows no improvement in 2500 epochs; BC + augmentation completes the task by 1750",
}


@dataclass(frozen=True)
class Fig4Config:
    """What the bench compares, on which demos, and how often it looks."""

    task: str
    out: Path
    store: Path | None = None
    """Demo store; None = ``OUT/demos``, filled by the scripted operator (``vrimit collect``) as needed."""
    demos: tuple[int, ...] = (10,)
    """Numbers of demos to sweep (the first N kept demos of the store)."""
    seeds: tuple[int, ...] = (0,)
    epochs: int = 2500
    eval_every: int = 250
    episodes: int = 100
    per_state: int = 4
    std_scale: float = 1.0
    stage1_epochs: int = 10_000
    """Epochs of BC and IBC in stage 1 (the paper: up to 10^4)."""
    equal_steps: bool = True
    extra_arms: tuple[str, ...] = ()
    """Arms of ``EXTRA_ARMS`` to run beside the paper's three."""
    eval_seed: int = 0
    """Evaluation seeds start at 1000000 + this, held-out test seeds at 2000000 + this (as ``train --eval-seed``)."""
    threshold: float = 0.9
    """Success rate whose first crossing is reported as "epochs to reach"."""
    workers: int = 1
    test_episodes: int = 100
    """Held-out rollouts of each run's chosen checkpoint (``best.pt``) once it is trained (0: none). Its
    evaluations picked it, so their maximum flatters it; the held-out seeds did not."""
    train: TrainConfig = field(default_factory=TrainConfig)
    """Network and optimiser of every BC (and stage-1) run; epochs and seed are set per run."""

    def __post_init__(self) -> None:
        if not self.demos or any(not isinstance(n, int) or n < 1 for n in self.demos):
            raise ConfigError(f"numbers of demos must be integers >= 1, got {list(self.demos)}")
        if not self.seeds or any(not isinstance(s, int) or s < 0 for s in self.seeds):
            raise ConfigError(f"seeds must be integers >= 0, got {list(self.seeds)}")
        for name in ("epochs", "eval_every", "episodes", "stage1_epochs"):
            value = getattr(self, name)
            if not isinstance(value, int) or value < 1:
                raise ConfigError(f"fig4 {name} must be an integer >= 1, got {value}")
        if not isinstance(self.test_episodes, int) or self.test_episodes < 0:
            raise ConfigError(f"fig4 test episodes must be an integer >= 0, got {self.test_episodes}")
        if not 0 < self.threshold <= 1:
            raise ConfigError(f"threshold must be in (0, 1], got {self.threshold}")
        unknown = [a for a in self.extra_arms if a not in EXTRA_ARMS]
        if unknown:
            raise ConfigError(f"unknown fig4 arm {unknown[0]!r}; the extra arms are {', '.join(EXTRA_ARMS)}")
        if not isinstance(self.eval_seed, int) or self.eval_seed < 0:
            raise ConfigError(f"fig4 eval seed must be an integer >= 0, got {self.eval_seed}")
        if self.train.chunk > 1:
            raise ConfigError("fig4 compares single-step BC, as the paper's: augmented pairs carry one action, "
                              "so action chunks cannot be trained on them (with --preset strong, add --chunk 1)")


def ensure_demos(store: Path, task: str, n: int, seed: int = 0) -> None:
    """Make ``store`` hold at least ``n`` usable demos of ``task``, recording the missing ones with
    ``vrimit collect`` (the scripted operator through the full pipeline), in a child process."""
    have = 0
    if store.exists():
        try:
            have = len(load_demos(store, task).episode_ids)
        except DataError:
            have = 0
    if have >= n:
        return
    cmd = [sys.executable, "-m", "vrimit_tui", "collect", "--task", task, "--episodes", str(n - have),
           "--store", str(store), "--seed", str(seed + have), "--json"]
    done = subprocess.run(cmd, capture_output=True, text=True, check=False)
    if done.returncode != 0:
        raise DataError(f"collecting {task} demos failed: {done.stderr.strip().splitlines()[-1:]}")
    if len(load_demos(store, task).episode_ids) < n:
        raise DataError(f"{store} still holds fewer than {n} usable {task} demos after collecting "
                        "(some demos failed their task)")


def _train(run_dir: Path, config: RunConfig, test_episodes: int,
           backend: Backend | None) -> tuple[TrainRun, dict[str, Any]]:
    """Train (or finish) one run and give its chosen checkpoint a held-out test, unless the run folder
    already holds that test; returns the run and its part of the cell: the curve comes later."""
    session = TrainRun(replace(config, out=run_dir), resume=(run_dir / CHECKPOINT_NAME).exists(),
                       epochs=config.train.epochs, backend=backend)
    session.run()
    evals, test = read_metrics(run_dir)
    chosen = session.best["epoch"] if session.best else session.trainer.epoch
    if test_episodes and (test is None or test["epoch"] != chosen or test["episodes"] != test_episodes):
        test = session.test(episodes=test_episodes)
    arm: dict[str, Any] = {"pairs": session.trainer.fitter.n_pairs, "evals": evals}
    if test_episodes:
        arm["held_out"] = {k: test[k] for k in ("epoch", "success_rate", "wilson_95", "episodes", "seeds")}
    return session, arm


def first_crossing(curve: list[dict[str, Any]], threshold: float, key: str = "epoch") -> int | None:
    """The first ``key`` (epoch or steps) at which success reached ``threshold``, else None."""
    for point in curve:
        if point["success_rate"] >= threshold:
            return int(point[key])
    return None


def _arm(arm: dict[str, Any], steps_per_epoch: int) -> dict[str, Any]:
    """One condition's entry of a cell: pairs, steps per epoch, the evaluation curve and the held-out test."""
    curve = [{"epoch": e["epoch"], "steps": e["epoch"] * steps_per_epoch, "success_rate": e["success_rate"],
              "wilson_95": e["wilson_95"]} for e in arm["evals"]]
    out = {"pairs": arm["pairs"], "steps_per_epoch": steps_per_epoch, "curve": curve}
    if "held_out" in arm:
        out["held_out"] = arm["held_out"] | {"steps": arm["held_out"]["epoch"] * steps_per_epoch}
    return out


@dataclass(frozen=True)
class Cell:
    """One task of the bench: one arm (condition), trained and evaluated on ``demos`` demos with ``seed``."""

    demos: int
    seed: int
    arm: str

    @property
    def folder(self) -> str:
        """The sub-folder of the output folder that the three arms of these demos and seed share."""
        return f"n{self.demos}-seed{self.seed}"

    @property
    def key(self) -> str:
        return f"{self.folder}/{self.arm}"


def plan_cells(config: Fig4Config) -> list[Cell]:
    """Every cell of the bench, in the order of its results: demos, then seed, then arm."""
    arms = (CONDITIONS if config.equal_steps else CONDITIONS[:2]) + tuple(config.extra_arms)
    return [Cell(n, seed, arm) for n in config.demos for seed in config.seeds for arm in arms]


def _steps_per_epoch(pairs: int, batch_size: int) -> int:
    return -(-pairs // batch_size)


def run_cell(config: Fig4Config, cell: Cell, store: Path, out: Path, backend: Backend | None = None) -> dict[str, Any]:
    """Train and evaluate one arm in ``out`` (the cell's folder, resumed where a run stopped); its curve and
    wall time, and for ``bc_aug`` the augmentation report. Evaluations run on ``backend`` (default: this machine)."""
    n, seed = cell.demos, cell.seed
    t0 = time.perf_counter()
    base = replace(config.train, seed=seed)
    run = RunConfig(store=store, task=config.task, out=out, demos=n, eval_every=config.eval_every,
                    eval_episodes=config.episodes, eval_seed=config.eval_seed, workers=config.workers,
                    checkpoint_every=config.eval_every, train=replace(base, epochs=config.epochs))
    result: dict[str, Any] = {}
    if cell.arm == "bc":
        bc, arm = _train(out / "bc", run, config.test_episodes, backend)
        result["bc"] = _arm(arm, bc.trainer.fitter.steps_per_epoch)
    elif cell.arm == "bc_aug":
        report_path = out / "augment_report.json"
        if not report_path.exists():
            job = AugmentJob(AugmentJobConfig(
                store=store, task=config.task, out=out / "augmented", checkpoint=out / "stage1.pt", demos=n,
                train=replace(base, epochs=config.stage1_epochs),
                augment=AugmentConfig(per_state=config.per_state, std_scale=config.std_scale, seed=seed),
                checkpoint_every=max(1, config.stage1_epochs // 4), replace=True,
            ), resume=(out / "stage1.pt").exists(), epochs=config.stage1_epochs)
            job.run_stage1()
            report = job.augment()
            report.pop("augmented_episode_ids")
            atomic_write_bytes(report_path, json.dumps(report).encode(), durable=False)
        result["augmentation"] = json.loads(report_path.read_text(encoding="utf-8"))
        aug, arm = _train(out / "bc_aug", replace(run, augmented=out / "augmented"), config.test_episodes, backend)
        result["bc_aug"] = _arm(arm, aug.trainer.fitter.steps_per_epoch)
    elif cell.arm == "bc_equal_steps":
        # An augmented epoch holds the demo pairs and per_state new pairs for each: (1 + k)x the pairs.
        pairs = load_demos(store, config.task, demos=n).n_pairs
        spe_bc = _steps_per_epoch(pairs, base.batch_size)
        ratio = _steps_per_epoch(pairs * (1 + config.per_state), base.batch_size) / spe_bc
        every = max(1, round(config.eval_every * ratio))
        equal_run = replace(run, eval_every=every, checkpoint_every=every,
                            train=replace(run.train, epochs=every * (config.epochs // config.eval_every)))
        _, arm = _train(out / "bc_equal_steps", equal_run, config.test_episodes, backend)
        result["bc_equal_steps"] = _arm(arm, spe_bc) | {"pairs": pairs, "epoch_ratio": round(ratio, 4)}
    elif cell.arm in EXTRA_ARMS:
        demos = load_demos(store, config.task, demos=n)
        spe_bc = _steps_per_epoch(demos.n_pairs, base.batch_size)
        train = replace(base, **EXTRA_ARMS[cell.arm])
        spe = _steps_per_epoch(_relabelled_pairs(demos, train), base.batch_size)
        every = max(1, round(config.eval_every * spe_bc / spe))
        arm_run = replace(run, eval_every=every, checkpoint_every=every,
                          train=replace(train, epochs=every * (config.epochs // config.eval_every)))
        session, arm = _train(out / cell.arm, arm_run, config.test_episodes, backend)
        result[cell.arm] = _arm(arm, session.trainer.fitter.steps_per_epoch) | {"epoch_ratio": round(spe_bc / spe, 4)}
    else:
        raise ConfigError(f"fig4 arms are {', '.join(ARMS)}, not {cell.arm!r}")
    result[cell.arm]["wall_s"] = round(time.perf_counter() - t0, 1)
    return result


def _relabelled_pairs(demos, train: TrainConfig) -> int:
    """Training pairs of BC on ``demos`` with ``train``'s hindsight and yaw episodes (the trainer's own expansion)."""
    if not (train.hindsight or train.yaw_copies):
        return demos.n_pairs
    return len(relabelled(demos.states, demos.actions, demos.episode_index, demos.state_names, demos.action_names,
                          train, None)[0])


def _cell_job(spec: tuple[Fig4Config, Cell], inputs: dict[str, Path], out: Path, backend: Backend) -> dict[str, Any]:
    """A backend job: one cell (see ``backends.Job``)."""
    config, cell = spec
    return run_cell(config, cell, inputs["store"], out, backend)


def summarize_cells(cells: list[dict[str, Any]], threshold: float) -> dict[str, Any]:
    """Per number of demos and condition: mean success per evaluation, and who reached the threshold when."""
    out: dict[str, Any] = {}
    for n in sorted({c["demos"] for c in cells}):
        group = [c for c in cells if c["demos"] == n]
        per_condition = {}
        for cond in ARMS:
            runs = [c[cond] for c in group if cond in c]
            if not runs:
                continue
            length = min(len(r["curve"]) for r in runs)
            mean = [round(float(np.mean([r["curve"][i]["success_rate"] for r in runs])), 4) for i in range(length)]
            key = "epoch" if cond in ("bc", "bc_aug") else "steps"
            tested = [r["held_out"] for r in runs if "held_out" in r]
            per_condition[cond] = {
                "epochs": [runs[0]["curve"][i]["epoch"] for i in range(length)],
                "steps": [runs[0]["curve"][i]["steps"] for i in range(length)],
                "mean_success": mean,
                "final_mean_success": mean[-1] if mean else None,
                "best_mean_success": max(mean) if mean else None,
                "held_out_mean_success": (round(float(np.mean([t["success_rate"] for t in tested])), 4)
                                          if tested and len(tested) == len(runs) else None),
                "held_out_success": [t["success_rate"] for t in tested],
                "held_out_epochs": [t["epoch"] for t in tested],
                "held_out_episodes": tested[0]["episodes"] if tested else 0,
                f"epochs_to_{threshold:g}": [first_crossing(r["curve"], threshold) for r in runs],
                f"steps_to_{threshold:g}": [first_crossing(r["curve"], threshold, "steps") for r in runs],
                "reached": sum(first_crossing(r["curve"], threshold, key) is not None for r in runs),
                "runs": len(runs),
            }
        out[str(n)] = per_condition
    return out


def _median_or_none(values: list[int | None]) -> float | None:
    """Median over seeds of the epochs (or steps) to the threshold, a seed that never got there counting
    as later than any; None when the median seed never got there."""
    if not values:
        return None
    median = float(np.median([math.inf if v is None else v for v in values]))
    return None if math.isinf(median) else median


SAME_POINT = 0.01
"""Relative gap below which two step counts are the same evaluation point (equal-steps evaluations sit at
whole epochs, so they land a few steps off the augmented run's)."""


def _faster(first: float | None, other: float | None) -> bool | None:
    """Did the run that took ``first`` get there clearly before the one that took ``other`` (None: never)?
    Undecided (None) only when neither got there."""
    if first is None:
        return None if other is None else False
    return other is None or first < other * (1 - SAME_POINT)


def verdict(summary: dict[str, Any], threshold: float) -> dict[str, Any]:
    """Plain answers per number of demos: who reached the threshold, and was augmentation faster
    in epochs (the paper's axis) and in gradient steps (the fair one)."""
    answers = {}
    key_e, key_s = f"epochs_to_{threshold:g}", f"steps_to_{threshold:g}"
    for n, conds in summary.items():
        bc, aug, eq = conds.get("bc"), conds.get("bc_aug"), conds.get("bc_equal_steps")
        row: dict[str, Any] = {}
        if bc and aug:
            e_bc, e_aug = _median_or_none(bc[key_e]), _median_or_none(aug[key_e])
            row |= {
                "bc_reached": f"{bc['reached']}/{bc['runs']}", "bc_aug_reached": f"{aug['reached']}/{aug['runs']}",
                "median_epochs_bc": e_bc, "median_epochs_bc_aug": e_aug,
                "aug_faster_in_epochs": _faster(e_aug, e_bc),
                "final_mean_success_bc": bc["final_mean_success"],
                "final_mean_success_bc_aug": aug["final_mean_success"],
                "held_out_mean_success_bc": bc.get("held_out_mean_success"),
                "held_out_mean_success_bc_aug": aug.get("held_out_mean_success"),
            }
        if aug and eq:
            s_eq, s_aug = _median_or_none(eq[key_s]), _median_or_none(aug[key_s])
            row |= {"median_steps_bc_equal_steps": s_eq, "median_steps_bc_aug": s_aug,
                    "bc_equal_steps_reached": f"{eq['reached']}/{eq['runs']}",
                    "aug_faster_in_steps": _faster(s_aug, s_eq),
                    "final_mean_success_bc_equal_steps": eq["final_mean_success"],
                    "held_out_mean_success_bc_equal_steps": eq.get("held_out_mean_success")}
        for name in EXTRA_ARMS:
            if bc and name in conds:
                row |= _against_bc(name, bc, conds[name])
        answers[n] = row
    return answers


def _pooled(summary_arm: dict[str, Any], episodes: int) -> tuple[float, float] | None:
    """Wilson 95 % interval of the held-out successes pooled over the seeds, or None without a test."""
    from vrimit_tui.evaluation.stats import wilson_interval

    rates = summary_arm.get("held_out_success") or []
    if not rates or not episodes:
        return None
    low, high = wilson_interval(round(sum(r * episodes for r in rates)), episodes * len(rates))
    return round(low, 4), round(high, 4)


def _against_bc(name: str, bc: dict[str, Any], arm: dict[str, Any]) -> dict[str, Any]:
    """An extra arm against pure BC at the same gradient steps, on the held-out test: means, pooled intervals,
    and whether the arm is better by more than the intervals (its lower bound above pure BC's upper one)."""
    ours, theirs = _pooled(arm, arm.get("held_out_episodes", 0)), _pooled(bc, bc.get("held_out_episodes", 0))
    return {f"held_out_mean_success_{name}": arm.get("held_out_mean_success"),
            f"held_out_wilson_95_{name}": ours, "held_out_wilson_95_bc": theirs,
            f"{name}_beats_bc_beyond_intervals": None if ours is None or theirs is None else ours[0] > theirs[1]}


NOTES = {
    "best_mean_success": "selection-biased: the highest of the mean curve's points, chosen on the very evaluations "
                         "it reports, so it flatters; quote held_out_mean_success or final_mean_success",
    "held_out_mean_success": "each run's chosen checkpoint (best.pt, its highest evaluation) rolled out on held-out "
                             "seeds no evaluation used, averaged over the seeds of training",
    "final_mean_success": "the last evaluation, averaged over the seeds of training",
}
"""What the summary's success figures mean; ``fig4.json`` carries them beside the numbers."""


def plot(result: dict[str, Any], path: Path) -> Path:
    """Success vs epochs (bc, bc_aug) and vs gradient steps (bc_equal_steps, bc_aug), one column per N."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.ticker import FuncFormatter

    summary = result["summary"]
    ns = list(summary)
    fig, axes = plt.subplots(2, len(ns), figsize=(5 * len(ns), 7), squeeze=False)
    colours = {"bc": "tab:blue", "bc_aug": "tab:orange", "bc_equal_steps": "tab:green", "bc_hindsight": "tab:red",
               "bc_yaw": "tab:purple", "bc_hindsight_yaw": "tab:brown", "bc_state_noise": "tab:olive"}
    extra = tuple(EXTRA_ARMS)
    for col, n in enumerate(ns):
        rows = (("epochs", ("bc", "bc_aug")), ("steps", ("bc_equal_steps", "bc_aug", *extra)))
        for row, (axis, conds) in enumerate(rows):
            ax = axes[row][col]
            for cond in conds:
                if cond not in summary[n]:
                    continue
                for cell in result["cells"]:
                    if cell["demos"] == int(n) and cond in cell:
                        xs = [p[axis if axis == "steps" else "epoch"] for p in cell[cond]["curve"]]
                        ax.plot(xs, [p["success_rate"] for p in cell[cond]["curve"]], color=colours[cond],
                                alpha=0.25, linewidth=1)
                s = summary[n][cond]
                held = s.get("held_out_mean_success")
                label = FIG4_LABELS[cond] + ("" if held is None else f" (held-out {held:.2f})")
                ax.plot(s[axis], s["mean_success"], color=colours[cond], marker="o", markersize=3, label=label)
            ax.axhline(result["config"]["threshold"], color="grey", linestyle=":", linewidth=1)
            ax.set_ylim(-0.02, 1.02)
            ax.set_xlabel("epoch" if axis == "epochs" else "gradient steps")
            if axis == "steps":
                ax.xaxis.set_major_formatter(FuncFormatter(lambda v, _: f"{v / 1000:g}k"))
            ax.set_ylabel("success rate")
            ax.set_title(f"{result['config']['task']}, {n} demos" + (" (equal steps)" if row else ""))
            ax.legend(loc="lower right", fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


ARM_TITLES = {"bc": "pure BC", "bc_aug": "stage 1 + 2 (augmentation), then BC on demos + augmented pairs",
              "bc_equal_steps": "pure BC at equal gradient steps",
              **{name: f"pure BC with {settings} at pure BC's gradient steps" for name, settings in EXTRA_ARMS.items()}}
CELL_RECORD = "{arm}.cell.json"
"""A finished cell's result beside its run folder (``n10-seed0/bc.cell.json``): what a restarted bench skips."""
_NOT_SETTINGS = ("out", "store", "demos", "seeds", "workers", "threshold", "equal_steps")
"""Settings that choose which cells run or how they are summarised, not what a cell computes."""


def _cell_settings(settings: dict[str, Any]) -> dict[str, Any]:
    """What a cell's result depends on, as it reads back from JSON (tuples as lists)."""
    return json.loads(json.dumps({k: v for k, v in settings.items() if k not in _NOT_SETTINGS}))


def _assemble(plan: list[Cell], done: dict[str, dict[str, Any]]) -> list[dict[str, Any]]:
    """One record per demos and seed with the arms finished so far, in plan order."""
    cells: dict[tuple[int, int], dict[str, Any]] = {}
    for cell in plan:
        if cell.key in done:
            cells.setdefault((cell.demos, cell.seed), {"demos": cell.demos, "seed": cell.seed}).update(done[cell.key])
    return list(cells.values())


def run_fig4(config: Fig4Config, log: Callable[[str], None] | None = None,
             backend: Backend | None = None) -> dict[str, Any]:
    """Run (or finish) every cell on ``backend`` (default: this machine, ``config.workers`` evaluation
    processes), rewriting ``fig4.json`` as each finishes, then draw ``fig4.png``; returns the result.
    Cells recorded as finished in ``config.out`` are not run again."""
    from vrimit_tui.evaluation.backends import Job, LocalBackend, finished_result, record_finished

    say = log or (lambda message: None)
    out = Path(config.out)
    out.mkdir(parents=True, exist_ok=True)
    store = Path(config.store) if config.store is not None else out / "demos"
    t0 = time.perf_counter()
    if config.store is None:
        say(f"collecting up to {max(config.demos)} {config.task} demos into {store}")
        ensure_demos(store, config.task, max(config.demos))
    settings = asdict(config)
    settings.update(out=str(out), store=str(store), train=config.train.to_dict())
    fingerprint = _cell_settings(settings)
    plan = plan_cells(config)
    done = {c.key: r for c in plan
            if (r := finished_result(out / c.folder / CELL_RECORD.format(arm=c.arm), fingerprint, "fig4 cell"))
            is not None}
    if done:
        say(f"{len(done)} of {len(plan)} cells already finished in {out}")

    def write() -> dict[str, Any]:
        cells = _assemble(plan, done)
        summary = summarize_cells(cells, config.threshold)
        result = {
            "config": settings, "paper_claim": PAPER_CLAIMS.get(config.task), "complete": len(done) == len(plan),
            "cells_done": len(done), "cells_planned": len(plan), "notes": NOTES, "summary": summary,
            "verdict": verdict(summary, config.threshold), "cells": cells,
            "wall_s": round(time.perf_counter() - t0, 1),
        }
        # Rewritten after every cell, so a reader (the evaluation screen, `vrimit results`) sees a long bench grow.
        atomic_write_bytes(out / FIG4_JSON, json.dumps(result, indent=1).encode(), durable=False)
        return result

    result = write()
    jobs = [Job(key=c.key, fn=_cell_job, spec=(config, c), out=out / c.folder, inputs={"store": store})
            for c in plan if c.key not in done]
    runner = backend or LocalBackend(config.workers)
    for job, cell_result in runner.run_jobs(jobs, on_start=lambda j: say(
            f"n={j.spec[1].demos} seed={j.spec[1].seed}: {ARM_TITLES[j.spec[1].arm]}")):
        cell = job.spec[1]
        record_finished(Path(job.out) / CELL_RECORD.format(arm=cell.arm), fingerprint, cell_result)
        done[cell.key] = cell_result
        say(f"{cell.key} finished ({len(done)}/{len(plan)} cells, {cell_result[cell.arm]['wall_s']:.0f} s)")
        result = write()
    try:
        result["plot"] = str(plot(result, out / FIG4_PNG))
    except ImportError:
        result["plot"] = None
        say("matplotlib is not installed: fig4.png was not drawn (fig4.json holds the curves)")
    result["json"] = str(out / FIG4_JSON)
    return result
