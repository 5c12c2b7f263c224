"""Progress of a long command as JSON lines, for whoever watches it from another process (the operator app).

``vrimit train|augment|eval --progress-file PATH`` appends one line per step it already reports
on stderr: ``{"t": unix_s, "phase": "train", "done": 250, "total": 2000, "loss": 0.01}``. Phases:
``train`` (epochs), ``stage1`` (augmentation's BC + IBC epochs), ``eval`` (rollouts of one
evaluation, with its ``epoch``), ``test`` (held-out rollouts), ``augment`` (stage 2). A training's
first line, at its starting epoch, announces its evaluations (``eval_every``, ``episodes``,
``test_episodes``) for the ETA. A reader follows the file incrementally and never trusts a line that
is not complete yet.
"""

from __future__ import annotations

import json
import math
import time
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Any

PHASES: tuple[str, ...] = ("train", "stage1", "eval", "test", "augment")
TRAINING_PHASES: tuple[str, ...] = ("train", "stage1")
"""Phases whose ``done`` counts epochs (an ETA is taken over them)."""
PLAN_KEYS: tuple[str, ...] = ("eval_every", "episodes", "test_episodes")
"""What a training's first line announces of the evaluations to come (for its ETA)."""


class ProgressLog:
    """Appends progress lines to ``path`` (None: does nothing), one flushed line per call."""

    def __init__(self, path: Path | None) -> None:
        self._file: IO[str] | None = None
        if path is not None:
            Path(path).parent.mkdir(parents=True, exist_ok=True)
            self._file = open(path, "a", encoding="utf-8")  # noqa: SIM115 - kept open for the command's life

    def __call__(self, phase: str, done: int, total: int, **figures: float | int | None) -> None:
        if self._file is None:
            return
        record: dict[str, Any] = {"t": round(time.time(), 3), "phase": phase, "done": int(done), "total": int(total)}
        for key, value in figures.items():
            if value is not None and not (isinstance(value, float) and not math.isfinite(value)):
                record[key] = value
        self._file.write(json.dumps(record) + "\n")
        self._file.flush()

    def close(self) -> None:
        if self._file is not None:
            self._file.close()
            self._file = None

    def __enter__(self) -> ProgressLog:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


@dataclass(frozen=True, slots=True)
class Step:
    """One progress line."""

    t_unix_s: float
    phase: str
    done: int
    total: int
    figures: dict[str, Any]


@dataclass(frozen=True, slots=True)
class Eta:
    """Seconds left of a job; ``partial``: the evaluations to come are not in it (none has been timed yet)."""

    seconds: float
    partial: bool


class ProgressReader:
    """Follows a progress file: ``update`` reads the lines appended since the last call.

    The ETA of a training adds its two parts: the epochs left at the rate of the chunks trained so far
    (the time between two training lines with no evaluation between them), and the rollouts left (of the
    evaluations its plan line announces: ``eval_every``, ``episodes``, ``test_episodes``) at the rate of
    the evaluations seen. So it shows after the first chunk, before any evaluation has run.
    """

    def __init__(self, path: Path) -> None:
        self.path = Path(path)
        self._offset = 0
        self._partial = b""
        self.latest: Step | None = None
        """The newest line."""
        self.last_training: Step | None = None
        """The newest line of a training phase (evaluations come between them)."""
        self.losses: list[tuple[int, float]] = []
        """(epoch, loss) of every training line that carried a loss, in order."""
        self.stage1_ibc_losses: list[tuple[int, float]] = []
        """(epoch, IBC loss) of augmentation's stage 1."""
        self.plan: dict[str, int] = {}
        """What the training announced: eval_every, episodes, test_episodes (absent: no evaluations)."""
        self._train_s = 0.0
        self._train_epochs = 0
        self._rollout_s = 0.0
        self._rollouts = 0
        self._eval_start: Step | None = None
        self._test_seen = False

    def update(self) -> bool:
        """Read what was appended; True if anything new arrived. A vanished file reads as nothing new."""
        try:
            with open(self.path, "rb") as f:
                f.seek(self._offset)
                data = f.read()
        except OSError:
            return False
        if not data:
            return False
        self._offset += len(data)
        lines = (self._partial + data).split(b"\n")
        self._partial = lines.pop()  # a line the writer has not finished yet
        new = False
        for line in lines:
            step = _parse(line)
            if step is not None:
                self._take(step)
                new = True
        return new

    def _take(self, step: Step) -> None:
        previous = self.latest
        if step.phase in TRAINING_PHASES:
            plan = {k: int(v) for k, v in step.figures.items() if k in PLAN_KEYS and isinstance(v, int)}
            if plan or (previous is not None and previous.phase != step.phase and previous.phase in TRAINING_PHASES):
                self.plan = plan  # a new phase (augmentation's stage 1 has no evaluations) or a new plan
            chunk_from = self.last_training
            if previous is not None and chunk_from is not None and chunk_from.phase == step.phase \
                    and step.done > chunk_from.done:  # the chunk began at the line before it (an evaluation's end)
                self._train_s += step.t_unix_s - previous.t_unix_s
                self._train_epochs += step.done - chunk_from.done
            self.last_training = step
            loss = step.figures.get("loss")
            if isinstance(loss, int | float):
                self.losses.append((step.done, float(loss)))
            ibc = step.figures.get("ibc_loss")
            if isinstance(ibc, int | float):
                self.stage1_ibc_losses.append((step.done, float(ibc)))
        elif step.phase in ("eval", "test"):
            self._test_seen = self._test_seen or step.phase == "test"
            if previous is not None and previous.phase not in ("eval", "test"):
                self._eval_start = previous  # the evaluation began when the chunk before it ended
            start = self._eval_start
            if step.done >= step.total and start is not None:
                self._rollout_s += step.t_unix_s - start.t_unix_s
                self._rollouts += step.total
                self._eval_start = None
        self.latest = step

    def eta(self, now_unix_s: float | None = None) -> Eta | None:
        """The time left of the newest training phase and the evaluations it announced (see the class
        docstring), less the time since the last line; None before a chunk has been timed or once nothing
        is left."""
        last = self.last_training
        if last is None or self._train_epochs <= 0 or self._train_s <= 0:
            return None
        seconds = max(0, last.total - last.done) * self._train_s / self._train_epochs
        rollouts = self._rollouts_left(last)
        if last.done >= last.total and rollouts == 0:
            return None
        partial = rollouts > 0 and self._rollouts == 0
        if rollouts and self._rollouts:
            seconds += rollouts * self._rollout_s / self._rollouts
        since_last = 0.0 if now_unix_s is None else max(0.0, now_unix_s - self.latest.t_unix_s)
        return Eta(max(0.0, seconds - since_last), partial)

    def _rollouts_left(self, last: Step) -> int:
        """Rollouts still to come: of the evaluation under way, of those due at the epochs ahead (and at the
        epoch just trained, when its evaluation has not begun), and of the held-out test."""
        every, episodes = self.plan.get("eval_every", 0), self.plan.get("episodes", 0)
        latest = self.latest
        evaluating = latest is not None and latest.phase in ("eval", "test")
        evals = 0 if every <= 0 else last.total // every - last.done // every
        if every > 0 and not evaluating and last.done > 0 and last.done % every == 0:
            evals += 1  # due at the epoch just trained: it starts next
        current = latest.total - latest.done if evaluating else 0
        test_begun = self._test_seen or (latest is not None and latest.phase == "test")
        return evals * episodes + current + (0 if test_begun else self.plan.get("test_episodes", 0))

    def eta_s(self, now_unix_s: float | None = None) -> float | None:
        """``eta``'s seconds."""
        eta = self.eta(now_unix_s)
        return None if eta is None else eta.seconds


def _parse(line: bytes) -> Step | None:
    try:
        d = json.loads(line)
        figures = {k: v for k, v in d.items() if k not in ("t", "phase", "done", "total")}
        return Step(float(d["t"]), str(d["phase"]), int(d["done"]), int(d["total"]), figures)
    except (json.JSONDecodeError, UnicodeDecodeError, KeyError, TypeError, ValueError, AttributeError):
        return None
