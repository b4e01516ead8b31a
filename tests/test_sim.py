"""The simulated workcell: external torques, scripted insertions, the robot boundary."""

import numpy as np
import pytest

from flexasm.errors import ConfigError
from flexasm.geometry import se3
from flexasm.robot.interface import ImpedanceCommand, RobotInterface, RobotStatus
from flexasm.robot.kinematics import RobotModel
from flexasm.sim.robot import SimRobot
from flexasm.experiments.scripted_run import run_scenario
from flexasm.sim.scenarios import get_scenario
from flexasm.sim.workcell import SensorConfig, Workcell

QUIET = SensorConfig(tau_sigma=0.0, lowpass_hz=None)


def _press_into_contact(name="round-peg", steps=60):
    """Lower the peg onto the hole's rim (offset sideways) and collect samples in contact."""
    inst = get_scenario(name).build(offset=np.array([0.004, 0.0, 0.0, 0, 0, 0]), sensor=QUIET)
    wc = Workcell(inst.workcell)
    robot = SimRobot(wc, np.random.default_rng(0))
    H = inst.H_BCbar @ se3.make_pose(se3.euler_zyx_to_matrix(np.deg2rad([0.0, 4.0, 0.0])), np.array([0.0, 0.0, -0.006]))
    robot.command(ImpedanceCommand(H_BD=H))
    samples = []
    for _ in range(steps):
        m = robot.measure()
        gt = robot.latest_ground_truth
        samples.append((m, gt, wc.data.qfrc_constraint[wc.dof_ids].copy()))
    return robot, wc, samples


def test_sim_robot_is_a_robot_interface():
    wc = Workcell(get_scenario("round-peg").build().workcell)
    assert isinstance(SimRobot(wc, np.random.default_rng(0)), RobotInterface)


def test_tau_ext_matches_contact_wrench_and_mujoco_constraint_forces():
    robot, wc, samples = _press_into_contact()
    model = RobotModel.iiwa14()
    in_contact = [s for s in samples if s[1].contact_force > 5.0]
    assert len(in_contact) > 10, "the peg never pressed on the rim"
    for m, gt, qfrc in in_contact:
        # Oracle 1: J_D^T w_D with our own kinematics and the total contact wrench on the held part.
        J_D = model.body_jacobian(m.q, robot.H_AD)
        tau_ref = J_D.T @ gt.wrench_D
        assert np.linalg.norm(m.tau_ext - tau_ref) <= 0.01 * np.linalg.norm(tau_ref)
        # Oracle 2: MuJoCo's own constraint forces in joint space (no joint limit is active).
        assert np.linalg.norm(m.tau_ext - qfrc) <= 0.01 * np.linalg.norm(qfrc)


def test_tau_ext_is_zero_once_the_contact_is_gone():
    """Lifted off the rim, the arm feels nothing: no torque of the last contact may linger (MuJoCo's
    mj_mulJacTVec leaves its output as it was when there are no constraint rows)."""
    robot, wc, samples = _press_into_contact()
    assert any(gt.contact_force > 5.0 for _, gt, _ in samples)
    H_up = robot.latest_ground_truth.H_BD @ se3.make_pose(np.eye(3), np.array([0.0, 0.0, -0.03]))  # D's z points down
    p_up = robot.latest_ground_truth.H_BD[:3, 3] + [0, 0, 0.03]
    robot.command(ImpedanceCommand(H_BD=se3.make_pose(H_up[:3, :3], p_up)))
    free = 0
    for _ in range(60):
        m = robot.measure()
        qfrc = wc.data.qfrc_constraint[wc.dof_ids]
        assert np.allclose(m.tau_ext, qfrc, atol=1e-6 + 0.01 * np.linalg.norm(qfrc))
        if wc.data.ncon == 0:
            free += 1
            assert np.all(m.tau_ext == 0.0)
    assert free > 20, "the peg never left the rim"


def test_measurements_at_the_configured_rate_and_without_ground_truth():
    inst = get_scenario("round-peg").build()
    robot = SimRobot(Workcell(inst.workcell), np.random.default_rng(1))
    ms = [robot.measure() for _ in range(34)]
    dt = np.diff([m.t for m in ms])
    assert np.allclose(dt, 1 / 33, atol=1.1e-3)
    assert set(vars(ms[0])) == {"t", "q", "dq", "tau_ext", "detections", "frame_t"}  # frame_t: a time, no pose
    # Noise is on: the free-space tau_ext is pure sensor noise of sigma 0.5 Nm.
    tau = np.array([m.tau_ext for m in ms])
    assert 0.3 < tau.std() < 0.7


def test_in_realtime_the_arm_moves_on_while_the_caller_computes():
    """TimingMode: in lockstep every sample reaches the caller; in realtime the next sample is the first at or
    after the last one plus the caller's wall-clock time since it (the arm does not wait for the estimator)."""
    import time

    from flexasm.sim.robot import TimingMode

    inst = get_scenario("round-peg").build()
    for timing, pause in ((TimingMode.LOCKSTEP, 0.1), (TimingMode.REALTIME, 0.1)):
        robot = SimRobot(Workcell(inst.workcell), np.random.default_rng(1), timing=timing)
        t = []
        for _ in range(5):
            t.append(robot.measure().t)
            time.sleep(pause)
        dt = np.diff(t)
        if timing is TimingMode.LOCKSTEP:
            assert np.all(dt < 1.5 / 33), dt  # the next sample, however long the caller took
        else:
            assert np.all(dt >= pause - 1e-6) and np.all(dt < pause + 1.0), dt  # at least the caller's time


def test_force_limit_stops_the_arm_with_a_typed_status():
    inst = get_scenario("round-peg").build(sensor=QUIET)
    wc = Workcell(inst.workcell)
    robot = SimRobot(wc, np.random.default_rng(0))
    # Drive straight down into the hole's top surface, 3 cm past it, very stiff.
    H = inst.H_BCbar @ se3.make_pose(np.eye(3), np.array([0.06, 0.0, -0.03]))
    robot.command(ImpedanceCommand(H_BD=H, stiffness=(20000.0,) * 3 + (300.0,) * 3, max_linear_velocity=0.1))
    for _ in range(150):
        robot.measure()
        if robot.status is not RobotStatus.OK:
            break
    assert robot.status in (RobotStatus.FORCE_LIMIT, RobotStatus.TORQUE_LIMIT)
    assert "beyond" in robot.status_reason


@pytest.mark.parametrize("name", ["profile-fixture", "round-peg", "round-peg-1mm", "square-peg", "round-in-square"])
def test_scripted_insertion_from_the_nominal_pose(name):
    summary, trace = run_scenario(name, seed=0)
    assert summary.outcome == "completed", summary.reason
    assert summary.final_position_error_mm < 1.0
    assert summary.final_rotation_error_deg < 1.0
    assert summary.inserted
    assert max(trace.depth_mm) > 50.0


def test_an_arm_given_as_urdf_runs_the_same_insertion():
    """Any URDF/MJCF arm: the iiwa as a URDF (no actuators, no armature in the file)."""
    from pathlib import Path

    from flexasm.sim.workcell import ArmConfig

    urdf = Path(__file__).parent / "data" / "lbr_iiwa.urdf"
    arm = ArmConfig(path=str(urdf), base_body="lbr_iiwa_link_0", flange_body="lbr_iiwa_link_7")
    summary, _ = run_scenario("round-in-square", arm=arm)
    assert summary.inserted, summary


def _workcell_with(motion, name="round-peg"):
    from dataclasses import replace

    inst = get_scenario(name).build(sensor=QUIET)
    return Workcell(replace(inst.workcell, env_motion=motion))


def test_carried_part_follows_its_trajectory():
    from flexasm.sim.environment import Carried

    motion = Carried(direction=(0.0, 1.0, 0.0), distance=0.1, speed=0.01, start_s=0.2)
    wc = _workcell_with(motion)
    robot = SimRobot(wc, np.random.default_rng(0))
    p0 = wc.H_BC()[:3, 3].copy()
    while robot.t < 1.2:
        robot.measure()
        gt = robot.latest_ground_truth
    moved = gt.H_BC[:3, 3] - p0
    assert np.allclose(moved, [0.0, 0.01 * (gt.t - 0.2), 0.0], atol=2e-6)


@pytest.mark.parametrize("axis, force, moves", [(1, 25.0, True), (1, 6.0, False), (0, 50.0, None)])
def test_sliding_part_under_the_planar_impedance(axis, force, moves):
    """Free along y against 10 N of friction; a 5000 N/m spring along x (Publication 3)."""
    from flexasm.sim.environment import Sliding
    import mujoco

    wc = _workcell_with(Sliding(free=("y",)))
    m, d = wc.model, wc.data
    p0 = wc.H_BC()[:3, 3].copy()
    d.xfrc_applied[wc.env_body, axis] = force
    for _ in range(1500):  # 1.5 s, the arm held by gravity compensation only
        mujoco.mj_step1(m, d)
        d.ctrl[wc.actuator_ids] = d.qfrc_bias[wc.dof_ids]
        mujoco.mj_step2(m, d)
    mujoco.mj_kinematics(m, d)
    dp = wc.H_BC()[:3, 3] - p0
    if moves is True:
        assert dp[1] > 0.05  # (25 - 10) N on 3.4 kg for 1.5 s
    elif moves is False:
        assert abs(dp[1]) < 1e-4
    else:
        assert dp[0] == pytest.approx(force / 5000.0, rel=0.05)


def test_part_friction_is_set_on_both_parts_and_checked():
    from dataclasses import replace

    from flexasm.errors import ConfigError
    from flexasm.sim.scenarios import get_scenario
    from flexasm.sim.workcell import Workcell

    cfg = get_scenario("round-peg").build().workcell
    wc = Workcell(replace(cfg, part_friction=0.15))
    m = wc.model
    for body in (wc.held_body, wc.env_body):
        mask = m.geom_bodyid == body
        assert mask.any() and np.all(m.geom_friction[mask, 0] == 0.15)
    from flexasm.sim.part_geoms import CONTACT

    default = Workcell(cfg).model
    colliding = (default.geom_bodyid == wc.env_body) & ((default.geom_contype != 0) | (default.geom_conaffinity != 0))
    assert colliding.any() and np.all(default.geom_friction[colliding, 0] == CONTACT.friction[0])
    with pytest.raises(ConfigError, match="part_friction"):
        replace(cfg, part_friction=-1.0)


def test_the_force_limit_ignores_a_one_step_impact_spike_but_not_a_sustained_force():
    """Measured on a profile run: 18 N, 0 N for 15 ms, then 251 N for one 1 ms step as the edge dropped."""
    from flexasm.sim.controller import ControllerConfig
    from flexasm.sim.robot import ForceWatch

    limit = ControllerConfig().force_limit
    w = ForceWatch(ControllerConfig().force_limit_hz, 1e-3)
    seen = [w.update(f) for f in [18.0] * 50 + [0.0] * 15 + [251.0] + [0.0] * 20]
    assert max(seen) < limit
    w = ForceWatch(ControllerConfig().force_limit_hz, 1e-3)
    seen = [w.update(f) for f in [250.0] * 30]
    assert seen[-1] > limit and next(i for i, f in enumerate(seen) if f > limit) < 20  # within 20 ms
    w = ForceWatch(None, 1e-3)
    assert w.update(251.0) == 251.0
    with pytest.raises(ConfigError, match="force_limit_hz"):
        ControllerConfig(force_limit_hz=0.0)
