"""Replay a saved episode through the simulator: does the recording drive the arm where it went?

The full-rate commanded joint targets are fed to ``Sim`` on their recorded time base (each
held until the next tick, as the live engine does). Episodes without a trajectory replay their
actions, each held for one demo period, from the first state's joint angles (the paper's state
starts with the joint angles). Only the robot is simulated; task objects are not rebuilt.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Literal

import numpy as np

from vrimit_tui.store.episode import Episode

if TYPE_CHECKING:
    from vrimit_tui.robot.sim import SimConfig


@dataclass(frozen=True, slots=True)
class ReplayResult:
    """Where the replayed arm went, and how closely it followed the recording."""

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

    def to_json(self) -> dict[str, Any]:
        r5 = _rounded
        return {
            "source": self.source, "steps": self.steps, "duration_s": round(self.duration_s, 4),
            "tcp_start_m": r5(self.tcp_start_m), "tcp_final_m": r5(self.tcp_final_m),
            "tcp_path_m": round(self.tcp_path_m, 5), "q_final_rad": r5(self.q_final_rad),
            "gripper_final": round(self.gripper_final, 4),
            "tracking_max_rad": None if self.tracking_max_rad is None else round(self.tracking_max_rad, 5),
            "tracking_rms_rad": None if self.tracking_rms_rad is None else round(self.tracking_rms_rad, 5),
        }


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


def replay_episode(ep: Episode, sim_config: SimConfig | None = None) -> ReplayResult:
    """Drive a fresh ``Sim`` with the episode's commands and report the TCP path and final state."""
    from vrimit_tui.robot.sim import Sim

    t_cmd, q_cmd, grip, q_start, source = _commands(ep)
    end_s = float(t_cmd[-1]) + (1.0 / ep.demo_rate_hz if source == "pairs" else 0.0)
    with Sim(sim_config) as sim:
        sim.reset(q_start, float(grip[0]))
        steps = max(1, round(end_s / sim.dt_s))
        t_steps = np.arange(1, steps + 1) * sim.dt_s
        index = np.clip(np.searchsorted(t_cmd, t_steps - 1e-12, side="right") - 1, 0, len(t_cmd) - 1)
        tcp = np.empty((steps + 1, 3))
        q_sim = np.empty((steps, len(q_start)))
        tcp[0] = sim.tcp_pose()[0]
        for k in range(steps):
            i = int(index[k])
            sim.command(q_cmd[i], float(grip[i]))
            sim.step()
            q_sim[k] = sim.q_rad()
            tcp[k + 1] = sim.tcp_pose()[0]
        gripper_final = sim.gripper_open()
        dt_s = sim.dt_s
    tracking_max = tracking_rms = None
    if source == "trajectory":
        t_rec = (ep.traj_t_ns - ep.traj_t_ns[0]).astype(np.float64) * 1e-9
        q_rec = np.stack([np.interp(t_steps, t_rec, np.asarray(ep.traj_q_rad)[:, j]) for j in range(q_sim.shape[1])],
                         axis=1)
        err = np.abs(q_sim - q_rec)
        tracking_max, tracking_rms = float(err.max()), float(np.sqrt(np.mean(err**2)))
    return ReplayResult(
        source=source, steps=steps, duration_s=steps * dt_s, tcp_start_m=tuple(tcp[0]),
        tcp_final_m=tuple(tcp[-1]), tcp_path_m=float(np.sum(np.linalg.norm(np.diff(tcp, axis=0), axis=1))),
        q_final_rad=tuple(q_sim[-1]), gripper_final=float(gripper_final), tracking_max_rad=tracking_max,
        tracking_rms_rad=tracking_rms,
    )
