"""A training run (``vrimit train``): BC on demos (+ augmented pairs), checkpoints, evaluation every K epochs.

The run lives in one output folder: ``checkpoint.pt`` (the latest, resumable, rewritten
atomically), ``best.pt`` (the best evaluated so far), ``metrics.jsonl`` (one JSON object per
training chunk and per evaluation) and ``run.json`` (what the run trains on, for the readers of
``learning.results``). Ctrl-C stops at the next chunk boundary and leaves a valid
checkpoint; ``resume`` continues from it on the same episodes. Evaluation is the evaluation
module's closed-loop rollouts of the checkpoint file, the path ``vrimit eval --policy`` takes.
"""

from __future__ import annotations

import contextlib
import json
import math
import shutil
import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from vrimit_tui import __version__
from vrimit_tui.errors import ConfigError
from vrimit_tui.learning.checkpoint import CHECKPOINTS, load_checkpoint, save_checkpoint
from vrimit_tui.learning.data import bounds_for, combine, load_augmented, load_demos
from vrimit_tui.learning.errors import CheckpointError
from vrimit_tui.learning.results import METRICS_JSONL, RUN_JSON
from vrimit_tui.learning.train import STOP_CHECK_EPOCHS, ModelTrainer, StopFlag, TrainConfig
from vrimit_tui.store.fsio import atomic_write_bytes

if TYPE_CHECKING:
    from vrimit_tui.evaluation.backends import Backend

CHECKPOINT_NAME = "checkpoint.pt"
BEST_NAME = "best.pt"


@dataclass(frozen=True)
class RunConfig:
    """Where the data comes from, where the run goes, and how often it is evaluated and saved."""

    store: Path
    task: str
    out: Path
    augmented: Path | None = None
    """A store of augmented pairs (``vrimit augment``); only those drawn from the demos in use are taken."""
    demos: int | None = None
    """Use the first this many kept demos (None: all)."""
    include_failed: bool = False
    skip_damaged: bool = False
    """Leave out episodes that do not read back as saved (``vrimit demos verify``) instead of refusing."""
    eval_every: int = 500
    """Evaluate every this many epochs (0: never)."""
    eval_episodes: int = 100
    eval_seed: int = 0
    test_episodes: int = 0
    """After the last epoch, roll out ``best.pt`` this many times on held-out seeds that no evaluation uses
    (0: no test): the best checkpoint is chosen by its evaluation score, so that score flatters it."""
    workers: int = 1
    checkpoint_every: int = 500
    train: TrainConfig = field(default_factory=TrainConfig)
    preset: str | None = None
    """The ``learning.train.PRESETS`` name ``train`` started from, kept in ``run.json`` for the readers."""

    def __post_init__(self) -> None:
        for name in ("eval_every", "checkpoint_every"):
            value = getattr(self, name)
            if not isinstance(value, int) or value < 0:
                raise ConfigError(f"{name.replace('_', ' ')} must be an integer >= 0, got {value}")
        if not isinstance(self.test_episodes, int) or self.test_episodes < 0:
            raise ConfigError(f"test episodes must be >= 0, got {self.test_episodes}")
        if not isinstance(self.eval_episodes, int) or self.eval_episodes < 1:
            raise ConfigError(f"evaluation episodes must be >= 1, got {self.eval_episodes}")
        if not isinstance(self.workers, int) or self.workers < 1:
            raise ConfigError(f"workers must be >= 1, got {self.workers}")


class TrainRun:
    """One training run in its output folder; ``run`` trains up to ``train.epochs`` epochs."""

    def __init__(self, config: RunConfig, *, resume: bool = False, epochs: int | None = None,
                 backend: Backend | None = None) -> None:
        """Start a run, or ``resume`` the one in ``config.out``: then the network, the training settings and
        the data come from its checkpoint, and it trains to ``epochs`` (default: the run's own target).
        Evaluations run on ``backend`` (default: ``config.workers`` processes of this machine)."""
        self.config = config
        self.backend = backend
        self.out = Path(config.out)
        self.checkpoint_path = self.out / CHECKPOINT_NAME
        self.best_path = self.out / BEST_NAME
        self.metrics_path = self.out / METRICS_JSONL
        if self.checkpoint_path.exists() and not resume:
            raise ConfigError(f"{self.out} already holds a run; pass --resume to continue it or choose another --out")
        if resume and not self.checkpoint_path.exists():
            raise ConfigError(f"nothing to resume: no {CHECKPOINT_NAME} in {self.out}")
        self.best: dict[str, Any] | None = None
        self.last_eval_epoch = -1
        """The epoch of the latest logged evaluation (a run killed mid-evaluation redoes it on resume)."""
        if resume:
            self._resume(epochs)
        else:
            self._start()

    def _start(self) -> None:
        c = self.config
        self.demos = load_demos(c.store, c.task, demos=c.demos, include_failed=c.include_failed,
                                skip_damaged=c.skip_damaged)
        self.augmented = load_augmented(c.augmented, c.task, self.demos.episode_ids,
                                        skip_damaged=c.skip_damaged) if c.augmented else None
        states, actions = combine(self.demos, self.augmented)
        self.trainer = ModelTrainer.create("bc", states, actions, self.demos.state_names, self.demos.action_names,
                                           c.train, *bounds_for(self.demos.action_names),
                                           episode_index=self._episode_index())
        self.epochs = c.train.epochs
        self._describe()

    def data(self) -> dict[str, Any]:
        """What the run trains on: the demos and pairs taken, and the episodes left out by reason (damaged
        augmented episodes, ``skip_damaged``, as ``damaged_augmented``)."""
        left_out = {reason: list(ids) for reason, ids in self.demos.left_out.items()}
        if self.augmented is not None and self.augmented.skipped_damaged:
            left_out["damaged_augmented"] = list(self.augmented.skipped_damaged)
        return {"store": self.demos.store, "demos": len(self.demos.episode_ids),
                "demo_pairs": self.demos.n_pairs, "demo_ids": list(self.demos.episode_ids),
                "left_out": left_out,
                "augmented": self.augmented.store if self.augmented else None,
                "augmented_pairs": self.augmented.n_pairs if self.augmented else 0}

    def _describe(self) -> None:
        """Write ``run.json``: the task, the data and the settings, readable without torch."""
        c = self.config
        record = {"task": c.task, "vrimit_version": __version__, "created": time.strftime("%Y-%m-%dT%H:%M:%S"),
                  **self.data(), "epochs": c.train.epochs, "eval_every": c.eval_every, "episodes": c.eval_episodes,
                  "test_episodes": c.test_episodes, "preset": c.preset, "train": c.train.to_dict()}
        self.out.mkdir(parents=True, exist_ok=True)
        atomic_write_bytes(self.out / RUN_JSON, json.dumps(record, indent=1).encode(), durable=False)

    def _resume(self, epochs: int | None) -> None:
        c = self.config
        ckpt = load_checkpoint(self.checkpoint_path, kind="train")
        p = ckpt.payload
        if p.get("task") != c.task:
            raise CheckpointError(f"{self.checkpoint_path} is a run on task {p.get('task')!r}, not {c.task!r}")
        src = p["sources"]
        self.demos = replace(load_demos(src["demos"]["store"], c.task, ids=tuple(src["demos"]["episode_ids"])),
                             left_out={k: tuple(v) for k, v in src["demos"].get("left_out", {}).items()})
        self.augmented = None
        if src.get("augmented"):
            aug = src["augmented"]
            self.augmented = load_augmented(aug["store"], c.task, self.demos.episode_ids,
                                            skip_damaged=c.skip_damaged)
            if self.augmented.episode_ids != tuple(aug["episode_ids"]):
                raise CheckpointError(f"the augmented store {aug['store']} changed since this run began")
        states, actions = combine(self.demos, self.augmented)
        self.trainer = ModelTrainer.from_record(ckpt.model("bc"), states, actions, self._episode_index())
        self.best = p.get("best")
        self.last_eval_epoch = int(p.get("last_eval_epoch", -1))
        self.epochs = max(int(p["epochs"]) if epochs is None else epochs, self.trainer.epoch)

    def _episode_index(self) -> np.ndarray | None:
        """Each training pair's episode (what action chunks are cut from); augmented pairs have none."""
        return None if self.augmented is not None else self.demos.episode_index

    def payload(self) -> dict[str, Any]:
        """The checkpoint: everything needed to use the policy or resume the run."""
        return {
            "kind": "train", "task": self.config.task, "vrimit_version": __version__,
            "state_names": list(self.demos.state_names), "action_names": list(self.demos.action_names),
            "sources": {"demos": self.demos.sources(),
                        "augmented": self.augmented.sources() if self.augmented else None},
            "epoch": self.trainer.epoch, "epochs": self.epochs,
            "eval": {"every": self.config.eval_every, "episodes": self.config.eval_episodes,
                     "seed": self.config.eval_seed},
            "best": self.best, "last_eval_epoch": self.last_eval_epoch,
            "models": {"bc": self.trainer.to_record()},
        }

    def save(self) -> Path:
        """Write the checkpoint atomically."""
        return save_checkpoint(self.checkpoint_path, self.payload())

    def _log(self, record: dict[str, Any]) -> None:
        self.out.mkdir(parents=True, exist_ok=True)
        with self.metrics_path.open("a", encoding="utf-8") as f:
            f.write(json.dumps(record) + "\n")

    def _rollouts(self, event: str, epoch: int, path: Path, seeds: list[int],
                  progress: Callable[[int, int], None] | None, stop: StopFlag | None,
                  held_out: bool = False) -> dict[str, Any]:
        """Closed-loop rollouts of the checkpoint file ``path`` on ``seeds``, logged as one ``event`` record
        with the seed range (first, last); a ``held_out`` test also names the file and keeps every outcome.

        A stop request (Ctrl-C) ends them at once: the record of the episodes that finished comes back
        with ``partial`` set and is not logged, so no curve or best checkpoint rests on it.
        """
        from vrimit_tui.evaluation.backends import LocalBackend
        from vrimit_tui.evaluation.parallel import EvaluationInterrupted, summarize

        t0 = time.perf_counter()
        partial = False
        backend = self.backend or LocalBackend(self.config.workers)
        try:
            with stop.stopping_at_once() if stop is not None else contextlib.nullcontext():
                outcomes, _ = backend.run_episodes(self.config.task, str(path), seeds, progress=progress,
                                                   checkpoints=CHECKPOINTS)
        except EvaluationInterrupted as exc:
            outcomes, partial = exc.outcomes, True
        summary = summarize(outcomes)
        record = {"event": event, "epoch": epoch, "success_rate": summary["success_rate"],
                  "successes": summary["successes"], "episodes": summary["episodes"],
                  "wilson_95": summary["wilson_95"], "mean_length_s": summary["mean_length_s"],
                  "seeds": [seeds[0], seeds[-1]], "wall_s": round(time.perf_counter() - t0, 2)}
        if held_out:
            record |= {"checkpoint": str(path), "outcomes": summary["outcomes"]}
        if partial:
            return record | {"partial": True, "planned": len(seeds)}
        self._log(record)
        return record

    def test(self, progress: Callable[[int, int], None] | None = None, stop: StopFlag | None = None,
             episodes: int | None = None) -> dict[str, Any]:
        """Roll out ``best.pt`` (the latest checkpoint if nothing was evaluated) on ``episodes`` (default: the
        run's ``test_episodes``) held-out seeds.

        The ``test`` record names the checkpoint file and holds every episode's outcome, so the run
        folder itself shows which policy met which held-out scenes."""
        from vrimit_tui.tasks.seeds import holdout_seeds

        c = self.config
        n = c.test_episodes if episodes is None else episodes
        if n < 1:
            raise ConfigError(f"a held-out test needs at least 1 episode, got {n}")
        path, epoch = (self.best_path, self.best["epoch"]) if self.best else (self.checkpoint_path, self.trainer.epoch)
        return self._rollouts("test", epoch, path, holdout_seeds(c.eval_seed, n), progress, stop, held_out=True)

    def evaluate(self, progress: Callable[[int, int], None] | None = None,
                 stop: StopFlag | None = None) -> dict[str, Any]:
        """Closed-loop rollouts of the current checkpoint (saved first); logs and returns the summary.

        An evaluation cut short (``partial`` in the record) changes neither the best checkpoint nor
        the epoch of the latest evaluation, so a resumed run evaluates that epoch again.
        """
        from vrimit_tui.tasks.seeds import eval_seeds

        c = self.config
        self.save()
        record = self._rollouts("eval", self.trainer.epoch, self.checkpoint_path,
                                eval_seeds(c.eval_seed, c.eval_episodes), progress, stop)
        if record.get("partial"):
            return record
        self.last_eval_epoch = self.trainer.epoch
        if self.best is None or record["success_rate"] > self.best["success_rate"]:
            self.best = {"epoch": self.trainer.epoch, "success_rate": record["success_rate"]}
        self.save()
        if self.best["epoch"] == self.trainer.epoch:
            shutil.copyfile(self.checkpoint_path, self.best_path)
        return record

    def _eval_due(self, epoch: int) -> bool:
        every = self.config.eval_every
        return bool(every) and epoch > 0 and epoch % every == 0 and epoch != self.last_eval_epoch

    def run(self, stop: StopFlag | None = None, on_event: Callable[[dict[str, Any]], None] | None = None,
            eval_progress: Callable[[int, int], None] | None = None) -> dict[str, Any]:
        """Train to ``epochs``, checkpointing and evaluating on schedule; returns the run's summary.

        Ctrl-C (``stop``) ends training at the next chunk boundary and an evaluation at once; the
        summary's ``cut_short`` is then the record of the evaluation's finished episodes.
        """
        c = self.config
        emit = on_event or (lambda record: None)
        t_start = time.perf_counter()
        evals: list[dict[str, Any]] = []
        cut_short: dict[str, Any] | None = None
        loss = math.nan

        def stopping() -> bool:
            return stop is not None and stop.requested

        def evaluation() -> bool:
            """Evaluate now; False when Ctrl-C came before or during it."""
            nonlocal cut_short
            if stopping():
                return False
            record = self.evaluate(eval_progress, stop)
            if record.get("partial"):
                cut_short = record
                return False
            evals.append(record)
            emit(record)
            return True

        interrupted = self._eval_due(self.trainer.epoch) and not evaluation()
        while not interrupted and self.trainer.epoch < self.epochs:
            if stopping():
                interrupted = True
                break
            epoch = self.trainer.epoch
            boundaries = [self.epochs, epoch + STOP_CHECK_EPOCHS]
            for every in (c.eval_every, c.checkpoint_every):
                if every:
                    boundaries.append((epoch // every + 1) * every)
            t0 = time.perf_counter()
            loss = float(np.mean(self.trainer.train(min(boundaries) - epoch)))
            now = self.trainer.epoch
            record = {"event": "train", "epoch": now, "loss": round(loss, 8),
                      "wall_s": round(time.perf_counter() - t0, 3)}
            self._log(record)
            emit(record)
            if self._eval_due(now):
                interrupted = not evaluation()
            elif c.checkpoint_every and now % c.checkpoint_every == 0:
                self.save()
        self.save()
        interrupted = interrupted or stopping()
        test = None
        if c.test_episodes and not interrupted:
            test = self.test(eval_progress, stop)
            if test.get("partial"):
                cut_short, test, interrupted = test, None, True
            else:
                emit(test)
        return {
            "task": c.task, "out": str(self.out), "checkpoint": str(self.checkpoint_path),
            "best": self.best, "test": test, "epoch": self.trainer.epoch, "epochs": self.epochs,
            "interrupted": interrupted, "cut_short": cut_short,
            "final_loss": round(loss, 8) if math.isfinite(loss) else None, **self.data(),
            "evaluations": evals, "wall_s": round(time.perf_counter() - t_start, 2),
        }
