"""Where work runs: this machine's processes (the default) or a Ray cluster, behind one small interface.

Two kinds of work go through a backend. *Episodes*: closed-loop rollouts of one policy on many
seeds (``vrimit eval``, the evaluations of a training run), whose outcomes depend on the seed
alone, so every backend returns the same outcomes. *Jobs*: a training run with its evaluations
(a Figure 4 cell, a sweep point), a module-level function that reads named input paths and
writes into one output folder; a backend runs many of them and yields each as it finishes.

``LocalBackend`` is what one machine always did: jobs one after another in this process,
episodes on worker processes (``evaluation.parallel``). ``RayBackend`` (``ray_backend``, which
alone imports Ray, so the core stays light) runs both as Ray tasks.
"""

from __future__ import annotations

import json
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, Protocol

from vrimit_tui.errors import ConfigError, VrimitError
from vrimit_tui.evaluation.rollout import EpisodeOutcome, RolloutConfig

if TYPE_CHECKING:
    from vrimit_tui.evaluation.policies import CheckpointLoader

BACKENDS: tuple[str, ...] = ("local", "ray")
RAY_MISSING = "--backend ray needs Ray, which is not installed: pip install -e '.[ray]' (in the vrimit checkout)"


class BackendError(VrimitError):
    """The backend cannot be reached or lost work it cannot recover (Ray missing, a dead cluster)."""

    title = "Backend error"


JobFn = Callable[[Any, dict[str, Path], Path, "Backend"], dict[str, Any]]
"""``fn(spec, inputs, out, backend) -> result``: read the named ``inputs``, write into ``out``, evaluate
through ``backend``; the result must be JSON-able. Module-level, so a Ray worker can import it."""


@dataclass(frozen=True)
class Job:
    """One unit of work: ``fn(spec, inputs, out, backend)`` with ``out`` the folder it fills on the driver."""

    key: str
    """Unique among the jobs of one ``run_jobs`` call."""
    fn: JobFn
    spec: Any
    """Picklable settings of the job."""
    out: Path
    inputs: dict[str, Path] = field(default_factory=dict)
    """Files or folders the job reads (demo stores, checkpoints), by name."""


def finished_result(path: Path, settings: dict[str, Any], what: str) -> dict[str, Any] | None:
    """The result ``record_finished`` left at ``path``: None if there is none (or it is torn, so the job runs
    again); ConfigError naming the settings that differ if it was run with other ``settings`` (JSON-normalised)."""
    try:
        record = json.loads(Path(path).read_text(encoding="utf-8"))
    except FileNotFoundError:
        return None
    except (OSError, UnicodeDecodeError, json.JSONDecodeError):
        return None
    theirs = record.get("settings") or {}
    if theirs != settings:
        differ = sorted(k for k in set(theirs) | set(settings) if theirs.get(k) != settings.get(k))
        raise ConfigError(f"{path} records a finished {what} run with other settings ({', '.join(differ)}); "
                          "choose another output or the same settings")
    return record["result"]


def record_finished(path: Path, settings: dict[str, Any], result: dict[str, Any]) -> None:
    """Record a finished job's ``result`` and the ``settings`` it ran with, atomically, for ``finished_result``."""
    from vrimit_tui.store.fsio import atomic_write_bytes

    atomic_write_bytes(Path(path), json.dumps({"settings": settings, "result": result}).encode(), durable=False)


class Backend(Protocol):
    """What evaluation, Figure 4 and sweeps call; ``close`` releases what the backend started."""

    name: str

    @property
    def workers(self) -> int:
        """How many episodes (or jobs) run at once."""
        ...

    def run_episodes(self, task: str, policy_spec: str, seeds: Sequence[int], config: RolloutConfig | None = None,
                     progress: Callable[[int, int], None] | None = None,
                     checkpoints: CheckpointLoader | None = None) -> tuple[list[EpisodeOutcome], int]:
        """Outcomes of ``policy_spec`` on every seed, in seed order, and the physics steps run; a checkpoint
        file as ``policy_spec`` is read by ``checkpoints`` (the caller's loader: evaluation has none)."""
        ...

    def run_jobs(self, jobs: Sequence[Job], on_start: Callable[[Job], None] | None = None,
                 ) -> Iterator[tuple[Job, dict[str, Any]]]:
        """Run every job; yield ``(job, result)`` as each finishes, its files already in ``job.out``."""
        ...

    def close(self) -> None:
        ...

    def __enter__(self) -> Backend:
        ...

    def __exit__(self, *exc: object) -> None:
        ...


class LocalBackend:
    """This machine: jobs in turn in this process, episodes on ``workers`` processes."""

    name = "local"

    def __init__(self, workers: int = 1) -> None:
        if not isinstance(workers, int) or workers < 1:
            raise ConfigError(f"workers must be an integer >= 1, got {workers}")
        self.workers = workers

    def run_episodes(self, task: str, policy_spec: str, seeds: Sequence[int], config: RolloutConfig | None = None,
                     progress: Callable[[int, int], None] | None = None,
                     checkpoints: CheckpointLoader | None = None) -> tuple[list[EpisodeOutcome], int]:
        from vrimit_tui.evaluation.parallel import run_episodes

        return run_episodes(task, policy_spec, seeds, workers=min(self.workers, max(1, len(seeds))), config=config,
                            progress=progress, checkpoints=checkpoints)

    def run_jobs(self, jobs: Sequence[Job], on_start: Callable[[Job], None] | None = None,
                 ) -> Iterator[tuple[Job, dict[str, Any]]]:
        for job in jobs:
            if on_start is not None:
                on_start(job)
            Path(job.out).mkdir(parents=True, exist_ok=True)
            yield job, job.fn(job.spec, dict(job.inputs), Path(job.out), self)

    def close(self) -> None:
        """Nothing outlives a call: the worker processes of each evaluation are gone when it returns."""

    def __enter__(self) -> LocalBackend:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def make_backend(name: str, *, workers: int | None = None, address: str | None = None,
                 shared: Sequence[Path] = ()) -> Backend:
    """The backend ``--backend name`` asks for.

    ``workers``: local worker processes, or the CPUs of a Ray instance started here (default: the cores
    of this machine). ``address``: a Ray cluster to join (``auto``, ``HOST:PORT``, ``ray://…``); without
    it Ray starts a private instance on this machine. ``shared``: folders every Ray worker sees at the
    same path, whose files are used in place instead of going through Ray's object store.
    """
    from vrimit_tui.evaluation.parallel import default_workers

    if name == "local":
        if address is not None or shared:
            raise ConfigError("--address and --shared are options of --backend ray")
        return LocalBackend(workers or default_workers())
    if name == "ray":
        from vrimit_tui.evaluation.ray_backend import RayBackend

        return RayBackend.connect(address=address, workers=workers, shared=tuple(Path(p) for p in shared))
    raise ConfigError(f"backend must be one of {', '.join(BACKENDS)}, got {name!r}")
