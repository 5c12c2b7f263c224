"""What the fuzz and soak benches share: the known hand motion, the valid stream's encoder, the engine
under test, and a streaming child process that shares no GIL with the engine's loop."""

from __future__ import annotations

import math
import multiprocessing as mp
import time
from collections.abc import Callable
from dataclasses import replace
from multiprocessing.connection import Connection
from typing import Any, Final

import numpy as np

from vrimit_tui.errors import VrimitError
from vrimit_tui.hand.protocol import FORMAT_NAMES, codec_named
from vrimit_tui.hand.synthetic import DEFAULT_CENTER_M, CirclePath, SyntheticHand
from vrimit_tui.types import Hand, HandFrame

STREAM_RATE_HZ: Final = 90.0
"""The valid hand stream's rate, as a Quest's hand tracking."""
HOLD_S: Final = 1.0
"""The hand rests this long before it starts circling, so the clutch engages at a known pose."""
CIRCLE_RADIUS_M: Final = 0.05
CIRCLE_FREQ_HZ: Final = 0.25
CIRCLE_PERIOD_S: Final = 1.0 / CIRCLE_FREQ_HZ
STREAM_FORMATS: Final = FORMAT_NAMES


class HeldCircle:
    """The known motion: the right hand held still for ``HOLD_S``, then a horizontal circle."""

    def __init__(self) -> None:
        self.circle = CirclePath(DEFAULT_CENTER_M["right"], radius_m=CIRCLE_RADIUS_M, freq_hz=CIRCLE_FREQ_HZ)

    def sample(self, t_s: float) -> tuple[np.ndarray, np.ndarray, float]:
        return self.circle.sample(max(0.0, t_s - HOLD_S))


class ValidStream:
    """The valid samples of the known motion, encoded in ``fmt``; sample ``k`` is due at ``k / 90`` s.
    (Another ``hand`` makes the same motion: a second sender's stream.)"""

    def __init__(self, fmt: str, t0_wall_s: float, hand: Hand = "right") -> None:
        if fmt not in STREAM_FORMATS:
            raise VrimitError(f"stream format must be one of {', '.join(STREAM_FORMATS)}, got {fmt!r}")
        codec = codec_named(fmt)
        self.path = HeldCircle()
        self.t0_wall_s = t0_wall_s
        self._hand = SyntheticHand(hand, codec.layout)
        self._encode: Callable[[HandFrame], bytes] = lambda frame: codec.encode(frame, None, False)

    def packet(self, k: int, seq: int | None = None) -> bytes:
        """Sample ``k`` (path time ``k / 90`` s), carrying sequence number ``seq`` (default ``k``)."""
        t_s = k / STREAM_RATE_HZ
        pos, quat, pinch = self.path.sample(t_s)
        frame = self._hand.frame(pos, quat, pinch, seq=k if seq is None else seq, t_sample_s=self.t0_wall_s + t_s)
        return self._encode(frame)


def engine_config(rate_hz: float) -> Any:
    """The engine as the benches run it: the default stages at ``rate_hz``, any free port, no real-time
    scheduling (a bench compares against a bare loop under the same scheduling)."""
    from vrimit_tui.engine.engine import EngineConfig
    from vrimit_tui.engine.realtime import RealtimeConfig
    from vrimit_tui.hand.receiver import ReceiverConfig

    return replace(EngineConfig(), rate_hz=rate_hz, receiver=ReceiverConfig(port=0),
                   realtime=RealtimeConfig(enabled=False))


def start_child(target: Callable[..., None], *args: Any, timeout_s: float = 60.0,
                ) -> tuple[mp.process.BaseProcess, Connection]:
    """Spawn ``target(conn, *args)`` in a process of its own and wait (``timeout_s``) for its first message,
    the wall time [s] its stream starts at; returns the process and the parent's end of the pipe."""
    ctx = mp.get_context("spawn")
    parent, child = ctx.Pipe()
    proc = ctx.Process(target=target, args=(child, *args), daemon=True)
    proc.start()
    child.close()
    if not parent.poll(timeout_s):
        proc.kill()
        raise VrimitError(f"the bench's sender did not start within {timeout_s:.0f} s")
    return proc, parent


def stop_child(proc: mp.process.BaseProcess, conn: Connection) -> None:
    """End the sender (it normally has) and release the pipe."""
    proc.join(5.0)
    if proc.is_alive():
        proc.kill()
        proc.join()
    conn.close()


def sleep_until(t_perf_s: float) -> None:
    """Sleep to ``t_perf_s`` on the ``perf_counter`` clock (no-op when it has passed)."""
    dt = t_perf_s - time.perf_counter()
    if dt > 0:
        time.sleep(dt)


def drain_until_quiet(engine: Any, quiet_drains: int) -> None:
    """Drain ``engine``'s receiver until ``quiet_drains`` drains in a row take nothing more, so a run's counts
    cover everything that was sent (what is still queued once the senders stopped)."""
    idle = 0
    while idle < quiet_drains:
        before = engine.receiver.stats.received
        engine.receiver.drain()
        idle = idle + 1 if engine.receiver.stats.received == before else 0
        time.sleep(0.002)


def path_time(run: dict, settle_s: float) -> tuple[np.ndarray, np.ndarray]:
    """Circle time [s] (0 when the circle starts) and TCP [m] of a run's samples from ``settle_s`` after the
    circle starts to the end of its stream."""
    s = run["samples"]
    t = s[:, 0] - run["t0_wall"] - HOLD_S
    stream_s = run["sent"]["stream_s"] - HOLD_S if run["sent"] else math.inf
    keep = (t >= settle_s) & (t <= stream_s)
    return t[keep], s[keep, 1:]


def periodic_reference(t_s: np.ndarray, xyz: np.ndarray, period_s: float) -> Callable[[np.ndarray], np.ndarray]:
    """A periodic function of time made from samples of one or more periods: ``f(t)`` interpolates the
    samples at the same phase (used to compare a fuzzed run's TCP with a clean run's)."""
    phase = np.mod(t_s, period_s)
    order = np.argsort(phase)
    p, v = phase[order], xyz[order]

    def at(t: np.ndarray) -> np.ndarray:
        q = np.mod(t, period_s)
        return np.stack([np.interp(q, p, v[:, i], period=period_s) for i in range(v.shape[1])], axis=1)

    return at


def rss_mb() -> float:
    """This process's resident set size now [MiB] (``/proc/self/statm``)."""
    import os

    with open("/proc/self/statm") as f:
        pages = int(f.read().split()[1])
    return pages * os.sysconf("SC_PAGE_SIZE") / 2**20


def loadavg() -> list[float]:
    """The 1, 5 and 15 minute load averages, rounded (the machine is shared: figures need them)."""
    import os

    return [round(v, 2) for v in os.getloadavg()]
