"""Self-describing checkpoints, written atomically, read without executing code.

A checkpoint is one ``torch.save`` file of plain data and tensors: the format tag, the task, the
state and action names, where the data came from (store paths, episode ids), the training config,
the epoch, each network's weights with its normalisation and parametrisation, and each trainer's
optimizer and RNG state. It is written to a temporary file beside the target and moved over it
with ``os.replace``, so a reader (or a crash, or Ctrl-C) only ever sees a whole checkpoint; like
every file a run writes it gets the mode the umask gives. Before ``torch.load(weights_only=True)``
(which refuses anything but data) reads it, the zip archive's directory and every entry's CRC are
checked: torch reads a file with damaged tensor bytes without a word; before that, an archive that
unpacks to more than it takes on disk (a zip bomb: torch never compresses) is refused unpacked. A
damaged file, whatever the damage, is one ``CheckpointError``: "CKPT is damaged or truncated: …"; a
pickle that asks to run code is refused as that, naming what it asks for.

torch is imported where it is used, so a command can check a ``--policy`` file without loading it.
"""

from __future__ import annotations

import io
import pickle
import re
import time
import zipfile
from dataclasses import dataclass
from pathlib import Path

from vrimit_tui.learning.errors import CheckpointError
from vrimit_tui.store.fsio import atomic_write_bytes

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
    import torch

    target = Path(path)
    if payload.get("kind") not in KINDS:
        raise CheckpointError(f"checkpoint kind must be one of {', '.join(KINDS)}, got {payload.get('kind')!r}")
    data = {"format": FORMAT, "version": VERSION, "saved": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
            **payload}
    buffer = io.BytesIO()
    torch.save(data, buffer)
    try:
        target.parent.mkdir(parents=True, exist_ok=True)
        atomic_write_bytes(target, buffer.getvalue(), durable=True)
    except OSError as exc:
        raise CheckpointError(f"cannot write checkpoint {target}: {exc}") from exc
    return target


def damaged(path: Path, reason: str) -> CheckpointError:
    """The one error for a checkpoint file that cannot be read whole, whatever the damage."""
    return CheckpointError(f"{path} is damaged or truncated: {reason}")


def check_file(path: str | Path) -> None:
    """CheckpointError unless ``path`` is a whole checkpoint archive (its directory and CRCs check out).

    Reads the file but not torch: cheap enough to run before starting evaluation workers.
    """
    source = Path(path)
    try:
        with zipfile.ZipFile(source) as archive:
            _check_sizes(source, archive)
            bad = archive.testzip()
    except zipfile.BadZipFile:
        raise damaged(source, "it is not a whole checkpoint archive (a file `vrimit train` writes)") from None
    except (OSError, EOFError, ValueError, NotImplementedError, zipfile.LargeZipFile) as exc:
        raise damaged(source, f"its archive cannot be read ({exc})") from None
    if bad is not None:
        raise damaged(source, f"its entry {bad} does not match its checksum")


def _check_sizes(source: Path, archive: zipfile.ZipFile) -> None:
    """CheckpointError for an archive that unpacks to more than it takes on disk, before a byte is unpacked:
    torch stores every entry uncompressed, so only a foreign file (a zip bomb) expands."""
    on_disk = source.stat().st_size
    unpacked = sum(info.file_size for info in archive.infolist())
    if unpacked > on_disk:
        raise CheckpointError(f"{source} is not a checkpoint vrimit writes: its {on_disk} bytes unpack to {unpacked} "
                              "(torch stores a checkpoint uncompressed); refused without unpacking it")


_GLOBAL = re.compile(r"(?:unsupported|Unsupported global:) GLOBAL ([\w.]+)")


def _refused_pickle(source: Path, exc: Exception) -> CheckpointError | None:
    """The error for a pickle that asks to run code (what ``weights_only`` refuses), naming what it asked for."""
    text = str(exc)
    if "Weights only load failed" not in text:
        return None
    m = _GLOBAL.search(text)
    what = f" (it asks for {m.group(1)})" if m else ""
    return CheckpointError(f"{source} asks to run code when loaded{what}, which a checkpoint vrimit writes never "
                           "does: refused without running it. Load it only if you trust who made it, and not "
                           "with vrimit")


def load_checkpoint(path: str | Path, kind: str | None = None) -> Checkpoint:
    """Read a checkpoint; CheckpointError when it is missing, damaged, foreign or not of ``kind``."""
    import torch

    source = Path(path)
    if not source.is_file():
        raise CheckpointError(f"no checkpoint at {source}")
    check_file(source)
    try:
        data = torch.load(source, map_location="cpu", weights_only=True)
    except (OSError, EOFError, RuntimeError, ValueError, pickle.UnpicklingError) as exc:
        refused = _refused_pickle(source, exc)
        if refused is not None:
            raise refused from None
        # torch's messages run to a paragraph; its first sentence says what failed
        reason = str(exc).strip().split("\n")[0].split(". ")[0] or type(exc).__name__
        raise damaged(source, reason) from None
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
    """The trained policy of a checkpoint file: ``policy.load_checkpoint_policy``."""
    from vrimit_tui.learning.policy import load_checkpoint_policy

    return load_checkpoint_policy(path, task)


class CheckpointPolicies:
    """Evaluation's ``CheckpointLoader`` for vrimit checkpoints: what the commands, runs and benches that
    evaluate a trained policy inject (``CHECKPOINTS``)."""

    def check_file(self, path: Path) -> None:
        check_file(path)

    def load_policy(self, path: Path, task: object):
        return load_policy(path, task)


CHECKPOINTS = CheckpointPolicies()
