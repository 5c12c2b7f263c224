"""Replay a saved episode through the simulator, in its scene: does the recording still do what it did?

The full-rate commanded joint targets are fed to ``Sim`` on their recorded time base (each
held until the next tick, as the live engine does). Episodes without a trajectory replay their
actions, each held for one demo period, from the first state's joint angles (the paper's state
starts with the joint angles). When the episode's task is known, its scene is rebuilt from the
episode's seed first (the reach target, the cube at its start pose), so the replayed arm meets
the objects the operator saw and the task judges the replay; the scene is as ``reset`` makes it,
so an object the operator touched before pressing record starts where the seed put it.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal

import numpy as np

from vrimit_tui.errors import ConfigError
from vrimit_tui.store.episode import Episode

if TYPE_CHECKING:
    from vrimit_tui.robot.sim import Sim, SimConfig
    from vrimit_tui.tasks.base import Task

DEFAULT_FRAME_HZ = 10.0
"""Frames per second a replay keeps for drawing (the operator app redraws at 10 Hz)."""


@dataclass(frozen=True, slots=True)
class ReplayResult:
    """Where the replayed arm went, how closely it followed the recording, and what the task made of it."""

    source: Literal["trajectory", "pairs"]
    steps: int
    duration_s: float
    tcp_start_m: tuple[float, float, float]
    tcp_final_m: tuple[float, float, float]
    tcp_path_m: float
    """Length of the TCP path in the base frame [m]."""
    q_final_rad: tuple[float, ...]
    gripper_final: float
    """Measured gripper opening at the end, in [0, 1]."""
    tracking_max_rad: float | None
    """Largest |q_sim − q_recorded| over joints and time [rad]; None for a pairs-only replay."""
    tracking_rms_rad: float | None
    scene: str | None = None
    """The task whose scene was rebuilt (from ``seed``); None when only the robot was simulated."""
    seed: int | None = None
    success: bool | None = None
    """Whether the task counts the replay a success (None without a scene)."""

    def to_json(self) -> dict[str, Any]:
        r5 = _rounded
        return {
            "source": self.source, "steps": self.steps, "duration_s": round(self.duration_s, 4),
            "tcp_start_m": r5(self.tcp_start_m), "tcp_final_m": r5(self.tcp_final_m),
            "tcp_path_m": round(self.tcp_path_m, 5), "q_final_rad": r5(self.q_final_rad),
            "gripper_final": round(self.gripper_final, 4),
            "tracking_max_rad": None if self.tracking_max_rad is None else round(self.tracking_max_rad, 5),
            "tracking_rms_rad": None if self.tracking_rms_rad is None else round(self.tracking_rms_rad, 5),
            "scene": self.scene, "seed": self.seed, "success": self.success,
        }


@dataclass(frozen=True, slots=True)
class ReplayFrames:
    """What a view draws of the replay, ``frame_hz`` times per simulated second (frame 0 = the start)."""

    frame_hz: float
    t_s: np.ndarray
    """(F,) simulated time of each frame [s]."""
    arm_points_m: np.ndarray
    """(F, len(ARM_POINTS), 3) the arm as a stick figure, base frame [m]."""
    q_rad: np.ndarray
    """(F, J) measured joint angles [rad]."""
    gripper_open: np.ndarray
    """(F,) measured gripper opening in [0, 1]."""
    goal_pos_m: np.ndarray
    """(F, 3) the task's goal [m]; NaN without a scene."""
    object_pos_m: np.ndarray
    """(F, 3) the task's object [m]; NaN when the task has none (or without a scene)."""
    success: np.ndarray
    """(F,) bool: the task counts the replay a success at that frame."""

    def __len__(self) -> int:
        return int(self.t_s.shape[0])


def _rounded(values: tuple[float, ...]) -> list[float]:
    return [round(float(x), 5) for x in values]


def _commands(ep: Episode) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, Literal["trajectory", "pairs"]]:
    """(t_cmd [s], q_cmd (n, J), gripper (n,), q_start (J,), source) of the replay."""
    j = ep.n_joints
    if ep.n_ticks >= 2 and ep.traj_q_cmd_rad is not None and ep.traj_q_rad is not None:
        t = (ep.traj_t_ns - ep.traj_t_ns[0]).astype(np.float64) * 1e-9
        return (t, np.asarray(ep.traj_q_cmd_rad, np.float64), np.asarray(ep.traj_gripper_cmd, np.float64),
                np.asarray(ep.traj_q_rad[0], np.float64), "trajectory")
    t = np.arange(ep.n_pairs, dtype=np.float64) / ep.demo_rate_hz
    q_start = np.asarray(ep.state[0, :j], np.float64)
    return t, np.asarray(ep.action[:, :j], np.float64), np.asarray(ep.action[:, j], np.float64), q_start, "pairs"


def _scene_task(ep: Episode, scene: bool) -> Task | None:
    """The episode's task, to rebuild its scene from the seed; None for a task this build does not know."""
    from vrimit_tui.tasks.registry import make_task

    if not scene or ep.seed is None:
        return None
    try:
        return make_task(ep.task)
    except ConfigError:
        return None


def replay_episode(ep: Episode, sim_config: SimConfig | None = None, *, scene: bool = True) -> ReplayResult:
    """Drive a fresh ``Sim`` with the episode's commands, in the episode's scene when ``scene`` and its task
    and seed are known; report the TCP path, the final state and the task's verdict."""
    return _replay(ep, sim_config, scene, None)[0]


def replay_frames(ep: Episode, sim_config: SimConfig | None = None,
                  frame_hz: float = DEFAULT_FRAME_HZ) -> tuple[ReplayResult, ReplayFrames]:
    """``replay_episode`` in the episode's scene, keeping ``frame_hz`` frames per simulated second for a view
    to play back at real speed (the simulation itself runs as fast as it can)."""
    if not 0.0 < frame_hz <= 1000.0:
        raise ConfigError(f"replay frame rate must be in (0, 1000] Hz, got {frame_hz}")
    result, frames = _replay(ep, sim_config, True, frame_hz)
    assert frames is not None  # a frame rate was given
    return result, frames


def _replay(ep: Episode, sim_config: SimConfig | None, scene: bool,
            frame_hz: float | None) -> tuple[ReplayResult, ReplayFrames | None]:
    from vrimit_tui.robot.sim import Sim, SimConfig
    from vrimit_tui.tasks.base import sim_config_for

    t_cmd, q_cmd, grip, q_start, source = _commands(ep)
    end_s = float(t_cmd[-1]) + (1.0 / ep.demo_rate_hz if source == "pairs" else 0.0)
    task = _scene_task(ep, scene)
    config = sim_config if sim_config is not None else SimConfig()
    with Sim(sim_config_for(task, config) if task is not None else config) as sim:
        if task is not None:
            task.build(sim)
            task.reset(sim, int(ep.seed))  # type: ignore[arg-type]  # _scene_task checked it
        sim.reset(q_start, float(grip[0]))
        steps = max(1, round(end_s / sim.dt_s))
        t_steps = np.arange(1, steps + 1) * sim.dt_s
        index = np.clip(np.searchsorted(t_cmd, t_steps - 1e-12, side="right") - 1, 0, len(t_cmd) - 1)
        every = 0 if frame_hz is None else max(1, round(1.0 / (frame_hz * sim.dt_s)))
        frames = _FrameLog(task) if every else None
        if frames is not None:
            frames.add(sim, 0.0)
        tcp = np.empty((steps + 1, 3))
        q_sim = np.empty((steps, len(q_start)))
        tcp[0] = sim.tcp_pose()[0]
        for k in range(steps):
            i = int(index[k])
            sim.command(q_cmd[i], float(grip[i]))
            sim.step()
            if task is not None:
                task.on_tick(sim)
            q_sim[k] = sim.q_rad()
            tcp[k + 1] = sim.tcp_pose()[0]
            if frames is not None and (k + 1) % every == 0:
                frames.add(sim, (k + 1) * sim.dt_s)
        gripper_final = sim.gripper_open()
        verdict = None if task is None else bool(task.success(sim))
        dt_s = sim.dt_s
    tracking_max = tracking_rms = None
    if source == "trajectory":
        t_rec = (ep.traj_t_ns - ep.traj_t_ns[0]).astype(np.float64) * 1e-9
        q_rec = np.stack([np.interp(t_steps, t_rec, np.asarray(ep.traj_q_rad)[:, j]) for j in range(q_sim.shape[1])],
                         axis=1)
        err = np.abs(q_sim - q_rec)
        tracking_max, tracking_rms = float(err.max()), float(np.sqrt(np.mean(err**2)))
    result = ReplayResult(
        source=source, steps=steps, duration_s=steps * dt_s, tcp_start_m=tuple(tcp[0]),
        tcp_final_m=tuple(tcp[-1]), tcp_path_m=float(np.sum(np.linalg.norm(np.diff(tcp, axis=0), axis=1))),
        q_final_rad=tuple(q_sim[-1]), gripper_final=float(gripper_final), tracking_max_rad=tracking_max,
        tracking_rms_rad=tracking_rms, scene=None if task is None else task.name,
        seed=None if task is None else ep.seed, success=verdict,
    )
    return result, None if frames is None else frames.done(1.0 / (every * dt_s))


class _FrameLog:
    """Frames collected during a replay (lists, stacked once at the end)."""

    def __init__(self, task: Task | None) -> None:
        self.task = task
        self.rows: list[tuple[float, np.ndarray, np.ndarray, float, np.ndarray, np.ndarray, bool]] = []

    def add(self, sim: Sim, t_s: float) -> None:
        nan3 = np.full(3, np.nan)
        task = self.task
        goal = nan3 if task is None else np.array(task.goal_pos_m(sim), np.float64)
        obj = None if task is None else task.object_pos_m(sim)
        self.rows.append((t_s, sim.arm_points_m().copy(), sim.q_rad().copy(), float(sim.gripper_open()), goal,
                          nan3 if obj is None else np.array(obj, np.float64), task is not None and task.success(sim)))

    def done(self, frame_hz: float) -> ReplayFrames:
        cols = list(zip(*self.rows, strict=True))
        return ReplayFrames(frame_hz=frame_hz, t_s=np.array(cols[0]), arm_points_m=np.stack(cols[1]),
                            q_rad=np.stack(cols[2]), gripper_open=np.array(cols[3]), goal_pos_m=np.stack(cols[4]),
                            object_pos_m=np.stack(cols[5]), success=np.array(cols[6], dtype=bool))


def replay_stored(store: str | Path, episode_id: str,
                  frame_hz: float = DEFAULT_FRAME_HZ) -> tuple[ReplayResult, ReplayFrames]:
    """``replay_frames`` of an episode read from its store without the lock: a worker process's entry point
    (its arguments are a path and an id, its result a few arrays)."""
    from vrimit_tui.store.store import DemoStore

    with DemoStore.open(store) as demos:
        episode = demos.get_episode(episode_id, with_raw=False)
    return replay_frames(episode, frame_hz=frame_hz)
