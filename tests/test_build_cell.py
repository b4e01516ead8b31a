"""The simulated build cell against MuJoCo and ground truth: a scripted top-down grasp lifts a profile,
tau_ext is noise-level where nothing external acts, joint commands arrive, the tool changer couples only at
the coupling, and a screw is driven only where it sits in its nut."""

import mujoco
import numpy as np
import pytest

from flexasm.geometry import se3
from flexasm.planning import kit
from flexasm.planning.planner import plan
from flexasm.planning.spec import load_product
from flexasm.robot.interface import NO_OSCILLATION, Gripper, ImpedanceCommand, JointCommand, RobotInterface, ToolChanger
from flexasm.robot.kinematics import RobotModel
from flexasm.robot.scene import tool_tip_pose_K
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


def test_a_transfer_path_is_tracked_within_the_transfer_margin(product):
    """A joint path at the transfer speed (1 rad/s, 2 rad/s^2), followed as the skills follow it: the TCP stays
    within the believed scene's transfer margin (10 mm) of the path's point at each time, 4 mm at the median.
    (A damping on dq alone, against a moving set-point, lags 35 mm behind on this path.)"""
    from flexasm.motion.transfer import time_parametrize
    from flexasm.skills import moves
    from flexasm.skills.cell import TRANSFER_MARGIN

    cell = _cell(product)
    r, rm = cell.robot, RobotModel.bundled("iiwa14")
    q0 = r.measure().q.copy()
    path = np.linspace(q0, q0 + np.array([1.2, 0.5, 0.3, 0.6, 0.4, -0.5, 0.8]), 10)
    t, Q = time_parametrize(path, moves.TRANSFER_DQ_MAX, moves.TRANSFER_DDQ_MAX)
    errors, t_start = [], []
    measure = r.measure

    def watched():
        m = measure()
        t_start[:] = t_start or [m.t]  # the path's time starts at follow_joint_path's first measurement
        s = m.t - t_start[0]
        if s <= t[-1]:
            q_ref = Q[min(int(np.searchsorted(t, s)), len(t) - 1)]
            errors.append(np.linalg.norm(rm.fk(m.q)[:3, 3] - rm.fk(q_ref)[:3, 3]))
        return m

    r.measure = watched
    res = moves.follow_joint_path(r, path)
    assert res.ok, res.reason
    assert max(errors) < TRANSFER_MARGIN and np.median(errors) < 4e-3, (max(errors), np.median(errors))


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


ROBOT = RobotModel.iiwa14()


def _ik(H_BF, H_AF, q0, iters=200):
    """Joint angles that put the frame F (H_AF on the flange) at H_BF (damped least squares)."""
    q = np.array(q0, float)
    for _ in range(iters):
        H = ROBOT.fk(q, H_AF)
        e = np.concatenate([H_BF[:3, 3] - H[:3, 3], se3.log_so3(H_BF[:3, :3] @ H[:3, :3].T)])
        if np.linalg.norm(e) < 1e-10:
            break
        J = ROBOT.jacobian(q, H_AF)
        q = np.clip(q + J.T @ np.linalg.solve(J @ J.T + 1e-8 * np.eye(6), e), ROBOT.q_min, ROBOT.q_max)
    return q if np.linalg.norm(e) < 1e-7 else None


def _ik_about_z(H_BF, H_AF, seeds):
    """IK of H_BF turned about its own z by a quarter turn at a time (a tool tip's free axis)."""
    for k in range(4):
        c, s = np.cos(k * np.pi / 2), np.sin(k * np.pi / 2)
        turn = se3.make_pose(np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]), np.zeros(3))
        for seed in seeds:
            q = _ik(H_BF @ turn, H_AF, seed)
            if q is not None:
                return q
    raise AssertionError("unreachable")


def _teleport_arm(cell, q):
    """Ground truth, test only: put the arm at q and hold it there."""
    r, d = cell.robot, cell.data
    d.qpos[r.qpos_ids], d.qvel[r.dof_ids] = q, 0.0
    mujoco.mj_forward(cell.model, d)
    if r.changer.tool is not None:  # the coupled tool comes along
        _place(cell, r.changer.tool, _H_flange(cell) @ _H_A_K(cell))
    r.command(JointCommand(q=q))
    r.joint.reset(q)


def _place(cell, name, H):
    """Ground truth, test only: put the free body `name` at H, at rest."""
    m, d = cell.model, cell.data
    j = m.joint(f"{name}/free").id
    a, v = m.jnt_qposadr[j], m.jnt_dofadr[j]
    d.qpos[a:a + 3] = H[:3, 3]
    q = np.zeros(4)
    mujoco.mju_mat2Quat(q, np.ascontiguousarray(H[:3, :3]).ravel())
    d.qpos[a + 3:a + 7] = q
    d.qvel[v:v + 6] = 0.0
    cell.wake(name)
    mujoco.mj_forward(m, d)


def _H_A_K(cell):
    return cell.robot.H_gripper_K  # the gripper body sits at the flange frame


def _couple(cell, tool):
    """The arm moved (teleported) to the tool's rack coupling; the changer locks it."""
    r = cell.robot
    H_rest = cell.nominal_poses()[tool]
    q = _ik(H_rest, _H_A_K(cell), r.q_start)
    _teleport_arm(cell, q)
    for _ in range(3):
        r.measure()
    return r.changer.lock()


def test_changer_locks_only_at_the_coupling(product):
    cell = _cell(product)
    r = cell.robot
    H_rest = cell.nominal_poses()["nut_tool"]
    away = H_rest @ se3.make_pose(np.eye(3), [0.0, 0.0, -0.02])  # 2 cm short of the plate
    _teleport_arm(cell, _ik(away, _H_A_K(cell), r.q_start))
    for _ in range(3):
        r.measure()
    assert r.changer.lock() is None and r.changer.tool is None
    assert _couple(cell, "nut_tool") == "nut_tool" and r.changer.tool == "nut_tool"
    q_up = _ik(H_rest @ se3.make_pose(np.eye(3), [0.0, 0.05, -0.03]), _H_A_K(cell), r.measure().q)
    r.command(JointCommand(q=q_up))
    for _ in range(60):
        r.measure()
    H_K = _H_flange(cell) @ _H_A_K(cell)
    E = se3.inv(H_K) @ cell.true_pose("nut_tool")
    assert np.linalg.norm(E[:3, 3]) < 1e-3  # the tool comes along, at its coupling
    assert cell.true_pose("nut_tool")[2, 3] - H_rest[2, 3] > 0.04
    assert r.changer.lock() == "nut_tool"  # locking again keeps it
    assert r.changer.lock() is not None
    r.changer.unlock()
    assert r.changer.tool is None
    z = cell.true_pose("nut_tool")[2, 3]
    for _ in range(10):
        r.measure()
    assert cell.true_pose("nut_tool")[2, 3] < z - 0.01  # away from its rack, an unlocked tool falls


def _goal_in_B(cell, name):
    p = cell.product
    base = p.parts[p.base]
    return cell.true_pose(base.name) @ se3.inv(base.H_WP) @ p.parts[p.index(name)].H_WP


def test_drive_screw_only_where_the_screw_sits_in_its_nut(product):
    cell = _cell(product)
    r = cell.robot
    assert _couple(cell, "screwdriver") == "screwdriver"
    H_A_tip = _H_A_K(cell) @ tool_tip_pose_K("screwdriver")
    r.set_tcp(H_A_tip)
    head = se3.make_pose(np.eye(3), [0.0, 0.0, -kit.SCREW_HEAD_HEIGHT])  # the bit on the head's top
    H_goal = _goal_in_B(cell, "S1a")
    for offset, expected in ((0.002, False), (0.0, True)):
        r.magnet(False)
        H_s = H_goal @ se3.make_pose(np.eye(3), [offset, 0.0, 0.0])  # along the slot, off the nut's hole
        _teleport_arm(cell, _ik_about_z(H_s @ head, H_A_tip, (r.q_start, cell.data.qpos[r.qpos_ids])))
        for name in ("P2", "B1", "N1a"):  # the joint's parts at their goals (ground truth, test only)
            _place(cell, name, _goal_in_B(cell, name))
        _place(cell, "S1a", H_s)
        r.magnet(True)
        assert r.magnet_latched == "S1a"
        assert r.drive_screw() is expected
        assert cell.fastened("S1a") is expected and cell.fastened("B1") is expected
    r.changer.unlock()
    r.command(JointCommand(q=r.measure().q + np.array([0.0, -0.1, 0.0, 0.1, 0.0, 0.0, 0.0])))
    for _ in range(30):
        r.measure()
    # fastened, the screw stays in the joint when the screwdriver leaves
    E = se3.inv(_goal_in_B(cell, "S1a")) @ cell.true_pose("S1a")
    assert np.linalg.norm(E[:3, 3]) < 0.5e-3
    dp, _ = cell.goal_errors()["S1a"]
    assert dp < 0.5e-3


def test_magnet_takes_a_nut_and_a_slot_holds_it(product):
    cell = _cell(product)
    r = cell.robot
    assert _couple(cell, "nut_tool") == "nut_tool"
    H_A_tip = _H_A_K(cell) @ tool_tip_pose_K("nut_tool")
    r.set_tcp(H_A_tip)
    H_nut = cell.true_pose("N1a")  # the blade on the nut's top face (z = 0 of the nut frame), along its z
    q = _ik_about_z(H_nut, H_A_tip, (r.q_start, cell.data.qpos[r.qpos_ids]))
    _teleport_arm(cell, q)
    r.magnet(True)
    assert r.magnet_latched == "N1a"
    r.command(ImpedanceCommand(r.tcp_pose() @ se3.make_pose(np.eye(3), [0.0, 0.0, -0.03]),
                               oscillation=NO_OSCILLATION, max_linear_velocity=0.05))  # the tip 3 cm up
    for _ in range(40):
        r.measure()
    assert cell.true_pose("N1a")[2, 3] - H_nut[2, 3] == pytest.approx(0.03, abs=2e-3)
    r.magnet(False)  # in the air: it falls
    z = cell.true_pose("N1a")[2, 3]
    for _ in range(8):
        r.measure()
    assert cell.true_pose("N1a")[2, 3] < z - 0.01
    # let go inside the base profile's slot (placed there, ground truth): the spring ball holds it
    H_slot = _goal_in_B(cell, "N1a")
    _teleport_arm(cell, _ik_about_z(H_slot, H_A_tip, (q, r.q_start)))
    _place(cell, "N1a", H_slot)
    r.magnet(True)
    r.magnet(False)
    assert cell.welds.active("nut/N1a/P1")
    for _ in range(15):
        r.measure()
    assert np.linalg.norm(cell.true_pose("N1a")[:3, 3] - H_slot[:3, 3]) < 0.1e-3


def test_offsets_are_bounded_and_the_parts_rest(product):
    cell = _cell(product, seed=3)
    nominal = cell.nominal_poses()
    lay = cell.layout
    for name in cell.part_bodies:
        d = cell.true_pose(name)[:3, 3] - nominal[name][:3, 3]
        assert np.all(np.abs(d[:2]) <= lay.offset_max + 1e-12) and abs(d[2]) < 1e-12, name
        E = se3.inv(nominal[name]) @ cell.true_pose(name)
        assert np.linalg.norm(se3.log_so3(E[:3, :3])) <= lay.yaw_max + 1e-9
    start = {n: cell.true_pose(n) for n in cell.part_bodies}
    for _ in range(17):  # 0.5 s
        cell.robot.measure()
    d = cell.data
    assert max([-c.dist for c in d.contact[: d.ncon]] + [0.0]) < 0.5e-3
    for n, H in start.items():
        assert np.linalg.norm(cell.true_pose(n)[:3, 3] - H[:3, 3]) < 1e-3, n
    errors = cell.goal_errors()
    assert set(errors) == set(cell.part_bodies) - {"P1"}
