"""The headset video in a process of its own: it reads the engine's shared-memory telemetry and serves HTS.

The engine never waits for it: the renderer copies telemetry snapshots under the buffer's sequence lock
(the writer never blocks), on its own GIL, at nice 10 under SCHED_BATCH on every thread (the encoder's
too), and renders less while an engine without real-time scheduling is late (``headset.governor``).
The client (the session) sends it ``attach`` (the engine's telemetry, task and whether its loop is
real-time; again after a task switch) and ``camera`` commands over a pipe and reads its statistics from
the same pipe, never blocking either.
"""

from __future__ import annotations

import asyncio
import contextlib
import errno
import importlib.util
import multiprocessing as mp
import os
import signal
import time
from multiprocessing.connection import Connection
from multiprocessing.shared_memory import SharedMemory
from typing import Any

from vrimit_tui.engine.realtime import lower_priority
from vrimit_tui.engine.telemetry import Telemetry, TelemetryBuffer
from vrimit_tui.errors import ConfigError
from vrimit_tui.hand.protocol import DROP_REASONS
from vrimit_tui.headset.config import CAMERA_MODES, HeadsetVideoConfig

STATS_PERIOD_S = 0.5
_MEDIA_MODULES = ("aiortc", "av", "cv2", "websockets", "hand_tracking_sdk")


class HeadsetVideo:
    """Client handle of the headset video process; ``start`` it, ``attach`` it to an engine, read ``stats``."""

    def __init__(self, config: HeadsetVideoConfig) -> None:
        self.config = config
        self._proc: mp.process.BaseProcess | None = None
        self._conn: Connection | None = None
        self._stats: dict[str, Any] = {}
        self.port: int | None = None
        """The port it listens on, once it said so (the OS's pick when the config says 0)."""
        self.error: str | None = None
        """Why it is not serving (port taken, died while starting), one line; None while fine."""
        self.camera = config.camera

    def start(self) -> None:
        """Spawn the renderer without waiting for it (it loads PyBullet and the media stack for seconds;
        the app must not wait): ``wait_ready`` waits, ``stats`` and ``error`` tell later. ConfigError at
        once when the media packages are not installed."""
        missing = [name for name in _MEDIA_MODULES if importlib.util.find_spec(name) is None]
        if missing:
            raise ConfigError(
                f"headset video: {', '.join(missing)} not installed "
                "(pip install 'vrimit[headset-video]'); the headset view is off"
            )
        ctx = mp.get_context("spawn")
        parent, child = ctx.Pipe()
        self._conn = parent
        self._proc = ctx.Process(target=_child_main, args=(self.config, child), daemon=True, name="vrimit-headset")
        self._proc.start()
        child.close()

    def wait_ready(self, timeout_s: float = 60.0) -> int:
        """Wait until the renderer listens; its port. ConfigError (one line) if the port is taken or it died."""
        deadline = time.monotonic() + timeout_s
        while self.port is None and self.error is None:
            if self._conn is None or time.monotonic() > deadline:
                self.error = f"headset video: not ready within {timeout_s:.0f} s"
                break
            self._conn.poll(0.1)
            self._read()
        if self.error is not None:
            raise ConfigError(self.error)
        assert self.port is not None
        return self.port

    def _read(self) -> None:
        """Take what the renderer sent: ready (its port), error (why it stopped), stats."""
        conn = self._conn
        try:
            while conn is not None and conn.poll():
                kind, payload = conn.recv()
                if kind == "ready":
                    self.port = int(payload)
                elif kind == "error":
                    self.error = payload
                elif kind == "stats":
                    self._stats = payload
        except (EOFError, OSError):
            if self.error is None and self.port is None:
                self.error = "headset video: the renderer process died while starting"
            self._conn = None

    def _send(self, *message: Any) -> None:
        if self._conn is not None:
            with contextlib.suppress(BrokenPipeError, OSError):
                self._conn.send(message)

    def attach(self, telemetry_name: str | None, task: str, realtime: bool = False) -> None:
        """Render the engine whose telemetry lives in shared memory ``telemetry_name`` (None: none now);
        ``realtime``: its loop runs under real-time scheduling (no cut of the rate for it, FrameMaker.adapt_to)."""
        self._send("attach", telemetry_name, task, realtime)

    def set_camera(self, mode: str) -> None:
        """``head`` (the operator's head pose, the overview without one) or ``overview``."""
        if mode not in CAMERA_MODES:
            raise ConfigError(f"camera must be one of {', '.join(CAMERA_MODES)}, got {mode!r}")
        self.camera = mode
        self._send("camera", mode)

    def toggle_camera(self) -> str:
        """Switch between the head and the overview camera; returns the new mode."""
        self.set_camera("overview" if self.camera == "head" else "head")
        return self.camera

    @property
    def alive(self) -> bool:
        return self._proc is not None and self._proc.is_alive()

    @property
    def pid(self) -> int | None:
        """The renderer process's id (for its CPU share)."""
        return self._proc.pid if self._proc is not None else None

    def stats(self) -> dict[str, Any]:
        """The newest statistics (client, state, fps, frame age, render time); {} before the first."""
        self._read()
        return dict(self._stats)

    def stop(self, timeout_s: float = 5.0) -> None:
        self._send("stop")
        if self._proc is not None and self._proc.pid is not None:
            self._proc.join(timeout_s)
            if self._proc.is_alive():
                self._proc.kill()
                self._proc.join()
        if self._conn is not None:
            self._conn.close()
        self._proc = self._conn = None

    def __enter__(self) -> HeadsetVideo:
        self.start()
        try:
            self.wait_ready()
        except BaseException:
            self.stop()
            raise
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()


class _Reader:
    """The engine's telemetry, attached by name; None while no engine is attached."""

    def __init__(self) -> None:
        self._shm: SharedMemory | None = None
        self._buffer: TelemetryBuffer | None = None

    def attach(self, name: str | None) -> None:
        self.detach()
        if name is None:
            return
        try:
            self._shm = SharedMemory(name=name)
        except FileNotFoundError:
            return
        self._buffer = TelemetryBuffer(DROP_REASONS, self._shm.buf, attach=True)

    def detach(self) -> None:
        self._buffer = None
        if self._shm is not None:
            with contextlib.suppress(BufferError):  # a snapshot's view still held: the OS frees it at exit
                self._shm.close()
            self._shm = None

    def __call__(self) -> Telemetry | None:
        buffer = self._buffer
        return buffer.snapshot() if buffer is not None else None


def _child_main(config: HeadsetVideoConfig, conn: Connection) -> None:
    _quiet_output()
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGHUP, signal.SIG_IGN)
    lower_to_renderer_priority()
    asyncio.run(_serve(config, conn))


RENDER_NICE = 10
"""The renderer's niceness, the app's drawing thread's too: above jobs (nice 19), so the operator's view
stays smooth while a training runs; SCHED_IDLE bought the real-time loop nothing and starved the view
under load (docs/headset-video.md)."""


def lower_to_renderer_priority() -> None:
    """Nice 10 under SCHED_BATCH (it never preempts on waking) for this process's threads and the ones
    they start later (the render worker, the encoder's and the sender's)."""
    lower_priority(nice=RENDER_NICE)


def _quiet_output() -> None:
    """Point this process's stdout and stderr (the C libraries' too) at /dev/null: they are the operator's
    terminal, where PyBullet's build banner or a media library's log line would tear the app's screen."""
    devnull = os.open(os.devnull, os.O_WRONLY)
    os.dup2(devnull, 1)
    os.dup2(devnull, 2)
    os.close(devnull)


async def _serve(config: HeadsetVideoConfig, conn: Connection) -> None:
    from vrimit_tui.headset.server import HeadsetVideoServer

    reader = _Reader()
    server = HeadsetVideoServer(config, reader)
    try:
        await server.start()
    except OSError as exc:
        where = f"{config.host}:{config.port}"
        text = (
            f"headset video: {where} is already in use (another vrimit?); the headset view is off"
            if exc.errno == errno.EADDRINUSE
            else f"headset video: cannot listen on {where}: {exc.strerror or exc}"
        )
        conn.send(("error", text))
        await server.stop()
        return
    conn.send(("ready", server.port))
    loop = asyncio.get_running_loop()
    sent = 0.0
    try:
        while True:
            await asyncio.sleep(0.05)
            try:
                while conn.poll():
                    kind, *args = conn.recv()
                    if kind == "stop":
                        return
                    if kind == "attach":
                        await loop.run_in_executor(server.worker, reader.attach, args[0])
                        server.maker.task = args[1]
                        server.maker.adapt_to(realtime=args[2])
                    elif kind == "camera":
                        server.maker.camera_mode = args[0]
            except (EOFError, OSError):
                return  # the client went away
            if loop.time() - sent >= STATS_PERIOD_S:
                sent = loop.time()
                conn.send(("stats", server.stats.to_json()))
    finally:
        await server.stop()
        reader.detach()
