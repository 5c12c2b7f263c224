"""Engine telemetry in one flat float64 buffer that a reader copies without slowing the loop.

The engine writes scalars (q, TCP, counters …) and per-tick ring entries (stage compute times,
period, lateness, latency) into the buffer; ``snapshot()`` copies it under a sequence lock and
computes the percentiles on the reader's side. The buffer may live in ``SharedMemory`` so that a
UI in another process reads the engine's state for free.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

STAGES: tuple[str, ...] = ("receive", "smooth", "retarget", "ik", "sim", "record", "publish")
RING = 4096
"""Ticks kept for the rolling statistics (≈ 4 s at 1 kHz)."""

_SCALARS: tuple[tuple[str, int], ...] = (
    ("seq", 1), ("t_ns", 1), ("tick", 1), ("rate_hz", 1), ("running", 1),
    ("engaged", 1), ("tracked", 1), ("recording", 1), ("pair_count", 1),
    ("q_rad", 6), ("q_cmd_rad", 6), ("gripper_cmd", 1), ("gripper_open", 1),
    ("tcp_pos_m", 3), ("tcp_quat_xyzw", 4), ("target_pos_m", 3), ("target_quat_xyzw", 4),
    ("packet_rate_hz", 1), ("received", 1), ("accepted", 1),
    ("slots_total", 1), ("slots_skipped", 1), ("overruns", 1), ("ik_faults", 1),
    ("ring_count", 1), ("latency_count", 1),
)


@dataclass(frozen=True, slots=True)
class Telemetry:
    """A consistent copy of the engine's state and its rolling timing statistics."""

    t_ns: int
    tick: int
    rate_hz: float
    running: bool
    engaged: bool
    tracked: bool
    recording: bool
    pair_count: int
    q_rad: np.ndarray
    q_cmd_rad: np.ndarray
    gripper_cmd: float
    gripper_open: float
    tcp_pos_m: np.ndarray
    tcp_quat_xyzw: np.ndarray
    target_pos_m: np.ndarray
    target_quat_xyzw: np.ndarray
    packet_rate_hz: float
    received: int
    accepted: int
    drops: dict[str, int]
    slots_total: int
    slots_skipped: int
    overruns: int
    """Ticks whose own compute took longer than a period."""
    ik_faults: int
    stage_us: dict[str, np.ndarray]
    """Per-stage compute time of the last ≤ RING ticks [µs], oldest first."""
    total_us: np.ndarray
    period_us: np.ndarray
    late_us: np.ndarray
    latency_us: np.ndarray
    """Receive→command latency of the last ≤ RING new samples [µs]."""

    def stage_percentiles(self, q: float) -> dict[str, float]:
        """Percentile ``q`` of each stage's compute time [µs] (NaN when no tick ran yet)."""
        return {name: _pct(v, q) for name, v in self.stage_us.items()} | {"total": _pct(self.total_us, q)}

    @property
    def on_time_fraction(self) -> float:
        """Fraction of the recent ticks that started < 0.5 ms late (skipped slots excluded)."""
        return float(np.mean(self.late_us < 500.0)) if self.late_us.size else float("nan")


def _pct(values: np.ndarray, q: float) -> float:
    return float(np.percentile(values, q)) if values.size else float("nan")


class TelemetryBuffer:
    """The flat layout; writer methods are for the engine only, ``snapshot`` for any reader."""

    def __init__(self, drop_reasons: tuple[str, ...], buffer: memoryview | None = None) -> None:
        self.drop_reasons = drop_reasons
        offsets: dict[str, slice] = {}
        pos = 0
        for name, size in (*_SCALARS, ("drops", len(drop_reasons))):
            offsets[name] = slice(pos, pos + size)
            pos += size
        self._rings: dict[str, slice] = {}
        for name in (*STAGES, "total", "period", "late", "latency"):
            self._rings[name] = slice(pos, pos + RING)
            pos += RING
        self.size = pos
        self._slot = offsets
        self.array = np.ndarray((pos,), dtype=np.float64, buffer=buffer) if buffer is not None else np.zeros(pos)
        if buffer is not None:
            self.array[:] = 0.0
        self._i = {name: s.start for name, s in offsets.items()}
        self._ring_start = {name: s.start for name, s in self._rings.items()}
        self._ring_n = 0
        self._lat_n = 0

    @staticmethod
    def nbytes(drop_reasons: tuple[str, ...]) -> int:
        """Bytes a shared-memory block must have to hold this layout."""
        return TelemetryBuffer(drop_reasons).size * 8

    # -- writer side (the engine loop) --------------------------------------------------------
    def push_tick(self, stage_ns: list[int], total_ns: int, period_ns: int, late_ns: int) -> None:
        """Append one tick's timings to the rings (cheap: a handful of stores)."""
        a = self.array
        j = self._ring_n % RING
        rs = self._ring_start
        for name, ns in zip(STAGES, stage_ns, strict=True):
            a[rs[name] + j] = ns * 1e-3
        a[rs["total"] + j] = total_ns * 1e-3
        a[rs["period"] + j] = period_ns * 1e-3
        a[rs["late"] + j] = late_ns * 1e-3
        self._ring_n += 1

    def push_latency(self, latency_ns: int) -> None:
        """Append one receive→command latency."""
        self.array[self._ring_start["latency"] + self._lat_n % RING] = latency_ns * 1e-3
        self._lat_n += 1

    def publish(self, **values: float | np.ndarray) -> None:
        """Write scalar fields (and the ring counters) as one consistent update."""
        a, i = self.array, self._i
        seq = a[i["seq"]] + 1.0
        a[i["seq"]] = seq  # odd: an update is in progress
        for name, value in values.items():
            s = self._slot[name]
            if s.stop - s.start == 1:
                a[s.start] = value
            else:
                a[s] = value
        a[i["ring_count"]] = self._ring_n
        a[i["latency_count"]] = self._lat_n
        a[i["t_ns"]] = time.time_ns()
        a[i["seq"]] = seq + 1.0

    def publish_drops(self, drops: dict[str, int]) -> None:
        """Write the drop counters by reason (inside the same sequence lock as ``publish``)."""
        start = self._slot["drops"].start
        a = self.array
        a[self._i["seq"]] += 1.0
        for k, reason in enumerate(self.drop_reasons):
            a[start + k] = drops.get(reason, 0)
        a[self._i["seq"]] += 1.0

    # -- reader side ---------------------------------------------------------------------------
    def snapshot(self, retries: int = 100) -> Telemetry:
        """A consistent copy (retries while the writer is mid-update)."""
        seq_i = self._i["seq"]
        for _ in range(retries):
            before = self.array[seq_i]
            copy = self.array.copy()
            if before % 2 == 0 and self.array[seq_i] == before:
                break
            time.sleep(0.0001)
        return self._decode(copy)

    def _ring(self, a: np.ndarray, name: str, count: int) -> np.ndarray:
        s = self._rings[name]
        ring = a[s]
        n = min(count, RING)
        if count <= RING:
            return ring[:n].copy()
        j = count % RING
        return np.concatenate([ring[j:], ring[:j]])

    def _decode(self, a: np.ndarray) -> Telemetry:
        def one(name: str) -> float:
            return float(a[self._slot[name].start])

        def vec(name: str) -> np.ndarray:
            return a[self._slot[name]].copy()

        n, n_lat = int(one("ring_count")), int(one("latency_count"))
        drops_start = self._slot["drops"].start
        return Telemetry(
            t_ns=int(one("t_ns")), tick=int(one("tick")), rate_hz=one("rate_hz"), running=bool(one("running")),
            engaged=bool(one("engaged")), tracked=bool(one("tracked")), recording=bool(one("recording")),
            pair_count=int(one("pair_count")), q_rad=vec("q_rad"), q_cmd_rad=vec("q_cmd_rad"),
            gripper_cmd=one("gripper_cmd"), gripper_open=one("gripper_open"),
            tcp_pos_m=vec("tcp_pos_m"), tcp_quat_xyzw=vec("tcp_quat_xyzw"),
            target_pos_m=vec("target_pos_m"), target_quat_xyzw=vec("target_quat_xyzw"),
            packet_rate_hz=one("packet_rate_hz"), received=int(one("received")), accepted=int(one("accepted")),
            drops={r: int(a[drops_start + k]) for k, r in enumerate(self.drop_reasons)},
            slots_total=int(one("slots_total")), slots_skipped=int(one("slots_skipped")),
            overruns=int(one("overruns")), ik_faults=int(one("ik_faults")),
            stage_us={name: self._ring(a, name, n) for name in STAGES},
            total_us=self._ring(a, "total", n), period_us=self._ring(a, "period", n),
            late_us=self._ring(a, "late", n), latency_us=self._ring(a, "latency", n_lat),
        )
