"""The engine: one object owning the receiver, the stages and the simulator, ticked at a fixed rate.

Each tick: drain UDP (latest wins) → Kalman smooth → clutch/retarget → placo IK → limits → PyBullet
step → telemetry. The engine is single-threaded and never blocks; a UI talks to it through
``EngineProcess`` (commands in, telemetry snapshots out) and never touches the simulator.

Time: smoothing, latency and demo sampling run on the monotonic clock (``engine/clock.py``); the
kernel's wall-clock receive stamps are brought onto it at each drain, so a step of the wall clock
moves nothing. Safety: whatever the IK returns, the joint command stays within the joint limits and
moves at most the joint speed limit per tick, ramped in over ``engage_ramp_s`` after each engage.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from vrimit_tui.engine.clock import SYSTEM_CLOCK, Clock, StampConverter
from vrimit_tui.engine.rate import RateSchedule, Tick
from vrimit_tui.engine.realtime import RealtimeConfig, Scheduling, enter_realtime, in_force
from vrimit_tui.engine.runlog import RunLog
from vrimit_tui.engine.telemetry import STAGES, WIRE_FORMATS, TelemetryBuffer
from vrimit_tui.engine.writer import EpisodeWriter
from vrimit_tui.errors import ConfigError
from vrimit_tui.hand.protocol import DROP_REASONS
from vrimit_tui.hand.receiver import ReceiverConfig, open_receiver
from vrimit_tui.robot.ik import IKConfig, IKSolver
from vrimit_tui.robot.model import HOME_Q_RAD, TOP_DOWN_QUAT_XYZW
from vrimit_tui.robot.sim import Sim, SimConfig
from vrimit_tui.smooth.kalman import HandSmoother, SmootherConfig
from vrimit_tui.store.recorder import EpisodeRecorder, RecorderConfig
from vrimit_tui.tasks.base import ACTION_NAMES, JOINT_STATE_NAMES, sim_config_for
from vrimit_tui.tasks.seeds import EVAL_SEED_BASE
from vrimit_tui.teleop.retarget import RetargetConfig, Retargeter
from vrimit_tui.types import Hand, HandState

if TYPE_CHECKING:
    from vrimit_tui.store.store import DemoStore
    from vrimit_tui.tasks.base import Task

_NAN3 = np.full(3, np.nan)
_NAN4 = np.full(4, np.nan)
_NAN9 = np.full(9, np.nan)
FREE_STATE_NAMES: tuple[str, ...] = (*JOINT_STATE_NAMES, "tcp_x", "tcp_y", "tcp_z")
"""State recorded without a task: 6 joint angles and the TCP position (no target exists)."""


@dataclass(frozen=True, slots=True)
class EngineConfig:
    """Everything the engine needs; each stage keeps its own config dataclass."""

    rate_hz: float = 500.0
    """Control rate: one receive/smooth/IK/physics step per tick [Hz]."""
    hand: Hand = "right"
    """Which hand drives the arm."""
    auto_engage: bool = True
    """Engage the clutch whenever the hand is tracked (else only on an ``engage`` command)."""
    engage_ramp_s: float = 0.5
    """After each engage (the first one after start included) the joint speed limit ramps in
    linearly from 0 to the full limit over this long, so an engage with the hand already moving, or a
    target the arm must catch up with, starts gently [s]; 0 = no ramp."""
    publish_period_s: float = 0.004
    """Publish the telemetry scalars at most this often (the rings get every tick); 250 Hz is far
    more than a 10–20 Hz UI reads, and each publish costs a forward-kinematics call."""
    receiver: ReceiverConfig = field(default_factory=ReceiverConfig)
    smoother: SmootherConfig = field(default_factory=SmootherConfig)
    retarget: RetargetConfig = field(default_factory=lambda: RetargetConfig(fixed_quat_xyzw=TOP_DOWN_QUAT_XYZW))
    ik: IKConfig = field(default_factory=IKConfig)
    """IK settings; its time step is always the engine's period."""
    sim: SimConfig = field(default_factory=SimConfig)
    """Simulator settings; its rate is always the engine's rate, and a task's overrides apply on top."""
    recorder: RecorderConfig = field(default_factory=RecorderConfig)
    realtime: RealtimeConfig = field(default_factory=RealtimeConfig)
    """Scheduling the loop asks for where it runs as the engine process (``enabled=False``: none)."""

    def __post_init__(self) -> None:
        if not 10.0 <= self.rate_hz <= 2000.0:
            raise ConfigError(f"engine rate must be in [10, 2000] Hz, got {self.rate_hz}")
        if self.hand not in ("left", "right"):
            raise ConfigError(f"hand must be left or right, got {self.hand!r}")
        if self.realtime.spin_us * 1000 > 1e9 / self.rate_hz:
            raise ConfigError(f"a spin of {self.realtime.spin_us} µs is longer than one period at {self.rate_hz} Hz")
        if not 0.0 <= self.publish_period_s <= 1.0:
            raise ConfigError(f"publish_period_s must be in [0, 1] s, got {self.publish_period_s}")
        if not (isinstance(self.engage_ramp_s, int | float) and 0.0 <= self.engage_ramp_s <= 10.0):
            raise ConfigError(f"engage_ramp_s must be in [0, 10] s, got {self.engage_ramp_s!r}")


class Engine:
    """Owns the control loop's state; ``tick()`` runs one period, ``run()`` runs the fixed-rate loop."""

    def __init__(
        self, config: EngineConfig | None = None, telemetry: TelemetryBuffer | None = None, task: Task | None = None,
        clock: Clock | None = None,
    ) -> None:
        self.config = config or EngineConfig()
        c = self.config
        self.clock = clock or SYSTEM_CLOCK
        """Where the engine reads the time (the system's clocks unless a test injects others)."""
        self._stamps = StampConverter(self.clock)
        self._rec_anchor_ns = 0
        self.dt_s = 1.0 / c.rate_hz
        self._period_ns = round(1e9 / c.rate_hz)
        self._publish_period_ns = round(c.publish_period_s * 1e9)
        self._published_at_ns = 0
        self._publishes = 0
        self.receiver = open_receiver(c.receiver)
        try:
            self.smoother = HandSmoother(c.smoother)
            self.retargeter = Retargeter(c.retarget)
            # One physics step and one IK step per tick: both run at the engine's rate.
            self.ik = IKSolver(replace(c.ik, dt_s=self.dt_s))
            sim_config = sim_config_for(task, c.sim) if task is not None else c.sim
            self.sim = Sim(replace(sim_config, rate_hz=c.rate_hz))
        except BaseException:
            self.receiver.close()
            raise
        self.task = task
        if task is not None:
            task.build(self.sim)
        limits = self.ik.limits
        self._q_lo, self._q_hi = limits.lower_rad.copy(), limits.upper_rad.copy()
        speed = limits.velocity_radps if c.ik.max_joint_speed_radps is None else \
            np.full(len(limits.names), c.ik.max_joint_speed_radps)
        self.joint_step_max_rad = np.asarray(speed, dtype=np.float64) * self.dt_s
        """The most each joint command may move in one tick at full speed (speed limit × period) [rad]."""
        self._step_max, self._lo_list, self._hi_list = (
            self.joint_step_max_rad.tolist(), self._q_lo.tolist(), self._q_hi.tolist())
        self._ramp_ticks = round(c.engage_ramp_s * c.rate_hz)
        self._engaged_ticks = 0
        self.limit_clamps = 0
        """Ticks whose IK result the engine's own limits had to clamp (the IK keeps them itself: 0)."""
        self.recorder = EpisodeRecorder(c.recorder)
        self.writer = EpisodeWriter(self.recorder)
        """Saves handed-over episodes beside the loop (``writer.start()`` before any real-time request)."""
        self._sample_state = np.zeros(0)
        self.telemetry = telemetry or TelemetryBuffer(DROP_REASONS)
        self.log: RunLog | None = None
        self._schedule: RateSchedule | None = None
        self._hand = HandState(tracked=False)
        self.engage_events: list[tuple[int, np.ndarray]] = []
        self.episode_seed: int | None = None
        """Seed of the task scene now in the simulator (None until the first ``reset_episode``)."""
        self.tick_count = 0
        self.overruns = 0
        self.ik_faults = 0
        self.tcp_step_max_m = 0.0
        """Largest TCP move between two on-schedule ticks since start (resets, homing and the ticks
        after a stall of the loop excluded) [m]."""
        self.target_step_max_m = 0.0
        """Largest move of the engaged IK target between two on-schedule ticks since start, across
        releases and re-engages (the same exclusions): a clutch that re-anchors badly shows here [m]."""
        self.late_ticks = 0
        """Ticks since start that began ≥ 0.5 ms late. These counters are never reset (an episode reset
        included), so two snapshots of them give any window of the run."""
        self._pinch_m = float("nan")
        self._wire = 0
        self._sender: tuple[tuple[str, int] | None, str] = (None, "")
        self._head_seen: tuple[object, int, np.ndarray, np.ndarray] = (None, -1, _NAN3, _NAN4)
        """The head pose last mapped to the base frame, the anchors it was mapped with, and the result."""
        self.reset_arm()

    # -- operator commands ---------------------------------------------------------------------
    def reset_arm(self, q_rad: np.ndarray | None = None) -> None:
        """Put the arm at ``q_rad`` (default HOME), open the gripper, release the clutch."""
        q = np.array(HOME_Q_RAD if q_rad is None else q_rad, dtype=np.float64)
        self.sim.reset(q, gripper_open=1.0)
        self.ik.reset(q)
        self.retargeter.reset()
        self.q_cmd_rad = q.copy()
        self.gripper_cmd = 1.0
        self.q_rad = self.sim.q_rad()
        self._hold_here()
        self._engage_requested = False
        self._operator_released = False
        self._prev_start_ns = 0
        self._last_publish_ns = 0
        self._target_pos_m, self._target_quat = self.ik.fk(self.q_cmd_rad)
        self._continuity_break()

    def _continuity_break(self) -> None:
        """A deliberate discontinuity (a reset teleports the arm, home re-targets it): the next tick's
        TCP and target steps are not measured against the ones before."""
        self._tcp_prev: tuple[float, ...] | None = None
        self._target_prev: tuple[float, ...] | None = None

    def reset_episode(self, seed: int) -> None:
        """Start a new episode: the task samples its scene from ``seed``, the arm goes HOME, clutch released."""
        if self.recorder.is_recording:
            raise ConfigError("a demo is being recorded: save or discard it before resetting the episode")
        if self.task is not None:
            self.task.reset(self.sim, seed)
        self.episode_seed = int(seed)
        self.smoother.reset()
        self.reset_arm()

    def home(self) -> None:
        """Release the clutch and drive the arm back to HOME; the servo's acceleration and speed limits
        make the move smooth, and the next engage anchors the hand there."""
        if self.recorder.is_recording:
            raise ConfigError("a demo is being recorded: stop it before homing the arm")
        self.release()
        self.q_cmd_rad = np.array(HOME_Q_RAD, dtype=np.float64)
        self.ik.reset(self.q_cmd_rad)
        self._hold_here()
        self._target_pos_m, self._target_quat = self.ik.fk(self.q_cmd_rad)
        self._continuity_break()

    # -- recording -----------------------------------------------------------------------------
    def start_recording(self, operator: str = "", source: str = "operator", seed: int | None = None) -> None:
        """Begin sampling state-action pairs (and keeping the raw stream) from the live loop.

        The episode records its scene's seed (default: the seed of the last ``reset_episode``); a seed
        from the evaluation or held-out ranges is refused, so no demo ever shows a test scene.
        """
        if seed is None:
            seed = self.episode_seed
        if seed is not None and not 0 <= seed < EVAL_SEED_BASE:
            raise ConfigError(f"episode seed {seed} is outside the demo range [0, {EVAL_SEED_BASE}): evaluation "
                              "and held-out scenes are never demonstrated; reset the episode with a demo seed")
        names = self.task.state_names if self.task is not None else FREE_STATE_NAMES
        task_name = self.task.name if self.task is not None else "free"
        self.recorder.start(task_name, names, ACTION_NAMES, operator=operator, source=source, seed=seed)
        # Recorded times are monotonic, shifted so that they read as the wall clock did at the start:
        # they line up with ``created_unix_s`` and never step back within the episode.
        self._rec_anchor_ns = self.clock.wall_ns() - self.clock.mono_ns()
        self.receiver.keep_raw = True

    def stop_recording(self) -> None:
        """Stop sampling; the episode stays in memory until saved or discarded."""
        self.recorder.stop()
        self.receiver.keep_raw = False

    def save_recording(self, store: DemoStore, success: bool | None = None, label: str = "") -> str:
        """Save the episode now, on this thread (success from the task when not given); returns its id."""
        if self.recorder.is_recording:
            self.stop_recording()
        return self.recorder.save(store, success=self.judge_success(success), label=label)

    def save_beside(self, store: Path | str, success: bool | None = None, label: str = "") -> int:
        """Hand the episode to the writer and return its ticket at once; the loop keeps ticking.
        ``writer.outcomes()`` later says how it ended; a failed one comes back into the recorder."""
        if self.recorder.is_recording:
            self.stop_recording()
        taken = self.recorder.hand_over(success=self.judge_success(success), label=label)
        return self.writer.submit(taken, Path(store))

    def take_back_failed(self) -> bool:
        """An episode whose save failed goes back in memory (unsaved) once the recorder is free; True if
        one did."""
        if self.writer.held and not self.recorder.has_episode:
            taken = self.writer.take_failed()
            if taken is not None:
                self.recorder.take_back(taken)
                return True
        return False

    def judge_success(self, success: bool | None) -> bool | None:
        """Success as given, else as judged at a first save that failed, else as the task judges it now."""
        if success is not None:
            return success
        if self.recorder.judged_success is not None:
            return self.recorder.judged_success
        return self.task.success(self.sim) if self.task is not None else None

    def discard_recording(self) -> None:
        """Throw the in-progress episode away."""
        self.receiver.keep_raw = False
        self.recorder.discard()

    def _state(self) -> np.ndarray:
        if self.task is not None:
            return self.task.state(self.sim, self.q_rad, self.sim.gripper_open())
        return np.concatenate([self.q_rad, self.sim.tcp_pose()[0]])

    def engage(self) -> None:
        """Engage the clutch at the next tick the hand is tracked (and resume auto-engage)."""
        self._engage_requested = True
        self._operator_released = False

    def release(self) -> None:
        """Release the clutch: the arm holds its current command until the next ``engage``,
        even with auto-engage on (the operator's release wins over the hand being tracked)."""
        self._engage_requested = False
        self._operator_released = True
        self.retargeter.release()

    @property
    def engaged(self) -> bool:
        return self.retargeter.engaged

    @property
    def hand_state(self) -> HandState:
        return self._hand

    def _hold_here(self) -> None:
        pos, quat = self.ik.fk(self.q_cmd_rad)
        self.retargeter.hold_at(pos, quat, self.gripper_cmd)

    # -- the tick ------------------------------------------------------------------------------
    def tick(self, tick: Tick | None = None) -> None:
        """Run one control period; never raises because of what arrived on the socket."""
        c = self.config
        perf = time.perf_counter_ns
        t0 = perf()
        batch = self.receiver.drain()
        stamps = self._stamps
        now_ns = stamps.sync()
        frame = batch.latest.get(c.hand)
        if frame is not None:
            frame = replace(frame, t_recv_ns=stamps.to_mono(frame.t_recv_ns))
        t1 = perf()

        hand = self.smoother.step(now_ns, frame)
        self._hand = hand
        if frame is not None:
            self._wire = WIRE_FORMATS.index(frame.wire) if frame.wire in WIRE_FORMATS else 0
        t2 = perf()

        if self.retargeter.engaged and not hand.tracked:
            self.retargeter.release()
        start_ns = tick.start_ns if tick is not None else t0
        gap_ns = start_ns - self._prev_start_ns if self._prev_start_ns else 0
        wants = self._engage_requested or (c.auto_engage and not self._operator_released)
        if hand.tracked and not self.retargeter.engaged and wants:
            self.ik.reset(self.q_cmd_rad)
            tcp_pos, tcp_quat = self.ik.fk(self.q_cmd_rad)
            self.retargeter.engage(hand, tcp_pos, tcp_quat)
            # The first engaged target must be where the arm is commanded, not where the target was
            # at the release (the IK may have lagged it): that is what a step measures from here.
            self._target_prev = tuple(tcp_pos)
            self._engage_requested = False
            self._engaged_ticks = 0
            self.engage_events.append((self.tick_count, self.sim.tcp_pose()[0]))
        target = self.retargeter.step(hand)
        t3 = perf()

        if target.engaged:
            ramp = self.speed_scale
            self._engaged_ticks += 1
            # The IK bounds each joint's step by dt × its speed limit: a shorter dt ramps the speed in.
            q_new = self.ik.solve(target.pos_m, target.quat_xyzw, self.dt_s * ramp)
            if np.all(np.isfinite(q_new)):
                self.q_cmd_rad = self._limited(q_new, ramp)
                self.gripper_cmd = target.gripper_open
                self._target_pos_m, self._target_quat = target.pos_m, target.quat_xyzw
            else:
                self.ik_faults += 1
                self.ik.reset(self.q_cmd_rad)
        t4 = perf()

        self.sim.command(self.q_cmd_rad, self.gripper_cmd)
        if hand.new_sample:
            latency_ns = self.clock.mono_ns() - hand.t_last_sample_ns
            self.telemetry.push_latency(latency_ns)
            if self.log is not None:
                self.log.add_latency(latency_ns)
        self.sim.step()
        self.q_rad = self.sim.q_rad()
        if gap_ns > 2 * self._period_ns:
            # After a stall the hand has moved on: a step then measures the stall (overruns and on-time
            # say how long it was), not how the arm is driven.
            self._continuity_break()
        self._measure_steps(target.pos_m if target.engaged else None)
        t5 = perf()

        if self.task is not None:
            self.task.on_tick(self.sim)
        if self.recorder.is_recording:
            anchor = self._rec_anchor_ns
            if batch.raw:
                self.recorder.on_packets([(stamps.to_mono(t) + anchor, data) for t, data in batch.raw])
            t_ns = self.clock.mono_ns() + anchor
            if t_ns >= self.recorder.next_sample_ns:  # the state is only read on demo-rate samples
                self._sample_state = self._state()
            self.recorder.on_tick(
                t_ns, self.q_rad, self.q_cmd_rad, self.gripper_cmd, self._sample_state, not hand.tracked,
            )
        elif self.writer.held and self.take_back_failed():
            self._published_at_ns = 0  # published this tick: a client that reads the failure finds it back
        t6 = perf()

        stage_ns = [t1 - t0, t2 - t1, t3 - t2, t4 - t3, t5 - t4, t6 - t5, self._last_publish_ns]
        total_ns = t6 - t0 + self._last_publish_ns
        late_ns = tick.late_ns if tick is not None else 0
        period_ns = start_ns - self._prev_start_ns if self._prev_start_ns else 0
        self._prev_start_ns = start_ns
        if total_ns > 1e9 / c.rate_hz:
            self.overruns += 1
        if late_ns >= 500_000:
            self.late_ticks += 1
        self.telemetry.push_tick(stage_ns, total_ns, period_ns, late_ns)
        if self.log is not None:
            self.log.add_tick(
                stage_ns, total_ns, tick.due_ns if tick else t0, late_ns, tick.skipped if tick else 0,
            )
        if t6 - self._published_at_ns >= self._publish_period_ns:
            self._published_at_ns = t6
            self._publish()
            self._last_publish_ns = perf() - t6
        else:
            self._last_publish_ns = 0
        self.tick_count += 1

    @property
    def speed_scale(self) -> float:
        """Fraction of the joint speed limit the arm may use now: ramps from 0 to 1 over
        ``engage_ramp_s`` after an engage."""
        if self._engaged_ticks >= self._ramp_ticks:
            return 1.0
        return (self._engaged_ticks + 1) / (self._ramp_ticks + 1)

    def _limited(self, q_new: np.ndarray, scale: float) -> np.ndarray:
        """``q_new`` within the joint limits and at most ``scale`` × the speed limit × dt from the last
        command. The IK keeps both limits itself; this guard holds whatever a solver returns."""
        # Plain floats first (~2 µs; numpy's element-wise calls cost ~10 µs on a 6-vector): the IK keeps
        # its limits, so the clamp below runs only if a solver ever breaks them.
        tol = 1e-9
        for x, p, s, lo, hi in zip(q_new.tolist(), self.q_cmd_rad.tolist(), self._step_max, self._lo_list,
                                   self._hi_list, strict=True):
            s *= scale
            if x - p > s + tol or p - x > s + tol or x < lo - tol or x > hi + tol:
                break
        else:
            return q_new
        step = self.joint_step_max_rad * scale
        q_prev = self.q_cmd_rad
        q = np.minimum(np.maximum(q_new, np.maximum(q_prev - step, self._q_lo)), np.minimum(q_prev + step, self._q_hi))
        self.limit_clamps += 1
        self.ik.reset(q)  # the IK continues from the command that was sent, not from its own result
        return q

    def _measure_steps(self, target_m: np.ndarray | None) -> None:
        tcp = tuple(self.sim.tcp_pose()[0])
        if self._tcp_prev is not None:
            self.tcp_step_max_m = max(self.tcp_step_max_m, math.dist(tcp, self._tcp_prev))
        self._tcp_prev = tcp
        if target_m is not None:
            target = tuple(target_m)
            if self._target_prev is not None:
                self.target_step_max_m = max(self.target_step_max_m, math.dist(target, self._target_prev))
            self._target_prev = target

    def publish_now(self) -> None:
        """Publish the telemetry between ticks (after a command changed the state), so a client that
        reads it after the command's reply sees the change instead of the tick before it."""
        self._published_at_ns = time.perf_counter_ns()
        self._publish()

    def _publish(self) -> None:
        received, accepted, packet_rate_hz, last_source = self.receiver.counts()
        schedule = self._schedule
        arm_points, tcp_pos, tcp_quat = self.sim.arm_points_and_tcp()
        hand = self._hand
        if hand.fingers_tracked:
            self._pinch_m = math.dist(hand.thumb_tip_m.tolist(), hand.index_tip_m.tolist())
        if last_source != self._sender[0]:
            src = last_source
            self._sender = (src, "" if src is None else (f"[{src[0]}]:{src[1]}" if ":" in src[0] else
                                                          f"{src[0]}:{src[1]}"))
        hand_points, hand_quat = _NAN9, _NAN4
        if hand.tracked:
            mapped = self.retargeter.points_to_base(np.array([hand.wrist_m, hand.thumb_tip_m, hand.index_tip_m]))
            if mapped is not None:
                if not hand.fingers_tracked:
                    mapped[1:] = np.nan
                hand_points = mapped.reshape(-1)
            if hand.wrist_quat_xyzw is not None:
                hand_quat = self.retargeter.wrist_quat_in_base(hand.wrist_quat_xyzw)
        task = self.task
        if task is not None:
            goal = task.goal_pos_m(self.sim)
            obj = task.object_pos_m(self.sim)
            obj_quat = task.object_quat_xyzw(self.sim)
            grip = task.grip(self.sim)
            success = float(task.success(self.sim))
        else:
            goal, obj, obj_quat, grip, success = _NAN3, None, None, None, math.nan
        head = self.receiver.head
        if head is not self._head_seen[0] or self.retargeter.anchor_count != self._head_seen[1]:
            # Only on a new head pose or new anchors: HTS sends the head at its frame rate, publishes are 250 Hz.
            base = None if head is None else self.retargeter.to_base(head.pos_m, head.quat_xyzw)
            self._head_seen = (head, self.retargeter.anchor_count, *((_NAN3, _NAN4) if base is None else base))
        _, _, head_pos, head_quat = self._head_seen
        self.telemetry.publish(
            head_pos_m=head_pos, head_quat_xyzw=head_quat, head_sample_ns=0 if head is None else head.t_recv_ns,
            tick=self.tick_count, rate_hz=self.config.rate_hz, running=1.0,
            engaged=float(self.retargeter.engaged), tracked=float(self._hand.tracked),
            recording=float(self.recorder.is_recording), pair_count=self.recorder.pair_count,
            q_rad=self.q_rad, q_cmd_rad=self.q_cmd_rad, gripper_cmd=self.gripper_cmd,
            gripper_open=self.sim.gripper_open(), tcp_pos_m=tcp_pos, tcp_quat_xyzw=tcp_quat,
            target_pos_m=self._target_pos_m, target_quat_xyzw=self._target_quat,
            packet_rate_hz=packet_rate_hz, received=received, accepted=accepted,
            overruns=self.overruns, ik_faults=self.ik_faults, tcp_step_max_m=self.tcp_step_max_m,
            target_step_max_m=self.target_step_max_m,
            slots_total=schedule.slots_total if schedule else self.tick_count,
            slots_skipped=schedule.slots_skipped if schedule else 0, late_ticks=self.late_ticks,
            episode_seed=math.nan if self.episode_seed is None else self.episode_seed,
            has_episode=float(self.recorder.has_episode), recording_s=self.recorder.duration_s,
            success_now=success, pinch_m=self._pinch_m, fingers_tracked=float(hand.fingers_tracked),
            last_sample_ns=self._stamps.to_wall(hand.t_last_sample_ns) if hand.t_last_sample_ns else 0,
            wire=self._wire, sender=self._sender[1], arm_points_m=arm_points.reshape(-1),
            goal_pos_m=goal, object_pos_m=_NAN3 if obj is None else obj,
            saves_in_flight=self.writer.in_flight, saves_held=self.writer.held, save_outcomes=self.writer.ready,
            object_quat_xyzw=_NAN4 if obj_quat is None else obj_quat,
            object_held=math.nan if grip is None else float(grip[0]),
            object_lifted=math.nan if grip is None else float(grip[1]),
            hand_points_m=hand_points, hand_quat_xyzw=hand_quat,
        )
        self._publishes += 1
        if self._publishes % 25 == 0:  # drop counters change rarely: ~10 Hz is plenty
            self.telemetry.publish_drops(self.receiver.stats.dropped)

    # -- the loop ------------------------------------------------------------------------------
    def enter_realtime(self) -> Scheduling:
        """Give the calling thread the scheduling ``config.realtime`` asks for (after start-up, before
        ``run``); the result, also in ``summary()``, says what the system granted."""
        return enter_realtime(self.config.realtime)

    @property
    def scheduling(self) -> Scheduling:
        """The scheduling the calling thread runs under now (a watchdog demotion shows here)."""
        return in_force()

    def run(self, duration_s: float | None = None, between_ticks: Callable[[], bool] | None = None) -> None:
        """Tick at ``rate_hz`` until ``duration_s`` elapsed or ``between_ticks()`` (called after every
        tick, so keep it cheap) returns True."""
        self._schedule = schedule = RateSchedule(self.config.rate_hz, spin_ns=self.config.realtime.spin_us * 1000)
        end_ns = None if duration_s is None else time.perf_counter_ns() + int(duration_s * 1e9)
        while True:
            tick = schedule.wait()
            if end_ns is not None and tick.start_ns >= end_ns:
                break
            self.tick(tick)
            if between_ticks is not None and between_ticks():
                break
        self._publish()
        self.telemetry.publish_drops(self.receiver.stats.dropped)
        self.telemetry.publish(running=0.0)

    def summary(self) -> dict[str, object]:
        """What a headless run reports: engagement, where the TCP went, packets and timing."""
        stats = self.receiver.stats
        tcp_pos, _ = self.sim.tcp_pose()
        out: dict[str, object] = {
            "rate_hz": self.config.rate_hz,
            "ticks": self.tick_count,
            "engaged": self.retargeter.engaged,
            "hand_tracked": self._hand.tracked,
            "engage_count": len(self.engage_events),
            "tcp_at_engage_m": _r(self.engage_events[0][1]) if self.engage_events else None,
            "tcp_final_m": _r(tcp_pos),
            "q_final_rad": _r(self.q_rad),
            "gripper_cmd": round(self.gripper_cmd, 4),
            "packets": {
                "received": stats.received, "accepted": stats.accepted,
                "rate_hz": round(stats.packet_rate_hz, 2), "dropped": dict(stats.dropped),
                "partial": dict(stats.partial), "transport": self.config.receiver.transport,
                "connections": stats.connections,
            },
            "ik_faults": self.ik_faults,
            "overruns": self.overruns,
            "scheduling": self.scheduling.to_json(),
        }
        if self.log is not None:
            out["loop"] = self.log.summary(round(1e9 / self.config.rate_hz))
        return out

    def close(self, writer_wait_s: float = 30.0) -> None:
        """Finish the saves in flight (waiting up to ``writer_wait_s``; the writer process finishes a
        later one on its own), then release the socket and the simulator."""
        self.writer.close(writer_wait_s)
        self.receiver.close()
        self.sim.close()

    def __enter__(self) -> Engine:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def _r(v: np.ndarray) -> list[float]:
    return [round(float(x), 5) for x in v]


__all__ = ["ACTION_NAMES", "FREE_STATE_NAMES", "STAGES", "Engine", "EngineConfig"]
