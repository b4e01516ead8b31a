"""Transfer motions on a MuJoCo scene: IK (mink), planning (OMPL), timing, the pick-place transfer.

Oracles: MuJoCo's own collision on the caller's unmodified model, `RobotModel.fk` (product of
exponentials) for poses, the mink tolerances asked for.
"""

from __future__ import annotations

import warnings

import mujoco
import numpy as np
import pytest

from flexasm.errors import ConfigError
from flexasm.motion.ik import ArmInScene, IkReason, pose_error, solve_ik
from flexasm.motion.transfer import PathReason, plan_transfer, time_parametrize, transfer_via
from flexasm.robot.kinematics import RobotModel, iiwa14_path

JOINTS = [f"arm/iiwa_joint_{i}" for i in range(1, 8)]
Q_HOME = np.array([0.0, 0.5, 0.0, -1.4, 0.0, 1.2, 0.0])
# Two postures reaching forward-low on either side of the wall (TCP about 0.3 m above the table).
Q_LEFT = np.array([0.7, 0.9, 0.0, -1.2, 0.0, 1.0, 0.0])
Q_RIGHT = np.array([-0.7, 0.9, 0.0, -1.2, 0.0, 1.0, 0.0])
BASE = np.array([0.05, -0.02, 0.01])  # m: the arm's mount in the world, so B != W


def _scene(wall: bool = True, free_box: bool = False) -> mujoco.MjModel:
    spec = mujoco.MjSpec()
    spec.option.timestep = 0.001
    spec.option.integrator = mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    wb = spec.worldbody
    box = mujoco.mjtGeom.mjGEOM_BOX
    # The workcell's filter bits: environment contype 1 / conaffinity 10 meets the arm's 2 / 0.
    wb.add_geom(name="table", type=box, size=[0.6, 0.6, 0.02], pos=[0.6, 0, -0.02], contype=1, conaffinity=10)
    wb.add_geom(name="box", type=box, size=[0.05, 0.05, 0.05], pos=[0.6, -0.45, 0.05], contype=1, conaffinity=10)
    if wall:
        wb.add_geom(name="wall", type=box, size=[0.25, 0.02, 0.2], pos=[0.6, 0, 0.2], contype=1, conaffinity=10)
    if free_box:
        b = wb.add_body(name="part", pos=[2.0, 0, 0.05])
        b.add_freejoint(name="part_free")
        b.add_geom(name="part_geom", type=box, size=[0.03, 0.03, 0.03], mass=0.1, contype=1, conaffinity=10)
    arm = mujoco.MjSpec.from_file(str(iiwa14_path()))
    spec.attach(arm, prefix="arm/", frame=wb.add_frame(pos=BASE))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return spec.compile()


@pytest.fixture(scope="module")
def wall_model():
    return _scene(wall=True)


@pytest.fixture(scope="module")
def arm(wall_model):
    return ArmInScene(wall_model, JOINTS, "arm/flange")


def _penetrates(model: mujoco.MjModel, data: mujoco.MjData, arm: ArmInScene, q) -> bool:
    """MuJoCo on the caller's own model (its filter bits): a contact with dist < 0 touching an arm geom."""
    data.qpos[:] = arm.qpos_full(q)
    mujoco.mj_kinematics(model, data)
    mujoco.mj_collision(model, data)
    for c in data.contact[:data.ncon]:
        names = [mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_GEOM, g) or "" for g in (c.geom1, c.geom2)]
        if c.dist < 0 and any(s.startswith("arm/") for s in names):
            return True
    return False


def test_fk_matches_product_of_exponentials(arm):
    rm = RobotModel.iiwa14()
    rng = np.random.default_rng(1)
    for _ in range(10):
        q = rng.uniform(rm.q_min, rm.q_max)
        np.testing.assert_allclose(arm.fk(q), rm.fk(q), atol=1e-9)
    np.testing.assert_allclose(arm.q_min, rm.q_min)
    np.testing.assert_allclose(arm.H_WB()[:3, 3], BASE, atol=1e-12)


def test_collision_counts_mujoco_contacts_and_margin(wall_model, arm):
    data = mujoco.MjData(wall_model)
    q_mid = Q_LEFT.copy()
    q_mid[0] = 0.0  # the forearm inside the wall
    assert _penetrates(wall_model, data, arm, q_mid)
    assert arm.collides(q_mid)
    hits = arm.contacts(q_mid)
    assert any("wall" in (g1, g2) and d < 0 for g1, g2, d in hits)
    assert not arm.collides(Q_LEFT) and not _penetrates(wall_model, data, arm, Q_LEFT)
    # Ignoring the wall-link pairs removes those contacts.
    links = [f"arm/iiwa_link_{i}" for i in range(8)]
    ignoring = ArmInScene(wall_model, JOINTS, "arm/flange", ignore_pairs=[("world", b) for b in links])
    assert not ignoring.collides(q_mid)
    # The margin: raise the arm until the TCP clears the table by 3 mm, which collides at 5 mm, not at 2 mm.
    H = arm.fk(Q_HOME)
    H[1, 3] = -0.25  # beside the wall
    # Flange pointing down: link 7's capsule (radius 0.045 m, to 0.03 m past joint 7) ends 0.03 m below
    # the flange; the table top is at z = -BASE[2] in B.
    H[2, 3] = -BASE[2] + 0.03 + 0.003
    r = solve_ik(arm, H, Q_HOME, collision_margin=0.0)
    assert r.success, r
    dists = [d for g1, g2, d in arm.contacts(r.q, margin=0.01) if "table" in (g1, g2)]
    assert min(dists) == pytest.approx(0.003, abs=1e-4)
    assert arm.collides(r.q) and not arm.collides(r.q, margin=0.002)
    assert not _penetrates(wall_model, data, arm, r.q)


def test_rest_qpos_of_other_joints_is_kept():
    model = _scene(wall=False, free_box=True)
    arm = ArmInScene(model, JOINTS, "arm/flange")
    assert not arm.collides(Q_HOME)
    H_BT = arm.fk(Q_HOME)
    rest = mujoco.MjData(model).qpos.copy()
    j = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, "part_free")
    adr = model.jnt_qposadr[j]
    # The part just under the TCP, overlapping the end of link 7's capsule.
    rest[adr:adr + 3] = arm.H_WB()[:3, :3] @ H_BT[:3, 3] + arm.H_WB()[:3, 3] - [0, 0, 0.05]
    arm.set_rest(rest)
    assert arm.collides(Q_HOME)
    assert arm.qpos_full(Q_HOME)[adr:adr + 3] == pytest.approx(rest[adr:adr + 3])
    # IK moves only the arm; the part's free joint stays where the rest put it.
    r = solve_ik(arm, arm.fk(Q_LEFT), Q_HOME)
    assert r.success and r.reason is IkReason.OK


def test_ik_reaches_random_reachable_poses():
    arm = ArmInScene(_scene(wall=False), JOINTS, "arm/flange")  # the table and a box on it
    rm = RobotModel.iiwa14()
    rng = np.random.default_rng(7)
    hits = 0
    for _ in range(20):
        while True:
            q = rng.uniform(rm.q_min, rm.q_max)
            if not arm.collides(q):
                break
        H_BT = rm.fk(q)
        r = solve_ik(arm, H_BT, Q_HOME)
        assert np.all(r.q >= rm.q_min) and np.all(r.q <= rm.q_max)
        pos_err, rot_err = pose_error(rm.fk(r.q), H_BT)
        if r.success:
            assert pos_err < 1e-4 and rot_err < 1e-3
            hits += 1
        elif not r.success:
            # A local minimum from the home seed: random restarts find the pose.
            r = solve_ik(arm, H_BT, Q_HOME, restarts=5, rng=np.random.default_rng(0))
            assert r.success and pose_error(rm.fk(r.q), H_BT)[0] < 1e-4
    assert hits >= 18


def test_ik_reports_unreachable_and_collision(arm):
    H = arm.fk(Q_HOME)
    H[:3, 3] = [3.0, 0.0, 0.5]  # beyond the reach (0.8 m)
    r = solve_ik(arm, H, Q_HOME, max_iters=50)
    assert not r.success and r.reason is IkReason.NOT_CONVERGED
    q_mid = Q_LEFT.copy()
    q_mid[0] = 0.0
    r = solve_ik(arm, arm.fk(q_mid), q_mid)
    assert not r.success and r.reason is IkReason.COLLISION and r.contacts


def test_plan_around_the_wall(wall_model, arm):
    assert not arm.segment_free(Q_LEFT, Q_RIGHT, 0.01)
    r = plan_transfer(arm, Q_LEFT, Q_RIGHT, rng=np.random.default_rng(0))
    assert r.success and r.reason is PathReason.OK and r.planner == "RRTConnect"
    np.testing.assert_array_equal(r.path[0], Q_LEFT)
    np.testing.assert_array_equal(r.path[-1], Q_RIGHT)
    data = mujoco.MjData(wall_model)
    for q_a, q_b in zip(r.path[:-1], r.path[1:]):
        steps = int(np.ceil(np.max(np.abs(q_b - q_a)) / 0.0025))
        for s in np.linspace(0, 1, steps + 1):
            q = q_a + s * (q_b - q_a)
            assert not _penetrates(wall_model, data, arm, q)
            assert arm.within_limits(q)
    # Same rng seed, same path; another seed, another search.
    again = plan_transfer(arm, Q_LEFT, Q_RIGHT, rng=np.random.default_rng(0))
    np.testing.assert_array_equal(again.path, r.path)
    others = [plan_transfer(arm, Q_LEFT, Q_RIGHT, rng=np.random.default_rng(s)).path for s in (1, 2, 3)]
    assert any(p.shape != r.path.shape or not np.array_equal(p, r.path) for p in others)


def test_plan_straight_line_and_bad_endpoints(arm):
    q_b = Q_LEFT + 0.1
    r = plan_transfer(arm, Q_LEFT, q_b, rng=np.random.default_rng(0))
    assert r.success and r.planner == "straight" and r.path.shape == (2, 7)
    q_mid = Q_LEFT.copy()
    q_mid[0] = 0.0
    r = plan_transfer(arm, Q_LEFT, q_mid, rng=np.random.default_rng(0))
    assert not r.success and r.reason is PathReason.GOAL_INVALID and "wall" in r.detail
    with pytest.raises(ConfigError):
        plan_transfer(arm, Q_LEFT, q_b, rng=np.random.default_rng(0), resolution=0.0)


def test_time_parametrize_respects_limits_and_passes_waypoints():
    rng = np.random.default_rng(3)
    path = rng.uniform(-1, 1, size=(5, 7))
    path[2] = path[1]  # a repeated waypoint is a zero-length segment
    path[3, :3] = path[2, :3]  # some joints at rest on a segment
    dq_max = np.array([1.5, 1.5, 1.7, 1.3, 2.2, 2.3, 2.3])
    ddq_max = np.full(7, 4.0)
    dt = 0.002
    t, Q = time_parametrize(path, dq_max, ddq_max, dt=dt)
    assert t[0] == 0.0 and np.all(np.diff(t) > 0) and np.max(np.diff(t)) <= dt + 1e-12
    for w in path:
        assert np.min(np.max(np.abs(Q - w), axis=1)) < 1e-12
    np.testing.assert_array_equal(Q[-1], path[-1])
    dqs = np.diff(Q, axis=0) / np.diff(t)[:, None]  # mean speeds over each step
    assert np.all(np.abs(dqs) <= dq_max * (1 + 1e-9))
    t_mid = 0.5 * (t[1:] + t[:-1])
    ddq = np.diff(dqs, axis=0) / np.diff(t_mid)[:, None]
    assert np.all(np.abs(ddq) <= ddq_max * (1 + 1e-6))
    # Synchronised: the most limiting joint reaches its speed or acceleration limit on a long segment.
    assert np.max(np.abs(dqs) / dq_max) > 0.95 or np.max(np.abs(ddq) / ddq_max) > 0.95


def test_transfer_via_lifts_crosses_and_approaches(wall_model, arm):
    rm = RobotModel.iiwa14()
    H_goal = rm.fk(Q_RIGHT)
    H_goal[2, 3] -= 0.1  # 0.1 m lower than the right posture's TCP, still above the table
    H_start = arm.fk(Q_LEFT)
    r = transfer_via(arm, Q_LEFT, H_goal, lift=0.1, rng=np.random.default_rng(0))
    assert r.success, (r.reason, r.detail)
    np.testing.assert_array_equal(r.path[0], Q_LEFT)
    pos_err, rot_err = pose_error(rm.fk(r.path[-1]), H_goal)
    assert pos_err < 1e-4 and rot_err < 1e-3
    i0, i1 = r.stages["lift"]
    np.testing.assert_allclose(rm.fk(r.path[i1])[:3, 3], H_start[:3, 3] + [0, 0, 0.1], atol=1e-4)
    j0, _ = r.stages["approach"]
    np.testing.assert_allclose(rm.fk(r.path[j0])[:3, 3], H_goal[:3, 3] + [0, 0, 0.1], atol=1e-4)
    data = mujoco.MjData(wall_model)
    for q_a, q_b in zip(r.path[:-1], r.path[1:]):
        for s in np.linspace(0, 1, 1 + int(np.ceil(np.max(np.abs(q_b - q_a)) / 0.005))):
            assert not _penetrates(wall_model, data, arm, q_a + s * (q_b - q_a))
