"""The app's synthetic operator (``vrimit --synthetic``): a person in the headset who does the task.

It sees the scene only as an operator does, through the engine's telemetry (the reach target, the
cube, the place, whether the hand is tracked and the clutch engaged), and streams a hand over the
real UDP (or TCP) link. Told that a scene is ready (at start, after ``n``, a save or a discard) it
takes the hand out of view and back to rest if it is elsewhere — so the clutch anchors it there, at
HOME — waits for the recording to start (``r``) and a reaction time, and demonstrates: a bowed
minimum-jerk approach that overshoots a little and corrects, tremor, a pause before the grasp, a
look at the held cube before setting it down. Then it holds still until the next scene. It never
presses a key: the operator's ``r`` and ``s`` decide what is recorded. Some episodes miss on
purpose (``MISS_RATE``), as a person's do.
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, replace

import numpy as np

from vrimit_tui.engine.telemetry import Telemetry
from vrimit_tui.errors import VrimitError
from vrimit_tui.hand.sender import HandSender, SenderConfig
from vrimit_tui.hand.synthetic import HandPath, Waypoint, WaypointPath
from vrimit_tui.operators.plan import (
    PLACE_LOOK_INDEX,
    REACH_MIN_DEMO_S,
    Style,
    TcpPlan,
    TcpWaypoint,
    pick_place_plan,
    place_correction_m,
)
from vrimit_tui.operators.scripted import OperatorConfig, OperatorStream, ScriptedOperator
from vrimit_tui.robot.model import HOME_TCP_POS_M
from vrimit_tui.tasks.registry import make_task
from vrimit_tui.types import Hand

MISS_RATE = 0.1
"""Fraction of episodes in which the operator's aim is off by ``MISS_M`` and stays off (a failed demo)."""
MISS_M = 0.04
"""How far a missed reach target or grasp is off, sideways [m] (reach counts within 2 cm)."""
RECENTRE_BEYOND_M = 0.005
"""The hand goes out of view and back to rest at a new scene when it is farther than this from rest [m]."""
HELD_DISTANCE_M = 0.03
"""The operator takes the cube for held when its centre is this close to the TCP with the gripper closing."""
WAITING_FOR_RECORDING = "waiting for r"
"""Its phase while the scene is ready and no recording runs: it starts when one does, as a person in the
headset waits for "go", so that ``r``, a wait and ``s`` always record one whole demonstration."""
_POLL_S = 0.02


@dataclass(frozen=True, slots=True)
class Habits:
    """How the operator moves in one episode (seeded per scene, so a replayed seed moves alike)."""

    reaction_s: float
    """From the scene being ready (and the clutch engaged) to the first movement [s]."""
    bow_m: float
    """Sideways bow of the approach at its middle [m] (a person's reach is curved, not straight)."""
    overshoot_m: float
    """How far the approach goes past its aim before the correction back [m]."""
    correction_s: float
    """Duration of the correction back onto the aim [s]."""
    grasp_pause_s: float
    """Pause with the fingers around the cube before closing them [s]."""
    miss: bool
    """This episode's aim is ``MISS_M`` off sideways (the demo fails its task)."""
    tempo: float

    @staticmethod
    def sample(rng: np.random.Generator) -> Habits:
        return Habits(reaction_s=float(rng.uniform(0.35, 0.8)), bow_m=float(rng.uniform(0.012, 0.03)),
                      overshoot_m=float(rng.uniform(0.006, 0.014)), correction_s=float(rng.uniform(0.3, 0.45)),
                      grasp_pause_s=float(rng.uniform(0.25, 0.5)), miss=bool(rng.random() < MISS_RATE),
                      tempo=float(rng.uniform(0.92, 1.1)))


def _sideways(direction: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """A unit vector perpendicular to ``direction``, mostly horizontal, on a random side."""
    d = direction / max(float(np.linalg.norm(direction)), 1e-9)
    side = np.cross(d, [0.0, 0.0, 1.0])
    if np.linalg.norm(side) < 1e-6:
        side = np.array([0.0, 1.0, 0.0])
    side /= np.linalg.norm(side)
    up = np.cross(side, d)
    v = side * (1.0 if rng.random() < 0.5 else -1.0) + 0.3 * float(rng.uniform(-1, 1)) * up
    return v / np.linalg.norm(v)


class BowedPath:
    """``path`` with ``offset_m`` · sin²(π u) added while waypoint moves run (u: the move's time fraction),
    so an approach curves sideways and still starts and ends where it was planned, at rest."""

    def __init__(self, path: WaypointPath, bows: dict[int, np.ndarray]) -> None:
        self.path = path
        starts = np.concatenate([[0.0], np.cumsum([w.duration_s + w.hold_s for w in path.waypoints])])
        self._bows = [(float(starts[i]), path.waypoints[i].duration_s, np.asarray(v)) for i, v in bows.items()]

    @property
    def duration_s(self) -> float:
        return self.path.duration_s

    def sample(self, t_s: float) -> tuple[np.ndarray, np.ndarray, float]:
        pos, quat, pinch = self.path.sample(t_s)
        for start, dur, offset in self._bows:
            if dur > 0 and start < t_s < start + dur:
                pos = pos + offset * math.sin(math.pi * (t_s - start) / dur) ** 2
        return pos, quat, pinch


def reach_waypoints(goal_m: np.ndarray, h: Habits, rng: np.random.Generator) -> tuple[list[TcpWaypoint], np.ndarray]:
    """The TCP waypoints of a reach to ``goal_m`` (and the bow's TCP offset on the approach, index 1)."""
    start = HOME_TCP_POS_M
    aim = np.asarray(goal_m, dtype=np.float64) + np.array([*rng.normal(0.0, 0.002, size=2), 0.0])
    direction = aim - start
    side = _sideways(direction, rng)
    if h.miss:
        aim = aim + MISS_M * side
    unit = direction / max(float(np.linalg.norm(direction)), 1e-9)
    move_s = (1.5 + 3.0 * float(np.linalg.norm(direction))) / h.tempo
    hold_s = max(1.0, REACH_MIN_DEMO_S - h.reaction_s - move_s - h.correction_s)
    return [
        TcpWaypoint(tuple(start), 1.0, 0.0, h.reaction_s),
        TcpWaypoint(tuple(aim + h.overshoot_m * unit), 1.0, move_s),
        TcpWaypoint(tuple(aim), 1.0, h.correction_s, hold_s),
    ], h.bow_m * side


def pick_place_waypoints(cube_m: np.ndarray, place_m: np.ndarray, h: Habits,
                         rng: np.random.Generator) -> tuple[list[TcpWaypoint], np.ndarray, int]:
    """The TCP waypoints of a pick-and-place (the scripted plan, humanised), the bow of the approach
    (index 1) and the index at whose start the operator looks at the held cube."""
    style = Style(tempo=h.tempo, aim_error_m=0.002, start_hold_s=min(h.reaction_s, 2.0))
    w = list(pick_place_plan(cube_m, place_m, style, rng).waypoints)
    above_cube = np.asarray(w[1].pos_m)
    side = _sideways(above_cube - HOME_TCP_POS_M, rng)
    if h.miss:
        off = MISS_M * np.array([side[0], side[1], 0.0])
        w[2] = replace(w[2], pos_m=tuple(np.add(w[2].pos_m, off)))
        w[3] = replace(w[3], pos_m=tuple(np.add(w[3].pos_m, off)))
        w[4] = replace(w[4], pos_m=tuple(np.add(w[4].pos_m, off)))
    w[2] = replace(w[2], hold_s=h.grasp_pause_s)
    unit = (above_cube - HOME_TCP_POS_M) / max(float(np.linalg.norm(above_cube - HOME_TCP_POS_M)), 1e-9)
    overshoot = replace(w[1], pos_m=tuple(above_cube + h.overshoot_m * np.array([unit[0], unit[1], 0.0])))
    correction = TcpWaypoint(w[1].pos_m, 1.0, h.correction_s)
    return [w[0], overshoot, correction, *w[2:]], h.bow_m * side, PLACE_LOOK_INDEX + 1


class TaskOperator:
    """Streams a person doing ``task`` to ``target`` (see the module docstring). ``telemetry`` is how
    it sees; ``scene_ready`` is what it is told (the arm went HOME on a new scene)."""

    def __init__(self, task: str, target: tuple[str, int], telemetry: Callable[[], Telemetry | None], *,
                 fmt: str = "binary", rate_hz: float = 90.0, noise_mm: float = 2.0, transport: str = "udp",
                 hand: Hand = "right", key: bytes | None = None, scale: float = 1.0,
                 operator_yaw_deg: float = 0.0, seed: int = 0) -> None:
        self.task = make_task(task)
        base = OperatorConfig(hand=hand, scale=scale, operator_yaw_deg=operator_yaw_deg)
        noise = replace(base.noise, white_std_m=noise_mm / 1000.0, tremor_amp_m=0.0015)
        self.config = replace(base, fmt=fmt, rate_hz=rate_hz, noise=noise)
        self.scripted = ScriptedOperator(self.task, self.config)
        self.stream = OperatorStream(self.config.rest_pos_m, hand)
        self.sender = HandSender(SenderConfig(target=target, transport=transport, fmt=fmt, rate_hz=rate_hz,
                                              hand=hand, noise=noise, key=key, seed=seed), path=self.stream)
        self._telemetry = telemetry
        self._seed = seed
        self._wake = threading.Condition()
        self._scene: tuple[int, int, int] | None = None  # (generation, seed, notified time_ns)
        self._generation = 0
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._error: BaseException | None = None
        self.phase = "waiting for a scene"
        """What the operator is doing, for the screen: waiting, re-centring, reacting, demonstrating, holding."""
        self.episodes = 0
        """Episodes demonstrated (played to the end)."""

    # -- lifecycle -----------------------------------------------------------------------------
    def start(self) -> None:
        self.sender.start()
        self._thread = threading.Thread(target=self._run_guarded, name="vrimit-synthetic-operator", daemon=True)
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        with self._wake:
            self._wake.notify_all()
        if self._thread is not None:
            self._thread.join(5.0)
        self.sender.close()

    def check(self) -> str | None:
        """None while it runs; the error that ended the operator or its sender otherwise."""
        if self._error is not None:
            return f"synthetic operator: {self._error}"
        if self.sender._error is not None:
            return f"synthetic operator's sender: {self.sender._error}"
        return None

    def mute(self, seconds: float) -> None:
        """Send nothing for ``seconds`` (a tracker that loses the hand)."""
        self.sender.mute(seconds)

    def scene_ready(self, seed: int) -> None:
        """A new scene (seed ``seed``) is set: demonstrate it, dropping whatever was being played."""
        with self._wake:
            self._generation += 1
            self._scene = (self._generation, int(seed), time.time_ns())
            self.phase = "looking at the scene"
            self._wake.notify_all()

    @property
    def finished(self) -> bool:
        """The current episode has been demonstrated and the hand holds still."""
        return self.phase == "holding still"

    # -- the operator's thread -----------------------------------------------------------------
    def _run_guarded(self) -> None:
        try:
            self._run()
        except BaseException as exc:  # reported by check() on the app's thread
            self._error = exc

    def _run(self) -> None:
        done = 0
        while not self._stop.is_set():
            with self._wake:
                while not self._stop.is_set() and (self._scene is None or self._scene[0] == done):
                    self._wake.wait(0.5)
                if self._stop.is_set():
                    return
                generation, seed, notified_ns = self._scene
            done = generation
            self._episode(generation, seed, notified_ns)

    def _stale(self, generation: int) -> bool:
        return self._stop.is_set() or self._generation != generation

    def _wait_for(self, generation: int, predicate: Callable[[Telemetry], bool], timeout_s: float) -> Telemetry | None:
        deadline = time.monotonic() + timeout_s
        while not self._stale(generation) and time.monotonic() < deadline:  # (inf: until it holds)
            t = self._telemetry()
            if t is not None and predicate(t):
                return t
            self._stop.wait(_POLL_S)
        return None

    def _episode(self, generation: int, seed: int, notified_ns: int) -> None:
        t = self._wait_for(generation, lambda t: t.t_ns > notified_ns and t.episode_seed == seed
                           and bool(np.all(np.isfinite(t.goal_pos_m))), 5.0)
        if t is None:
            return
        if self._recentre(generation) is False:
            return
        t = self._wait_for(generation, lambda t: t.engaged, 1.5) or self._telemetry()
        if t is None or self._stale(generation):
            return
        if not t.recording:
            self.phase = WAITING_FOR_RECORDING
            t = self._wait_for(generation, lambda t: t.recording, math.inf)
            if t is None or self._stale(generation):
                return
        rng = np.random.default_rng([self._seed, seed, 0x5E7])
        habits = Habits.sample(rng)
        if self.task.name == "reach":
            waypoints, bow, look_index = *reach_waypoints(t.goal_pos_m, habits, rng), None
        else:
            waypoints, bow, look_index = pick_place_waypoints(t.object_pos_m, t.goal_pos_m, habits, rng)
        plan = TcpPlan(HOME_TCP_POS_M, waypoints)
        self.phase = "demonstrating"
        self.stream.play(self._hand_path(plan, bow))
        if look_index is not None:
            self._look(generation, plan, bow, look_index)
        while not self._stale(generation) and not self.stream.finished:
            self._stop.wait(_POLL_S)
        with self._wake:  # not over a newer scene's phase
            if not self._stale(generation):
                self.episodes += 1
                self.phase = "holding still"

    def _hand_path(self, plan: TcpPlan, bow_tcp_m: np.ndarray) -> HandPath:
        path = self.scripted.hand_path(plan)
        bow_hand_m = self.scripted.hand_of(HOME_TCP_POS_M + bow_tcp_m) - self.scripted.hand_of(HOME_TCP_POS_M)
        return BowedPath(path, {1: bow_hand_m})

    def _recentre(self, generation: int) -> bool:
        """Out of view and back to rest if the hand is elsewhere; False if a newer scene came meanwhile."""
        pos = self.stream.last_pos_m
        rest = self.config.rest_pos_m
        if float(np.linalg.norm(pos - rest)) <= RECENTRE_BEYOND_M:
            return True
        self.phase = "re-centring the hand"
        self.sender.mute(10.0)
        muted_ns = time.time_ns()
        try:
            # Lost as the engine sees it: a snapshot taken well after the last sample (the one just after
            # the scene's reset, before any sample, says "not tracked" too).
            self._wait_for(generation, lambda t: not t.tracked and t.t_ns > muted_ns + 50_000_000, 3.0)
            self.stream.play(WaypointPath([Waypoint(tuple(rest), 0.0, 0.0)], rest, hand=self.config.hand))
            # The sender samples the path before it waits for a sample's send time: let the samples taken
            # before the jump go by unsent, or the engine would engage on the hand where it was.
            self._stop.wait(3.0 / self.config.rate_hz)
        finally:
            self.sender.mute(0.0)
        return not self._stale(generation)

    def _look(self, generation: int, plan: TcpPlan, bow: np.ndarray, look_index: int) -> None:
        """At the descent onto the place, aim the cube as it sits in the grip (from the telemetry)."""
        look_at_s = plan.start_of(look_index)
        while not self._stale(generation) and self.stream.elapsed_s < look_at_s and not self.stream.finished:
            self._stop.wait(0.01)
        t = self._telemetry()
        if self._stale(generation) or t is None or self.stream.finished:
            return
        held = float(np.linalg.norm(t.object_pos_m - t.tcp_pos_m)) < HELD_DISTANCE_M and t.gripper_open < 0.9
        if not held:
            return
        release = plan.waypoints[look_index].pos_m
        shift = place_correction_m(t.object_pos_m, t.tcp_pos_m, t.goal_pos_m, release)
        self.stream.swap(self._hand_path(plan.shifted(look_index, shift), bow))


def telemetry_reader(snapshot: Callable[[], Telemetry]) -> Callable[[], Telemetry | None]:
    """``snapshot`` that answers None instead of raising while the engine is not running."""
    def read() -> Telemetry | None:
        try:
            return snapshot()
        except VrimitError:
            return None
    return read
