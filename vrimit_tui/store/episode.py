"""What one demonstration holds (``Episode``) and what the store knows about it (``EpisodeInfo``).

An episode has three time bases: the demo-rate state-action pairs (the paper's data), the
full-rate joint trajectory of every control tick, and the raw keypoint datagrams as received.
Pure numpy: the engine builds episodes without importing zarr.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Literal, NamedTuple

import numpy as np

from vrimit_tui.store.errors import EpisodeError

Source = Literal["operator", "synthetic", "augmented", "external"]
"""Who made a demo: a person through the engine, a scripted operator, augmentation, or another tool
that appended it to the store (taken in by ``vrimit demos adopt``)."""
Status = Literal["kept", "discarded"]
SOURCES: tuple[str, ...] = ("operator", "synthetic", "augmented", "external")
STATUSES: tuple[str, ...] = ("kept", "discarded")

JOINT_LIMIT_RAD = 2.0 * math.pi
"""The paper's action range for joint targets: within ±2π rad."""
_RANGE_TOL = 1e-6
MAX_TEXT = 200
"""Longest task name, operator or label [characters]."""


@dataclass(slots=True)
class Episode:
    """One demonstration, in memory. Arrays are owned by the episode (never views of live buffers).

    Action layout (the paper's): the ``n_joints`` next joint targets [rad], then the gripper
    opening in [0, 1]; so ``n_joints = len(action_names) - 1``.
    """

    task: str
    state_names: tuple[str, ...]
    action_names: tuple[str, ...]
    state: np.ndarray
    """(K, S) float32: s_k, the state at demo sample k."""
    action: np.ndarray
    """(K, A) float32: a_k, the joint targets + gripper opening commanded at sample k + 1."""
    t_s: np.ndarray
    """(K,) float64: time of s_k since the episode's first tick [s]."""
    lost: np.ndarray
    """(K,) bool: the hand was lost at some tick between sample k and sample k + 1."""
    traj_t_ns: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    """(N,) int64: time of every control tick [ns]: the engine's monotonic clock, shifted to read as the
    wall clock did when the recording started (so it never steps back within an episode)."""
    traj_q_rad: np.ndarray | None = None
    """(N, J) measured joint angles at every tick [rad]; None = no full-rate trajectory."""
    traj_q_cmd_rad: np.ndarray | None = None
    """(N, J) commanded joint targets at every tick [rad]."""
    traj_gripper_cmd: np.ndarray = field(default_factory=lambda: np.zeros(0, np.float32))
    """(N,) commanded gripper opening in [0, 1]."""
    traj_lost: np.ndarray = field(default_factory=lambda: np.zeros(0, bool))
    """(N,) bool: hand lost at that tick."""
    raw_bytes: np.ndarray = field(default_factory=lambda: np.zeros(0, np.uint8))
    """(B,) uint8: every accepted datagram, concatenated in arrival order."""
    raw_ends: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    """(P,) int64: exclusive end of each datagram in ``raw_bytes`` (episode-local offsets)."""
    raw_t_recv_ns: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    """(P,) int64: receive time of each datagram [ns], on the same time base as ``traj_t_ns``."""
    operator: str = ""
    source: Source = "operator"
    success: bool | None = None
    label: str = ""
    seed: int | None = None
    demo_rate_hz: float = 10.0
    created_unix_s: float = 0.0
    """Wall-clock time the recording started [s since the epoch]."""
    id: str | None = None
    """Set once the episode is in a store."""
    status: Status = "kept"

    @property
    def n_pairs(self) -> int:
        return int(self.state.shape[0])

    @property
    def n_joints(self) -> int:
        return len(self.action_names) - 1

    @property
    def n_ticks(self) -> int:
        return int(self.traj_t_ns.shape[0])

    @property
    def n_packets(self) -> int:
        return int(self.raw_ends.shape[0])

    def packets(self) -> list[tuple[int, bytes]]:
        """The raw stream as ``(t_recv_ns, datagram)`` tuples, the shape the recorder was given."""
        starts = np.concatenate([[0], self.raw_ends[:-1]]) if self.n_packets else np.zeros(0, np.int64)
        data = self.raw_bytes.tobytes()
        return [(int(t), data[int(a):int(b)])
                for t, a, b in zip(self.raw_t_recv_ns, starts, self.raw_ends, strict=True)]

    def duration_s(self) -> float:
        """From the first to the last control tick; without a trajectory, K demo periods."""
        if self.n_ticks >= 2:
            return float(self.traj_t_ns[-1] - self.traj_t_ns[0]) * 1e-9
        return self.n_pairs / self.demo_rate_hz


@dataclass(frozen=True, slots=True)
class Quality:
    """Figures an operator judges a demo by, in joint space (the store has q, not the TCP)."""

    path_length_rad: float
    """Joint-space arc length Σ‖q_{i+1} − q_i‖ of the measured trajectory [rad]."""
    jerk_rms_rad_s3: float | None
    """RMS of ‖d³q/dt³‖ on a uniform 100 Hz resampling [rad/s³]; None when too short."""
    idle_fraction: float
    """Fraction of the time the joint speed ‖dq/dt‖ stayed below the idle threshold [0, 1]."""
    lost_s: float
    """Time the hand was lost during the recording [s]."""
    lost_pairs: int
    """State-action pairs flagged as spanning a lost hand."""

    def to_json(self) -> dict[str, Any]:
        return {
            "path_length_rad": self.path_length_rad, "jerk_rms_rad_s3": self.jerk_rms_rad_s3,
            "idle_fraction": self.idle_fraction, "lost_s": self.lost_s, "lost_pairs": self.lost_pairs,
        }

    @classmethod
    def from_json(cls, d: dict[str, Any]) -> Quality:
        jerk = d.get("jerk_rms_rad_s3")
        return cls(
            path_length_rad=float(d["path_length_rad"]), jerk_rms_rad_s3=None if jerk is None else float(jerk),
            idle_fraction=float(d["idle_fraction"]), lost_s=float(d["lost_s"]), lost_pairs=int(d["lost_pairs"]),
        )


@dataclass(frozen=True, slots=True)
class Spans:
    """Where an episode's rows lie in the store's concatenated arrays: [start, end) per time base."""

    data: tuple[int, int]
    traj: tuple[int, int]
    raw_packets: tuple[int, int]
    raw_bytes: tuple[int, int]


INTERRUPTED_LABEL = "interrupted"
"""Label of an episode the engine saved by itself because its client vanished or it was told to stop:
kept, but left out of training until the operator reviews it (labels it otherwise, or discards it)."""


class RecordingKey(NamedTuple):
    """What tells one recording from every other: when it started, what, by whom, and its lengths. A save
    retried after its writer died between the commit and the answer finds the first one by it
    (``DemoStore.saved_as``) instead of storing the demo twice."""

    created_unix_s: float
    task: str
    operator: str
    seed: int | None
    n_pairs: int
    n_ticks: int
    n_packets: int
    n_raw_bytes: int

    @classmethod
    def of(cls, ep: Episode) -> RecordingKey:
        return cls(float(ep.created_unix_s), ep.task, ep.operator, None if ep.seed is None else int(ep.seed),
                   ep.n_pairs, ep.n_ticks, ep.n_packets, int(np.asarray(ep.raw_bytes).shape[0]))


@dataclass(frozen=True, slots=True)
class EpisodeInfo:
    """The metadata of one stored episode: one record of the store's commit, read without zarr."""

    id: str
    index: int
    """Position in the store (the row of ``meta/episode_ends``); changes on compact."""
    task: str
    operator: str
    label: str
    status: Status
    success: bool | None
    source: Source
    created: str
    """ISO 8601 UTC time the recording started."""
    duration_s: float
    n_pairs: int
    n_ticks: int
    n_packets: int
    n_raw_bytes: int
    demo_rate_hz: float
    seed: int | None
    quality: Quality
    spans: Spans

    def to_json(self) -> dict[str, Any]:
        """The public view (``--json`` output): everything but the internal row spans."""
        return {
            "id": self.id, "index": self.index, "task": self.task, "operator": self.operator, "label": self.label,
            "status": self.status, "success": self.success, "source": self.source, "created": self.created,
            "duration_s": self.duration_s, "n_pairs": self.n_pairs, "n_ticks": self.n_ticks,
            "n_packets": self.n_packets, "n_raw_bytes": self.n_raw_bytes, "demo_rate_hz": self.demo_rate_hz,
            "seed": self.seed, "quality": self.quality.to_json(),
        }


def check_text(value: object, what: str, *, empty_ok: bool = True) -> str:
    """A short single-line string, or EpisodeError naming ``what``."""
    if not isinstance(value, str):
        raise EpisodeError(f"{what} must be a string, got {type(value).__name__}")
    if not empty_ok and not value.strip():
        raise EpisodeError(f"{what} must not be empty")
    if len(value) > MAX_TEXT or not value.isprintable():
        raise EpisodeError(f"{what} must be at most {MAX_TEXT} printable characters on one line, got {value!r}")
    return value


def check_names(names: object, what: str, min_len: int) -> tuple[str, ...]:
    """A tuple of distinct non-empty field names."""
    if isinstance(names, str) or not hasattr(names, "__iter__"):
        raise EpisodeError(f"{what} must be a sequence of names, got {names!r}")
    out = tuple(names)  # type: ignore[arg-type]
    if len(out) < min_len or not all(isinstance(n, str) and n.strip() for n in out):
        raise EpisodeError(f"{what} must hold at least {min_len} non-empty names, got {list(out)!r}")
    if len(set(out)) != len(out):
        raise EpisodeError(f"{what} has duplicate names: {list(out)!r}")
    return out


def _array(value: object, what: str, dtype: type, ndim: int, cols: int | None = None) -> np.ndarray:
    try:
        arr = np.ascontiguousarray(value, dtype=dtype)
    except (TypeError, ValueError) as exc:
        raise EpisodeError(f"episode {what} cannot be read as {np.dtype(dtype).name}: {exc}") from None
    if arr.ndim != ndim or (cols is not None and arr.shape[1] != cols):
        want = "(n,)" if ndim == 1 else f"(n, {cols})"
        raise EpisodeError(f"episode {what} must have shape {want}, got {arr.shape}")
    return arr


def _finite(arr: np.ndarray, what: str) -> None:
    if arr.size and not np.all(np.isfinite(arr)):
        bad = int(np.argwhere(~np.isfinite(arr))[0][0])
        raise EpisodeError(f"episode {what} holds NaN or inf (first at row {bad})")


def normalized(ep: Episode) -> Episode:
    """The episode with every array in its stored dtype and every invariant checked.

    Raises EpisodeError naming the offending field, so a bad demo never reaches the disk.
    """
    check_text(ep.task, "task", empty_ok=False)
    check_text(ep.operator, "operator")
    check_text(ep.label, "label")
    state_names = check_names(ep.state_names, "state_names", 1)
    action_names = check_names(ep.action_names, "action_names", 2)
    if ep.source not in SOURCES:
        raise EpisodeError(f"source must be one of {', '.join(SOURCES)}, got {ep.source!r}")
    if ep.status not in STATUSES:
        raise EpisodeError(f"status must be one of {', '.join(STATUSES)}, got {ep.status!r}")
    if ep.success is not None and not isinstance(ep.success, bool | np.bool_):
        raise EpisodeError(f"success must be True, False or None, got {ep.success!r}")
    if ep.seed is not None and not isinstance(ep.seed, int | np.integer):
        raise EpisodeError(f"seed must be an integer or None, got {ep.seed!r}")
    if not (math.isfinite(ep.demo_rate_hz) and ep.demo_rate_hz > 0):
        raise EpisodeError(f"demo_rate_hz must be a number > 0, got {ep.demo_rate_hz}")
    n_joints = len(action_names) - 1

    state = _array(ep.state, "state", np.float32, 2, len(state_names))
    action = _array(ep.action, "action", np.float32, 2, len(action_names))
    t_s = _array(ep.t_s, "t_s", np.float64, 1)
    lost = _array(ep.lost, "lost", np.bool_, 1)
    k = state.shape[0]
    if k < 1:
        raise EpisodeError("episode has no state-action pairs")
    for arr, what in ((action, "action"), (t_s, "t_s"), (lost, "lost")):
        if arr.shape[0] != k:
            raise EpisodeError(f"episode {what} has {arr.shape[0]} rows but state has {k}")
    for arr, what in ((state, "state"), (action, "action"), (t_s, "t_s")):
        _finite(arr, what)
    if np.any(np.diff(t_s) < 0):
        raise EpisodeError("episode t_s must not decrease")
    grip = action[:, -1]
    if np.any(grip < -_RANGE_TOL) or np.any(grip > 1.0 + _RANGE_TOL):
        raise EpisodeError(f"action gripper opening must lie in [0, 1], got [{grip.min():.4g}, {grip.max():.4g}]")
    joints = action[:, :-1]
    if np.any(np.abs(joints) > JOINT_LIMIT_RAD + _RANGE_TOL):
        raise EpisodeError(f"action joint targets must lie within ±2π rad, got max |q| {np.abs(joints).max():.4g}")

    traj_t = _array(ep.traj_t_ns, "traj_t_ns", np.int64, 1)
    n = traj_t.shape[0]
    if n and (ep.traj_q_rad is None or ep.traj_q_cmd_rad is None):
        raise EpisodeError("episode has trajectory times but no traj_q_rad / traj_q_cmd_rad")
    empty_q = np.zeros((0, n_joints))
    traj_q = _array(ep.traj_q_rad if ep.traj_q_rad is not None else empty_q, "traj_q_rad", np.float32, 2, n_joints)
    traj_qc = _array(
        ep.traj_q_cmd_rad if ep.traj_q_cmd_rad is not None else empty_q, "traj_q_cmd_rad", np.float32, 2, n_joints,
    )
    traj_g = _array(ep.traj_gripper_cmd, "traj_gripper_cmd", np.float32, 1)
    traj_lost = _array(ep.traj_lost, "traj_lost", np.bool_, 1)
    for arr, what in ((traj_q, "traj_q_rad"), (traj_qc, "traj_q_cmd_rad"), (traj_g, "traj_gripper_cmd"),
                      (traj_lost, "traj_lost")):
        if arr.shape[0] != n:
            raise EpisodeError(f"episode {what} has {arr.shape[0]} rows but traj_t_ns has {n}")
    for arr, what in ((traj_q, "traj_q_rad"), (traj_qc, "traj_q_cmd_rad"), (traj_g, "traj_gripper_cmd")):
        _finite(arr, what)
    if np.any(np.diff(traj_t) < 0):
        raise EpisodeError("episode traj_t_ns must not decrease")

    raw = _array(ep.raw_bytes, "raw_bytes", np.uint8, 1)
    ends = _array(ep.raw_ends, "raw_ends", np.int64, 1)
    t_recv = _array(ep.raw_t_recv_ns, "raw_t_recv_ns", np.int64, 1)
    if t_recv.shape[0] != ends.shape[0]:
        raise EpisodeError(f"episode raw_t_recv_ns has {t_recv.shape[0]} entries but raw_ends has {ends.shape[0]}")
    if ends.size and (ends[0] < 0 or np.any(np.diff(ends) < 0) or ends[-1] != raw.shape[0]):
        raise EpisodeError("episode raw_ends must rise from 0 to len(raw_bytes)")
    if not ends.size and raw.size:
        raise EpisodeError("episode raw_bytes holds data but raw_ends lists no datagram")

    return Episode(
        task=ep.task, state_names=state_names, action_names=action_names, state=state, action=action, t_s=t_s,
        lost=lost, traj_t_ns=traj_t, traj_q_rad=traj_q, traj_q_cmd_rad=traj_qc, traj_gripper_cmd=traj_g,
        traj_lost=traj_lost, raw_bytes=raw, raw_ends=ends, raw_t_recv_ns=t_recv, operator=ep.operator,
        source=ep.source, success=None if ep.success is None else bool(ep.success), label=ep.label,
        seed=None if ep.seed is None else int(ep.seed), demo_rate_hz=float(ep.demo_rate_hz),
        created_unix_s=float(ep.created_unix_s), id=ep.id, status=ep.status,
    )
