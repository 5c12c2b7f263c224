"""The episode recorder the engine calls every control tick: pure numpy, no per-tick allocation.

It keeps the full-rate joint trajectory in preallocated buffers that grow by doubling, samples
the paper's state-action pairs on the tick times at the demo rate, and keeps the raw datagrams.
Pair k is (s_k, a_k) with a_k = (q_cmd, gripper_cmd) at sample k + 1, so the last sample, which
has no successor, is dropped. A pair whose span saw a lost hand is flagged, never filled in.

``hand_over`` gives the finished episode away without copying it (its buffers move to a
``HandedOver``, the recorder takes spare ones), so an engine can save it on another thread and
record the next episode meanwhile; ``recycle`` returns a saved episode's buffers for reuse.
"""

from __future__ import annotations

import math
import time
from array import array
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from vrimit_tui.errors import ConfigError
from vrimit_tui.store.episode import SOURCES, Episode, RecordingKey, Source, check_names, check_text
from vrimit_tui.store.errors import EpisodeError, RecorderError

if TYPE_CHECKING:
    from vrimit_tui.store.store import DemoStore

_NEVER_NS = -(1 << 62)
_BUFFERS = ("_nj", "_ns", "_cap", "_t", "_q", "_qc", "_g", "_lost", "_kcap", "_s_state", "_s_tick", "_pair_lost")
"""The preallocated arrays of one episode and their shapes: what ``hand_over`` moves and ``recycle`` returns."""
_TAKE = (*_BUFFERS, "_n", "_k", "_t0_ns", "_raw", "_raw_ends", "_raw_t", "_task", "_state_names", "_action_names",
         "_operator", "_source", "_seed", "_created_unix_s", "_judged")
"""Everything one recorded episode is: its buffers, how far they are filled, what it was recorded as."""
SPARE_BUFFERS = 2
"""Buffer sets kept for reuse after saves (more saves in flight than this allocate fresh, initial-size ones)."""


@dataclass(frozen=True, slots=True)
class RecorderConfig:
    """Demo sampling and buffer sizes."""

    demo_rate_hz: float = 10.0
    """Rate of the state-action pairs [Hz]; 10 Hz gives the paper's 32–78 pairs per demo."""
    max_duration_s: float = 600.0
    """A recording stops itself after this long [s], so a forgotten one cannot eat the memory."""
    initial_ticks: int = 8192
    """Full-rate rows preallocated per episode (the buffers double when full)."""

    def __post_init__(self) -> None:
        if not (math.isfinite(self.demo_rate_hz) and 0.1 <= self.demo_rate_hz <= 1000.0):
            raise ConfigError(f"recorder demo_rate_hz must be in [0.1, 1000], got {self.demo_rate_hz}")
        if not (math.isfinite(self.max_duration_s) and 1.0 <= self.max_duration_s <= 86_400.0):
            raise ConfigError(f"recorder max_duration_s must be in [1, 86400], got {self.max_duration_s}")
        if not 16 <= self.initial_ticks <= 10_000_000:
            raise ConfigError(f"recorder initial_ticks must be in [16, 1e7], got {self.initial_ticks}")


class EpisodeRecorder:
    """Owns the in-progress episode: ``start`` → ``on_tick``/``on_packets`` → ``stop`` → ``save``/``discard``."""

    def __init__(self, config: RecorderConfig | None = None) -> None:
        self.config = config or RecorderConfig()
        self._period_ns = round(1e9 / self.config.demo_rate_hz)
        self._max_ns = round(self.config.max_duration_s * 1e9)
        self._recording = False
        self._has_episode = False
        self.stopped_reason = ""
        """Why the last recording ended by itself ("" after a ``stop`` call)."""
        self._spares: deque[dict[str, object]] = deque()
        self._judged: bool | None = None
        self._alloc(6, 9, self.config.initial_ticks)
        self._reset_counters()

    def _alloc(self, n_joints: int, n_state: int, ticks: int) -> None:
        self._nj, self._ns = n_joints, n_state
        self._cap = ticks
        self._t = np.zeros(ticks, np.int64)
        self._q = np.zeros((ticks, n_joints))
        self._qc = np.zeros((ticks, n_joints))
        self._g = np.zeros(ticks)
        self._lost = np.zeros(ticks, bool)
        kcap = 1024
        self._kcap = kcap
        self._s_state = np.zeros((kcap, n_state))
        self._s_tick = np.zeros(kcap, np.int64)
        self._pair_lost = np.zeros(kcap, bool)

    def _reset_counters(self) -> None:
        self._n = 0
        self._k = 0
        self._next_ns = _NEVER_NS
        self._t0_ns = 0
        self._lost_acc = False
        self._raw = bytearray()
        self._raw_ends = array("q")
        self._raw_t = array("q")

    # -- commands ------------------------------------------------------------------------------
    def start(
        self, task: str, state_names: Sequence[str], action_names: Sequence[str], operator: str = "",
        source: Source = "operator", seed: int | None = None,
    ) -> None:
        """Begin a new episode. ``action_names`` are the joint targets then the gripper opening."""
        if self._recording:
            raise RecorderError("a recording is already running: stop and save or discard it first")
        if self._has_episode:
            raise RecorderError("an unsaved episode is in memory: save or discard it first")
        try:
            check_text(task, "task", empty_ok=False)
            check_text(operator, "operator")
            states = check_names(state_names, "state_names", 1)
            actions = check_names(action_names, "action_names", 2)
        except EpisodeError as exc:
            raise RecorderError(exc.message) from None
        if source not in SOURCES:
            raise RecorderError(f"source must be one of {', '.join(SOURCES)}, got {source!r}")
        if seed is not None and not isinstance(seed, int):
            raise RecorderError(f"seed must be an integer or None, got {seed!r}")
        if (len(actions) - 1, len(states)) != (self._nj, self._ns):
            self._alloc(len(actions) - 1, len(states), self._cap)
        self._reset_counters()
        self._judged = None
        self._task, self._state_names, self._action_names = task, states, actions
        self._operator, self._source, self._seed = operator, source, seed
        self._created_unix_s = time.time()
        self.stopped_reason = ""
        self._recording = True
        self._has_episode = True

    def on_tick(
        self, t_ns: int, q_rad: np.ndarray, q_cmd_rad: np.ndarray, gripper_cmd: float, state: np.ndarray, lost: bool,
    ) -> None:
        """Record one control tick (call it every tick while recording; a no-op otherwise)."""
        if not self._recording:
            return
        i = self._n
        if i == self._cap:
            self._grow_ticks()
        self._t[i] = t_ns
        self._q[i] = q_rad
        self._qc[i] = q_cmd_rad
        self._g[i] = gripper_cmd
        self._lost[i] = lost
        self._n = i + 1
        if lost:
            self._lost_acc = True
        if t_ns >= self._next_ns:
            self._sample(i, t_ns, state, lost)

    def _sample(self, i: int, t_ns: int, state: np.ndarray, lost: bool) -> None:
        k = self._k
        if k == 0:
            self._t0_ns = t_ns
            self._next_ns = t_ns
        elif t_ns - self._t0_ns > self._max_ns:
            self._recording = False
            self.stopped_reason = f"reached max_duration_s = {self.config.max_duration_s:g} s"
            return
        if k == self._kcap:
            self._grow_samples()
        self._s_state[k] = state
        self._s_tick[k] = i
        if k > 0:
            # Pair k-1 spans the ticks of samples k-1..k; the shared tick counts for both pairs.
            self._pair_lost[k - 1] = self._lost_acc
        self._lost_acc = lost
        self._k = k + 1
        self._next_ns += self._period_ns
        if self._next_ns <= t_ns:
            # The loop stalled past whole demo periods: stay on the grid, one sample now.
            self._next_ns += ((t_ns - self._next_ns) // self._period_ns + 1) * self._period_ns

    def _grow_ticks(self) -> None:
        cap = self._cap * 2
        for name in ("_t", "_q", "_qc", "_g", "_lost"):
            old = getattr(self, name)
            new = np.zeros((cap, *old.shape[1:]), old.dtype)
            new[: self._cap] = old
            setattr(self, name, new)
        self._cap = cap

    def _grow_samples(self) -> None:
        cap = self._kcap * 2
        for name in ("_s_state", "_s_tick", "_pair_lost"):
            old = getattr(self, name)
            new = np.zeros((cap, *old.shape[1:]), old.dtype)
            new[: self._kcap] = old
            setattr(self, name, new)
        self._kcap = cap

    def on_packets(self, raw: list[tuple[int, bytes]]) -> None:
        """Keep the accepted datagrams ``(t_recv_ns, bytes)`` exactly as received."""
        if not self._recording:
            return
        for t_recv_ns, data in raw:
            self._raw += data
            self._raw_ends.append(len(self._raw))
            self._raw_t.append(t_recv_ns)

    def stop(self) -> None:
        """Stop sampling; the episode stays in memory for ``save`` or ``discard``."""
        self._recording = False

    def discard(self) -> None:
        """Forget the in-progress episode (the buffers are kept for the next one)."""
        self._recording = False
        self._has_episode = False
        self._reset_counters()

    def episode(self, success: bool | None = None, label: str = "") -> Episode:
        """The recorded episode as an ``Episode`` (copies; the recorder keeps its buffers)."""
        if not self._has_episode:
            raise RecorderError("nothing recorded: start a recording first")
        self._check_pairs()
        return _episode_of(self, success, label, self.config.demo_rate_hz)

    def _check_pairs(self) -> None:
        if self._k < 2:
            raise RecorderError(
                f"the recording has {self._k} demo sample(s); a state-action pair needs two "
                f"(record at least {2 / self.config.demo_rate_hz:g} s)"
            )

    def save(self, store: DemoStore, success: bool | None = None, label: str = "") -> str:
        """Stop, write the episode to ``store`` and return its id. On failure it stays in memory."""
        self._recording = False
        episode_id = store.append_episode(self.episode(success=success, label=label))
        self.discard()
        return episode_id

    def hand_over(self, success: bool | None = None, label: str = "") -> HandedOver:
        """Stop and give the episode away as it is (no copy: its buffers move), to be saved elsewhere;
        the recorder continues with spare buffers, or fresh ones of ``initial_ticks`` rows."""
        if not self._has_episode:
            raise RecorderError("nothing recorded: start a recording first")
        self._check_pairs()
        self._recording = False
        taken = HandedOver({name: getattr(self, name) for name in _TAKE}, success, label, self.config.demo_rate_hz)
        spare = self._spare_like(self._nj, self._ns)
        if spare is not None:
            for name, value in spare.items():
                setattr(self, name, value)
        else:
            self._alloc(self._nj, self._ns, self.config.initial_ticks)
        self._has_episode = False
        self._judged = None
        self._reset_counters()
        return taken

    def take_back(self, taken: HandedOver) -> None:
        """Put a handed-over episode back in memory (its save failed), as stopped and unsaved; the
        success it was judged with is kept (``judged_success``), since the scene has moved on since."""
        if self._has_episode:
            raise RecorderError("an episode is in memory: save or discard it before taking another back")
        self.recycle_buffers({name: getattr(self, name) for name in _BUFFERS})
        for name, value in taken.fields.items():
            setattr(self, name, value)
        self._judged = taken.success
        self._recording = False
        self._has_episode = True

    def recycle(self, taken: HandedOver) -> None:
        """Keep a saved episode's buffers for a later ``hand_over`` (callable from any thread)."""
        self.recycle_buffers({name: taken.fields[name] for name in _BUFFERS})

    def recycle_buffers(self, buffers: dict[str, object]) -> None:
        if len(self._spares) < SPARE_BUFFERS:
            self._spares.append(buffers)

    def _spare_like(self, n_joints: int, n_state: int) -> dict[str, object] | None:
        while self._spares:
            spare = self._spares.popleft()
            if (spare["_nj"], spare["_ns"]) == (n_joints, n_state):
                return spare
        return None

    # -- state ---------------------------------------------------------------------------------
    @property
    def is_recording(self) -> bool:
        return self._recording

    @property
    def has_episode(self) -> bool:
        """True from ``start`` until ``save`` or ``discard``."""
        return self._has_episode

    @property
    def pair_count(self) -> int:
        """State-action pairs completed so far (samples − 1)."""
        return max(0, self._k - 1)

    @property
    def tick_count(self) -> int:
        return self._n

    @property
    def duration_s(self) -> float:
        """Recorded time from the first to the last tick [s]."""
        return float(self._t[self._n - 1] - self._t[0]) * 1e-9 if self._n else 0.0

    @property
    def judged_success(self) -> bool | None:
        """The success an episode taken back was saved with (None for one recorded since)."""
        return self._judged

    @property
    def next_sample_ns(self) -> int:
        """Tick time at or after which the next demo sample is taken (the state is used only then)."""
        return self._next_ns


class HandedOver:
    """An episode the recorder gave away: its buffers as they were filled, and how to save it."""

    __slots__ = ("demo_rate_hz", "fields", "label", "success")

    def __init__(self, fields: dict[str, object], success: bool | None, label: str, demo_rate_hz: float) -> None:
        self.fields = fields
        self.success = success
        self.label = label
        self.demo_rate_hz = demo_rate_hz

    @property
    def pair_count(self) -> int:
        return int(self.fields["_k"]) - 1

    @property
    def tick_count(self) -> int:
        return int(self.fields["_n"])

    def key(self) -> RecordingKey:
        """Which recording this is (``DemoStore.saved_as`` finds it in a store), without copying anything."""
        f: dict[str, Any] = self.fields
        seed = f["_seed"]
        return RecordingKey(float(f["_created_unix_s"]), str(f["_task"]), str(f["_operator"]),
                            None if seed is None else int(seed), self.pair_count, self.tick_count,
                            len(f["_raw_ends"]), len(f["_raw"]))

    def episode(self) -> Episode:
        """The ``Episode`` to store (copies out of the buffers; call it on the writer's thread)."""
        return _episode_of(_Fields(self.fields), self.success, self.label, self.demo_rate_hz)


class _Fields:
    """Attribute access to a handed-over episode's fields, as ``_episode_of`` reads a recorder's."""

    def __init__(self, fields: dict[str, object]) -> None:
        self.__dict__.update(fields)


def _episode_of(src: object, success: bool | None, label: str, demo_rate_hz: float) -> Episode:
    """The ``Episode`` in a recorder's (or a handed-over episode's) buffers, copied out."""
    r: Any = src
    k, n, nj = r._k, r._n, r._nj
    ticks = r._s_tick[:k]
    action = np.empty((k - 1, nj + 1), np.float32)
    action[:, :nj] = r._qc[ticks[1:]]
    action[:, nj] = r._g[ticks[1:]]
    return Episode(
        task=r._task, state_names=r._state_names, action_names=r._action_names,
        state=r._s_state[: k - 1].astype(np.float32),
        action=action,
        t_s=(r._t[ticks[: k - 1]] - r._t0_ns).astype(np.float64) * 1e-9,
        lost=r._pair_lost[: k - 1].copy(),
        traj_t_ns=r._t[:n].copy(),
        traj_q_rad=r._q[:n].astype(np.float32),
        traj_q_cmd_rad=r._qc[:n].astype(np.float32),
        traj_gripper_cmd=r._g[:n].astype(np.float32),
        traj_lost=r._lost[:n].copy(),
        raw_bytes=np.frombuffer(bytes(r._raw), np.uint8),
        raw_ends=np.frombuffer(r._raw_ends.tobytes(), np.int64).copy(),
        raw_t_recv_ns=np.frombuffer(r._raw_t.tobytes(), np.int64).copy(),
        operator=r._operator, source=r._source, success=success, label=label, seed=r._seed,
        demo_rate_hz=demo_rate_hz, created_unix_s=r._created_unix_s,
    )
