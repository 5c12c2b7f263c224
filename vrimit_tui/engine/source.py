"""The built-in synthetic hand as a separate process (``vrimit send``), so it shares no GIL with the loop."""

from __future__ import annotations

import contextlib
import ctypes
import signal
import subprocess
import sys
import threading
from collections.abc import Sequence

_PR_SET_PDEATHSIG = 1


def _die_with_parent() -> None:
    """In the child before exec: the kernel sends SIGTERM when the thread that started it dies, so a
    killed client never leaves a sender streaming into the port (Linux; a no-op elsewhere)."""
    with contextlib.suppress(OSError, AttributeError):
        ctypes.CDLL(None, use_errno=True).prctl(_PR_SET_PDEATHSIG, signal.SIGTERM)


class SyntheticSource:
    """Runs ``vrimit send`` towards ``target``; a stand-in for a headset on the same machine.

    Start it from a thread that lives as long as the source should (the main thread): on Linux the
    sender is tied to that thread and ends with it.
    """

    def __init__(self, target: tuple[str, int], extra_args: Sequence[str] = (), transport: str = "udp") -> None:
        self.target = target
        self.extra_args = list(extra_args)
        self.transport = transport
        self._proc: subprocess.Popen[bytes] | None = None

    def start(self) -> None:
        host, port = self.target
        cmd = [sys.executable, "-m", "vrimit_tui", "send", "--to", f"{self.transport}://{host}:{port}",
               *self.extra_args]
        preexec = _die_with_parent if sys.platform.startswith("linux") else None
        self._proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                                      stdin=subprocess.DEVNULL, preexec_fn=preexec)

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

    def __enter__(self) -> SyntheticSource:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()
