"""The Ray backend: episodes and jobs as Ray tasks, inputs and outputs through Ray's object store.

The only module that imports Ray (lazily: ``--backend ray`` without Ray installed is a one-line
error). Episodes: one task per episode (as the local pool gives its workers one episode at a
time); a worker process builds its world and loads the policy with ``parallel``'s worker code, so
"each worker its own PyBullet world" holds as on one machine, and keeps both for later episodes
while the policy's content is the same. A checkpoint goes to the workers as bytes in the object store. Jobs: one task
each, at most one per cluster CPU in flight; inputs are packed into the object store once and
unpacked in a temporary folder on the worker; the job's folder comes back packed, its paths
re-pointed at the driver's (``transfer``). Folders the user names as shared (``--shared``) are
used in place instead. A task whose worker dies is run again by Ray (``MAX_RETRIES``) from scratch
in a fresh folder, so its result cannot change, and the driver takes one result per job.
"""

from __future__ import annotations

import contextlib
import dataclasses
import hashlib
import os
import shutil
import sys
import tempfile
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

from vrimit_tui.errors import VrimitError
from vrimit_tui.evaluation.backends import RAY_MISSING, BackendError, Job, JobFn
from vrimit_tui.evaluation.rollout import EpisodeOutcome, RolloutConfig
from vrimit_tui.evaluation.transfer import install, pack, pack_contents, relocate, relocate_tree, unpack

if TYPE_CHECKING:
    from vrimit_tui.evaluation.policies import CheckpointLoader

MAX_RETRIES = 3
"""Times Ray runs a task again after its worker process or node died."""
_LOOPBACK_ONLY = "RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER"
"""Ray reads this once at import: "0" makes an instance single-machine, listening on loopback only."""

_remote: dict[str, Any] = {}
_worker_key: tuple[Any, ...] | None = None
"""What the evaluation world of this worker process was built for (task, config, policy)."""


def _ray(private_instance: bool = False) -> Any:
    """The ``ray`` module; BackendError with the install line when it is missing."""
    if private_instance and "ray" not in sys.modules:
        # A private instance of this machine needs no address reachable from elsewhere.
        os.environ.setdefault(_LOOPBACK_ONLY, "0")
    try:
        import ray
    except ImportError:
        raise BackendError(RAY_MISSING) from None
    return ray


def _tasks() -> dict[str, Any]:
    """The remote functions, made on first use (so importing this module does not import Ray)."""
    if not _remote:
        ray = _ray()
        options = {"num_cpus": 1, "max_retries": MAX_RETRIES, "scheduling_strategy": "SPREAD"}
        _remote["episodes"] = ray.remote(**options)(_episodes_on_worker)
        _remote["job"] = ray.remote(**options)(_job_on_worker)
    return _remote


def _under(path: Path, roots: Sequence[Path]) -> bool:
    resolved = Path(path).resolve()
    return any(resolved == r or r in resolved.parents for r in (Path(p).resolve() for p in roots))


def _first_line(exc: BaseException) -> str:
    text = str(exc).strip()
    return text.splitlines()[0] if text else type(exc).__name__


class RayBackend:
    """Evaluation episodes and jobs on the Ray instance this process is connected to."""

    name = "ray"

    def __init__(self, shared: Sequence[Path] = (), *, owns_connection: bool = False) -> None:
        self.shared = tuple(Path(p) for p in shared)
        self._owns = owns_connection

    @classmethod
    def connect(cls, address: str | None = None, workers: int | None = None,
                shared: Sequence[Path] = ()) -> RayBackend:
        """Join the cluster at ``address``, or start a private instance of ``workers`` CPUs (default: every
        core) on this machine; an existing connection of this process is used as it is."""
        ray = _ray(private_instance=address is None)
        if ray.is_initialized():
            return cls(shared)
        kwargs: dict[str, Any] = {"include_dashboard": False, "logging_level": "WARNING"}
        try:
            if address is None:
                from vrimit_tui.evaluation.parallel import default_workers

                ray.init(address="local", num_cpus=workers or default_workers(), **kwargs)
            else:
                ray.init(address=address, **kwargs)
        except (ConnectionError, RuntimeError, ValueError) as exc:
            where = f"the Ray cluster at {address}" if address else "a local Ray instance"
            raise BackendError(f"cannot start or reach {where}: {_first_line(exc)}") from None
        return cls(shared, owns_connection=True)

    @property
    def workers(self) -> int:
        """CPUs of the cluster: how many tasks run at once."""
        return max(1, int(_ray().cluster_resources().get("CPU", 1)))

    def close(self) -> None:
        """Disconnect (and stop the private instance) if ``connect`` made the connection."""
        if self._owns:
            _ray().shutdown()
            self._owns = False

    def __enter__(self) -> RayBackend:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- episodes ------------------------------------------------------------------------------
    def run_episodes(self, task: str, policy_spec: str, seeds: Sequence[int], config: RolloutConfig | None = None,
                     progress: Callable[[int, int], None] | None = None,
                     checkpoints: CheckpointLoader | None = None) -> tuple[list[EpisodeOutcome], int]:
        from vrimit_tui.evaluation.parallel import EvaluationInterrupted
        from vrimit_tui.evaluation.policies import BUILTIN_POLICIES, check_policy_spec

        ray = _ray()
        config = config or RolloutConfig()
        seeds = list(seeds)
        if not seeds:
            return [], 0
        check_policy_spec(policy_spec, checkpoints)
        blob, name, version = None, policy_spec, policy_spec
        if policy_spec not in BUILTIN_POLICIES:
            # Workers keep a policy while its content is the same: a run rewrites checkpoint.pt in place.
            path = Path(policy_spec).resolve()
            data = path.read_bytes()
            version = hashlib.sha256(data).hexdigest()
            if _under(path, self.shared):
                name = str(path)
            else:
                blob, name = ray.put(data), f"{version[:16]}.pt"
        remote = _tasks()["episodes"]
        pending = [remote.remote(task, config, [seed], name, version, blob, checkpoints) for seed in seeds]
        by_seed: dict[int, EpisodeOutcome] = {}
        steps = 0
        try:
            for chunk, n in self._as_finished(pending):
                steps += n
                by_seed.update((o.seed, o) for o in chunk)
                if progress is not None:
                    progress(len(by_seed), len(seeds))
        except KeyboardInterrupt:
            raise EvaluationInterrupted([by_seed[s] for s in seeds if s in by_seed], steps, len(seeds)) from None
        return [by_seed[s] for s in seeds], steps

    # -- jobs ----------------------------------------------------------------------------------
    def run_jobs(self, jobs: Sequence[Job], on_start: Callable[[Job], None] | None = None,
                 ) -> Iterator[tuple[Job, dict[str, Any]]]:
        ray = _ray()
        shipped: dict[Path, Any] = {}

        def inputs_of(job: Job) -> dict[str, tuple[str, Any]]:
            out = {}
            for name, path in job.inputs.items():
                resolved = Path(path).resolve()
                if _under(resolved, self.shared):
                    out[name] = (str(resolved), None)
                    continue
                if resolved not in shipped:
                    if not resolved.exists():
                        raise BackendError(f"job {job.key}: input {name} {resolved} does not exist")
                    shipped[resolved] = ray.put(pack(resolved))
                out[name] = (str(resolved), shipped[resolved])
            return out

        remote = _tasks()["job"]
        queue = list(jobs)
        running: dict[Any, Job] = {}

        def submit() -> None:
            while queue and len(running) < self.workers:
                job = queue.pop(0)
                out = Path(job.out).resolve()
                inputs = inputs_of(job)  # packed before the job counts as started: from then on nothing reads them
                if on_start is not None:
                    on_start(job)
                running[remote.remote(job.fn, job.spec, inputs, str(out), _under(out, self.shared), self.shared)] = job

        submit()
        try:
            while running:
                (ref,), _ = ray.wait(list(running), num_returns=1)
                job = running.pop(ref)
                result, blob = self._get(ref)
                if blob is not None:
                    install(blob, Path(job.out))
                submit()
                yield job, result
        finally:
            self._cancel(list(running))

    # -- plumbing ------------------------------------------------------------------------------
    def _as_finished(self, refs: list[Any]) -> Iterator[Any]:
        ray = _ray()
        pending = list(refs)
        try:
            while pending:
                (ref,), pending = ray.wait(pending, num_returns=1)
                yield self._get(ref)
        finally:
            self._cancel(pending)

    @staticmethod
    def _get(ref: Any) -> Any:
        """``ray.get`` with our errors: a VrimitError raised in a task as itself, lost work as BackendError
        (a bug in a task still shows its remote traceback)."""
        ray = _ray()
        try:
            return ray.get(ref)
        except ray.exceptions.RayTaskError as exc:
            cause = getattr(exc, "cause", None)
            if isinstance(cause, VrimitError):
                raise cause from None
            raise
        except ray.exceptions.RayError as exc:
            raise BackendError(f"Ray lost a task ({type(exc).__name__}): {_first_line(exc)}") from None

    @staticmethod
    def _cancel(refs: list[Any]) -> None:
        ray = _ray()
        for ref in refs:
            # Finished meanwhile, or already gone with its worker: nothing left to stop.
            with contextlib.suppress(ray.exceptions.RayError, TypeError, ValueError):
                ray.cancel(ref, force=True)


def _episodes_on_worker(task: str, config: RolloutConfig, seeds: list[int], policy: str, version: str,
                        blob: bytes | None, checkpoints: CheckpointLoader | None,
                        ) -> tuple[list[EpisodeOutcome], int]:
    """A Ray task: roll out ``seeds`` in this worker's world, built (or rebuilt) for this policy:
    ``policy`` is a built-in name or a path (a file name in ``blob``'s folder), ``version`` its content's digest."""
    from vrimit_tui.evaluation import parallel

    global _worker_key
    # Plain values: a config unpickled in a task need not compare equal to the one of the task before.
    key = (task, dataclasses.astuple(config), policy, version)
    if _worker_key != key:
        parallel._close_worker()
        _worker_key = None
        if blob is None:
            parallel._init_worker(task, policy, config, checkpoints)
        else:
            # The policy is loaded while the world is built, so the file need not outlive that.
            with tempfile.TemporaryDirectory(prefix="vrimit-policy-") as tmp:
                path = Path(tmp) / policy
                path.write_bytes(blob)
                parallel._init_worker(task, str(path), config, checkpoints)
        _worker_key = key
    return parallel._run_chunk(seeds)


def _job_on_worker(fn: JobFn, spec: Any, inputs: dict[str, tuple[str, Any]], out: str, in_place: bool,
                   shared: tuple[Path, ...]) -> tuple[dict[str, Any], bytes | None]:
    """A Ray task: one job in a fresh folder of this worker; its result and, unless in place, its packed folder."""
    ray = _ray()
    backend = RayBackend(shared)
    tmp = Path(tempfile.mkdtemp(prefix="vrimit-job-"))
    try:
        local: dict[str, Path] = {}
        mapping: dict[str, str] = {}
        for name, (driver_path, blob) in inputs.items():
            if blob is None:
                local[name] = Path(driver_path)
            else:
                copy = unpack(ray.get(blob), tmp / "in" / name)
                local[name] = copy
                mapping[str(copy.resolve())] = driver_path
        work = Path(out) if in_place else tmp / "out"
        work.mkdir(parents=True, exist_ok=True)
        result = fn(spec, local, work, backend)
        if not in_place:
            mapping[str(work.resolve())] = out
        if mapping:
            relocate_tree(work, mapping)
            result = relocate(result, mapping)
        return result, None if in_place else pack_contents(work)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
