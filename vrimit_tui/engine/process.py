"""The engine in a process of its own: commands over a pipe, telemetry in shared memory.

A UI (or any client) never shares a GIL with the control loop, so a UI hiccup never stalls
control, and a UI crash never takes the robot or an in-progress demo with it. The child ignores
SIGINT and SIGHUP (the client decides when to stop: a dropped SSH link hangs up the whole process
group), stops on SIGTERM, and exits by itself when the client goes away. However it stops, an
episode still in memory is saved first into the store the client named, labelled ``interrupted``.
"""

from __future__ import annotations

import contextlib
import importlib
import multiprocessing as mp
import os
import signal
import sys
import threading
import time
from multiprocessing.connection import Connection
from multiprocessing.shared_memory import SharedMemory
from pathlib import Path
from typing import Any

from vrimit_tui.engine import segments
from vrimit_tui.engine.engine import Engine, EngineConfig
from vrimit_tui.engine.realtime import Scheduling
from vrimit_tui.engine.telemetry import Telemetry, TelemetryBuffer
from vrimit_tui.errors import ConfigError, RobotError, StoreError, VrimitError
from vrimit_tui.hand.protocol import DROP_REASONS
from vrimit_tui.store.episode import INTERRUPTED_LABEL
from vrimit_tui.tasks.registry import make_task

POLL_EVERY_TICKS = 10
"""Commands are picked up every N ticks (10 ms at 1 kHz): a pipe poll is a syscall."""
RESCUE_WAIT_S = 5.0
"""How long the rescue save waits for a store another tool holds locked [s]."""

_ERRORS: dict[str, type[VrimitError]] = {"ConfigError": ConfigError, "RobotError": RobotError, "StoreError": StoreError}


class EngineProcess:
    """Starts an ``Engine`` in a child process; ``snapshot()`` and ``command()`` talk to it."""

    def __init__(self, config: EngineConfig | None = None, task: str | None = None,
                 log_path: Path | None = None) -> None:
        self.config = config or EngineConfig()
        self.task = task
        """Name of the task whose scene the engine builds (``reach``, ``pick_place``), or None."""
        self.log_path = log_path
        """Where the child's stdout and stderr go (appended); None keeps the client's. A full-screen
        client passes one, so nothing the engine prints lands on its screen."""
        self._shm: SharedMemory | None = None
        self._conn: Connection | None = None
        self._proc: mp.process.BaseProcess | None = None
        self._telemetry: TelemetryBuffer | None = None
        self._telemetry_lock = threading.Lock()
        self.address: tuple[str, int] | None = None
        self.scheduling: Scheduling | None = None
        """What the engine's loop runs under (policy, priority, nice, CPU, one-line message), from its ready message."""

    def start(self, timeout_s: float = 60.0) -> None:
        """Spawn the engine and wait until it is ticking; raises the child's error if it fails.
        Interrupted (Ctrl-C) while starting, it stops the child and frees the shared memory first."""
        try:
            self._start(timeout_s)
        except BaseException:
            self.stop()
            raise

    def _start(self, timeout_s: float) -> None:
        ctx = mp.get_context("spawn")
        segments.remove_orphans()  # left by an app or engine host killed before it could unlink its own
        self._shm = segments.create_segment(TelemetryBuffer.nbytes(DROP_REASONS))
        self._telemetry = TelemetryBuffer(DROP_REASONS, self._shm.buf)
        parent, child = ctx.Pipe()
        self._conn = parent
        log = str(self.log_path) if self.log_path is not None else None
        self._proc = ctx.Process(target=_child_main, args=(self.config, self.task, self._shm.name, child, log),
                                 daemon=True)
        self._proc.start()
        child.close()
        if not parent.poll(timeout_s):
            raise RobotError(f"the engine did not start within {timeout_s:.0f} s")
        try:
            kind, *payload = parent.recv()
        except EOFError:
            where = f" (see {self.log_path})" if self.log_path is not None else ""
            raise RobotError(f"the engine process died while starting{where}") from None
        if kind == "error":
            raise _ERRORS.get(payload[0], VrimitError)(payload[1])
        self.address = tuple(payload[0])
        self.scheduling = payload[1]

    def snapshot(self) -> Telemetry:
        """A consistent copy of the engine's latest telemetry (no round trip to the engine). Safe
        beside a ``stop`` in another thread: the shared memory is never read once it is being freed."""
        with self._telemetry_lock:
            if self._telemetry is None:
                raise RobotError("the engine is not running")
            return self._telemetry.snapshot()

    def command(self, name: str, timeout_s: float = 5.0, **kwargs: Any) -> Any:
        """Send one command and return its reply: ``engage``, ``release``, ``reset``, ``home``,
        ``reset_episode(seed)``, ``record_start(operator, source, store)`` (``store``: where the episode
        goes if the engine must save it by itself), ``record_stop``, ``save(store, success, label)`` →
        episode id, ``discard``, ``summary``."""
        if self._conn is None or self._proc is None or not self._proc.is_alive():
            raise RobotError("the engine is not running")
        self._conn.send((name, kwargs))
        if not self._conn.poll(timeout_s):
            raise RobotError(f"the engine did not answer {name!r} within {timeout_s} s")
        kind, payload = self._conn.recv()
        if kind == "error":
            raise _ERRORS.get(payload[0], VrimitError)(payload[1])
        return payload

    @property
    def alive(self) -> bool:
        return self._proc is not None and self._proc.is_alive()

    @property
    def telemetry_name(self) -> str | None:
        """Name of the shared memory holding the telemetry, for readers in other processes
        (``TelemetryBuffer(..., attach=True)``); None while not running."""
        return self._shm.name if self._shm is not None else None

    @property
    def pid(self) -> int | None:
        """The engine process's id (its loop runs on the main thread, whose thread id this is too)."""
        return self._proc.pid if self._proc is not None else None

    def stop(self, timeout_s: float = 5.0) -> None:
        """Ask the engine to stop, wait for it, and free the shared memory."""
        if self._conn is not None:
            with contextlib.suppress(BrokenPipeError, OSError):
                self._conn.send(("stop", {}))
        if self._proc is not None and self._proc.pid is not None:  # started (a failed spawn never was)
            self._proc.join(timeout_s)
            if self._proc.is_alive():
                self._proc.kill()
                self._proc.join()
        if self._conn is not None:
            self._conn.close()
        with self._telemetry_lock:
            self._telemetry = None
        if self._shm is not None:
            self._shm.close()
            self._shm.unlink()
        self._shm = self._conn = self._proc = None

    def __enter__(self) -> EngineProcess:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()


def _child_main(config: EngineConfig, task_name: str | None, shm_name: str, conn: Connection,
                log_path: str | None = None) -> None:
    if log_path is not None:
        _redirect_output(log_path)
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGHUP, signal.SIG_IGN)
    # With "spawn" the child shares the client's resource tracker, so attaching adds no second owner.
    shm = SharedMemory(name=shm_name)
    try:
        task = make_task(task_name) if task_name is not None else None
        engine = Engine(config, TelemetryBuffer(DROP_REASONS, shm.buf), task=task)
        # The store (zarr, numcodecs) now, not at the first save, where importing it stalls the loop ~0.5 s.
        importlib.import_module("vrimit_tui.store.store")
    except VrimitError as exc:
        conn.send(("error", type(exc).__name__, exc.message))
        return
    # Start-up done (models loaded, first allocations made): now ask for real-time scheduling.
    conn.send(("ready", engine.receiver.address, engine.enter_realtime()))
    commands = _Commands(engine, conn)
    signal.signal(signal.SIGTERM, commands.on_sigterm)
    try:
        engine.run(between_ticks=commands.poll)
    finally:
        commands.rescue()
        engine.close()


class _Commands:
    """Runs inside the child between ticks: drains the command pipe every few ticks."""

    def __init__(self, engine: Engine, conn: Connection) -> None:
        self.engine = engine
        self.conn = conn
        self._k = 0
        self.store: str | None = None
        """Where an episode in memory goes if the engine has to save it by itself."""
        self._terminate = False

    def on_sigterm(self, _signum: int, _frame: object) -> None:
        self._terminate = True

    def poll(self) -> bool:
        self._k += 1
        if self._terminate:
            return True
        if self._k % POLL_EVERY_TICKS:
            return False
        try:
            while self.conn.poll():
                name, kwargs = self.conn.recv()
                if name == "stop":
                    return True
                self.conn.send(self._handle(name, kwargs))
        except (EOFError, OSError):
            return True  # the client is gone: stop, never run unattended
        return False

    def _save(self, kwargs: dict[str, Any]) -> str:
        """Open the store just for this save, so other tools (``vrimit demos label``) can write between saves.

        A save takes tens of ms; the loop skips those ticks (the simulated arm simply holds still).
        """
        from vrimit_tui.store.store import DemoStore

        with DemoStore.open(kwargs["store"], writable=True, create=True) as store:
            return self.engine.save_recording(store, success=kwargs.get("success"), label=str(kwargs.get("label", "")))

    def rescue(self) -> None:
        """Save the episode in memory (labelled ``interrupted``) before the engine exits, so a dead client
        never loses a demo; waits a little for a store another tool holds. Failures go to stderr."""
        from vrimit_tui.store.errors import StoreLockedError

        if not self.engine.recorder.has_episode or self.store is None:
            return
        deadline = time.monotonic() + RESCUE_WAIT_S
        while True:
            try:
                episode_id = self._save({"store": self.store, "label": INTERRUPTED_LABEL})
                break
            except StoreLockedError as exc:
                if time.monotonic() >= deadline:
                    _warn(f"could not save the episode in progress into {self.store}: {exc.message}")
                    return
                time.sleep(0.1)
            except VrimitError as exc:
                _warn(f"could not save the episode in progress into {self.store}: {exc.message}")
                return
        _warn(f"saved the episode in progress as {episode_id} ({INTERRUPTED_LABEL}) into {self.store}")

    def _handle(self, name: str, kwargs: dict[str, Any]) -> tuple[str, Any]:
        e = self.engine
        try:
            if name == "engage":
                e.engage()
                return "ok", None
            if name == "release":
                e.release()
                return "ok", None
            if name == "reset":
                e.reset_arm()
                return "ok", None
            if name == "home":
                e.home()
                return "ok", None
            if name == "summary":
                return "ok", e.summary()
            if name == "reset_episode":
                e.reset_episode(int(kwargs.get("seed", 0)))
                return "ok", None
            if name == "record_start":
                e.start_recording(
                    operator=str(kwargs.get("operator", "")), source=str(kwargs.get("source", "operator")),
                )
                if kwargs.get("store") is not None:
                    self.store = str(kwargs["store"])
                return "ok", None
            if name == "record_stop":
                e.stop_recording()
                return "ok", e.recorder.pair_count
            if name == "discard":
                e.discard_recording()
                return "ok", None
            if name == "save":
                self.store = str(kwargs["store"])
                return "ok", self._save(kwargs)
            return "error", ("ConfigError", f"unknown engine command {name!r}")
        except VrimitError as exc:
            return "error", (type(exc).__name__, exc.message)


def _redirect_output(log_path: str) -> None:
    """Send this process's stdout and stderr (Python's and the C libraries') to ``log_path``, appended."""
    Path(log_path).parent.mkdir(parents=True, exist_ok=True)
    fd = os.open(log_path, os.O_WRONLY | os.O_CREAT | os.O_APPEND, 0o644)
    os.dup2(fd, 1)
    os.dup2(fd, 2)
    os.close(fd)
    print(f"--- vrimit engine {os.getpid()} starting {time.strftime('%Y-%m-%d %H:%M:%S')}", file=sys.stderr, flush=True)


def _warn(text: str) -> None:
    print(f"vrimit engine: {text}", file=sys.stderr, flush=True)
