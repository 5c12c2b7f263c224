"""The built-in synthetic hand as a separate process (``vrimit send``), so it shares no GIL with the loop."""

from __future__ import annotations

import contextlib
import ctypes
import os
import signal
import subprocess
import sys
import tempfile
import threading
from collections.abc import Sequence
from typing import Any

_PR_SET_PDEATHSIG = 1


def _libc_prctl() -> Any:
    with contextlib.suppress(OSError, AttributeError):
        return ctypes.CDLL(None, use_errno=True).prctl
    return None


_PRCTL = _libc_prctl() if sys.platform.startswith("linux") else None
"""Looked up here, not in the forked child: a ``dlopen`` there deadlocks when another thread of the
parent (an asyncio or media worker) held the loader's lock at the fork, and the parent then waits forever."""


def _die_with_parent() -> None:
    """In the child before exec: the kernel sends SIGTERM when the thread that started it dies, so a
    killed client never leaves a sender streaming into the port (Linux; a no-op elsewhere)."""
    if _PRCTL is not None:
        _PRCTL(_PR_SET_PDEATHSIG, signal.SIGTERM)


class SyntheticSource:
    """Runs ``vrimit send`` towards ``target``; a stand-in for a headset on the same machine.

    Start it from a thread that lives as long as the source should (the main thread): on Linux the
    sender is tied to that thread and ends with it. With the engine's ``key`` it signs its datagrams
    (binary, the only signed format); the key goes to it in a private file (mode 0600, removed at
    ``stop``) named by its environment, never in its arguments, which every user can read.
    """

    def __init__(self, target: tuple[str, int], extra_args: Sequence[str] = (), transport: str = "udp",
                 key: bytes | None = None) -> None:
        self.target = target
        self.extra_args = list(extra_args)
        self.transport = transport
        self.key = key
        self._proc: subprocess.Popen[bytes] | None = None
        self._key_path: str | None = None

    def start(self) -> None:
        from vrimit_tui.hand.protocol import KEY_ENV, KEY_FILE_ENV

        host, port = self.target
        cmd = [sys.executable, "-m", "vrimit_tui", "send", "--to", f"{self.transport}://{host}:{port}",
               *self.extra_args]
        env = None
        if self.key is not None:
            cmd += ["--format", "binary"]
            fd, self._key_path = tempfile.mkstemp(prefix="vrimit-key-")
            with os.fdopen(fd, "wb") as f:
                f.write(self.key)
            env = {k: v for k, v in os.environ.items() if k != KEY_ENV}
            env[KEY_FILE_ENV] = self._key_path
        preexec = _die_with_parent if sys.platform.startswith("linux") else None
        self._proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                                      stdin=subprocess.DEVNULL, preexec_fn=preexec, env=env)

    def mute(self, seconds: float) -> None:
        """Freeze the sender for ``seconds`` (SIGSTOP, then SIGCONT), as a headset that stalls: it then
        sends the samples it owes in a burst and goes on where its clock is."""
        if self._proc is None or self._proc.poll() is not None:
            return
        self._proc.send_signal(signal.SIGSTOP)
        timer = threading.Timer(seconds, self._resume)
        timer.daemon = True
        timer.start()

    def _resume(self) -> None:
        if self._proc is not None and self._proc.poll() is None:
            self._proc.send_signal(signal.SIGCONT)

    @property
    def finished(self) -> bool:
        """The sender streamed its (finite) path to the end and exited cleanly."""
        return self._proc is not None and self._proc.poll() == 0

    def running(self) -> bool:
        """Whether the sender process is still running."""
        return self._proc is not None and self._proc.poll() is None

    def check(self) -> str | None:
        """None while the sender runs (or ended cleanly); its error text if it failed."""
        if self._proc is None or self._proc.poll() is None or self._proc.returncode == 0:
            return None
        err = self._proc.stderr.read().decode(errors="replace").strip() if self._proc.stderr else ""
        return err or f"synthetic sender exited with status {self._proc.returncode}"

    def stop(self) -> None:
        if self._proc is not None and self._proc.poll() is None:
            self._proc.send_signal(signal.SIGCONT)  # a paused sender cannot act on SIGTERM
            self._proc.terminate()
            try:
                self._proc.wait(3)
            except subprocess.TimeoutExpired:
                self._proc.kill()
                self._proc.wait()
        if self._proc is not None and self._proc.stderr:
            self._proc.stderr.close()
        self._proc = None
        if self._key_path is not None:
            with contextlib.suppress(OSError):
                os.unlink(self._key_path)
            self._key_path = None

    def __enter__(self) -> SyntheticSource:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()
