"""Progress of a long command as JSON lines, for whoever watches it from another process (the operator app).

``vrimit train|augment|eval --progress-file PATH`` appends one line per step it already reports
on stderr: ``{"t": unix_s, "phase": "train", "done": 250, "total": 2000, "loss": 0.01}``. Phases:
``train`` (epochs), ``stage1`` (augmentation's BC + IBC epochs), ``eval`` (rollouts of one
evaluation, with its ``epoch``), ``test`` (held-out rollouts), ``augment`` (stage 2). A reader
follows the file incrementally and never trusts a line that is not complete yet.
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
ETA_WINDOW_S = 10.0
"""The shortest stretch of training an ETA is estimated from [s]."""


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


class ProgressReader:
    """Follows a progress file: ``update`` reads the lines appended since the last call."""

    def __init__(self, path: Path) -> None:
        self.path = Path(path)
        self._offset = 0
        self._partial = b""
        self.latest: Step | None = None
        """The newest line."""
        self.first_training: Step | None = None
        """The first line of the newest training phase (where its ETA starts counting)."""
        self.last_training: Step | None = None
        """The newest line of a training phase (evaluations come between them)."""
        self.losses: list[tuple[int, float]] = []
        """(epoch, loss) of every training line that carried a loss, in order."""
        self.stage1_ibc_losses: list[tuple[int, float]] = []
        """(epoch, IBC loss) of augmentation's stage 1."""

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
        if step.phase in TRAINING_PHASES:
            if self.first_training is None or self.first_training.phase != step.phase:
                self.first_training = step
            self.last_training = step
            loss = step.figures.get("loss")
            if isinstance(loss, int | float):
                self.losses.append((step.done, float(loss)))
            ibc = step.figures.get("ibc_loss")
            if isinstance(ibc, int | float):
                self.stage1_ibc_losses.append((step.done, float(ibc)))
        self.latest = step

    def eta_s(self, now_unix_s: float | None = None) -> float | None:
        """Seconds left of the newest training phase at its rate since its first line (the evaluations in
        between included, on average), less the time since its last line. None until that rate spans
        ``ETA_WINDOW_S`` (a few chunks of fast epochs say nothing of the evaluations to come) or once done."""
        first, last = self.first_training, self.last_training
        if first is None or last is None or last.done <= first.done or last.done >= last.total:
            return None
        window_s = last.t_unix_s - first.t_unix_s
        if window_s < ETA_WINDOW_S:
            return None
        rate = (last.done - first.done) / window_s
        since_last = 0.0 if now_unix_s is None else max(0.0, now_unix_s - last.t_unix_s)
        return max(0.0, (last.total - last.done) / rate - since_last)


def _parse(line: bytes) -> Step | None:
    try:
        d = json.loads(line)
        figures = {k: v for k, v in d.items() if k not in ("t", "phase", "done", "total")}
        return Step(float(d["t"]), str(d["phase"]), int(d["done"]), int(d["total"]), figures)
    except (json.JSONDecodeError, UnicodeDecodeError, KeyError, TypeError, ValueError, AttributeError):
        return None
