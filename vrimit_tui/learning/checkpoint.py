"""Self-describing checkpoints, written atomically, read without executing code.

A checkpoint is one ``torch.save`` file of plain data and tensors: the format tag, the task, the
state and action names, where the data came from (store paths, episode ids), the training config,
the epoch, each network's weights with its normalisation and parametrisation, and each trainer's
optimizer and RNG state. It is written to a temporary file beside the target and moved over it
with ``os.replace``, so a reader (or a crash, or Ctrl-C) only ever sees a whole checkpoint. It is
read with ``torch.load(weights_only=True)``, which refuses anything but data.
"""

from __future__ import annotations

import os
import pickle
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import torch

from vrimit_tui.learning.errors import CheckpointError

FORMAT = "vrimit-checkpoint"
VERSION = 1
KINDS: tuple[str, ...] = ("train", "augment")
"""``train``: a BC policy (``vrimit train``); ``augment``: the stage-1 BC and IBC models."""


@dataclass(frozen=True)
class Checkpoint:
    """A loaded checkpoint: its payload and where it came from."""

    path: Path
    payload: dict

    @property
    def kind(self) -> str:
        return str(self.payload["kind"])

    @property
    def epoch(self) -> int:
        return int(self.payload["epoch"])

    @property
    def task(self) -> str | None:
        return self.payload.get("task")

    def model(self, name: str) -> dict:
        """The record of network ``name`` (``bc`` or ``ibc``); CheckpointError when it has none."""
        models = self.payload.get("models", {})
        if name not in models:
            have = ", ".join(models) or "none"
            raise CheckpointError(f"checkpoint {self.path} holds no {name!r} model (it has {have})")
        return models[name]

    def policy_record(self) -> dict:
        """The BC policy's record (the policy ``vrimit eval`` runs)."""
        return self.model("bc")


def save_checkpoint(path: str | Path, payload: dict) -> Path:
    """Write ``payload`` (with the format tag and the UTC time added) to ``path`` atomically; returns the path."""
    target = Path(path)
    if payload.get("kind") not in KINDS:
        raise CheckpointError(f"checkpoint kind must be one of {', '.join(KINDS)}, got {payload.get('kind')!r}")
    data = {"format": FORMAT, "version": VERSION, "saved": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
            **payload}
    try:
        target.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=target.parent, prefix=f".{target.name}.", suffix=".tmp")
    except OSError as exc:
        raise CheckpointError(f"cannot write checkpoint {target}: {exc}") from exc
    try:
        with os.fdopen(fd, "wb") as f:
            torch.save(data, f)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, target)
    except BaseException as exc:
        Path(tmp).unlink(missing_ok=True)
        if isinstance(exc, OSError):
            raise CheckpointError(f"cannot write checkpoint {target}: {exc}") from exc
        raise
    return target


def load_checkpoint(path: str | Path, kind: str | None = None) -> Checkpoint:
    """Read a checkpoint; CheckpointError when it is missing, damaged, foreign or not of ``kind``."""
    source = Path(path)
    if not source.is_file():
        raise CheckpointError(f"no checkpoint at {source}")
    try:
        data = torch.load(source, map_location="cpu", weights_only=True)
    except (OSError, EOFError, RuntimeError, ValueError, pickle.UnpicklingError) as exc:
        raise CheckpointError(f"cannot read checkpoint {source}: {exc}") from exc
    if not isinstance(data, dict) or data.get("format") != FORMAT:
        raise CheckpointError(f"{source} is not a vrimit checkpoint")
    if data.get("version") != VERSION:
        raise CheckpointError(
            f"checkpoint {source} has format version {data.get('version')}, this vrimit reads {VERSION}")
    checkpoint = Checkpoint(source, data)
    if kind is not None and checkpoint.kind != kind:
        raise CheckpointError(f"checkpoint {source} is a {checkpoint.kind!r} checkpoint, expected {kind!r}")
    return checkpoint


def load_policy(path: str | Path, task: object | None = None):
    """What ``vrimit_tui.evaluation.policies.load_policy`` calls for a checkpoint file
    (its ``CHECKPOINT_LOADER`` contract): ``policy.load_checkpoint_policy``."""
    from vrimit_tui.learning.policy import load_checkpoint_policy

    return load_checkpoint_policy(path, task)
