"""The engine in a process of its own: commands over a pipe, telemetry in shared memory.

A UI (or any client) never shares a GIL with the control loop, so a UI hiccup never stalls
control, and a UI crash never takes the robot or an in-progress demo with it. Commands are the
dataclasses of ``engine/protocol.py``, each handled by its entry in one table; errors come back as
their own class. A save is handed to the engine's writer (a thread shipping it to a writer
process) and the loop keeps ticking; its outcome is fetched later (``SaveOutcomes``). The child
ignores SIGINT and SIGHUP (the client decides when to stop: a dropped SSH link hangs up the whole
process group), stops on SIGTERM, and exits by itself when the client goes away. However it stops,
it lets the saves in flight finish, then saves an episode still in memory (and one whose save
failed) into the store the client named, labelled ``interrupted``.

Engines are forked from a forkserver that has imported the engine's modules once (PyBullet, placo,
filterpy with scipy.stats): the first engine of a client starts as a spawned one would (~2 s), every
later one (a task switch, a restart) in a fraction of that. The child takes the client's environment
and working directory as they are at its start, as a spawned child would.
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
from collections.abc import Callable
from multiprocessing.connection import Connection
from multiprocessing.shared_memory import SharedMemory
from pathlib import Path
from typing import Any

from vrimit_tui.engine import protocol as p
from vrimit_tui.engine import segments
from vrimit_tui.engine.engine import Engine, EngineConfig
from vrimit_tui.engine.realtime import Scheduling
from vrimit_tui.engine.telemetry import Telemetry, TelemetryBuffer
from vrimit_tui.engine.writer import SWITCH_INTERVAL_S, SaveOutcome
from vrimit_tui.errors import ConfigError, RobotError, VrimitError
from vrimit_tui.hand.protocol import DROP_REASONS
from vrimit_tui.store.episode import INTERRUPTED_LABEL
from vrimit_tui.tasks.registry import make_task

POLL_EVERY_TICKS = 10
"""Commands are picked up every N ticks (10 ms at 1 kHz): a pipe poll is a syscall."""
RESCUE_WAIT_S = 5.0
"""How long the rescue save waits for a store another tool holds locked [s]."""
ENGINE_MODULES = ["vrimit_tui.engine.process", "vrimit_tui.tasks", "vrimit_tui.store.store", "filterpy.kalman", "placo"]
"""What the forkserver imports once for every engine it forks (the engine's own imports come with the first).
Not pybullet: its C extension prints a build banner on the client's terminal at import; each engine imports
it with that silenced (``robot/bullet.py``)."""
DRAIN_S = 3.0
"""How long a stopping engine waits for the saves in flight [s]; then it stops its writer process (the
save it is in is cut, which the store survives) and saves that episode and the queued ones itself."""


class EngineProcess:
    """Starts an ``Engine`` in a child process; ``snapshot()`` and ``request()`` talk to it."""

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
        self._outcomes: dict[int, SaveOutcome] = {}
        self.address: tuple[str, int] | None = None
        self.scheduling: Scheduling | None = None
        """What the engine's loop runs under (policy, priority, nice, CPU, one-line message), from its ready message."""

    def start(self, timeout_s: float = 60.0) -> None:
        """Spawn the engine and wait until it is ticking; raises the child's error (as its own class:
        ``PortInUseError`` for a taken port) if it fails. Interrupted (Ctrl-C) while starting, it stops
        the child and frees the shared memory first."""
        try:
            self._start(timeout_s)
        except BaseException:
            self.stop()
            raise

    def _start(self, timeout_s: float) -> None:
        ctx = _engine_context()
        segments.remove_orphans()  # left by an app or engine host killed before it could unlink its own
        self._shm = segments.create_segment(TelemetryBuffer.nbytes(DROP_REASONS))
        self._telemetry = TelemetryBuffer(DROP_REASONS, self._shm.buf)
        parent, child = ctx.Pipe()
        self._conn = parent
        log = str(self.log_path) if self.log_path is not None else None
        self._proc = ctx.Process(target=_child_main, args=(self.config, self.task, self._shm.name, child, log,
                                                                 dict(os.environ), os.getcwd()),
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
            raise p.decode_error(*payload[0])
        self.address = tuple(payload[0])
        self.scheduling = payload[1]

    def snapshot(self) -> Telemetry:
        """A consistent copy of the engine's latest telemetry (no round trip to the engine). Safe
        beside a ``stop`` in another thread: the shared memory is never read once it is being freed."""
        with self._telemetry_lock:
            if self._telemetry is None:
                raise RobotError("the engine is not running")
            return self._telemetry.snapshot()

    def request(self, cmd: p.Command, timeout_s: float = 5.0) -> Any:
        """Send one command (``engine/protocol.py``) and return its reply; raises the engine's error as
        its own class."""
        if self._conn is None or self._proc is None or not self._proc.is_alive():
            raise RobotError("the engine is not running")
        self._conn.send(cmd)
        if not self._conn.poll(timeout_s):
            raise RobotError(f"the engine did not answer {type(cmd).__name__} within {timeout_s} s")
        try:
            kind, payload = self._conn.recv()
        except EOFError:
            raise RobotError(f"the engine process died while answering {type(cmd).__name__}") from None
        if kind == "error":
            raise p.decode_error(*payload)
        return payload

    def command(self, name: str, timeout_s: float = 5.0, **kwargs: Any) -> Any:
        """``request`` for a command named as in ``protocol.COMMANDS`` (``save`` replies a ticket)."""
        return self.request(p.command_named(name, **kwargs), timeout_s)

    def save_outcomes(self) -> list[SaveOutcome]:
        """Saves that ended and were not reported yet, oldest first; each is reported once."""
        for wire in self.request(p.SaveOutcomes()):
            outcome = p.outcome_from_wire(wire)
            self._outcomes[outcome.ticket] = outcome
        out = list(self._outcomes.values())
        self._outcomes.clear()
        return out

    def saved(self, ticket: int, timeout_s: float = 60.0) -> str:
        """Wait for save ``ticket`` to end: its episode id, or its error raised. Other saves that end
        meanwhile stay for ``save_outcomes``."""
        deadline = time.monotonic() + timeout_s
        while ticket not in self._outcomes:
            for wire in self.request(p.SaveOutcomes()):
                outcome = p.outcome_from_wire(wire)
                self._outcomes[outcome.ticket] = outcome
            if ticket in self._outcomes:
                break
            if time.monotonic() > deadline:
                raise RobotError(f"save {ticket} did not end within {timeout_s:.0f} s")
            time.sleep(0.02)
        outcome = self._outcomes.pop(ticket)
        if outcome.error is not None:
            raise outcome.error
        return str(outcome.episode_id)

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

    def stop(self, timeout_s: float = DRAIN_S + 3 * RESCUE_WAIT_S) -> None:
        """Ask the engine to stop (it finishes its saves first), wait for it, and free the shared memory."""
        if self._conn is not None:
            with contextlib.suppress(BrokenPipeError, OSError):
                self._conn.send(p.Stop())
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


def _engine_context() -> mp.context.BaseContext:
    """The forkserver context whose server has the engine's modules imported (started at first use)."""
    ctx = mp.get_context("forkserver")
    ctx.set_forkserver_preload(ENGINE_MODULES)
    return ctx


def _child_main(config: EngineConfig, task_name: str | None, shm_name: str, conn: Connection,
                log_path: str | None, environ: dict[str, str], cwd: str) -> None:
    # Forked from the forkserver, the child has the server's environment and folder: take the client's.
    os.environ.clear()
    os.environ.update(environ)
    os.chdir(cwd)
    if log_path is not None:
        _redirect_output(log_path)
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGHUP, signal.SIG_IGN)
    # The writer's shipping thread runs beside the loop: the loop waits at most this long for the GIL.
    sys.setswitchinterval(SWITCH_INTERVAL_S)
    # With "spawn" the child shares the client's resource tracker, so attaching adds no second owner.
    try:
        shm = SharedMemory(name=shm_name)
    except FileNotFoundError:
        return  # the client gave up on this start (interrupted) and freed the telemetry before it ran
    try:
        task = make_task(task_name) if task_name is not None else None
        engine = Engine(config, TelemetryBuffer(DROP_REASONS, shm.buf), task=task)
        # The store (zarr, numcodecs) now, not at the first save, where importing it stalls the loop ~0.5 s.
        importlib.import_module("vrimit_tui.store.store")
    except VrimitError as exc:
        conn.send(("error", p.encode_error(exc)))
        return
    # The writer's thread and process start with normal scheduling, before the loop asks for more.
    engine.writer.start()
    # Start-up done (models loaded, first allocations made): now ask for real-time scheduling.
    conn.send(("ready", engine.receiver.address, engine.enter_realtime()))
    commands = _Commands(engine, conn)
    signal.signal(signal.SIGTERM, commands.on_sigterm)
    try:
        engine.run(between_ticks=commands.poll)
    finally:
        commands.rescue()
        engine.close(writer_wait_s=1.0)


_READING = (p.Summary, p.SaveOutcomes)
"""Commands that only read: their replies need no fresh telemetry (the app polls them often); ``SaveOutcomes``
publishes itself when it puts a failed episode back."""


class _Commands:
    """Runs inside the child between ticks: drains the command pipe every few ticks."""

    def __init__(self, engine: Engine, conn: Connection) -> None:
        self.engine = engine
        self.conn = conn
        self._k = 0
        self.store: str | None = None
        """Where an episode in memory goes if the engine has to save it by itself."""
        self._terminate = False
        e = engine
        self._table: dict[type, Callable[[Any], Any]] = {
            p.Engage: lambda _c: e.engage(),
            p.Release: lambda _c: e.release(),
            p.ResetArm: lambda _c: e.reset_arm(),
            p.Home: lambda _c: e.home(),
            p.Summary: lambda _c: e.summary(),
            p.ResetEpisode: lambda c: e.reset_episode(int(c.seed)),
            p.RecordStart: self._record_start,
            p.RecordStop: self._record_stop,
            p.Discard: lambda _c: e.discard_recording(),
            p.Save: self._save,
            p.SaveOutcomes: self._outcomes,
        }
        """One handler per command type (``Stop`` ends the loop in ``poll``)."""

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
                cmd = self.conn.recv()
                if isinstance(cmd, p.Stop):
                    return True
                reply = self._handle(cmd)
                if type(cmd) not in _READING:
                    self.engine.publish_now()  # the reply's reader then finds its effect in the telemetry
                self.conn.send(reply)
        except (EOFError, OSError):
            return True  # the client is gone: stop, never run unattended
        return False

    def _handle(self, cmd: object) -> tuple[str, Any]:
        handler = self._table.get(type(cmd))
        try:
            if handler is None:
                raise ConfigError(f"not an engine command: {cmd!r}")
            return "ok", handler(cmd)
        except VrimitError as exc:
            return "error", p.encode_error(exc)

    def _record_start(self, cmd: p.RecordStart) -> None:
        self.engine.start_recording(operator=str(cmd.operator), source=str(cmd.source))
        if cmd.store is not None:
            self.store = str(cmd.store)

    def _record_stop(self, _cmd: p.RecordStop) -> int:
        self.engine.stop_recording()
        return self.engine.recorder.pair_count

    def _save(self, cmd: p.Save) -> int:
        """Hand the episode to the writer (the loop goes on); the store is opened there for just this
        save, so other tools (``vrimit demos label``) can write between saves."""
        self.store = str(cmd.store)
        return self.engine.save_beside(cmd.store, success=cmd.success, label=str(cmd.label))

    def _outcomes(self, _cmd: p.SaveOutcomes) -> list[tuple]:
        """The ended saves; a failed one is back in the recorder first if it is free, so a client that
        reads the failure finds the episode in memory."""
        outcomes = self.engine.writer.outcomes()  # a failed one is held before its outcome is out
        # One the loop took back was published on that tick (``Engine.tick``); one taken back here is now.
        if self.engine.take_back_failed():
            self.engine.publish_now()
        return [p.outcome_to_wire(o) for o in outcomes]

    def rescue(self) -> None:
        """Before the engine exits: let the saves in flight end, then save what is still in memory (the
        episode being recorded, labelled ``interrupted``; one whose save failed, with its own label),
        so a dead client never loses a demo; waits a little for a store another tool holds. What
        happens goes to stderr (the engine's log)."""
        writer = self.engine.writer
        pending: list[tuple[Any, str]] = []
        if not writer.drain(DRAIN_S):
            pending.extend((taken, str(store)) for taken, store in writer.unshipped())
            writer.abort()
            _warn(f"the writer was still saving after {DRAIN_S:.0f} s: the engine saves its episodes itself")
        for outcome in writer.outcomes():
            if outcome.error is not None:
                _warn(f"save {outcome.ticket} failed: {outcome.error.message}")
        recorder = self.engine.recorder
        if recorder.has_episode and self.store is not None:
            try:
                taken = recorder.hand_over(success=self.engine.judge_success(None), label=INTERRUPTED_LABEL)
            except VrimitError as exc:
                _warn(f"could not save the episode in progress into {self.store}: {exc.message}")
            else:
                pending.append((taken, self.store))
        pending.extend((taken, str(store)) for taken, store in writer.failed_stores())
        for taken, store in pending:
            self._rescue_one(taken, store)

    def _rescue_one(self, taken: Any, store: str) -> None:
        from vrimit_tui.store.errors import StoreLockedError
        from vrimit_tui.store.store import DemoStore

        deadline = time.monotonic() + RESCUE_WAIT_S
        while True:
            try:
                with DemoStore.open(store, writable=True, create=True) as s:
                    episode_id = s.append_once(taken.episode())  # the writer may have committed it unanswered
                break
            except StoreLockedError as exc:
                if time.monotonic() >= deadline:
                    _warn(f"could not save the episode in progress into {store}: {exc.message}")
                    return
                time.sleep(0.1)
            except VrimitError as exc:
                _warn(f"could not save the episode in progress into {store}: {exc.message}")
                return
        _warn(f"saved the episode in progress as {episode_id} ({taken.label}) into {store}")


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
