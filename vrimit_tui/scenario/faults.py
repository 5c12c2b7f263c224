"""Faults a scenario does to the hand stream, with real processes and real datagrams.

``garbage`` sends malformed datagrams of every kind the receiver must reject (random bytes,
truncated and bit-flipped packets of all three formats, NaN joints, oversized data) from a
socket of its own; ``silence`` freezes the synthetic sender; ``second_sender`` starts another
``vrimit send`` towards the same port.
"""

from __future__ import annotations

import contextlib
import socket
import threading
import time
from typing import Any

import numpy as np

from vrimit_tui.hand.protocol import MAX_DATAGRAM_BYTES, DecodeError, decode, encode_binary, encode_hts, encode_json
from vrimit_tui.hand.synthetic import DEFAULT_CENTER_M, NATURAL_WRIST_QUAT_XYZW, SyntheticHand


def garbage_datagrams(rng: np.random.Generator, n: int) -> list[bytes]:
    """``n`` datagrams that must each be dropped under some reason: mutations that still decode (a
    flipped bit inside a coordinate) are left out, so every one sent is a drop to count."""
    frame = SyntheticHand().frame(DEFAULT_CENTER_M["right"], NATURAL_WRIST_QUAT_XYZW["right"], 0.0, seq=1,
                                  t_sample_s=0.0)
    good = [encode_json(frame), encode_binary(frame), encode_hts(frame)]
    out: list[bytes] = []
    while len(out) < n:
        kind = int(rng.integers(6))
        base = good[int(rng.integers(len(good)))]
        if kind == 0:
            data = rng.bytes(int(rng.integers(1, 400)))
        elif kind == 1:
            data = base[: int(rng.integers(1, max(2, len(base) - 1)))]
        elif kind == 2:
            flipped = bytearray(base)
            for _ in range(int(rng.integers(1, 8))):
                flipped[int(rng.integers(len(flipped)))] ^= 1 << int(rng.integers(8))
            data = bytes(flipped)
        elif kind == 3:
            data = base.replace(b"[[", b"[[NaN,", 1) if base.startswith(b"{") else b"VRH9" + base[4:]
        elif kind == 4:
            data = b"x" * (MAX_DATAGRAM_BYTES + 1)
        else:
            data = b'{"v":1,"seq":"one","joints":[]}'
        try:
            decode(data, 0, None)
        except DecodeError:
            out.append(data)
    return out


class GarbageSender:
    """Sends garbage datagrams to ``target`` at ``rate_hz`` for ``seconds`` on a thread of its own."""

    def __init__(self, target: tuple[str, int], rate_hz: float, seconds: float, seed: int = 0) -> None:
        self.target, self.rate_hz, self.seconds = target, rate_hz, seconds
        self.sent = 0
        """Datagrams the kernel took (each one reaches a receiver on loopback or nobody)."""
        self._rng = np.random.default_rng(seed)
        self._thread = threading.Thread(target=self._run, name="scenario-garbage", daemon=True)

    def start(self) -> None:
        self._thread.start()

    def finish(self) -> None:
        self._thread.join(10.0)

    def _run(self) -> None:
        pool = garbage_datagrams(self._rng, 512)
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
            t0 = time.monotonic()
            period = 1.0 / self.rate_hz
            tried = 0
            while (elapsed := time.monotonic() - t0) < self.seconds:
                due = int(elapsed / period) + 1
                while tried < due:
                    with contextlib.suppress(OSError):  # a full buffer: that one is lost, as on a network
                        sock.sendto(pool[tried % len(pool)], self.target)
                        self.sent += 1
                    tried += 1
                time.sleep(period)


class Silence:
    """The hand source muted for ``seconds`` (it resumes by itself)."""

    def __init__(self, source: Any, seconds: float) -> None:
        source.mute(seconds)

    def finish(self) -> None:
        """Nothing to undo: the source resumes on its own clock."""


class SecondSender:
    """Another ``vrimit send`` towards the same port for ``seconds``."""

    def __init__(self, target: tuple[str, int], sender_args: list[str], seconds: float) -> None:
        from vrimit_tui.engine.source import SyntheticSource

        self._source = SyntheticSource(target, [*sender_args, "--duration", f"{seconds:g}", "--seed", "7"])
        self._source.start()

    def finish(self) -> None:
        self._source.stop()


def start_fault(kind: str, seconds: float, rate_hz: float, target: tuple[str, int], source: Any,
                sender_args: list[str]) -> GarbageSender | Silence | SecondSender:
    """Start one fault now; ``finish()`` it when the scenario ends (it also ends by itself)."""
    if kind == "garbage":
        garbage = GarbageSender(target, rate_hz, seconds)
        garbage.start()
        return garbage
    if kind == "silence":
        if source is None:
            raise ValueError("a silence fault needs the synthetic hand")
        return Silence(source, seconds)
    return SecondSender(target, sender_args, seconds)
