"""flexasm.geometry.se3 against oracles written elsewhere.

Oracles: scipy's Rotation (rotation vectors, ZYX Euler, quaternion means,
slerp), scipy.linalg.expm/logm on the 4x4 twist matrix, elementary rotations
built here, finite differences, and the physics of a point force.
"""

from __future__ import annotations

import numpy as np
import pytest
import scipy.linalg
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays
from scipy.spatial.transform import Rotation, Slerp

from flexasm.geometry import se3

SETTINGS = settings(max_examples=60, deadline=None)
TOL = 1e-10


# ------------------------------------------------------------- helpers written independently


def hat(t):
    """4x4 matrix of a linear-first twist, written out by hand."""
    v, w = t[:3], t[3:]
    return np.array(
        [
            [0.0, -w[2], w[1], v[0]],
            [w[2], 0.0, -w[0], v[1]],
            [-w[1], w[0], 0.0, v[2]],
            [0.0, 0.0, 0.0, 0.0],
        ]
    )


def Rx(a):
    c, s = np.cos(a), np.sin(a)
    return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])


def Ry(a):
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])


def Rz(a):
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])


def random_poses(rng, n):
    R = Rotation.random(n, random_state=rng).as_matrix()
    H = np.zeros((n, 4, 4))
    H[:, :3, :3] = R
    H[:, :3, 3] = rng.normal(size=(n, 3))
    H[:, 3, 3] = 1.0
    return H


finite = st.floats(-2.0, 2.0, allow_nan=False, allow_infinity=False)
vec3 = arrays(np.float64, 3, elements=finite)
vec6 = arrays(np.float64, 6, elements=finite)


@st.composite
def rotvecs(draw, max_angle=np.pi - 1e-6):
    """Rotation vectors with angle in [0, max_angle], including tiny ones."""
    axis = draw(arrays(np.float64, 3, elements=st.floats(-1, 1)).filter(lambda a: np.linalg.norm(a) > 1e-3))
    angle = draw(st.one_of(st.floats(0.0, max_angle), st.floats(0.0, 1e-6), st.just(0.0)))
    return angle * axis / np.linalg.norm(axis)


@st.composite
def twists(draw):
    return np.concatenate([draw(vec3), draw(rotvecs())])


@st.composite
def poses(draw):
    return se3.make_pose(se3.exp_so3(draw(rotvecs())), draw(vec3))


@st.composite
def states(draw):
    """eq. 3.47 states away from the gimbal singularity |beta| = pi/2."""
    pos = draw(vec3)
    a = draw(st.floats(-np.pi + 1e-9, np.pi - 1e-9))
    b = draw(st.floats(-np.pi / 2 + 0.1, np.pi / 2 - 0.1))
    g = draw(st.floats(-np.pi + 1e-9, np.pi - 1e-9))
    return np.concatenate([pos, [a, b, g]])


# ------------------------------------------------------------- skew, poses


@SETTINGS
@given(vec3, vec3)
def test_skew_is_cross_product_and_unskew_inverts(a, b):
    np.testing.assert_allclose(se3.skew(a) @ b, np.cross(a, b), atol=1e-14)
    np.testing.assert_array_equal(se3.unskew(se3.skew(a)), a)


@SETTINGS
@given(poses(), poses())
def test_inverse_composition_is_identity(H1, H2):
    assert se3.is_rigid(H1)
    np.testing.assert_allclose(se3.inv(H1) @ H1, np.eye(4), atol=TOL)
    np.testing.assert_allclose(H1 @ se3.inv(H1), np.eye(4), atol=TOL)
    np.testing.assert_allclose(se3.inv(H1), np.linalg.inv(H1), atol=TOL)
    np.testing.assert_allclose(se3.inv(H1 @ H2), se3.inv(H2) @ se3.inv(H1), atol=TOL)


def test_is_rigid_rejects_non_rigid_and_batches():
    rng = np.random.default_rng(0)
    H = random_poses(rng, 5)
    scaled, mirrored, bottom = H[1].copy(), H[2].copy(), H[3].copy()
    scaled[:3, :3] *= 1.01
    mirrored[:3, 0] *= -1.0  # orthogonal, det -1
    bottom[3, 0] = 0.1
    H[1], H[2], H[3] = scaled, mirrored, bottom
    out = se3.is_rigid(H)
    assert out.dtype == bool and out.shape == (5,)
    assert out.tolist() == [True, False, False, False, True]
    assert se3.is_rigid(H[0]) is True
    assert se3.is_rigid(H[2]) is False
    assert se3.is_rigid(np.full((4, 4), np.nan)) is False


def test_make_pose_broadcasts():
    R = Rotation.random(4, random_state=1).as_matrix()
    H = se3.make_pose(R, np.zeros(3))
    assert H.shape == (4, 4, 4)
    np.testing.assert_array_equal(H[:, 3], np.tile([0.0, 0, 0, 1], (4, 1)))


# ------------------------------------------------------------- exp / log


@SETTINGS
@given(rotvecs())
def test_so3_exp_log_against_scipy(w):
    R = Rotation.from_rotvec(w).as_matrix()
    np.testing.assert_allclose(se3.exp_so3(w), R, atol=1e-14)
    np.testing.assert_allclose(se3.log_so3(R), w, atol=1e-9)


@SETTINGS
@given(twists())
def test_exp_twist_against_expm_and_round_trip(t):
    H = se3.exp_twist(t)
    np.testing.assert_allclose(H, scipy.linalg.expm(hat(t)), atol=1e-12)
    assert se3.is_rigid(H)
    np.testing.assert_allclose(se3.log_pose(H), t, atol=1e-8)


@SETTINGS
@given(poses())
def test_log_pose_against_logm_and_round_trip(H):
    t = se3.log_pose(H)
    np.testing.assert_allclose(se3.exp_twist(t), H, atol=1e-12)
    if np.linalg.norm(t[3:]) < np.pi - 1e-3:  # logm's principal branch is ill-conditioned at pi
        with np.errstate(all="ignore"):  # logm's norm estimator warns on near-identity input
            L = np.real(scipy.linalg.logm(H))
        np.testing.assert_allclose(hat(t), L, atol=1e-8)


@SETTINGS
@given(twists())
def test_derivative_of_exp_at_zero_is_twist_matrix(t):
    h = 1e-6
    d = (se3.exp_twist(h * t) - se3.exp_twist(-h * t)) / (2 * h)
    np.testing.assert_allclose(d, hat(t), atol=1e-8)


@pytest.mark.parametrize("angle", [0.0, 1e-12, 1e-8, 1e-5, 1e-3 * (1 - 1e-9), 1e-3 * (1 + 1e-9), 1e-2, 0.5])
def test_tiny_angles_are_accurate(angle):
    axis = np.array([0.3, -0.5, 0.8]) / np.linalg.norm([0.3, -0.5, 0.8])
    t = np.concatenate([[0.4, -1.0, 2.0], angle * axis])
    H = se3.exp_twist(t)
    np.testing.assert_allclose(H, scipy.linalg.expm(hat(t)), rtol=0, atol=1e-15 * 4)
    np.testing.assert_allclose(se3.log_pose(H), t, rtol=0, atol=1e-14)
    # Relative accuracy of the angle itself, which arccos of the trace would lose.
    R = Rotation.from_rotvec(angle * axis).as_matrix()
    assert se3.rotation_distance(np.eye(3), R) == pytest.approx(angle, rel=1e-9, abs=1e-300)


@pytest.mark.parametrize("gap", [0.0, 1e-12, 1e-8, 1e-5, 1e-2])
@pytest.mark.parametrize("axis", [[1.0, 0, 0], [0, 0, 1.0], [1.0, -2.0, 0.5], [-1e-3, 1.0, 1e-4]])
def test_near_pi(gap, axis):
    axis = np.asarray(axis) / np.linalg.norm(axis)
    w = (np.pi - gap) * axis
    R = Rotation.from_rotvec(w).as_matrix()
    w_back = se3.log_so3(R)
    np.testing.assert_allclose(se3.exp_so3(w_back), R, atol=1e-14)
    assert np.linalg.norm(w_back) == pytest.approx(np.pi - gap, abs=1e-14)
    if gap > 0:  # at exactly pi both signs are right
        np.testing.assert_allclose(w_back, w, atol=1e-8)
    else:
        assert min(np.abs(w_back - w).max(), np.abs(w_back + w).max()) < 1e-14
    t = np.concatenate([[1.0, 2.0, -0.5], w])
    H = se3.exp_twist(t)
    np.testing.assert_allclose(se3.exp_twist(se3.log_pose(H)), H, atol=1e-12)


# ------------------------------------------------------------- adjoints


@SETTINGS
@given(poses(), vec6)
def test_adjoint_is_conjugation(H, t):
    # Ad(H) t is the twist whose matrix is H hat(t) H^-1.
    np.testing.assert_allclose(hat(se3.adjoint(H) @ t), H @ hat(t) @ se3.inv(H), atol=1e-12)


@SETTINGS
@given(poses(), poses())
def test_adjoint_is_homomorphism(H1, H2):
    np.testing.assert_allclose(se3.adjoint(H1 @ H2), se3.adjoint(H1) @ se3.adjoint(H2), atol=1e-12)
    np.testing.assert_allclose(se3.adjoint(se3.inv(H1)), np.linalg.inv(se3.adjoint(H1)), atol=1e-10)
    np.testing.assert_allclose(
        se3.wrench_adjoint(H1 @ H2), se3.wrench_adjoint(H1) @ se3.wrench_adjoint(H2), atol=1e-12
    )


@SETTINGS
@given(poses(), vec6, vec6)
def test_power_is_invariant(H, t, w):
    assert (se3.adjoint(H) @ t) @ (se3.wrench_adjoint(H) @ w) == pytest.approx(t @ w, abs=1e-11)


@SETTINGS
@given(poses(), vec3, vec3)
def test_wrench_adjoint_moves_a_point_force(H_CD, f_D, r_D):
    # A force f applied at point r: its wrench about a frame's origin is (f, r x f).
    R, p = H_CD[:3, :3], H_CD[:3, 3]
    f_C, r_C = R @ f_D, R @ r_D + p
    w_D = np.concatenate([f_D, np.cross(r_D, f_D)])
    np.testing.assert_allclose(se3.wrench_adjoint(H_CD) @ w_D, np.concatenate([f_C, np.cross(r_C, f_C)]), atol=1e-12)


# ------------------------------------------------------------- Euler ZYX, state


@SETTINGS
@given(states())
def test_euler_zyx_convention(x):
    a, b, g = x[3:]
    R = se3.euler_zyx_to_matrix(x[3:])
    np.testing.assert_allclose(R, Rz(a) @ Ry(b) @ Rx(g), atol=1e-14)
    # scipy: uppercase axes are intrinsic, so 'ZYX' is Rz @ Ry @ Rx.
    np.testing.assert_allclose(R, Rotation.from_euler("ZYX", [a, b, g]).as_matrix(), atol=1e-14)
    np.testing.assert_allclose(se3.matrix_to_euler_zyx(R), x[3:], atol=1e-9)


@SETTINGS
@given(states())
def test_state_pose_round_trip(x):
    H = se3.pose_from_state(x)
    assert se3.is_rigid(H)
    np.testing.assert_array_equal(H[:3, 3], x[:3])
    np.testing.assert_allclose(se3.state_from_pose(H), x, atol=1e-9)


@pytest.mark.parametrize("beta", [np.pi / 2, -np.pi / 2])
def test_gimbal_lock_still_reconstructs(beta):
    R = Rz(0.3) @ Ry(beta) @ Rx(-0.7)
    angles = se3.matrix_to_euler_zyx(R)
    assert angles[0] == 0.0
    assert angles[1] == pytest.approx(beta)
    np.testing.assert_allclose(se3.euler_zyx_to_matrix(angles), R, atol=1e-12)


def test_matrix_to_euler_matches_scipy():
    r = Rotation.random(50, random_state=2)
    np.testing.assert_allclose(se3.matrix_to_euler_zyx(r.as_matrix()), r.as_euler("ZYX"), atol=1e-12)


# ------------------------------------------------------------- distances, means, interpolation


def test_rotation_distance_against_scipy():
    r1, r2 = Rotation.random(200, random_state=3), Rotation.random(200, random_state=4)
    d = se3.rotation_distance(r1.as_matrix(), r2.as_matrix())
    np.testing.assert_allclose(d, (r1.inv() * r2).magnitude(), atol=1e-12)
    np.testing.assert_allclose(d, se3.rotation_distance(r2.as_matrix(), r1.as_matrix()), atol=1e-14)
    assert se3.rotation_distance(np.eye(3), np.eye(3)) == 0.0
    assert se3.rotation_distance(np.eye(3), Rx(np.pi)) == pytest.approx(np.pi, abs=1e-15)
    assert se3.rotation_distance(r1.as_matrix()[0], r2.as_matrix()).shape == (200,)


def test_average_of_identical_rotations_is_that_rotation():
    R = Rotation.random(random_state=5).as_matrix()
    np.testing.assert_allclose(se3.average_rotations(np.stack([R] * 7)), R, atol=1e-14)


@pytest.mark.parametrize("spread", [0.05, 0.5, 1.2])
def test_average_of_symmetric_spread_is_centre(spread):
    centre = Rotation.random(random_state=6).as_matrix()
    offsets = spread * np.concatenate([np.eye(3), -np.eye(3), [[1, 1, 1], [-1, -1, -1]] / np.sqrt(3)])
    R = centre @ se3.exp_so3(offsets)
    np.testing.assert_allclose(se3.average_rotations(R), centre, atol=1e-12)


def test_average_rotations_weights_and_scipy():
    r = Rotation.random(20, random_state=7)
    w = np.random.default_rng(8).uniform(0.0, 2.0, 20)
    np.testing.assert_allclose(se3.average_rotations(r.as_matrix(), w), r.mean(w).as_matrix(), atol=1e-12)
    np.testing.assert_allclose(se3.average_rotations(r.as_matrix(), 3 * w), r.mean(w).as_matrix(), atol=1e-12)
    one_hot = np.zeros(20)
    one_hot[11] = 1.0
    np.testing.assert_allclose(se3.average_rotations(r.as_matrix(), one_hot), r[11].as_matrix(), atol=1e-14)
    # q and -q are the same rotation; the mean must not care which one a sample has.
    near = Rotation.from_rotvec([[0, 0, np.pi - 0.01], [0, 0, -np.pi + 0.01]]).as_matrix()
    np.testing.assert_allclose(se3.average_rotations(near), Rz(np.pi), atol=1e-12)


def test_weighted_mean_pose():
    rng = np.random.default_rng(9)
    H = random_poses(rng, 10)
    w = rng.uniform(0.1, 1.0, 10)
    M = se3.weighted_mean_pose(H, w)
    assert se3.is_rigid(M)
    np.testing.assert_allclose(M[:3, 3], np.average(H[:, :3, 3], axis=0, weights=w), atol=1e-14)
    np.testing.assert_allclose(M[:3, :3], se3.average_rotations(H[:, :3, :3], w), atol=1e-14)
    one_hot = np.eye(10)[4]
    np.testing.assert_allclose(se3.weighted_mean_pose(H, one_hot), H[4], atol=1e-14)
    np.testing.assert_allclose(se3.weighted_mean_pose(H)[:3, 3], H[:, :3, 3].mean(axis=0), atol=1e-14)


def test_interpolate_pose():
    rng = np.random.default_rng(10)
    H0, H1 = random_poses(rng, 2)
    np.testing.assert_allclose(se3.interpolate_pose(H0, H1, 0.0), H0, atol=1e-14)
    np.testing.assert_allclose(se3.interpolate_pose(H0, H1, 1.0), H1, atol=1e-12)
    s = np.linspace(0.0, 1.0, 11)
    H = se3.interpolate_pose(H0, H1, s)
    assert H.shape == (11, 4, 4)
    assert se3.is_rigid(H).all()
    slerp = Slerp([0.0, 1.0], Rotation.from_matrix(np.stack([H0[:3, :3], H1[:3, :3]])))
    np.testing.assert_allclose(H[:, :3, :3], slerp(s).as_matrix(), atol=1e-12)
    np.testing.assert_allclose(H[:, :3, 3], (1 - s)[:, None] * H0[:3, 3] + s[:, None] * H1[:3, 3], atol=1e-14)
    # Constant angular speed along the geodesic.
    d = se3.rotation_distance(H0[:3, :3], H[:, :3, :3])
    np.testing.assert_allclose(d, s * se3.rotation_distance(H0[:3, :3], H1[:3, :3]), atol=1e-12)
    # Batches of pairs with one s each.
    Hb0, Hb1 = random_poses(rng, 5), random_poses(rng, 5)
    sb = rng.uniform(size=5)
    out = se3.interpolate_pose(Hb0, Hb1, sb)
    for i in range(5):
        np.testing.assert_allclose(out[i], se3.interpolate_pose(Hb0[i], Hb1[i], sb[i]), atol=1e-14)


# ------------------------------------------------------------- batches and shapes


def _batch_cases():
    rng = np.random.default_rng(11)
    H, H2 = random_poses(rng, 6), random_poses(rng, 6)
    R = H[:, :3, :3]
    # Include tiny, zero and near-pi rotations so every branch meets in one batch.
    w = np.concatenate([rng.normal(size=(3, 3)), [[0, 0, 0], [1e-7, 0, 0], [0, np.pi - 1e-9, 0]]])
    t = np.concatenate([rng.normal(size=(6, 3)), w], axis=1)
    R_special = se3.exp_so3(w)
    x = np.concatenate([rng.normal(size=(6, 3)), rng.uniform(-1.4, 1.4, (6, 3))], axis=1)
    cases = [
        ("skew", se3.skew, (w,)),
        ("unskew", se3.unskew, (se3.skew(w),)),
        ("make_pose", se3.make_pose, (R, w)),
        ("inv", se3.inv, (H,)),
        ("is_rigid", se3.is_rigid, (H,)),
        ("exp_so3", se3.exp_so3, (w,)),
        ("log_so3", se3.log_so3, (R_special,)),
        ("exp_twist", se3.exp_twist, (t,)),
        ("log_pose", se3.log_pose, (se3.exp_twist(t),)),
        ("adjoint", se3.adjoint, (H,)),
        ("wrench_adjoint", se3.wrench_adjoint, (H,)),
        ("euler_zyx_to_matrix", se3.euler_zyx_to_matrix, (x[:, 3:],)),
        ("matrix_to_euler_zyx", se3.matrix_to_euler_zyx, (R,)),
        ("pose_from_state", se3.pose_from_state, (x,)),
        ("state_from_pose", se3.state_from_pose, (H,)),
        ("rotation_distance", se3.rotation_distance, (R, R_special)),
        ("interpolate_pose", se3.interpolate_pose, (H, H2, np.linspace(0, 1, 6))),
    ]
    return [pytest.param(f, args, id=name) for name, f, args in cases]


@pytest.mark.parametrize("f, args", _batch_cases())
def test_batched_equals_looped(f, args):
    batched = np.asarray(f(*args))
    looped = np.stack([np.asarray(f(*(a[i] for a in args))) for i in range(len(args[0]))])
    np.testing.assert_allclose(batched, looped, rtol=0, atol=1e-15)
    # Extra leading dimensions work too.
    deep = np.asarray(f(*(a.reshape((2, 3) + a.shape[1:]) for a in args)))
    np.testing.assert_allclose(deep.reshape(batched.shape), batched, rtol=0, atol=1e-15)


@pytest.mark.parametrize(
    "f, arg, expected",
    [
        (se3.skew, np.zeros(4), "(..., 3)"),
        (se3.unskew, np.zeros((3, 4)), "(..., 3, 3)"),
        (se3.inv, np.eye(3), "(..., 4, 4)"),
        (se3.is_rigid, np.zeros((2, 4, 3)), "(..., 4, 4)"),
        (se3.exp_so3, np.zeros(6), "(..., 3)"),
        (se3.log_so3, np.eye(4), "(..., 3, 3)"),
        (se3.exp_twist, np.zeros(3), "(..., 6)"),
        (se3.log_pose, np.eye(3), "(..., 4, 4)"),
        (se3.adjoint, np.zeros(6), "(..., 4, 4)"),
        (se3.wrench_adjoint, np.eye(3), "(..., 4, 4)"),
        (se3.euler_zyx_to_matrix, np.zeros(6), "(..., 3)"),
        (se3.matrix_to_euler_zyx, np.eye(4), "(..., 3, 3)"),
        (se3.pose_from_state, np.zeros(3), "(..., 6)"),
        (se3.state_from_pose, np.zeros(6), "(..., 4, 4)"),
        (se3.average_rotations, np.eye(3), "(N, 3, 3)"),
        (se3.average_rotations, np.zeros((0, 3, 3)), "(N, 3, 3)"),
        (se3.weighted_mean_pose, np.eye(4), "(N, 4, 4)"),
    ],
)
def test_wrong_shape_names_expected_shape(f, arg, expected):
    with pytest.raises(ValueError, match=expected.replace("(", r"\(").replace(")", r"\)").replace(".", r"\.")):
        f(arg)


def test_other_invalid_inputs():
    R = Rotation.random(3, random_state=12).as_matrix()
    with pytest.raises(ValueError, match=r"\(3,\)"):
        se3.average_rotations(R, np.ones(4))
    with pytest.raises(ValueError, match="non-negative"):
        se3.average_rotations(R, [1.0, -1.0, 1.0])
    with pytest.raises(ValueError, match="not all zero"):
        se3.average_rotations(R, np.zeros(3))
    with pytest.raises(ValueError, match=r"\(\.\.\., 3\)"):
        se3.make_pose(np.eye(3), np.zeros(4))
    with pytest.raises(ValueError, match=r"\(\.\.\., 3, 3\)"):
        se3.rotation_distance(np.eye(3), np.eye(4))
