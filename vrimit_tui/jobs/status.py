"""Where a job stands, read from its folder and its run folder: state, progress, ETA, curves, outcome.

A ``JobWatcher`` follows one job: its process (running or not), its exit record, its progress
lines (read incrementally) and, for training, the run folder ``learning.results`` reads — the
success-vs-epoch curve with its Wilson bounds and the loss from ``metrics.jsonl``. Nothing here
needs the process that started the job: a new app instance sees exactly what the old one saw.
"""

from __future__ import annotations

import json
import os
import re
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from vrimit_tui.jobs.process import is_running
from vrimit_tui.jobs.progress import ProgressReader, Step
from vrimit_tui.jobs.record import (
    STDERR_NAME,
    STDOUT_NAME,
    ExitRecord,
    JobRecord,
    cancel_requested,
    read_exit,
)
from vrimit_tui.jobs.specs import STAGE1_CHECKPOINT, TRAIN_CHECKPOINT
from vrimit_tui.learning.results import Curve, ResultError, load_train, read_losses

STATES: tuple[str, ...] = ("starting", "running", "cancelling", "done", "cancelled", "failed", "died")
"""``died``: the process is gone without an exit record (killed, out of memory, the machine restarted)."""
ACTIVE_STATES: tuple[str, ...] = ("starting", "running", "cancelling")
INTERRUPTED_EXIT = 130
"""What a command returns when Ctrl-C (SIGINT) stopped it."""
START_GRACE_S = 10.0
"""A record without a process this young is still starting (the app writes the pid right after the fork)."""
_ANSI = re.compile(r"\x1b\[[0-9;?]*[A-Za-z]")


@dataclass(frozen=True)
class JobStatus:
    """A job now (see the module docstring)."""

    record: JobRecord
    state: str
    step: Step | None
    """The newest progress line (phase, done/total and its figures)."""
    epoch: tuple[int, int] | None
    """(epochs done, epochs planned) of its training phase."""
    eta_s: float | None
    eta_partial: bool
    """The ETA leaves out the evaluations to come (none has been timed yet): at least that long."""
    elapsed_s: float
    outcome: str
    """One line: the evaluation's result, the augmentation's report, the run's best, or why it failed."""
    resumable: bool
    """A checkpoint is there to continue from (a cancelled or killed training or augmentation)."""
    losses: tuple[tuple[str, tuple[int, ...], tuple[float, ...]], ...] = ()
    """(label, epochs, loss) series; filled only when curves were asked for."""
    success: Curve | None = None
    """Success against epochs with its 95 % Wilson bounds (training); only when curves were asked for."""
    problem: str | None = None
    """Why the run folder could not be read (it is shown, never raised)."""

    @property
    def active(self) -> bool:
        return self.state in ACTIVE_STATES


class JobWatcher:
    """Follows one job's folder (see the module docstring)."""

    def __init__(self, record: JobRecord) -> None:
        self.record = record
        self.progress = ProgressReader(record.progress_path)
        self._exit: ExitRecord | None = None
        self._final: dict[bool, JobStatus] = {}
        """The status of an ended job, with and without curves: nothing changes any more."""
        self._curves_key: tuple[float, int] | None = None
        self._curves: tuple[tuple[tuple[str, tuple[int, ...], tuple[float, ...]], ...], Curve | None, str | None] = \
            ((), None, None)

    def state(self, now_unix_s: float) -> str:
        r = self.record
        self._exit = self._exit or read_exit(r.folder)
        if self._exit is None and is_running(r):
            return "cancelling" if cancel_requested(r.folder) else "running"
        self._exit = self._exit or read_exit(r.folder)  # it may have been written as the process ended
        code = None if self._exit is None else self._exit.returncode
        if code == 0:
            return "done"
        if code == INTERRUPTED_EXIT or (code is None and cancel_requested(r.folder) and r.pid is not None):
            return "cancelled"
        if code is not None:
            return "failed"
        if r.pid is None and now_unix_s - r.created_unix_s < START_GRACE_S:
            return "starting"
        return "died"

    def status(self, curves: bool = False, now_unix_s: float | None = None) -> JobStatus:
        """The job now; ``curves`` also reads the loss and success series (the selected job only)."""
        if curves in self._final:
            return self._final[curves]
        now = time.time() if now_unix_s is None else now_unix_s
        state = self.state(now)
        self.progress.update()
        r = self.record
        step = self.progress.latest
        training = self.progress.last_training
        epoch = None if training is None else (training.done, training.total)
        ended = self._exit.ended_unix_s if self._exit is not None else None
        elapsed = (ended if ended is not None else now) - r.created_unix_s
        losses, success, problem = self._series() if curves else ((), None, None)
        eta = self.progress.eta(now) if state in ACTIVE_STATES else None
        status = JobStatus(
            record=r, state=state, step=step, epoch=epoch,
            eta_s=None if eta is None else eta.seconds, eta_partial=eta is not None and eta.partial,
            elapsed_s=max(0.0, elapsed),
            outcome=self._outcome(state, success), resumable=state in ("cancelled", "died") and self._checkpoint(),
            losses=losses, success=success, problem=problem,
        )
        if state not in ACTIVE_STATES:
            self._final[curves] = status
        return status

    def _checkpoint(self) -> bool:
        r = self.record
        if r.run_dir is None:
            return False
        name = TRAIN_CHECKPOINT if r.kind == "train" else STAGE1_CHECKPOINT
        return (r.run_dir / name).is_file()

    def _series(self) -> tuple[tuple[tuple[str, tuple[int, ...], tuple[float, ...]], ...], Curve | None, str | None]:
        r = self.record
        if r.kind == "augment":
            p = self.progress
            series = []
            if p.losses:
                series.append(("BC", *_unzip(p.losses)))
            if p.stage1_ibc_losses:
                series.append(("IBC", *_unzip(p.stage1_ibc_losses)))
            return tuple(series), None, None
        if r.kind != "train" or r.run_dir is None:
            return (), None, None
        try:
            st = os.stat(r.run_dir / "metrics.jsonl")
        except OSError:
            return (), None, None
        key = (st.st_mtime, st.st_size)
        if key != self._curves_key:
            epochs, loss = read_losses(r.run_dir)
            try:
                curve, problem = load_train(r.run_dir).curves[0], None
            except ResultError as exc:
                curve, problem = None, str(exc)
            self._curves = ((("loss", epochs, loss),) if epochs else (), curve, problem)
            self._curves_key = key
        return self._curves

    def _outcome(self, state: str, success: Curve | None) -> str:
        r = self.record
        if state == "failed":
            return _last_error(r.folder / STDERR_NAME) or f"exited with status {self._exit.returncode}"  # type: ignore[union-attr]
        if state == "died":
            return "the process ended without an exit record (killed?)" + (
                "; its checkpoint can be resumed" if self._checkpoint() else "")
        if r.kind == "eval" and state == "done":
            return _eval_outcome(_stdout_json(r.folder))
        if r.kind == "augment" and state == "done":
            report = _stdout_json(r.folder)
            if report:
                return (f"{report.get('augmented_pairs')} augmented pairs from {report.get('demo_pairs')} demo pairs "
                        f"→ {report.get('augmented_store')}")
        if r.kind == "train" and success is not None and success.success:
            epoch, best = success.best or (0, 0.0)
            return f"best {best:.2f} at epoch {epoch} (selection-biased), last {success.success[-1]:.2f}"
        if state == "cancelled":
            return "stopped; its checkpoint can be resumed" if self._checkpoint() else "stopped"
        return ""


def _unzip(points: list[tuple[int, float]]) -> tuple[tuple[int, ...], tuple[float, ...]]:
    return tuple(p[0] for p in points), tuple(p[1] for p in points)


def _stdout_json(folder: Path) -> dict[str, Any] | None:
    """The command's ``--json`` result: the last line of its stdout that is a JSON object."""
    try:
        lines = (folder / STDOUT_NAME).read_text(encoding="utf-8", errors="replace").splitlines()
    except OSError:
        return None
    for line in reversed(lines):
        try:
            value = json.loads(line)
        except json.JSONDecodeError:
            continue
        if isinstance(value, dict):
            return value
    return None


def _eval_outcome(result: dict[str, Any] | None) -> str:
    if not result or result.get("success_rate") is None:
        return "no result on stdout"
    lo, hi = result.get("wilson_95", (0.0, 0.0))
    return (f"success {result['success_rate']:.2f} ({result.get('successes')}/{result.get('episodes')}), "
            f"95% Wilson {lo:.2f}–{hi:.2f}")


def _last_error(path: Path) -> str:
    """The last line of a job's stderr worth showing (its ``vrimit: error:`` line when there is one)."""
    try:
        text = path.read_text(encoding="utf-8", errors="replace")
    except OSError:
        return ""
    lines = [_ANSI.sub("", line).strip() for line in text.splitlines()]
    lines = [line for line in lines if line]
    errors = [line for line in lines if line.startswith("vrimit: error:")]
    return (errors or lines or [""])[-1]
