"""Training sweeps (``vrimit sweep``): one ``vrimit train`` run per point of a grid, on any backend.

A point is a preset, a number of demos, a seed and values of chosen training options; each runs
as a job (``evaluation.backends``) into a run folder of its own directly under the runs root,
``NAME-LABEL``, so ``vrimit results`` and the evaluation screen show every point as a training
run. A finished point leaves ``sweep-point.json`` in its folder and is not run again by a
restarted sweep; an unfinished one resumes from its checkpoint where its folder is on this
machine. The summary (best, final and held-out success per point) is rewritten into
``ROOT/NAME.sweep.json`` as points finish.
"""

from __future__ import annotations

import json
import re
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import TYPE_CHECKING, Any

from vrimit_tui.errors import ConfigError
from vrimit_tui.learning.results import read_metrics
from vrimit_tui.learning.run import CHECKPOINT_NAME, RunConfig, TrainRun
from vrimit_tui.learning.train import TrainConfig
from vrimit_tui.store.fsio import atomic_write_bytes

if TYPE_CHECKING:
    from vrimit_tui.evaluation.backends import Backend

POINT_RECORD = "sweep-point.json"
SUMMARY_SUFFIX = ".sweep.json"
_NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9._+-]*$")


@dataclass(frozen=True)
class SweepPoint:
    """One run of the grid."""

    label: str
    """Unique within the sweep; its run folder is ``ROOT/NAME-LABEL``."""
    train: TrainConfig
    demos: int | None = None
    """The first this many kept demos (None: all)."""
    grid: dict[str, Any] = field(default_factory=dict)
    """The grid coordinates of the point (preset, demos, seed, each varied option), for the summary."""

    def __post_init__(self) -> None:
        if not _NAME.match(self.label):
            raise ConfigError(f"a sweep point label is letters, digits and ._+- only, got {self.label!r}")


@dataclass(frozen=True)
class SweepConfig:
    """The grid, the data it trains on, where the runs go and how each is evaluated."""

    store: Path
    task: str
    root: Path
    """The runs root: every point's folder and the summary go directly under it."""
    name: str
    points: tuple[SweepPoint, ...]
    eval_every: int = 500
    episodes: int = 100
    test_episodes: int = 100
    """Held-out rollouts of each point's ``best.pt`` after its last epoch (0: none)."""
    eval_seed: int = 0
    workers: int = 1
    """Evaluation processes of a point run on this machine."""
    checkpoint_every: int = 500

    def __post_init__(self) -> None:
        if not _NAME.match(self.name):
            raise ConfigError(f"a sweep name is letters, digits and ._+- only, got {self.name!r}")
        if not self.points:
            raise ConfigError("a sweep needs at least one point")
        labels = [p.label for p in self.points]
        if len(set(labels)) != len(labels):
            raise ConfigError(f"sweep points must differ: {sorted({x for x in labels if labels.count(x) > 1})}")

    def folder(self, point: SweepPoint) -> Path:
        return Path(self.root) / f"{self.name}-{point.label}"

    def run_config(self, point: SweepPoint) -> RunConfig:
        return RunConfig(store=Path(self.store), task=self.task, out=self.folder(point), demos=point.demos,
                         eval_every=self.eval_every, eval_episodes=self.episodes, eval_seed=self.eval_seed,
                         test_episodes=self.test_episodes, workers=self.workers,
                         checkpoint_every=self.checkpoint_every, train=point.train)


def _settings(run: RunConfig) -> dict[str, Any]:
    """What a point's result depends on, as it reads back from JSON (paths and workers left out)."""
    d = {k: v for k, v in asdict(run).items() if k not in ("store", "out", "augmented", "workers")}
    d["train"] = run.train.to_dict()
    return json.loads(json.dumps(d))


def run_point(run: RunConfig, inputs: dict[str, Path], out: Path, backend: Backend) -> dict[str, Any]:
    """A backend job: train one point in ``out`` (resuming its checkpoint), then its summary."""
    t0 = time.perf_counter()
    run = replace(run, store=inputs["store"], out=out)
    session = TrainRun(run, resume=(out / CHECKPOINT_NAME).exists(), epochs=run.train.epochs, backend=backend)
    summary = session.run()
    evals, test = read_metrics(out)
    final = evals[-1] if evals else None
    return {
        "epochs": summary["epoch"], "demos": summary["demos"], "demo_pairs": summary["demo_pairs"],
        "best": summary["best"],
        "final": None if final is None else {"epoch": final["epoch"], "success_rate": final["success_rate"],
                                             "wilson_95": final["wilson_95"]},
        "held_out": None if test is None else {k: test[k] for k in ("epoch", "success_rate", "episodes",
                                                                      "wilson_95")},
        "evaluations": len(evals), "wall_s": round(time.perf_counter() - t0, 1),
    }


def run_sweep(config: SweepConfig, log: Callable[[str], None] | None = None,
              backend: Backend | None = None) -> dict[str, Any]:
    """Run (or finish) every point on ``backend`` (default: this machine), rewriting the summary as each
    finishes; returns the summary."""
    from vrimit_tui.evaluation.backends import Job, LocalBackend, finished_result, record_finished
    from vrimit_tui.learning.data import load_demos

    say = log or (lambda message: None)
    root = Path(config.root)
    root.mkdir(parents=True, exist_ok=True)
    wanted = max((p.demos for p in config.points if p.demos is not None), default=1)
    load_demos(config.store, config.task, demos=wanted)  # refuse a store too small here, not on every worker
    t0 = time.perf_counter()
    runs = {p.label: config.run_config(p) for p in config.points}
    settings = {label: _settings(run) for label, run in runs.items()}
    done = {p.label: r for p in config.points
            if (r := finished_result(config.folder(p) / POINT_RECORD, settings[p.label], "sweep point")) is not None}
    if done:
        say(f"{len(done)} of {len(config.points)} points already finished")
    runner = backend or LocalBackend(config.workers)

    def write() -> dict[str, Any]:
        summary = {
            "name": config.name, "task": config.task, "store": str(config.store), "root": str(root),
            "backend": runner.name, "complete": len(done) == len(config.points), "points_done": len(done),
            "points_planned": len(config.points), "wall_s": round(time.perf_counter() - t0, 1),
            "points": [{"label": p.label, "folder": str(config.folder(p)), "grid": p.grid, **done[p.label]}
                       for p in config.points if p.label in done],
        }
        atomic_write_bytes(root / f"{config.name}{SUMMARY_SUFFIX}", json.dumps(summary, indent=1).encode(),
                           durable=False)
        return summary

    summary = write()
    jobs = [Job(key=p.label, fn=run_point, spec=runs[p.label], out=config.folder(p), inputs={"store": config.store})
            for p in config.points if p.label not in done]
    for job, result in runner.run_jobs(jobs, on_start=lambda j: say(f"{j.key}: training")):
        record_finished(Path(job.out) / POINT_RECORD, settings[job.key], result)
        done[job.key] = result
        say(f"{job.key} finished ({len(done)}/{len(config.points)} points, {result['wall_s']:.0f} s)")
        summary = write()
    return summary
