"""``vrimit bench ik``: IK accuracy on random reachable targets, IK + simulator tracking of a moving
target, a grasp-and-lift of a 4 cm cube, and the cost of one IK solve and one physics step.

Accuracy is judged by PyBullet's forward kinematics, independent of placo's model of the arm, over
every target: one the solver never settled on counts as a failure with the error it was left at.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from vrimit_tui.cli.args import float_in, int_in

NAME = "ik"
HELP = "IK accuracy on random targets, IK+sim tracking of a moving target, solve and step costs (JSON)"

WORKSPACE_LO_M = np.array([0.20, -0.25, 0.05])
WORKSPACE_HI_M = np.array([0.50, 0.25, 0.42])
_MAX_TILT_RAD = np.radians(30.0)
# The parallel gripper is symmetric under a half turn about its axis, so a yaw beyond ±90° from
# top-down is the same grasp as one within; differential IK from HOME can stall on joint limits
# when asked to turn the wrist by nearly 180°, which teleoperation never asks for.
_MAX_YAW_RAD = np.radians(90.0)
# Sampling ranges inside the joint limits that put the TCP in front of the robot, gripper downward.
_SAMPLE_LO_RAD = np.array([-1.2, -1.0, -2.9, -0.6, 0.0, -np.pi])
_SAMPLE_HI_RAD = np.array([1.2, 1.2, 0.19, 0.6, 2.6, np.pi])


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--targets", type=int_in(1, 100_000, "--targets"), default=200,
                        help="random reachable targets to solve (default 200)")
    parser.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    parser.add_argument("--rate", type=float_in(50.0, 5000.0, "--rate"), default=500.0,
                        help="control and physics rate of the tracking test [Hz] (default 500)")
    parser.add_argument("--speed", type=float_in(0.01, 2.0, "--speed"), default=0.5,
                        help="target speed in the tracking test [m/s] (default 0.5)")
    parser.add_argument("--duration", type=float_in(0.5, 60.0, "--duration"), default=4.0,
                        help="duration of each tracking run [s] (default 4)")
    parser.add_argument("--cost-samples", type=int_in(100, 1_000_000, "--cost-samples"), default=5000,
                        help="placo solves timed on their own (default 5000)")
    parser.add_argument("--max-iters", type=int_in(10, 100_000, "--max-iters"), default=3000,
                        help="IK ticks allowed to converge on one target (default 3000)")


def _pct(values: list[float] | np.ndarray, scale: float = 1.0, digits: int = 3) -> dict:
    arr = np.asarray(values, dtype=np.float64) * scale
    return {
        "p50": round(float(np.percentile(arr, 50)), digits),
        "p95": round(float(np.percentile(arr, 95)), digits),
        "p99": round(float(np.percentile(arr, 99)), digits),
        "max": round(float(arr.max()), digits),
    }


def _sample_targets(ik, rng: np.random.Generator, n: int) -> tuple[list, int]:
    """Poses reached by random joint angles with the TCP in the workspace, the gripper within 30° of
    pointing down and within 90° of the top-down yaw (tool x along base +X)."""
    from vrimit_tui.robot.model import quat_xyzw_to_matrix

    targets, tried = [], 0
    while len(targets) < n:
        tried += 1
        q = rng.uniform(_SAMPLE_LO_RAD, _SAMPLE_HI_RAD)
        pos, quat = ik.fk(q)
        if np.any(pos < WORKSPACE_LO_M) or np.any(pos > WORKSPACE_HI_M):
            continue
        R = quat_xyzw_to_matrix(quat)
        if np.arccos(np.clip(-R[2, 2], -1.0, 1.0)) > _MAX_TILT_RAD:
            continue
        if abs(np.arctan2(R[1, 0], R[0, 0])) > _MAX_YAW_RAD:
            continue
        targets.append((pos, quat))
    return targets, tried


POS_TOL_M = 1e-3
ROT_TOL_RAD = 1e-3
"""A target counts as reached when PyBullet puts the TCP within 1 mm and 1 mrad of it."""


def _accuracy(args: argparse.Namespace) -> dict:
    """Solve every target from HOME; errors over all targets (a solve that never settled counts with the
    pose it reached after ``max_iters``), and over the converged ones."""
    from vrimit_tui.robot.ik import IKSolver
    from vrimit_tui.robot.model import HOME_Q_RAD, quat_angle_rad
    from vrimit_tui.robot.sim import Sim, SimConfig

    ik = IKSolver()
    targets, tried = _sample_targets(ik, np.random.default_rng(args.seed), args.targets)
    pos_err, ang_err, converged_at = [], [], []
    stalled = []
    with Sim(SimConfig(with_table=False)) as sim:
        for pos, quat in targets:
            ik.reset(HOME_Q_RAD)
            q_prev = ik.q_rad
            converged, ticks = False, 0
            while ticks < args.max_iters:
                ticks += 1
                q = ik.solve(pos, quat)
                # Converged when the step has died out: the fixed point of the soft task.
                if np.max(np.abs(q - q_prev)) < 1e-7:
                    converged = True
                    break
                q_prev = q
            sim.reset(q)
            p_pb, quat_pb = sim.tcp_pose()
            pos_err.append(float(np.linalg.norm(p_pb - pos)))
            ang_err.append(quat_angle_rad(quat_pb, quat))
            converged_at.append(ticks if converged else None)
            if not converged:
                stalled.append({"target_m": np.round(pos, 4).tolist(), "quat_xyzw": np.round(quat, 4).tolist(),
                                "pos_err_mm": round(pos_err[-1] * 1e3, 2)})
    pos_all, ang_all = np.array(pos_err), np.array(ang_err)
    reached = (pos_all < POS_TOL_M) & (ang_all < ROT_TOL_RAD)
    done = np.array([c is not None for c in converged_at])
    n = len(targets)
    out = {
        "targets": n,
        "samples_drawn": tried,
        "workspace_m": {"lo": WORKSPACE_LO_M.tolist(), "hi": WORKSPACE_HI_M.tolist()},
        "max_tilt_deg": round(float(np.degrees(_MAX_TILT_RAD)), 1),
        "max_yaw_deg": round(float(np.degrees(_MAX_YAW_RAD)), 1),
        "max_iters": args.max_iters,
        "tolerance": {"pos_mm": POS_TOL_M * 1e3, "rot_mrad": ROT_TOL_RAD * 1e3},
        "all_targets": {
            "reached": int(reached.sum()),
            "failures": int(n - reached.sum()),
            "reached_rate": round(float(reached.mean()), 4),
            "pos_err_um": _pct(pos_all, 1e6, 3),
            "rot_err_urad": _pct(ang_all, 1e6, 3),
        },
        "converged_rate": round(float(done.mean()), 4),
        "converged": None,
        "not_converged": stalled[:10],
    }
    if done.any():
        out["converged"] = {
            "iters": _pct([c for c in converged_at if c is not None], digits=0),
            "pos_err_um": _pct(pos_all[done], 1e6, 3),
            "rot_err_urad": _pct(ang_all[done], 1e6, 3),
        }
    return out


def _trajectory(kind: str, t_s: float, speed_mps: float) -> np.ndarray:
    """Target TCP position [m] at time ``t_s``: a horizontal circle at constant speed (ramped up
    over the first 0.25 s), or a sinusoidal back-and-forth line along Y peaking at ``speed_mps``."""
    centre = np.array([0.35, 0.0, 0.20])
    if kind == "circle":
        radius, ramp = 0.10, 0.25
        omega = speed_mps / radius
        phase = omega * (t_s * t_s / (2 * ramp) if t_s < ramp else t_s - ramp / 2)
        return centre + radius * np.array([np.cos(phase), np.sin(phase), 0.0])
    half_stroke = 0.15
    omega = speed_mps / half_stroke
    return centre + np.array([0.0, -half_stroke * np.cos(omega * t_s), 0.0])


def _tracking(args: argparse.Namespace, kind: str) -> dict:
    from vrimit_tui.robot.ik import IKConfig, IKSolver
    from vrimit_tui.robot.model import TOP_DOWN_QUAT_XYZW
    from vrimit_tui.robot.sim import Sim, SimConfig

    dt_s = 1.0 / args.rate
    ik = IKSolver(IKConfig(dt_s=dt_s))
    start = _trajectory(kind, 0.0, args.speed)
    for _ in range(3000):
        q = ik.solve(start, TOP_DOWN_QUAT_XYZW)
    tcp_err, cmd_err, t_solve, t_cmd, t_step, t_read = [], [], [], [], [], []
    clock = time.perf_counter_ns
    with Sim(SimConfig(rate_hz=args.rate)) as sim:
        sim.reset(q, 1.0)
        for k in range(int(args.duration * args.rate)):
            target = _trajectory(kind, (k + 1) * dt_s, args.speed)
            t0 = clock()
            q = ik.solve(target, TOP_DOWN_QUAT_XYZW)
            t1 = clock()
            sim.command(q, 1.0)
            t2 = clock()
            sim.step()
            t3 = clock()
            sim.q_rad()
            t4 = clock()
            t_solve.append(t1 - t0)
            t_cmd.append(t2 - t1)
            t_step.append(t3 - t2)
            t_read.append(t4 - t3)
            tcp_err.append(float(np.linalg.norm(sim.tcp_pose()[0] - target)))
            cmd_err.append(float(np.linalg.norm(ik.tcp_pose()[0] - target)))
        gains = {"arm_position_gain": sim.config.arm_position_gain, "arm_velocity_gain": sim.config.arm_velocity_gain,
                 "velocity_feedforward": sim.config.velocity_feedforward}
    return {
        "path": ("circle r=0.10 m, centre (0.35, 0, 0.20), constant speed" if kind == "circle"
                 else "line along Y, 0.30 m stroke, centre (0.35, 0, 0.20), sinusoidal"),
        "speed_mps": args.speed,
        "ticks": len(tcp_err),
        "ik_failures": ik.failures,
        "sim": gains,
        "tcp_vs_target_mm": _pct(tcp_err, 1e3),
        "ik_cmd_vs_target_mm": _pct(cmd_err, 1e3),
        "cost_us": {
            "ik_solve": _pct(t_solve, 1e-3, 2), "sim_command": _pct(t_cmd, 1e-3, 2),
            "sim_step": _pct(t_step, 1e-3, 2), "sim_q_rad": _pct(t_read, 1e-3, 2),
        },
    }


def _grasp(args: argparse.Namespace) -> dict:
    """Close on a 4 cm, 100 g cube on the table, lift it 23 cm, and time the physics while holding it."""
    from vrimit_tui.robot.bullet import pybullet_module
    from vrimit_tui.robot.ik import IKConfig, IKSolver
    from vrimit_tui.robot.model import TOP_DOWN_QUAT_XYZW
    from vrimit_tui.robot.sim import TABLE_TOP_Z_M, Sim, SimConfig

    pb = pybullet_module()

    half, rate = 0.02, args.rate
    ik = IKSolver(IKConfig(dt_s=1.0 / rate))
    with Sim(SimConfig(rate_hz=rate)) as sim:
        cid = sim.client_id
        shape = pb.createCollisionShape(pb.GEOM_BOX, halfExtents=[half] * 3, physicsClientId=cid)
        cube = pb.createMultiBody(0.1, shape, -1, [0.4, 0.0, TABLE_TOP_Z_M + half], physicsClientId=cid)
        pb.changeDynamics(cube, -1, lateralFriction=1.0, physicsClientId=cid)
        step_us: list[float] = []

        def move(goal: tuple[float, float, float], open01: float, seconds: float, timed: bool = False) -> None:
            start = ik.tcp_pose()[0]
            n = int(seconds * rate)
            for k in range(n):
                s = min((k + 1) / (0.8 * n), 1.0)
                sim.command(ik.solve(start + (np.array(goal) - start) * (3 * s * s - 2 * s**3), TOP_DOWN_QUAT_XYZW),
                            open01)
                t0 = time.perf_counter_ns()
                sim.step()
                if timed:
                    step_us.append((time.perf_counter_ns() - t0) / 1e3)

        z_grasp = TABLE_TOP_Z_M + half
        move((0.4, 0.0, 0.15), 1.0, 0.8)
        move((0.4, 0.0, z_grasp), 1.0, 0.8)
        move((0.4, 0.0, z_grasp), 0.0, 0.5)
        move((0.4, 0.1, 0.25), 0.0, 1.0, timed=True)
        cube_m = np.array(pb.getBasePositionAndOrientation(cube, physicsClientId=cid)[0])
        offset_m = float(np.linalg.norm(cube_m - sim.tcp_pose()[0]))
        return {
            "cube": "4 cm, 0.1 kg, friction 1.0",
            "lifted_m": round(float(cube_m[2] - z_grasp), 4),
            "cube_to_tcp_mm": round(offset_m * 1e3, 2),
            "held": bool(offset_m < 0.01),
            "gripper_open_measured": round(sim.gripper_open(), 3),
            "sim_step_holding_us": _pct(step_us, digits=1),
        }


def _raw_placo_cost(n: int) -> dict:
    """placo ``solve(True)`` + ``update_kinematics`` alone on a moving target (DESIGN's ~5 µs)."""
    from vrimit_tui.robot.ik import IKSolver
    from vrimit_tui.robot.model import TOP_DOWN_QUAT_XYZW, quat_xyzw_to_matrix

    ik = IKSolver()
    T = np.eye(4)
    T[:3, :3] = quat_xyzw_to_matrix(np.array(TOP_DOWN_QUAT_XYZW))
    task, solver, robot = ik.tcp_task, ik.solver, ik.robot
    times = []
    for k in range(n):
        T[:3, 3] = (0.35 + 0.05 * np.cos(k / 200), 0.05 * np.sin(k / 200), 0.2)
        task.T_world_frame = T
        t0 = time.perf_counter_ns()
        solver.solve(True)
        robot.update_kinematics()
        times.append(time.perf_counter_ns() - t0)
    return _pct(times, 1e-3, 2)


def run(args: argparse.Namespace) -> dict:
    from vrimit_tui.robot.model import HOME_Q_RAD, HOME_TCP_POS_M, TCP_OFFSET_M

    t0 = time.perf_counter()
    result = {
        "bench": NAME,
        "seed": args.seed,
        "rate_hz": args.rate,
        "tcp_offset_m": TCP_OFFSET_M,
        "home_q_rad": HOME_Q_RAD.tolist(),
        "home_tcp_m": HOME_TCP_POS_M.tolist(),
        "accuracy": _accuracy(args),
        "tracking": {kind: _tracking(args, kind) for kind in ("circle", "line")},
        "grasp": _grasp(args),
        "placo_solve_update_us": _raw_placo_cost(args.cost_samples),
    }
    result["wall_s"] = round(time.perf_counter() - t0, 2)
    return result
