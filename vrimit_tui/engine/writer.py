"""Saves beside the control loop: handed-over episodes go to a writer process, which puts them in the store.

The loop hands a finished episode over (``EpisodeRecorder.hand_over``: its buffers move, nothing
is copied in the tick) with ``submit`` and keeps ticking. A thread of the engine ships it to the
writer process (``engine/writer_child.py``) through a pipe: the filled part of each buffer as raw
bytes, written with the GIL released, so the loop never waits for zarr, numcodecs or the disk and
never shares a GIL with them. The writer process opens the store for just that save (so other tools
can write between saves) and calls its ``append_episode``: durability is the store's, unchanged.
Each save ends in one ``SaveOutcome`` (the episode id, or the error as its own class), reported once
by ``outcomes()``. An episode leaves memory only when the store said it is durable: a failed one is
held (``take_failed``) for the loop to put back in the recorder, to be saved again or discarded.

``start`` (called before the loop asks for real-time scheduling) starts the thread, which keeps
normal scheduling and starts the process, which lowers itself to nice 10 under SCHED_BATCH
(``WRITER_NICE``) once it has imported the store; a writer never started starts at its first ``submit``.
"""

from __future__ import annotations

import contextlib
import os
import subprocess
import sys
import threading
from array import array
from collections import deque
from collections.abc import Iterator
from dataclasses import dataclass
from multiprocessing.connection import Connection
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from vrimit_tui.errors import StoreError, VrimitError

if TYPE_CHECKING:
    from vrimit_tui.store.recorder import EpisodeRecorder, HandedOver

SWITCH_INTERVAL_S = 0.0005
"""``sys.setswitchinterval`` in the engine process: the longest the loop waits for the GIL while the
shipping thread runs Python between its pipe writes (the default 5 ms is five ticks at 1 kHz) [s]."""

class WriterDiedError(StoreError):
    """The writer process died before it answered (killed, crashed): its save may or may not have committed."""


WRITER_NICE = 10
"""The writer process runs at this nice value under SCHED_BATCH, so under normal scheduling too the loop
wins the CPU from it (a save then takes longer; the loop does not)."""


@dataclass(frozen=True, slots=True)
class SaveOutcome:
    """How one save ended: ``episode_id`` when the store has it durably, else ``error``."""

    ticket: int
    """The number ``submit`` gave the save (one per hand-over, counting from 1)."""
    episode_id: str | None
    error: VrimitError | None = None
    pairs: int = 0
    ticks: int = 0

    @property
    def saved(self) -> bool:
        return self.episode_id is not None


@dataclass(slots=True)
class _Job:
    ticket: int
    episode: HandedOver
    store: Path


class EpisodeWriter:
    """Saves handed-over episodes in order, in a writer process fed by one thread; ``submit`` never blocks."""

    def __init__(self, recorder: EpisodeRecorder) -> None:
        self._recorder = recorder
        self._queue: deque[_Job] = deque()
        self._outcomes: deque[SaveOutcome] = deque()
        self._failed: deque[tuple[_Job, SaveOutcome]] = deque()
        self._wake = threading.Condition()
        self._busy = 0
        self._tickets = 0
        self._closing = False
        self._aborting = False
        self._thread: threading.Thread | None = None
        self._child: WriterChild | None = None

    def start(self) -> None:
        """Start the shipping thread (it starts the writer process); call it before real-time scheduling."""
        if self._thread is None:
            self._thread = threading.Thread(target=self._run, name="vrimit-writer", daemon=True)
            self._thread.start()

    def submit(self, episode: HandedOver, store: Path) -> int:
        """Queue ``episode`` for saving into ``store``; returns its ticket at once."""
        self.start()
        self._tickets += 1
        with self._wake:
            self._busy += 1
            self._queue.append(_Job(self._tickets, episode, Path(store)))
            self._wake.notify()
        return self._tickets

    @property
    def in_flight(self) -> int:
        """Saves handed over and not yet ended."""
        return self._busy

    @property
    def held(self) -> int:
        """Episodes whose save failed, held in memory until ``take_failed`` returns them."""
        return len(self._failed)

    @property
    def ready(self) -> int:
        """Outcomes waiting for ``outcomes()``."""
        return len(self._outcomes)

    @property
    def child_pid(self) -> int | None:
        """The writer process's id while it runs."""
        return self._child.pid if self._child is not None else None

    def outcomes(self) -> list[SaveOutcome]:
        """The saves that ended since the last call, oldest first (each reported once)."""
        out = []
        while self._outcomes:
            out.append(self._outcomes.popleft())
        return out

    def take_failed(self) -> HandedOver | None:
        """The oldest episode whose save failed (it leaves the writer's keeping), or None."""
        if not self._failed:
            return None
        job, _outcome = self._failed.popleft()
        return job.episode

    def failed_stores(self) -> Iterator[tuple[HandedOver, Path]]:
        """Take every held episode with the store it was meant for (an exiting engine saves them itself)."""
        while self._failed:
            job, _ = self._failed.popleft()
            yield job.episode, job.store

    def unshipped(self) -> list[tuple[HandedOver, Path]]:
        """Take the queued episodes the writer process has not been sent yet (an exiting engine that
        cannot wait longer saves them itself; the one being saved is finished by the writer process)."""
        with self._wake:
            jobs, self._queue = list(self._queue), deque()
            self._busy -= len(jobs)
        return [(job.episode, job.store) for job in jobs]

    def abort(self, timeout_s: float = 5.0) -> None:
        """Kill the writer process in the middle of its save (the store survives a cut save) and wait
        until its thread has held that episode as failed, so the caller can save it another way."""
        self._aborting = True  # the caller saves the cut episode itself, through ``append_once``
        child = self._child
        if child is not None:
            child.kill()
        self.drain(timeout_s)

    def drain(self, timeout_s: float) -> bool:
        """Wait until every submitted save ended; False if ``timeout_s`` passed first."""
        with self._wake:
            return self._wake.wait_for(lambda: self._busy == 0, timeout_s)

    def close(self, timeout_s: float = 30.0) -> None:
        """Finish the queued saves (up to ``timeout_s``), then end the thread and the writer process. One
        not finished by then is finished by the writer process on its own (it holds the whole episode)."""
        with self._wake:
            self._closing = True
            self._wake.notify_all()
        if self._thread is not None:
            self._thread.join(timeout_s)

    def _run(self) -> None:
        try:
            self._child = WriterChild()
        except OSError as exc:
            self._child = None
            _warn(f"cannot start the writer process ({exc}); saves will fail until it starts")
        try:
            while True:
                with self._wake:
                    self._wake.wait_for(lambda: self._queue or self._closing)
                    if not self._queue:
                        return
                    job = self._queue.popleft()
                outcome = self._save(job)
                with self._wake:
                    self._outcomes.append(outcome)
                    self._busy -= 1
                    self._wake.notify_all()
        finally:
            if self._child is not None:  # idle: every save it was given has been answered
                self._child.kill()
                self._child.close()

    def _find(self, episode: HandedOver, store: Path) -> str | None:
        """The id under which ``store`` holds ``episode`` (asked of a fresh writer process), or None;
        None too when that cannot be told (the save then counts as failed, and its retry saves once)."""
        try:
            return self._fresh_child().find(episode, store)
        except (VrimitError, OSError):
            return None

    def _fresh_child(self) -> WriterChild:
        """A new writer process in place of one that died (whose pipes are closed)."""
        if self._child is not None:
            self._child.close()
        self._child = None
        self._child = WriterChild()
        return self._child

    def _save(self, job: _Job) -> SaveOutcome:
        episode = job.episode
        figures = {"pairs": episode.pair_count, "ticks": episode.tick_count}
        try:
            child = self._child if self._child is not None and self._child.alive else self._fresh_child()
            try:
                episode_id = child.save(episode, job.store)
            except WriterDiedError:
                # It may have died between its commit and its answer: a fresh writer looks for the
                # recording first, so the episode is neither reported lost nor saved twice.
                found = None if self._aborting else self._find(episode, job.store)
                if found is None:
                    raise
                episode_id = found
        except VrimitError as exc:
            error: VrimitError = exc
        except OSError as exc:  # the writer process could not be started or died
            error = StoreError(f"the writer process failed before saving into {job.store}: {exc}")
        else:
            self._recorder.recycle(episode)
            return SaveOutcome(job.ticket, episode_id, **figures)
        outcome = SaveOutcome(job.ticket, None, error, **figures)
        self._failed.append((job, outcome))
        return outcome


class WriterChild:
    """The writer process (``python -m vrimit_tui.engine.writer_child``) and the pipe to it."""

    def __init__(self) -> None:
        env = dict(os.environ)
        root = str(Path(__file__).resolve().parents[2])
        env["PYTHONPATH"] = os.pathsep.join(p for p in (root, env.get("PYTHONPATH", "")) if p)
        self._proc = subprocess.Popen([sys.executable, "-m", "vrimit_tui.engine.writer_child", str(os.getpid())],
                                      stdin=subprocess.PIPE,
                                      stdout=subprocess.PIPE, env=env, close_fds=True)
        assert self._proc.stdin is not None and self._proc.stdout is not None
        self._to = Connection(os.dup(self._proc.stdin.fileno()), readable=False)
        self._from = Connection(os.dup(self._proc.stdout.fileno()), writable=False)
        self._proc.stdin.close()
        self._proc.stdout.close()

    @property
    def pid(self) -> int:
        return self._proc.pid

    @property
    def alive(self) -> bool:
        return self._proc.poll() is None

    def save(self, episode: HandedOver, store: Path) -> str:
        """Ship ``episode`` (the filled part of each buffer, as bytes) and wait for the store's answer."""
        header, arrays = pack(episode, store)
        try:
            self._to.send(header)
            for block in arrays:
                self._to.send_bytes(block)
            kind, payload = self._from.recv()
        except (EOFError, OSError) as exc:
            raise self._died(store, exc) from None
        return str(self._answer(kind, payload))

    def find(self, episode: HandedOver, store: Path) -> str | None:
        """The id of the committed episode in ``store`` that is ``episode``'s recording, or None."""
        try:
            self._to.send({"find": tuple(episode.key()), "store": str(store), "arrays": []})
            kind, payload = self._from.recv()
        except (EOFError, OSError) as exc:
            raise self._died(store, exc) from None
        found = self._answer(kind, payload)
        return None if found is None else str(found)

    def _died(self, store: Path, exc: BaseException) -> WriterDiedError:
        code = self._proc.poll()
        return WriterDiedError(f"the writer process died during the save into {store} (exit status {code}): "
                               f"{type(exc).__name__}")

    @staticmethod
    def _answer(kind: str, payload: Any) -> Any:
        if kind == "error":
            from vrimit_tui.engine.protocol import decode_error

            raise decode_error(*payload)
        return payload

    def kill(self) -> None:
        """Kill the writer process now (a save it is in is cut)."""
        with contextlib.suppress(OSError):
            self._proc.kill()

    def close(self) -> None:
        """End the writer process (it finishes the save it is in) and wait for it."""
        with contextlib.suppress(OSError):
            self._to.close()
        try:
            self._proc.wait(30.0)
        except subprocess.TimeoutExpired:
            self._proc.kill()
            self._proc.wait()
        self._from.close()


_ARRAYS = ("_t", "_q", "_qc", "_g", "_lost", "_s_state", "_s_tick", "_pair_lost", "_raw", "_raw_ends", "_raw_t")
_BUFFER_ONLY = ("_cap", "_kcap")
_ROWS = {"_t": "_n", "_q": "_n", "_qc": "_n", "_g": "_n", "_lost": "_n", "_s_state": "_k", "_s_tick": "_k",
         "_pair_lost": "_k"}


def pack(episode: HandedOver, store: Path) -> tuple[dict[str, Any], list[memoryview]]:
    """A handed-over episode as a small header and its buffers' filled parts as memoryviews (no copy)."""
    f = episode.fields
    header: dict[str, Any] = {k: v for k, v in f.items() if k not in _ARRAYS and k not in _BUFFER_ONLY}
    header.update(store=str(store), success=episode.success, label=episode.label, demo_rate_hz=episode.demo_rate_hz,
                  arrays=[])
    blocks = []
    for name in _ARRAYS:
        value = f[name]
        if name in _ROWS:
            arr = np.ascontiguousarray(value[: int(f[_ROWS[name]])])
            header["arrays"].append((name, arr.dtype.str, arr.shape))
            blocks.append(memoryview(arr).cast("B"))
        else:  # the raw stream: a bytearray and two array("q")
            header["arrays"].append((name, "raw", None))
            blocks.append(memoryview(value).cast("B"))
    return header, blocks


def unpack(header: dict[str, Any], blocks: list[bytes]) -> HandedOver:
    """The ``HandedOver`` that ``pack`` shipped, rebuilt on the writer's side."""
    from vrimit_tui.store.recorder import HandedOver

    fields = {k: v for k, v in header.items() if k not in ("store", "success", "label", "demo_rate_hz", "arrays")}
    for (name, dtype, shape), block in zip(header["arrays"], blocks, strict=True):
        if dtype != "raw":
            fields[name] = np.frombuffer(block, dtype=np.dtype(dtype)).reshape(shape)
        elif name == "_raw":
            fields[name] = bytearray(block)
        else:
            fields[name] = array("q", block)
    return HandedOver(fields, header["success"], header["label"], header["demo_rate_hz"])


def _warn(text: str) -> None:
    print(f"vrimit engine: {text}", file=sys.stderr, flush=True)
