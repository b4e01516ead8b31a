"""The simulated build cell against MuJoCo and ground truth: a scripted top-down grasp lifts a profile,
tau_ext is noise-level where nothing external acts, joint commands arrive, the tool changer couples only at
the coupling, and a screw is driven only where it sits in its nut."""

import numpy as np
import pytest

from flexasm.geometry import se3
from flexasm.planning import kit
from flexasm.planning.planner import plan
from flexasm.planning.spec import load_product
from flexasm.robot.interface import NO_OSCILLATION, Gripper, ImpedanceCommand, JointCommand, RobotInterface, ToolChanger
from flexasm.sim.build_cell import BuildCell
from flexasm.sim.workcell import SensorConfig
from flexasm.world.cell import CellLayout

NOISE = SensorConfig().tau_sigma  # Nm


@pytest.fixture(scope="module")
def product():
    return load_product("l-shape")


def _cell(product, seed=1):
    return BuildCell(product, CellLayout(), np.random.default_rng(seed))


def _H_tcp(cell):
    s = cell.data.site("tcp")
    return se3.make_pose(s.xmat.reshape(3, 3), s.xpos)


def _H_flange(cell):
    b = cell.data.body("arm/flange")
    return se3.make_pose(b.xmat.reshape(3, 3), b.xpos)


def _go(cell, H, v=0.15, max_samples=400, tol=1e-3):
    r = cell.robot
    r.command(ImpedanceCommand(H_BD=H, oscillation=NO_OSCILLATION, max_linear_velocity=v, max_angular_velocity=1.0))
    for _ in range(max_samples):
        ms = r.measure()
        if np.linalg.norm(_H_tcp(cell)[:3, 3] - H[:3, 3]) < tol and np.linalg.norm(ms.dq) < 0.01:
            break
    return ms


def test_protocols(product):
    cell = _cell(product)
    assert isinstance(cell.robot, RobotInterface)
    assert isinstance(cell.robot.gripper, Gripper)
    assert isinstance(cell.robot.changer, ToolChanger)
    assert np.allclose(cell.robot.H_AD, se3.inv(_H_flange(cell)) @ _H_tcp(cell), atol=1e-9)


def test_free_arm_standing_still_reads_noise(product):
    cell = _cell(product)
    taus = np.array([cell.robot.measure().tau_ext for _ in range(20)])
    assert np.all(np.abs(cell.robot.latest_ground_truth.tau_ext_true) < 0.05)
    assert np.all(np.abs(taus) < 5 * NOISE)
    assert 0.5 * NOISE < taus.std() < 1.5 * NOISE


def test_joint_command_reaches_its_target(product):
    cell = _cell(product)
    r = cell.robot
    q_target = r.measure().q + np.array([0.2, -0.1, 0.1, 0.15, -0.2, 0.1, 0.3])
    r.command(JointCommand(q=q_target, max_velocity=0.5))
    for _ in range(80):  # 2.4 s: 0.6 s of set-point motion, then settling
        ms = r.measure()
    assert np.max(np.abs(ms.q - q_target)) < 1e-3


@pytest.fixture(scope="module")
def lifted(product):
    """A scripted top-down grasp of P2 from its true pose, lifted 5 cm with its load data set."""
    cell = _cell(product)
    r = cell.robot
    g = next(s.grasp for s in plan(product, rng=np.random.default_rng(0)).steps if s.grasp.get("part") == "P2")
    P2 = product.parts[product.index("P2")]
    R, t = P2.H_WP[:3, :3], P2.H_WP[:3, 3]
    c, a, n = R.T @ (np.array(g["centre_m"]) - t), R.T @ np.array(g["closing_axis"]), R.T @ np.array(g["approach"])
    H_goal = cell.true_pose("P2") @ se3.make_pose(np.column_stack([a, np.cross(n, a), n]), c)
    flipped = H_goal @ np.diag([-1.0, -1.0, 1.0, 1.0])  # the same grasp, closing axis reversed: the nearer
    if se3.rotation_distance(flipped[:3, :3], _H_tcp(cell)[:3, :3]) < se3.rotation_distance(H_goal[:3, :3],
                                                                                           _H_tcp(cell)[:3, :3]):
        H_goal = flipped
    pre = H_goal.copy()
    pre[:3, 3] -= 0.1 * H_goal[:3, 2]
    _go(cell, pre)
    _go(cell, H_goal, v=0.05)
    z0 = cell.true_pose("P2")[2, 3]
    r.gripper.grip(0.03, 40.0)
    for _ in range(30):
        r.measure()
        if r.gripper.grasped:
            break
    grasped_at_close = r.gripper.grasped
    H_A_P = se3.inv(_H_flange(cell)) @ cell.true_pose("P2")
    H_tcp_P = se3.inv(_H_tcp(cell)) @ cell.true_pose("P2")
    up = H_goal.copy()
    up[2, 3] += 0.05
    _go(cell, up, v=0.05)
    tau_no_payload = np.array([r.measure().tau_ext for _ in range(10)]).mean(axis=0)
    r.set_payload(P2.geom.mass, H_A_P[:3, :3] @ P2.geom.centre_of_mass + H_A_P[:3, 3])
    for _ in range(10):
        r.measure()
    taus = np.array([r.measure().tau_ext for _ in range(20)])
    return dict(cell=cell, grasped=grasped_at_close, z0=z0, H_tcp_P=H_tcp_P, tau_no_payload=tau_no_payload,
                taus=taus, mass=P2.geom.mass)


def test_grasp_lifts_the_profile(lifted):
    cell = lifted["cell"]
    r = cell.robot
    assert lifted["grasped"] and r.gripper.grasped
    assert r.gripper.width == pytest.approx(kit.PROFILE_SIZE, abs=1e-3)
    assert cell.true_pose("P2")[2, 3] - lifted["z0"] == pytest.approx(0.05, abs=2e-3)
    slip = se3.inv(lifted["H_tcp_P"]) @ se3.inv(_H_tcp(cell)) @ cell.true_pose("P2")
    assert np.linalg.norm(slip[:3, 3]) < 1e-3
    assert r.status.value == "ok"


def test_held_part_with_its_payload_reads_noise(lifted):
    cell = lifted["cell"]
    assert np.max(np.abs(lifted["tau_no_payload"])) > 1.0  # a 0.58 kg part at half a metre: its weight shows
    assert np.all(np.abs(cell.robot.latest_ground_truth.tau_ext_true) < 0.1)
    assert np.all(np.abs(lifted["taus"]) < 5 * NOISE)


def test_release_lets_the_part_go(lifted):
    cell = lifted["cell"]
    r = cell.robot
    r.set_payload(0.0, np.zeros(3))
    r.gripper.release(0.08)
    z = cell.true_pose("P2")[2, 3]
    for _ in range(15):
        r.measure()
    assert not r.gripper.grasped and r.gripper.width > 0.07
    assert cell.true_pose("P2")[2, 3] < z - 0.01  # it falls back onto the table
