"""Tests of flexasm.robot.kinematics against oracles no one here wrote.

Oracles: MuJoCo's own forward kinematics (`mj_kinematics`), `mj_jac` and
`mj_applyFT`, scipy's `Rotation`, central finite differences, the published
Jacobian numbers of pytorch_kinematics' iiwa test, and hand-computed poses of a
small URDF (tests/data/three_link.urdf).
"""

from __future__ import annotations

from pathlib import Path

import mujoco
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from flexasm.errors import ConfigError, FlexasmError, InputFileError
from flexasm.robot.kinematics import RobotModel, iiwa14_path

DATA = Path(__file__).parent / "data"
THREE_LINK = DATA / "three_link.urdf"


# --------------------------------------------------------------------------- helpers


def pose(R=np.eye(3), p=(0.0, 0.0, 0.0)) -> np.ndarray:
    H = np.eye(4)
    H[:3, :3] = R
    H[:3, 3] = p
    return H


def mj_pose(d: mujoco.MjData, body_id: int) -> np.ndarray:
    return pose(d.xmat[body_id].reshape(3, 3), d.xpos[body_id])


def random_q(model: RobotModel, rng: np.random.Generator, n: int | None = None) -> np.ndarray:
    size = (model.n_joints,) if n is None else (n, model.n_joints)
    return rng.uniform(model.q_min, model.q_max, size=size)


def set_q(m: mujoco.MjModel, d: mujoco.MjData, joint_names, q) -> None:
    d.qpos[:] = 0.0
    for name, qi in zip(joint_names, q):
        d.qpos[m.jnt_qposadr[m.joint(name).id]] = qi
    mujoco.mj_kinematics(m, d)
    mujoco.mj_comPos(m, d)


def mj_point_jacobian(m, d, body_id: int, point_W: np.ndarray) -> np.ndarray:
    """(6, nv) MuJoCo Jacobian [jacp; jacr] of a point attached to `body_id`, in world coordinates."""
    jacp = np.zeros((3, m.nv))
    jacr = np.zeros((3, m.nv))
    mujoco.mj_jac(m, d, jacp, jacr, point_W, body_id)
    return np.vstack([jacp, jacr])


def dof_columns(m, joint_names) -> list[int]:
    return [int(m.jnt_dofadr[m.joint(name).id]) for name in joint_names]


# A tool 0.2 m along the flange's z axis, rotated 180 deg about x.
H_AF_TOOL = pose(Rotation.from_euler("x", np.pi).as_matrix(), (0.0, 0.0, 0.2))
# An arbitrary rigid offset with a rotation about all axes.
H_AF_SKEW = pose(Rotation.from_rotvec([0.3, -0.5, 0.9]).as_matrix(), (0.03, -0.07, 0.15))


@pytest.fixture(scope="module")
def iiwa() -> RobotModel:
    return RobotModel.iiwa14()


@pytest.fixture(scope="module")
def iiwa_mj():
    m = mujoco.MjModel.from_xml_path(str(iiwa14_path()))
    return m, mujoco.MjData(m)


# --------------------------------------------------------------------------- model data


def test_iiwa_description(iiwa):
    assert iiwa.n_joints == 7
    assert iiwa.joint_names == tuple(f"iiwa_joint_{i}" for i in range(1, 8))
    assert iiwa.base_body == "iiwa_link_0" and iiwa.flange_body == "flange"
    deg = np.deg2rad([170, 120, 170, 120, 170, 120, 175])
    np.testing.assert_allclose(iiwa.q_max, deg, atol=1e-5)
    np.testing.assert_allclose(iiwa.q_min, -deg, atol=1e-5)
    np.testing.assert_array_equal(iiwa.tau_max, [320, 320, 176, 176, 110, 40, 40])
    # Straight up at q = 0: 0.36 + 0.42 + 0.4 + 0.081 + 0.045 m (KUKA: 1.306 m to the flange).
    np.testing.assert_allclose(iiwa.H_BA0, pose(p=(0, 0, 1.306)), atol=1e-12)
    assert iiwa.twists_B.shape == (7, 6)
    with pytest.raises(ValueError):
        iiwa.q_max[0] = 0.0  # read-only


def test_defaults_pick_base_and_flange(iiwa):
    model = RobotModel.from_file(iiwa14_path())
    assert (model.base_body, model.flange_body) == ("iiwa_link_0", "flange")
    np.testing.assert_array_equal(model.twists_B, iiwa.twists_B)


# --------------------------------------------------------------------------- forward kinematics


def test_fk_matches_mujoco(iiwa, iiwa_mj):
    m, d = iiwa_mj
    flange = m.body("flange").id
    rng = np.random.default_rng(0)
    for q in random_q(iiwa, rng, 50):
        set_q(m, d, iiwa.joint_names, q)
        np.testing.assert_allclose(iiwa.fk(q), mj_pose(d, flange), atol=1e-9)


def test_fk_every_link_matches_mujoco(iiwa_mj):
    """Chains ending at intermediate links (flange_body=link k) match MuJoCo too."""
    m, d = iiwa_mj
    rng = np.random.default_rng(1)
    for k in range(1, 8):
        model = RobotModel.from_file(iiwa14_path(), base_body="iiwa_link_0", flange_body=f"iiwa_link_{k}")
        assert model.n_joints == k
        q = random_q(model, rng)
        set_q(m, d, model.joint_names, q)
        np.testing.assert_allclose(model.fk(q), mj_pose(d, m.body(f"iiwa_link_{k}").id), atol=1e-9)


def test_fk_with_tool_frame(iiwa, iiwa_mj):
    m, d = iiwa_mj
    q = random_q(iiwa, np.random.default_rng(2))
    set_q(m, d, iiwa.joint_names, q)
    np.testing.assert_allclose(iiwa.fk(q, H_AF_TOOL), mj_pose(d, m.body("flange").id) @ H_AF_TOOL, atol=1e-9)


def test_fk_batch_matches_fk(iiwa):
    Q = random_q(iiwa, np.random.default_rng(3), 64)
    H = iiwa.fk_batch(Q, H_AF_SKEW)
    assert H.shape == (64, 4, 4)
    for q, Hq in zip(Q, H):
        np.testing.assert_allclose(Hq, iiwa.fk(q, H_AF_SKEW), atol=1e-13)
    assert iiwa.fk_batch(np.zeros((0, 7))).shape == (0, 4, 4)


@settings(max_examples=40, deadline=None)
@given(st.lists(st.floats(-np.pi, np.pi), min_size=7, max_size=7))
def test_fk_is_a_rigid_transform(q):
    model = RobotModel.iiwa14()
    H = model.fk(np.array(q), H_AF_SKEW)
    R = H[:3, :3]
    np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-12)
    assert np.linalg.det(R) == pytest.approx(1.0, abs=1e-12)
    np.testing.assert_array_equal(H[3], [0, 0, 0, 1])


# --------------------------------------------------------------------------- Jacobians


def test_jacobian_matches_mj_jac(iiwa, iiwa_mj):
    m, d = iiwa_mj
    flange = m.body("flange").id
    cols = dof_columns(m, iiwa.joint_names)
    rng = np.random.default_rng(4)
    for H_AF in (None, H_AF_TOOL, H_AF_SKEW):
        for q in random_q(iiwa, rng, 10):
            set_q(m, d, iiwa.joint_names, q)
            H_WF = mj_pose(d, flange) @ (np.eye(4) if H_AF is None else H_AF)
            J_mj = mj_point_jacobian(m, d, flange, H_WF[:3, 3])[:, cols]
            np.testing.assert_allclose(iiwa.jacobian(q, H_AF), J_mj, atol=1e-9)


def test_jacobian_matches_finite_differences(iiwa):
    rng = np.random.default_rng(5)
    h = 1e-6
    for q in random_q(iiwa, rng, 5):
        J = iiwa.jacobian(q, H_AF_TOOL)
        Jb = iiwa.body_jacobian(q, H_AF_TOOL)
        J_fd = np.zeros((6, 7))
        Jb_fd = np.zeros((6, 7))
        for i in range(7):
            dq = np.zeros(7)
            dq[i] = h
            Hp, Hm = iiwa.fk(q + dq, H_AF_TOOL), iiwa.fk(q - dq, H_AF_TOOL)
            J_fd[:3, i] = (Hp[:3, 3] - Hm[:3, 3]) / (2 * h)
            J_fd[3:, i] = Rotation.from_matrix(Hp[:3, :3] @ Hm[:3, :3].T).as_rotvec() / (2 * h)
            # Body twist: F's own coordinates.
            H0 = iiwa.fk(q, H_AF_TOOL)
            Jb_fd[:3, i] = H0[:3, :3].T @ J_fd[:3, i]
            Jb_fd[3:, i] = Rotation.from_matrix(Hm[:3, :3].T @ Hp[:3, :3]).as_rotvec() / (2 * h)
        np.testing.assert_allclose(J, J_fd, atol=1e-7)
        np.testing.assert_allclose(Jb, Jb_fd, atol=1e-7)


def test_body_jacobian_is_adjoint_of_spatial(iiwa):
    """Eq. 3.13: J^F = Ad(H_BF)^-1 J^B_spatial, with Ad linear-first [[R, [p]R], [0, R]]."""
    q = random_q(iiwa, np.random.default_rng(6))
    H = iiwa.fk(q, H_AF_SKEW)
    Hi = np.linalg.inv(H)
    R, p = Hi[:3, :3], Hi[:3, 3]
    P = np.array([[0, -p[2], p[1]], [p[2], 0, -p[0]], [-p[1], p[0], 0]])
    Ad_inv = np.block([[R, P @ R], [np.zeros((3, 3)), R]])
    # the spatial Jacobian does not depend on the tool frame
    np.testing.assert_allclose(iiwa.body_jacobian(q, H_AF_SKEW), Ad_inv @ iiwa.spatial_jacobian(q), atol=1e-12)


def test_torques_from_wrench_match_mj_applyFT(iiwa, iiwa_mj):
    """tau = J.T @ (f, m) in B, and tau = J_body.T @ (f, m) in F, against MuJoCo's mj_applyFT."""
    m, d = iiwa_mj
    flange = m.body("flange").id
    cols = dof_columns(m, iiwa.joint_names)
    rng = np.random.default_rng(7)
    q = random_q(iiwa, rng)
    set_q(m, d, iiwa.joint_names, q)
    H_WF = mj_pose(d, flange) @ H_AF_TOOL
    f, tq = rng.normal(size=3) * 10, rng.normal(size=3)
    qfrc = np.zeros(m.nv)
    mujoco.mj_applyFT(m, d, f, tq, H_WF[:3, 3], flange, qfrc)
    np.testing.assert_allclose(iiwa.jacobian(q, H_AF_TOOL).T @ np.r_[f, tq], qfrc[cols], atol=1e-9)
    R = H_WF[:3, :3]  # base = world in the unmounted file
    np.testing.assert_allclose(iiwa.body_jacobian(q, H_AF_TOOL).T @ np.r_[R.T @ f, R.T @ tq], qfrc[cols], atol=1e-9)


def test_jacobian_matches_pytorch_kinematics_reference(iiwa):
    """pytorch_kinematics' test_jacobian.py: iiwa link 7 origin at q = [0, -pi/4, 0, pi/2, 0, pi/4, 0]."""
    q = np.array([0.0, -np.pi / 4, 0.0, np.pi / 2, 0.0, np.pi / 4, 0.0])
    H_A7 = pose(p=(0.0, 0.0, -0.045))  # link 7's origin, 0.045 m behind the flange
    r = np.sqrt(0.5)
    expected = np.array(
        [
            [0, 1.41421356e-02, 0, 2.82842712e-01, 0, 0, 0],
            [-6.60827561e-01, 0, -4.57275649e-01, 0, 5.72756493e-02, 0, 0],
            [0, 6.60827561e-01, 0, -3.63842712e-01, 0, 8.10000000e-02, 0],
            [0, 0, -r, 0, -r, 0, -1],
            [0, 1, 0, -1, 0, 1, 0],
            [1, 0, r, 0, -r, 0, 0],
        ]
    )
    np.testing.assert_allclose(iiwa.jacobian(q, H_A7), expected, atol=1e-8)


# --------------------------------------------------------------------------- mounted arm


def mounted_iiwa(pos, quat) -> mujoco.MjModel:
    """The arm mounted in a world at (pos, quat), as the simulator mounts it."""
    child = mujoco.MjSpec.from_file(str(iiwa14_path()))
    spec = mujoco.MjSpec()
    spec.option.timestep = child.option.timestep  # attach keeps the parent's options
    spec.option.integrator = child.option.integrator
    frame = spec.worldbody.add_frame(pos=pos, quat=quat)
    frame.attach_body(child.body("iiwa_link_0"), "arm/", "")
    return spec.compile()


def test_mounted_arm_matches_model(iiwa, tmp_path):
    quat = np.array([0.9, 0.1, 0.3, 0.2])
    m = mounted_iiwa([0.3, -0.2, 0.8], quat / np.linalg.norm(quat))
    assert m.nu == 7  # actuators travel with the attached body
    d = mujoco.MjData(m)
    base, flange = m.body("arm/iiwa_link_0").id, m.body("arm/flange").id
    names = tuple("arm/" + s for s in iiwa.joint_names)
    cols = dof_columns(m, names)
    rng = np.random.default_rng(8)
    for q in random_q(iiwa, rng, 10):
        set_q(m, d, names, q)
        H_WB = mj_pose(d, base)
        assert not np.allclose(H_WB, np.eye(4))
        H_WF = mj_pose(d, flange) @ H_AF_TOOL
        np.testing.assert_allclose(iiwa.fk(q, H_AF_TOOL), np.linalg.inv(H_WB) @ H_WF, atol=1e-9)
        # Jacobian in B = world Jacobian rotated into B.
        R_WB = H_WB[:3, :3]
        J_W = mj_point_jacobian(m, d, flange, H_WF[:3, 3])[:, cols]
        np.testing.assert_allclose(iiwa.jacobian(q, H_AF_TOOL), np.vstack([R_WB.T @ J_W[:3], R_WB.T @ J_W[3:]]),
                                   atol=1e-9)

    # Loading the mounted file itself gives the same model: the mount drops out.
    path = tmp_path / "mounted.xml"
    child = mujoco.MjSpec.from_file(str(iiwa14_path()))
    spec = mujoco.MjSpec()
    spec.option.timestep, spec.option.integrator = child.option.timestep, child.option.integrator
    frame = spec.worldbody.add_frame(pos=[1.0, 2.0, 0.5], euler=[0.4, -0.2, 1.0])
    frame.attach_body(child.body("iiwa_link_0"), "arm/", "")
    spec.compile()
    path.write_text(spec.to_xml())
    mounted = RobotModel.from_file(path, base_body="arm/iiwa_link_0", flange_body="arm/flange")
    np.testing.assert_allclose(mounted.twists_B, iiwa.twists_B, atol=1e-12)
    np.testing.assert_allclose(mounted.H_BA0, iiwa.H_BA0, atol=1e-12)
    np.testing.assert_array_equal(mounted.tau_max, iiwa.tau_max)


# --------------------------------------------------------------------------- URDF


def three_link_expected(q) -> np.ndarray:
    q1, q2, q3 = q
    L = 0.5 + q3
    p = (np.cos(q1) * L * np.cos(q2), np.sin(q1) * L * np.cos(q2), 0.6 - L * np.sin(q2))
    R = Rotation.from_euler("ZY", [q1, q2 + np.pi / 2]).as_matrix()  # intrinsic: Rz(q1) Ry(q2 + pi/2)
    return pose(R, p)


def test_urdf_description():
    model = RobotModel.from_file(THREE_LINK)
    assert (model.base_body, model.flange_body) == ("base_link", "tool")  # defaults
    assert model.joint_names == ("joint_1", "joint_2", "joint_3")
    assert list(model.is_revolute) == [True, True, False]
    np.testing.assert_allclose(model.q_min, [-3.0, -2.0, -0.1])
    np.testing.assert_allclose(model.q_max, [3.0, 2.0, 0.2])
    np.testing.assert_allclose(model.tau_max, [50.0, 30.0, 100.0])  # URDF effort limits


@pytest.mark.parametrize(
    "q, p",
    [
        ((0.0, 0.0, 0.0), (0.5, 0.0, 0.6)),
        ((np.pi / 2, 0.0, 0.1), (0.0, 0.6, 0.6)),
        ((0.0, np.pi / 2, 0.0), (0.0, 0.0, 0.1)),
        ((np.pi, -np.pi / 4, -0.1), (-0.4 * np.sqrt(0.5), 0.0, 0.6 + 0.4 * np.sqrt(0.5))),
    ],
)
def test_urdf_fk_hand_computed(q, p):
    model = RobotModel.from_file(THREE_LINK)
    H = model.fk(np.array(q))
    np.testing.assert_allclose(H[:3, 3], p, atol=1e-12)
    np.testing.assert_allclose(H, three_link_expected(q), atol=1e-12)


def test_urdf_fk_and_jacobian_match_mujoco():
    model = RobotModel.from_file(THREE_LINK)
    spec = mujoco.MjSpec.from_file(str(THREE_LINK))
    spec.compiler.fusestatic = False
    m = spec.compile()
    d = mujoco.MjData(m)
    tool = m.body("tool").id
    cols = dof_columns(m, model.joint_names)
    rng = np.random.default_rng(9)
    for q in random_q(model, rng, 10):
        set_q(m, d, model.joint_names, q)
        np.testing.assert_allclose(model.fk(q), mj_pose(d, tool), atol=1e-9)
        np.testing.assert_allclose(model.fk(q), three_link_expected(q), atol=1e-12)
        H_WF = mj_pose(d, tool) @ H_AF_SKEW
        J_mj = mj_point_jacobian(m, d, tool, H_WF[:3, 3])[:, cols]
        np.testing.assert_allclose(model.jacobian(q, H_AF_SKEW), J_mj, atol=1e-9)


def test_urdf_without_meshes_or_inertias(tmp_path):
    """A URDF whose mesh files are absent and whose links have no mass still gives its kinematics."""
    text = THREE_LINK.read_text()
    text = text.replace(
        '<link name="link_1">',
        '<link name="link_1"><collision><geometry><mesh filename="package://absent/link_1.stl"/></geometry></collision>',
    )
    for tag in ("link_1", "link_2", "link_3"):
        start = text.index(f'<link name="{tag}">')
        a, b = text.index("<inertial>", start), text.index("</inertial>", start) + len("</inertial>")
        text = text[:a] + text[b:]
    path = tmp_path / "bare.urdf"
    path.write_text(text)
    model = RobotModel.from_file(path)
    q = np.array([0.3, -0.7, 0.05])
    np.testing.assert_allclose(model.fk(q), three_link_expected(q), atol=1e-12)


def test_hinge_ref_is_not_the_zero_of_q(tmp_path):
    """q is MuJoCo's qpos: a joint's `ref` shifts the drawn pose, not the meaning of q = 0."""
    path = tmp_path / "ref.xml"
    path.write_text(
        """<mujoco><worldbody><body name="b">
             <body name="l1" pos="0 0 0.1"><joint name="j" axis="0 0 1" ref="0.5"/>
               <geom size="0.01"/><body name="t" pos="0.3 0 0"/></body>
           </body></worldbody></mujoco>"""
    )
    model = RobotModel.from_file(path)
    m = mujoco.MjModel.from_xml_path(str(path))
    d = mujoco.MjData(m)
    for q in (0.0, 0.9, -2.0):
        d.qpos[0] = q
        mujoco.mj_kinematics(m, d)
        np.testing.assert_allclose(model.fk([q]), mj_pose(d, m.body("t").id), atol=1e-12)


# --------------------------------------------------------------------------- bad input


def test_missing_file(tmp_path):
    path = tmp_path / "nope.urdf"
    with pytest.raises(InputFileError, match="nope.urdf.*no such file"):
        RobotModel.from_file(path)


def test_unparseable_file(tmp_path):
    path = tmp_path / "broken.xml"
    path.write_text("<mujoco><worldbody><body name='a'>")
    with pytest.raises(InputFileError, match="broken.xml.*could not parse"):
        RobotModel.from_file(path)


def test_unknown_body_names_the_body():
    with pytest.raises(ConfigError, match="flange_body='tool0'.*no such body.*iiwa_link_7"):
        RobotModel.from_file(iiwa14_path(), flange_body="tool0")
    with pytest.raises(ConfigError, match="base_body='world_plate'"):
        RobotModel.from_file(iiwa14_path(), base_body="world_plate")


def test_flange_not_below_base():
    with pytest.raises(ConfigError, match="not below base body 'iiwa_link_4'"):
        RobotModel.from_file(iiwa14_path(), base_body="iiwa_link_4", flange_body="iiwa_link_2")
    with pytest.raises(ConfigError, match="base body itself"):
        RobotModel.from_file(iiwa14_path(), base_body="iiwa_link_4", flange_body="iiwa_link_4")


def test_ball_joint_is_not_a_serial_chain_of_hinges(tmp_path):
    path = tmp_path / "ball.xml"
    path.write_text(
        """<mujoco><worldbody><body name="b">
             <body name="l1"><joint name="shoulder" type="ball"/><geom size="0.01"/>
               <body name="t" pos="0.3 0 0"/></body>
           </body></worldbody></mujoco>"""
    )
    with pytest.raises(ConfigError, match="'shoulder'.*ball joint.*serial chain of hinge and slide"):
        RobotModel.from_file(path)


def test_ambiguous_default_flange(tmp_path):
    path = tmp_path / "fork.xml"
    path.write_text(
        """<mujoco><worldbody><body name="b">
             <body name="left"><joint axis="0 0 1"/><geom size="0.01"/></body>
             <body name="right"><joint axis="0 0 1"/><geom size="0.01"/></body>
           </body></worldbody></mujoco>"""
    )
    with pytest.raises(ConfigError, match="ambiguous.*'left', 'right'"):
        RobotModel.from_file(path)
    assert RobotModel.from_file(path, flange_body="right").n_joints == 1


def test_no_joints(tmp_path):
    path = tmp_path / "static.xml"
    path.write_text("<mujoco><worldbody><body name='b'><body name='c'/></body></worldbody></mujoco>")
    with pytest.raises(ConfigError, match="no joints"):
        RobotModel.from_file(path)


def test_wrong_q_shape(iiwa):
    with pytest.raises(ConfigError, match=r"q=\(6,\).*\(7,\)"):
        iiwa.fk(np.zeros(6))
    with pytest.raises(ConfigError, match=r"q=\(1, 7\)"):
        iiwa.jacobian(np.zeros((1, 7)))
    with pytest.raises(ConfigError, match="must be finite"):
        iiwa.body_jacobian(np.full(7, np.nan))
    with pytest.raises(ConfigError, match=r"Q=\(7,\).*\(N, 7\)"):
        iiwa.fk_batch(np.zeros(7))


def test_bad_tool_frame(iiwa):
    with pytest.raises(ConfigError, match="H_AF"):
        iiwa.fk(np.zeros(7), np.eye(3))
    with pytest.raises(ConfigError, match="H_AF.*not a rotation"):
        iiwa.jacobian(np.zeros(7), np.diag([1.0, 1.0, -1.0, 1.0]))


def test_errors_are_flexasm_errors():
    assert issubclass(InputFileError, FlexasmError) and issubclass(ConfigError, FlexasmError)


def test_direct_construction_checks_twists():
    with pytest.raises(ConfigError, match="twists_B"):
        RobotModel(np.zeros((2, 6)), np.eye(4))
    # a hand-made 1-joint slide along x
    model = RobotModel([[1, 0, 0, 0, 0, 0]], np.eye(4))
    np.testing.assert_allclose(model.fk([0.25])[:3, 3], [0.25, 0, 0])
    np.testing.assert_allclose(model.jacobian([0.0]), [[1], [0], [0], [0], [0], [0]])
