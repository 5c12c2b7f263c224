"""Engine telemetry in one flat float64 buffer that a reader copies without slowing the loop.

The engine writes scalars (q, TCP, counters …) and per-tick ring entries (stage compute times,
period, lateness, latency) into the buffer; ``snapshot()`` copies it under a sequence lock and
computes the percentiles on the reader's side. The buffer may live in ``SharedMemory`` so that a
UI in another process reads the engine's state for free.
"""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass
from typing import Any

import numpy as np

from vrimit_tui.hand.protocol import FORMAT_NAMES
from vrimit_tui.robot.model import ARM_POINTS

STAGES: tuple[str, ...] = ("receive", "smooth", "retarget", "ik", "sim", "record", "publish")
RING = 4096
"""Ticks kept for the rolling statistics (≈ 4 s at 1 kHz)."""
WIRE_FORMATS: tuple[str, ...] = ("", *FORMAT_NAMES)
"""Wire format of the newest accepted sample, by the code the buffer stores ("" = none yet; then the codec
table's order)."""
TEXT_BYTES = 64
"""Room for the sender's address: printable ASCII only, so its bytes never form a NaN pattern."""

_SCALARS: tuple[tuple[str, int], ...] = (
    ("seq", 1), ("t_ns", 1), ("tick", 1), ("rate_hz", 1), ("running", 1),
    ("engaged", 1), ("tracked", 1), ("recording", 1), ("pair_count", 1),
    ("q_rad", 6), ("q_cmd_rad", 6), ("gripper_cmd", 1), ("gripper_open", 1),
    ("tcp_pos_m", 3), ("tcp_quat_xyzw", 4), ("target_pos_m", 3), ("target_quat_xyzw", 4),
    ("packet_rate_hz", 1), ("received", 1), ("accepted", 1),
    ("slots_total", 1), ("slots_skipped", 1), ("overruns", 1), ("ik_faults", 1),
    ("ring_count", 1), ("latency_count", 1), ("late_ticks", 1), ("tcp_step_max_m", 1), ("target_step_max_m", 1),
    ("episode_seed", 1), ("has_episode", 1), ("recording_s", 1), ("success_now", 1),
    ("pinch_m", 1), ("fingers_tracked", 1), ("last_sample_ns", 1), ("wire", 1), ("sender", TEXT_BYTES // 8),
    ("arm_points_m", 3 * len(ARM_POINTS)), ("goal_pos_m", 3), ("object_pos_m", 3),
    ("saves_in_flight", 1), ("saves_held", 1), ("save_outcomes", 1),
    ("object_quat_xyzw", 4), ("object_held", 1), ("object_lifted", 1),
    ("hand_points_m", 9), ("hand_quat_xyzw", 4),
    ("head_pos_m", 3), ("head_quat_xyzw", 4), ("head_sample_ns", 1),
)

_UNSET_NAN: tuple[str, ...] = (
    "episode_seed", "success_now", "pinch_m", "goal_pos_m", "object_pos_m", "object_quat_xyzw", "object_held",
    "object_lifted", "hand_points_m", "hand_quat_xyzw", "head_pos_m", "head_quat_xyzw",
)
"""Fields that read as "none" (NaN) until the engine first writes them."""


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
    tcp_step_max_m: float = 0.0
    """Largest TCP move between two ticks since start, resets and homing excluded [m]."""
    target_step_max_m: float = 0.0
    """Largest move of the engaged IK target between two ticks since start [m] (see ``Engine``)."""
    late_ticks: int = 0
    """Ticks since start that began ≥ 0.5 ms late (with ``slots_*``: the whole run's on-time fraction)."""
    episode_seed: int | None = None
    """Seed of the task scene in the engine now (None before the first ``reset_episode``)."""
    has_episode: bool = False
    """A recorded episode is in memory (recording, or stopped and not yet saved or discarded)."""
    recording_s: float = 0.0
    """Length of the episode in memory [s]."""
    success_now: bool | None = None
    """Whether the task counts as a success right now (None without a task)."""
    pinch_m: float | None = None
    """Smoothed thumb–index tip distance [m] (None before the first sample)."""
    fingers_tracked: bool = False
    """The thumb and index tips are tracked (else the gripper holds its opening)."""
    last_sample_ns: int = 0
    """Receive time of the newest fused hand sample (0 = none yet), ``time.time_ns`` clock."""
    wire: str = ""
    """Wire format of the newest accepted sample: json, binary, hts, or "" before any."""
    sender: str = ""
    """``host:port`` the newest accepted sample came from ("" before any)."""
    arm_points_m: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros((len(ARM_POINTS), 3)))
    """``ARM_POINTS`` (base … fingers, TCP) in the base frame [m]: the arm as a stick figure."""
    goal_pos_m: np.ndarray = dataclasses.field(default_factory=lambda: np.full(3, np.nan))
    """The task's goal (reach target, place position) [m]; NaN without a task."""
    object_pos_m: np.ndarray = dataclasses.field(default_factory=lambda: np.full(3, np.nan))
    """The task's object (the cube) [m]; NaN when the task has none."""
    saves_in_flight: int = 0
    """Episodes handed to the engine's writer whose save has not ended yet ("saving…")."""
    saves_held: int = 0
    """Episodes whose save failed, held by the writer until the recorder is free to take them back."""
    save_outcomes: int = 0
    """Ended saves the engine has not reported yet (a client fetches them with ``SaveOutcomes``)."""
    object_quat_xyzw: np.ndarray = dataclasses.field(default_factory=lambda: np.full(4, np.nan))
    """The task's object's orientation (xyzw); NaN when the task has none."""
    object_held: bool | None = None
    """Both gripper sides touch the object now (None when the task has none)."""
    object_lifted: bool | None = None
    """The object was lifted while held this episode, the task's lift record (None without an object)."""
    hand_points_m: np.ndarray = dataclasses.field(default_factory=lambda: np.full((3, 3), np.nan))
    """The smoothed wrist, thumb tip and index tip as the retargeter maps them into the base frame
    (the wrist lands on the target while engaged) [m]; NaN before the first engage or untracked."""
    hand_quat_xyzw: np.ndarray = dataclasses.field(default_factory=lambda: np.full(4, np.nan))
    """The smoothed wrist's orientation in the base frame; NaN where the format carries none."""
    head_pos_m: np.ndarray = dataclasses.field(default_factory=lambda: np.full(3, np.nan))
    """The operator's head (Hand Tracking Streamer's head pose) in the base frame by the hands' calibration
    (``Retargeter.to_base``) [m]; NaN before a head pose and an engage."""
    head_quat_xyzw: np.ndarray = dataclasses.field(default_factory=lambda: np.full(4, np.nan))
    """The head's orientation in the base frame (it looks along its −Z, +Y up); NaN like ``head_pos_m``."""
    head_sample_ns: int = 0
    """Receive time of the newest head pose (0 = none yet), ``time.time_ns`` clock."""

    def stage_percentiles(self, q: float) -> dict[str, float]:
        """Percentile ``q`` of each stage's compute time [µs] (NaN when no tick ran yet)."""
        return {name: _pct(v, q) for name, v in self.stage_us.items()} | {"total": _pct(self.total_us, q)}

    @property
    def on_time_fraction(self) -> float:
        """Fraction of the recent ticks that started < 0.5 ms late (skipped slots excluded)."""
        return float(np.mean(self.late_us < 500.0)) if self.late_us.size else float("nan")

    @property
    def run_on_time_fraction(self) -> float:
        """Fraction of every slot since start whose tick ran < 0.5 ms late (a skipped slot is not on time)."""
        return 1.0 - (self.late_ticks + self.slots_skipped) / self.slots_total if self.slots_total else float("nan")

    @property
    def hand_age_s(self) -> float | None:
        """Seconds between the newest hand sample and this snapshot (None before any sample)."""
        return (self.t_ns - self.last_sample_ns) * 1e-9 if self.last_sample_ns else None

    def counters(self) -> dict[str, Any]:
        """The run's cumulative counters (slots, late ticks, overruns, packets): two of them give a window."""
        return {"t_ns": self.t_ns, "slots_total": self.slots_total, "slots_skipped": self.slots_skipped,
                "late_ticks": self.late_ticks, "overruns": self.overruns, "received": self.received,
                "accepted": self.accepted, "drops": dict(self.drops)}

    def to_json(self) -> dict[str, Any]:
        """Every field as JSON values, so a snapshot can be recorded and replayed (UI snapshot tests)."""
        out: dict[str, Any] = {}
        for f in dataclasses.fields(self):
            value = getattr(self, f.name)
            if isinstance(value, np.ndarray):
                value = value.tolist()
            elif isinstance(value, dict):
                value = {k: v.tolist() if isinstance(v, np.ndarray) else v for k, v in value.items()}
            out[f.name] = value
        return out

    @classmethod
    def from_json(cls, data: dict[str, Any]) -> Telemetry:
        """The snapshot ``to_json`` wrote (arrays back as float64 numpy arrays)."""
        values: dict[str, Any] = {}
        for f in dataclasses.fields(cls):
            if f.name not in data:
                continue
            value = data[f.name]
            if f.name == "stage_us":
                value = {k: np.asarray(v, dtype=np.float64) for k, v in value.items()}
            elif isinstance(value, list):
                value = np.asarray(value, dtype=np.float64)
            values[f.name] = value
        return cls(**values)


def _pct(values: np.ndarray, q: float) -> float:
    return float(np.percentile(values, q)) if values.size else float("nan")


def _text_to_floats(text: str) -> np.ndarray:
    data = "".join(c if " " <= c <= "~" else "?" for c in text).encode("ascii")[:TEXT_BYTES]
    return np.frombuffer(data.ljust(TEXT_BYTES, b"\0"), dtype=np.float64)


def _floats_to_text(values: np.ndarray) -> str:
    return values.tobytes().rstrip(b"\0").decode("ascii", errors="replace")


def _optional(value: float) -> float | None:
    return None if value != value else value


def _flag(value: float) -> bool | None:
    return None if value != value else bool(value)


def window_on_time(first: dict[str, Any], last: dict[str, Any]) -> dict[str, float | int]:
    """On-time and overrun fractions between two ``Telemetry.counters()`` (a skipped slot is not on time)."""
    slots = last["slots_total"] - first["slots_total"]
    late = last["late_ticks"] - first["late_ticks"] + last["slots_skipped"] - first["slots_skipped"]
    overruns = last["overruns"] - first["overruns"]
    return {"slots": slots, "on_time_fraction": round(1.0 - late / slots, 5) if slots else float("nan"),
            "overrun_fraction": round(overruns / slots, 6) if slots else float("nan")}


class TelemetryBuffer:
    """The flat layout; writer methods are for the engine only, ``snapshot`` for any reader."""

    def __init__(self, drop_reasons: tuple[str, ...], buffer: memoryview | None = None, attach: bool = False) -> None:
        """A new layout (over ``buffer`` if given, which it clears); ``attach`` reads a live engine's
        ``buffer`` as it is (another process's reader: the headset renderer)."""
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
        if buffer is not None and not attach:
            self.array[:] = 0.0
        if not attach:
            for name in _UNSET_NAN:
                self.array[offsets[name]] = np.nan
        self._i = {name: s.start for name, s in offsets.items()}
        self._ring_start = {name: s.start for name, s in self._rings.items()}
        self._ring_n = 0
        self._lat_n = 0
        # The writer's per-field work, decided once: a scalar is one store through a memoryview (~4x
        # cheaper than numpy's item assignment), a vector one slice assignment, a text re-encoded only
        # when it changes. A publish at 250 Hz writes ~50 fields.
        self._view = memoryview(self.array)
        self._one = {name: s.start for name, s in offsets.items() if s.stop - s.start == 1}
        self._many = {name: s for name, s in offsets.items() if s.stop - s.start > 1 and name != "sender"}
        self._stage_starts = [self._ring_start[name] for name in STAGES]
        self._text = ("", _text_to_floats(""))

    @staticmethod
    def nbytes(drop_reasons: tuple[str, ...]) -> int:
        """Bytes a shared-memory block must have to hold this layout."""
        return TelemetryBuffer(drop_reasons).size * 8

    # -- writer side (the engine loop) --------------------------------------------------------
    def push_tick(self, stage_ns: list[int], total_ns: int, period_ns: int, late_ns: int) -> None:
        """Append one tick's timings to the rings (cheap: a handful of stores)."""
        v = self._view
        j = self._ring_n % RING
        rs = self._ring_start
        for start, ns in zip(self._stage_starts, stage_ns, strict=True):
            v[start + j] = ns * 1e-3
        v[rs["total"] + j] = total_ns * 1e-3
        v[rs["period"] + j] = period_ns * 1e-3
        v[rs["late"] + j] = late_ns * 1e-3
        self._ring_n += 1

    def push_latency(self, latency_ns: int) -> None:
        """Append one receive→command latency."""
        self._view[self._ring_start["latency"] + self._lat_n % RING] = latency_ns * 1e-3
        self._lat_n += 1

    def publish(self, **values: float | np.ndarray) -> None:
        """Write scalar fields (and the ring counters) as one consistent update; ``sender`` takes a str."""
        a, v, i, one = self.array, self._view, self._i, self._one
        seq = v[i["seq"]] + 1.0
        v[i["seq"]] = seq  # odd: an update is in progress
        for name, value in values.items():
            j = one.get(name)
            if j is not None:
                v[j] = value
            elif name == "sender":
                if value != self._text[0]:
                    self._text = (value, _text_to_floats(value))
                a[self._slot["sender"]] = self._text[1]
            else:
                a[self._many[name]] = value
        v[i["ring_count"]] = self._ring_n
        v[i["latency_count"]] = self._lat_n
        v[i["t_ns"]] = time.time_ns()
        v[i["seq"]] = seq + 1.0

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
            late_ticks=int(one("late_ticks")), tcp_step_max_m=one("tcp_step_max_m"),
            target_step_max_m=one("target_step_max_m"),
            episode_seed=None if one("episode_seed") != one("episode_seed") else int(one("episode_seed")),
            has_episode=bool(one("has_episode")), recording_s=one("recording_s"),
            success_now=None if one("success_now") != one("success_now") else bool(one("success_now")),
            pinch_m=_optional(one("pinch_m")), fingers_tracked=bool(one("fingers_tracked")),
            last_sample_ns=int(one("last_sample_ns")),
            wire=WIRE_FORMATS[int(one("wire"))] if 0 <= one("wire") < len(WIRE_FORMATS) else "",
            sender=_floats_to_text(a[self._slot["sender"]]),
            arm_points_m=vec("arm_points_m").reshape(len(ARM_POINTS), 3),
            goal_pos_m=vec("goal_pos_m"), object_pos_m=vec("object_pos_m"),
            saves_in_flight=int(one("saves_in_flight")), saves_held=int(one("saves_held")),
            save_outcomes=int(one("save_outcomes")),
            object_quat_xyzw=vec("object_quat_xyzw"), object_held=_flag(one("object_held")),
            object_lifted=_flag(one("object_lifted")),
            hand_points_m=vec("hand_points_m").reshape(3, 3), hand_quat_xyzw=vec("hand_quat_xyzw"),
            head_pos_m=vec("head_pos_m"), head_quat_xyzw=vec("head_quat_xyzw"),
            head_sample_ns=int(one("head_sample_ns")),
        )
