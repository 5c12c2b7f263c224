"""The robot layer against real placo and real PyBullet: model, FK agreement, IK, simulator, gripper."""

from __future__ import annotations

import argparse
import json
import tempfile
import xml.etree.ElementTree as ET
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from vrimit_tui.errors import ConfigError, RobotError
from vrimit_tui.robot.ik import IKConfig, IKSolver
from vrimit_tui.robot.model import (
    ARM_JOINTS,
    GRIPPER_CLOSED_RAD,
    GRIPPER_JOINTS,
    HOME_Q_RAD,
    HOME_TCP_POS_M,
    TCP_LINK,
    TCP_OFFSET_M,
    TOP_DOWN_QUAT_XYZW,
    arm_joint_limits,
    drive_rad_to_gripper_open,
    gripper_open_to_drive_rad,
    matrix_to_quat_xyzw,
    quat_angle_rad,
    quat_xyzw_to_matrix,
    robot_urdf_path,
)
from vrimit_tui.robot.sim import Sim, SimConfig

TOP_DOWN = np.array(TOP_DOWN_QUAT_XYZW)


@pytest.fixture(scope="module")
def ik() -> IKSolver:
    return IKSolver()


@pytest.fixture()
def sim():
    with Sim() as s:
        yield s


def _random_q(rng: np.random.Generator, n: int) -> np.ndarray:
    lim = arm_joint_limits()
    return rng.uniform(np.maximum(lim.lower_rad, -np.pi), np.minimum(lim.upper_rad, np.pi), size=(n, 6))


def _converge(ik: IKSolver, pos: np.ndarray, quat: np.ndarray, max_ticks: int = 3000) -> np.ndarray:
    q_prev = ik.q_rad
    for _ in range(max_ticks):
        q = ik.solve(pos, quat)
        if np.max(np.abs(q - q_prev)) < 1e-8:
            break
        q_prev = q
    return q


# --- model ---------------------------------------------------------------------------------


def test_derived_urdf_has_tcp_frame_and_absolute_meshes() -> None:
    path = robot_urdf_path()
    assert path == robot_urdf_path()
    root = ET.parse(path).getroot()
    tcp_joint = next(j for j in root.findall("joint") if j.find("child").get("link") == TCP_LINK)
    assert tcp_joint.get("type") == "fixed"
    assert tcp_joint.find("parent").get("link") == "xarm_gripper_base_link"
    assert np.allclose([float(v) for v in tcp_joint.find("origin").get("xyz").split()], [0, 0, TCP_OFFSET_M])
    meshes = [m.get("filename") for m in root.iter("mesh")]
    assert meshes and all(Path(m).is_absolute() and Path(m).is_file() for m in meshes)
    kinematic = ET.parse(robot_urdf_path(kinematics_only=True)).getroot()
    assert not list(kinematic.iter("mesh"))
    assert [ET.tostring(j) for j in kinematic.findall("joint")] == [ET.tostring(j) for j in root.findall("joint")]


def test_derived_urdf_goes_to_the_cache_dir_or_falls_back(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("VRIMIT_CACHE_DIR", str(tmp_path / "cache"))
    path = robot_urdf_path()
    assert path.parent == tmp_path / "cache" and path.read_text().count(f'<link name="{TCP_LINK}">') == 1
    path.write_text("truncated")
    assert robot_urdf_path().read_text().endswith("</robot>\n")
    blocker = tmp_path / "not_a_dir"
    blocker.write_text("")
    monkeypatch.setenv("VRIMIT_CACHE_DIR", str(blocker))
    assert robot_urdf_path().parent.parent == Path(tempfile.gettempdir())


def test_joint_limits_come_from_the_urdf() -> None:
    lim = arm_joint_limits()
    assert lim.names == ARM_JOINTS
    assert lim.upper_rad[2] == pytest.approx(0.19198) and lim.lower_rad[1] == pytest.approx(-2.059)
    assert np.allclose(lim.velocity_radps, 3.14)
    assert lim.contains(HOME_Q_RAD) and not lim.contains(np.array([0, 0, 0.5, 0, 0, 0]))


def test_gripper_mapping_round_trips_and_clamps() -> None:
    assert gripper_open_to_drive_rad(1.0) == 0.0
    assert gripper_open_to_drive_rad(0.0) == pytest.approx(GRIPPER_CLOSED_RAD)
    for open01 in np.linspace(0.0, 1.0, 11):
        assert drive_rad_to_gripper_open(gripper_open_to_drive_rad(open01)) == pytest.approx(open01)
    assert gripper_open_to_drive_rad(1.7) == 0.0 and gripper_open_to_drive_rad(-3.0) == GRIPPER_CLOSED_RAD
    with pytest.raises(RobotError):
        gripper_open_to_drive_rad(float("nan"))


def test_quaternion_helpers_agree() -> None:
    rng = np.random.default_rng(1)
    for _ in range(50):
        quat = rng.normal(size=4)
        quat /= np.linalg.norm(quat)
        R = quat_xyzw_to_matrix(quat)
        assert np.allclose(R @ R.T, np.eye(3)) and np.linalg.det(R) == pytest.approx(1.0)
        assert quat_angle_rad(matrix_to_quat_xyzw(R), quat) < 1e-9
    assert np.allclose(quat_xyzw_to_matrix(TOP_DOWN) @ [0, 0, 1], [0, 0, -1])


# --- kinematics: placo vs PyBullet ---------------------------------------------------------


def test_fk_placo_agrees_with_pybullet(ik: IKSolver, sim: Sim) -> None:
    for q in _random_q(np.random.default_rng(0), 40):
        pos, quat = ik.fk(q)
        sim.reset(q)
        pos_pb, quat_pb = sim.tcp_pose()
        assert np.linalg.norm(pos - pos_pb) < 1e-3
        assert quat_angle_rad(quat, quat_pb) < 0.01


def test_home_pose_points_down_at_the_stated_tcp(ik: IKSolver, sim: Sim) -> None:
    pos, quat = ik.fk(HOME_Q_RAD)
    assert np.linalg.norm(pos - HOME_TCP_POS_M) < 1e-5 and quat_angle_rad(quat, TOP_DOWN) < 1e-4
    sim.reset(HOME_Q_RAD)
    assert np.linalg.norm(sim.tcp_pose()[0] - HOME_TCP_POS_M) < 1e-5


# --- IK --------------------------------------------------------------------------------------


@pytest.mark.parametrize("target", [(0.45, 0.2, 0.08), (0.2, -0.25, 0.05), (0.5, 0.0, 0.4)])
def test_ik_converges_to_reachable_target(ik: IKSolver, sim: Sim, target: tuple) -> None:
    ik.reset(HOME_Q_RAD)
    q = _converge(ik, np.array(target), TOP_DOWN)
    sim.reset(q)
    pos_pb, quat_pb = sim.tcp_pose()
    assert np.linalg.norm(pos_pb - target) < 1e-3
    assert quat_angle_rad(quat_pb, TOP_DOWN) < 0.01
    assert arm_joint_limits().contains(q)


def test_ik_reaches_a_pose_from_random_joint_angles(ik: IKSolver) -> None:
    q_goal = np.array([0.4, 0.3, -1.2, 0.2, 1.1, -0.5])
    pos, quat = ik.fk(q_goal)
    ik.reset(HOME_Q_RAD)
    _converge(ik, pos, quat)
    pos_ik, quat_ik = ik.tcp_pose()
    assert np.linalg.norm(pos_ik - pos) < 1e-4 and quat_angle_rad(quat_ik, quat) < 1e-3


@pytest.mark.parametrize("target", [(1.5, 0.0, 0.3), (0.0, 0.0, -0.8), (0.0, 0.0, 0.0)])
def test_unreachable_target_clamps_within_limits(ik: IKSolver, target: tuple) -> None:
    lim = arm_joint_limits()
    ik.reset(HOME_Q_RAD)
    start_err = np.linalg.norm(ik.tcp_pose()[0] - target)
    q_prev = ik.q_rad
    for _ in range(1500):
        q = ik.solve(target, TOP_DOWN)
        assert np.all(np.isfinite(q)) and lim.contains(q, tol_rad=1e-6)
        assert np.max(np.abs(q - q_prev)) <= 3.14 * ik.config.dt_s + 1e-9
        q_prev = q
    assert ik.failures == 0
    end_err = np.linalg.norm(ik.tcp_pose()[0] - target)
    assert end_err < start_err
    # Clamped, not drifting: another 100 ticks barely move the arm.
    for _ in range(100):
        q = ik.solve(target, TOP_DOWN)
    assert np.max(np.abs(q - q_prev)) < 0.02


def test_unreachable_far_target_stretches_toward_it(ik: IKSolver) -> None:
    ik.reset(HOME_Q_RAD)
    target = np.array([1.5, 0.0, 0.3])
    for _ in range(1500):
        ik.solve(target, TOP_DOWN)
    pos = ik.tcp_pose()[0]
    # The xArm6 reaches about 0.7 m from the shoulder plus the gripper: the TCP ends far out toward +X.
    assert pos[0] > 0.7 and abs(pos[1]) < 0.01


def test_ik_rejects_bad_input_and_fk_keeps_state(ik: IKSolver) -> None:
    ik.reset(HOME_Q_RAD)
    with pytest.raises(RobotError):
        ik.solve([np.nan, 0.0, 0.2], TOP_DOWN)
    with pytest.raises(RobotError):
        ik.solve([0.3, 0.0], TOP_DOWN)
    with pytest.raises(RobotError):
        ik.solve([0.3, 0.0, 0.2], [0.0, 0.0, 0.0, 0.0])
    with pytest.raises(RobotError):
        ik.reset(np.array([0.0, 0.0, 1.0, 0.0, 0.0, 0.0]))
    before = ik.q_rad
    ik.fk(np.array([0.3, 0.2, -1.0, 0.1, 1.0, 0.2]))
    assert np.array_equal(ik.q_rad, before)
    assert np.allclose(ik.tcp_pose()[0], HOME_TCP_POS_M, atol=1e-5)


def test_ik_config_validation() -> None:
    assert replace(IKConfig(), dt_s=1 / 250).dt_s == pytest.approx(0.004)
    with pytest.raises(ConfigError):
        IKConfig(dt_s=-1.0)
    for bad in ({"dt_s": 0.0}, {"position_weight": 0.0}, {"regularization": -1.0},
                {"orientation_mode": "loose"}, {"max_joint_speed_radps": 0.0}, {"dt_s": float("nan")}):
        with pytest.raises(ConfigError):
            IKConfig(**bad)


def test_free_orientation_mode_reaches_position_only() -> None:
    ik = IKSolver(IKConfig(orientation_mode="free", max_joint_speed_radps=2.0))
    target = np.array([0.35, 0.15, 0.1])
    q_prev = ik.q_rad
    for _ in range(1000):
        q = ik.solve(target, None)
        assert np.max(np.abs(q - q_prev)) <= 2.0 * ik.config.dt_s + 1e-9
        q_prev = q
    assert np.linalg.norm(ik.tcp_pose()[0] - target) < 1e-4


# --- simulator -----------------------------------------------------------------------------


def test_sim_follows_commanded_q(sim: Sim) -> None:
    q_goal = HOME_Q_RAD + np.array([0.3, 0.2, -0.2, 0.3, -0.2, 0.5])
    sim.command(q_goal, 1.0)
    sim.step(int(0.5 * sim.config.rate_hz))
    assert np.max(np.abs(sim.q_rad() - q_goal)) < 2e-3
    assert np.max(np.abs(sim.qd_radps())) < 0.05
    assert sim.t_s == pytest.approx(0.5)


def test_one_link_states_call_gives_the_arm_points_and_the_tcp_pose(sim: Sim) -> None:
    """The engine's publish reads the stick figure and the TCP pose in one PyBullet call: both must be what
    ``arm_points_m`` and ``tcp_pose`` give, in any pose."""
    sim.reset(np.array([0.3, -0.2, -0.6, 0.4, 1.1, -0.5]), gripper_open=0.4)
    sim.step(20)
    points, tcp_pos, tcp_quat = sim.arm_points_and_tcp()
    pos, quat = sim.tcp_pose()
    np.testing.assert_allclose(points, sim.arm_points_m(), atol=1e-12)
    np.testing.assert_allclose(tcp_pos, pos, atol=1e-12)
    np.testing.assert_allclose(tcp_quat, quat, atol=1e-12)
    np.testing.assert_allclose(points[-1], pos, atol=1e-12)  # the stick figure ends at the TCP


def test_ik_and_sim_follow_a_moving_hand_target(ik: IKSolver, sim: Sim) -> None:
    """The teleop contract: a 10 cm hand motion (here at up to 0.5 m/s) is followed within 1 cm."""
    ik.reset(HOME_Q_RAD)
    sim.reset(HOME_Q_RAD)
    rate = sim.config.rate_hz
    worst = 0.0
    for k in range(int(1.0 * rate)):
        s = min(k / (0.3 * rate), 1.0)
        target = HOME_TCP_POS_M + np.array([0.0, 0.1, -0.05]) * (3 * s * s - 2 * s**3)
        sim.command(ik.solve(target, TOP_DOWN), 1.0)
        sim.step()
        worst = max(worst, float(np.linalg.norm(sim.tcp_pose()[0] - target)))
    assert worst < 0.01
    assert np.linalg.norm(sim.tcp_pose()[0] - target) < 1e-3


def test_gripper_measured_opening_follows_command(sim: Sim) -> None:
    pb = pytest.importorskip("pybullet")
    for open01 in (0.0, 0.5, 1.0, 0.25):
        sim.command(HOME_Q_RAD, open01)
        sim.step(int(0.3 * sim.config.rate_hz))
        assert sim.gripper_open() == pytest.approx(open01, abs=0.02)
        angles = [s[0] for s in pb.getJointStates(sim.robot_id, sim.gripper_joint_ids, physicsClientId=sim.client_id)]
        assert np.ptp(angles) < 0.01, f"mimic joints left the drive joint: {angles}"
    sim.reset(HOME_Q_RAD, 0.0)
    assert sim.gripper_open() == pytest.approx(0.0)


def test_gripper_grasps_and_lifts_a_4cm_cube(ik: IKSolver, sim: Sim) -> None:
    pb = pytest.importorskip("pybullet")
    cid = sim.client_id
    half = 0.02
    shape = pb.createCollisionShape(pb.GEOM_BOX, halfExtents=[half] * 3, physicsClientId=cid)
    cube = pb.createMultiBody(0.1, shape, -1, [0.4, 0.0, half], physicsClientId=cid)
    pb.changeDynamics(cube, -1, lateralFriction=1.0, physicsClientId=cid)
    ik.reset(HOME_Q_RAD)
    sim.reset(HOME_Q_RAD, 1.0)
    rate = int(sim.config.rate_hz)

    def move(goal: list[float], open01: float, seconds: float) -> None:
        start = ik.tcp_pose()[0]
        n = int(seconds * rate)
        for k in range(n):
            s = min((k + 1) / (0.8 * n), 1.0)
            sim.command(ik.solve(start + (np.array(goal) - start) * (3 * s * s - 2 * s**3), TOP_DOWN), open01)
            sim.step()

    move([0.4, 0.0, 0.15], 1.0, 0.6)
    move([0.4, 0.0, half], 1.0, 0.6)
    move([0.4, 0.0, half], 0.0, 0.4)
    move([0.4, 0.1, 0.25], 0.0, 0.8)
    cube_pos = np.array(pb.getBasePositionAndOrientation(cube, physicsClientId=cid)[0])
    assert np.linalg.norm(cube_pos - sim.tcp_pose()[0]) < 0.01, "the cube is not held at the TCP"
    # Closed on 4 cm the drive stops near 0.47 rad: an opening of about 0.45.
    assert 0.3 < sim.gripper_open() < 0.6
    move([0.4, 0.1, 0.25], 1.0, 0.3)
    sim.step(rate // 2)
    assert pb.getBasePositionAndOrientation(cube, physicsClientId=cid)[0][2] < 0.03, "released cube did not fall"


def test_sims_are_independent_and_close_cleanly() -> None:
    with Sim(SimConfig(with_table=False)) as a, Sim(SimConfig(rate_hz=1000.0)) as b:
        assert a.client_id != b.client_id and a.table_id is None and b.table_id is not None
        q_goal = HOME_Q_RAD + 0.2
        a.command(q_goal, 1.0)
        a.step(200)
        b.step(200)
        assert np.max(np.abs(a.q_rad() - q_goal)) < 5e-3
        assert np.max(np.abs(b.q_rad() - HOME_Q_RAD)) < 1e-3
        assert b.dt_s == pytest.approx(1e-3)
    a.close()
    with pytest.raises(RobotError):
        a.step()


def test_sim_rejects_bad_config_and_commands(sim: Sim) -> None:
    for bad in ({"rate_hz": 10.0}, {"arm_position_gain": 0.0}, {"arm_max_force_nm": (1.0, 2.0)},
                {"gripper_max_force_nm": -1.0}, {"gravity_mps2": float("inf")}):
        with pytest.raises(ConfigError):
            SimConfig(**bad)
    with pytest.raises(RobotError):
        sim.command(np.full(6, np.nan), 1.0)
    with pytest.raises(RobotError):
        sim.command(np.zeros(5), 1.0)
    with pytest.raises(RobotError):
        sim.reset(np.zeros(7))
    assert len(sim.gripper_joint_ids) == len(GRIPPER_JOINTS)


# --- benchmark -----------------------------------------------------------------------------


def test_bench_ik_reports_accuracy_tracking_and_costs() -> None:
    from vrimit_tui.bench import ik as bench_ik

    parser = argparse.ArgumentParser()
    bench_ik.add_arguments(parser)
    argv = ["--targets", "5", "--duration", "0.5", "--seed", "3", "--cost-samples", "500"]
    result = bench_ik.run(parser.parse_args(argv))
    json.dumps(result)
    acc = result["accuracy"]
    assert acc["targets"] == 5 and acc["converged_rate"] == 1.0
    assert acc["all_targets"]["reached"] == 5 and acc["all_targets"]["failures"] == 0
    assert acc["all_targets"]["pos_err_um"]["max"] < 1000.0 and acc["converged"]["pos_err_um"]["max"] < 1000.0
    for run in result["tracking"].values():
        assert run["tcp_vs_target_mm"]["max"] < 10.0
        assert run["cost_us"]["ik_solve"]["p50"] > 0
    assert result["grasp"]["held"] and result["grasp"]["lifted_m"] > 0.2
    assert result["placo_solve_update_us"]["p50"] > 0


def test_bench_ik_counts_a_target_it_never_settled_on_as_a_failure_with_its_error() -> None:
    from vrimit_tui.bench import ik as bench_ik

    parser = argparse.ArgumentParser()
    bench_ik.add_arguments(parser)
    # 10 IK ticks from HOME settle on no target: every one is a failure, and its error is in the figures.
    acc = bench_ik._accuracy(parser.parse_args(["--targets", "4", "--seed", "3", "--max-iters", "10"]))
    everything = acc["all_targets"]
    assert acc["converged_rate"] == 0.0 and acc["converged"] is None and len(acc["not_converged"]) == 4
    stalled_mm = sorted(t["pos_err_mm"] for t in acc["not_converged"])
    assert min(stalled_mm) > 1.0  # far off: none within the 1 mm tolerance
    assert everything["failures"] == 4 and everything["reached"] == 0 and everything["reached_rate"] == 0.0
    assert everything["pos_err_um"]["max"] == pytest.approx(stalled_mm[-1] * 1e3, rel=1e-3)


def test_ik_holds_the_last_command_when_the_qp_fails(ik: IKSolver) -> None:
    ik.reset(HOME_Q_RAD)
    held = ik.q_rad
    # A state far past joint 3's stop makes the limit constraints infeasible for this tick.
    ik.robot.state.q[9] = 1.0
    failures = ik.failures
    q = ik.solve(HOME_TCP_POS_M, TOP_DOWN)
    assert ik.failures == failures + 1
    assert q[2] == pytest.approx(1.0) and np.allclose(np.delete(q, 2), np.delete(held, 2))
    ik.reset(HOME_Q_RAD)
    ik.solve(HOME_TCP_POS_M, TOP_DOWN)
    assert ik.failures == failures + 1


def test_ik_dt_override_scales_the_velocity_limit(ik: IKSolver) -> None:
    ik.reset(HOME_Q_RAD)
    q0 = ik.q_rad
    q1 = ik.solve([0.45, 0.2, 0.1], TOP_DOWN, dt_s=0.01)
    assert 3.14 * 0.002 < np.max(np.abs(q1 - q0)) <= 3.14 * 0.01 + 1e-9
    q2 = ik.solve([0.45, 0.2, 0.1], TOP_DOWN, dt_s=ik.config.dt_s)
    assert np.max(np.abs(q2 - q1)) <= 3.14 * ik.config.dt_s + 1e-9


def test_ik_reset_clips_a_joint_resting_just_past_its_stop(ik: IKSolver) -> None:
    q = HOME_Q_RAD.copy()
    q[4] = arm_joint_limits().upper_rad[4] + 0.005
    ik.reset(q)
    assert ik.q_rad[4] == arm_joint_limits().upper_rad[4]
    assert np.all(np.isfinite(ik.solve(HOME_TCP_POS_M, TOP_DOWN)))


def test_sim_closes_large_jumps_without_overshoot(sim: Sim) -> None:
    """A sparse big command (a 10 Hz policy action, a re-engaged clutch) is approached speed- and
    acceleration-limited and stops on the command."""
    q_goal = HOME_Q_RAD + 0.3
    sim.command(q_goal, 1.0)
    worst_overshoot = 0.0
    for _ in range(int(0.6 * sim.config.rate_hz)):
        sim.step()
        worst_overshoot = max(worst_overshoot, float(np.max(sim.q_rad() - q_goal)))
    assert worst_overshoot < 0.02
    assert np.max(np.abs(sim.q_rad() - q_goal)) < 1e-3
