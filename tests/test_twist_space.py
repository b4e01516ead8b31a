"""flexasm.contact.twist_space on analytic contact sets.

Oracles written here, not in the module: the free motions of a round peg, a
square peg, a box on a plane and a ball in a socket, known from the geometry;
the velocity of a contact point ``v + w x p`` (reciprocity means its normal
component vanishes); the kinetic energy of point masses for the mass matrix;
least squares in the kinetic-energy norm (scipy) for the weighted projector;
scipy's Rotation for rigid transforms; and geometry.se3's adjoints, which are
tested against their own oracles in test_se3.py.
"""

from __future__ import annotations

import numpy as np
import pytest
import scipy.linalg
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from flexasm.contact.twist_space import (
    ContactSpaces,
    constraint_filter,
    contact_spaces,
    contact_wrenches,
    twist_filter,
    twist_space,
    wrench_space,
)
from flexasm.geometry import se3

SETTINGS = settings(max_examples=60, deadline=None)
TOL = 1e-9

E = np.eye(6)
VX, VY, VZ, WX, WY, WZ = (E[:, i] for i in range(6))


# ------------------------------------------------------------- analytic contact sets


def round_peg(radius=0.0395, heights=(0.0, 0.01, 0.025), n_around=8):
    """Peg of the z axis in a round hole: points all around the side, inward radial normals."""
    th = np.linspace(0.0, 2 * np.pi, n_around, endpoint=False)
    pts, nrm = [], []
    for z in heights:
        for a in th:
            pts.append([radius * np.cos(a), radius * np.sin(a), z])
            nrm.append([-np.cos(a), -np.sin(a), 0.0])
    return np.array(pts), np.array(nrm)


def square_peg(half=0.0395, heights=(0.0, 0.02), offsets=(-0.02, 0.02)):
    """Square peg along z in a square hole: points on the four side faces, face normals."""
    pts, nrm = [], []
    for z in heights:
        for u in offsets:
            for sgn in (1.0, -1.0):
                pts.append([sgn * half, u, z])
                nrm.append([-sgn, 0.0, 0.0])
                pts.append([u, sgn * half, z])
                nrm.append([0.0, -sgn, 0.0])
    return np.array(pts), np.array(nrm)


def box_on_plane(a=0.1, b=0.06):
    """Box resting on the plane z = 0: the four bottom corners, normals +z."""
    pts = np.array([[a, b, 0.0], [-a, b, 0.0], [-a, -b, 0.0], [a, -b, 0.0]])
    return pts, np.tile([0.0, 0.0, 1.0], (4, 1))


def ball_in_socket(center=(0.1, -0.2, 0.3), radius=0.02):
    """Ball in a spherical socket: normals through the centre from several directions."""
    d = np.array([[1, 0, 0], [0, 1, 0], [0, 0, 1], [1, 1, 1], [-1, 0.5, 0.2]], dtype=float)
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    c = np.asarray(center)
    return c + radius * d, -d


def rotation_about(point, axis):
    """Unit twist of a rotation about the line through ``point`` along ``axis``."""
    w = np.asarray(axis, dtype=float)
    w = w / np.linalg.norm(w)
    return np.concatenate([-np.cross(w, point), w])


def same_span(A, B, atol=1e-9):
    """Column spans of A and B are equal (compared through orthogonal projectors)."""
    def proj(X):
        if X.shape[1] == 0:
            return np.zeros((X.shape[0], X.shape[0]))
        Q, s, _ = np.linalg.svd(X, full_matrices=False)
        Q = Q[:, s > 1e-10 * s[0]]
        return Q @ Q.T

    return np.allclose(proj(A), proj(B), atol=atol)


def rigid(rotvec, p):
    return se3.make_pose(Rotation.from_rotvec(rotvec).as_matrix(), p)


def transform_set(H_CD, pts, nrm):
    """The contact set given in D, expressed in C."""
    R, p = H_CD[:3, :3], H_CD[:3, 3]
    return pts @ R.T + p, nrm @ R.T


def unit_map(s):
    """Twists (v, w) in m/s, rad/s -> in (s * unit)/s, rad/s."""
    return np.diag([s, s, s, 1.0, 1.0, 1.0])


def point_mass_inertia(masses, points):
    """6x6 mass matrix from point masses: 0.5 t^T M t = sum 0.5 m_k |v + w x p_k|^2."""
    M = np.zeros((6, 6))
    for m, p in zip(masses, points):
        J = np.zeros((3, 6))  # point velocity = J @ t
        J[:, :3] = np.eye(3)
        for i in range(3):  # column i of w -> e_i x p
            J[:, 3 + i] = np.cross(np.eye(3)[i], p)
        M += m * J.T @ J
    return M


# ------------------------------------------------------------- wrenches


def test_contact_wrenches_are_unit_normal_forces():
    rng = np.random.default_rng(0)
    pts = rng.normal(size=(7, 3))
    nrm = rng.normal(size=(7, 3))
    W = contact_wrenches(pts, nrm)
    assert W.shape == (6, 7)
    n_unit = nrm / np.linalg.norm(nrm, axis=1, keepdims=True)
    for i in range(7):
        f = n_unit[i]
        m = np.array(
            [
                pts[i, 1] * f[2] - pts[i, 2] * f[1],
                pts[i, 2] * f[0] - pts[i, 0] * f[2],
                pts[i, 0] * f[1] - pts[i, 1] * f[0],
            ]
        )
        np.testing.assert_allclose(W[:, i], np.concatenate([f, m]), atol=1e-14)
    # power of a twist with a contact wrench = normal velocity of the contact point
    t = rng.normal(size=6)
    v_pts = t[:3] + np.cross(t[3:], pts)
    np.testing.assert_allclose(t @ W, np.sum(v_pts * n_unit, axis=1), atol=1e-12)


def test_contact_wrenches_transform_with_wrench_adjoint():
    rng = np.random.default_rng(1)
    pts, nrm = rng.normal(size=(5, 3)), rng.normal(size=(5, 3))
    H_CD = rigid([0.3, -1.1, 0.7], [0.5, 0.2, -0.4])
    W_D = contact_wrenches(pts, nrm)
    W_C = contact_wrenches(*transform_set(H_CD, pts, nrm))
    np.testing.assert_allclose(se3.wrench_adjoint(H_CD) @ W_D, W_C, atol=1e-12)


# ------------------------------------------------------------- analytic free motions


def test_round_peg_in_round_hole_translates_and_rotates_about_axis():
    cs = contact_spaces(*round_peg())
    assert cs.dim == 2 and cs.rank == 4
    assert cs.T.shape == (6, 2) and cs.W.shape == (6, 4)
    assert same_span(cs.T, np.stack([VZ, WZ], axis=1))
    assert same_span(cs.W, np.stack([VX, VY, WX, WY], axis=1))  # Fx, Fy, Mx, My


def test_round_peg_off_origin_axis():
    # axis along x through (0, 0.2, 0.1): twist space = translation along x, rotation about that line
    pts, nrm = round_peg()
    H = rigid([0.0, np.pi / 2, 0.0], [0.0, 0.2, 0.1])  # z axis -> x axis
    T = twist_space(*transform_set(H, pts, nrm))
    assert T.shape == (6, 2)
    assert same_span(T, np.stack([VX, rotation_about([0.0, 0.2, 0.1], [1, 0, 0])], axis=1))


def test_round_peg_with_one_height_is_more_free():
    # a single ring of contacts cannot stop tilting: only Fx, Fy remain
    pts, nrm = round_peg(heights=(0.0,))
    assert twist_space(pts, nrm).shape == (6, 4)


def test_square_peg_in_square_hole_only_translates_along_axis():
    cs = contact_spaces(*square_peg())
    assert cs.dim == 1 and cs.rank == 5
    assert same_span(cs.T, VZ[:, None])


def test_box_on_plane():
    cs = contact_spaces(*box_on_plane())
    assert cs.dim == 3
    assert same_span(cs.T, np.stack([VX, VY, WZ], axis=1))
    assert same_span(cs.W, np.stack([VZ, WX, WY], axis=1))  # Fz, Mx, My


def test_ball_in_socket_rotates_about_centre():
    c = np.array([0.1, -0.2, 0.3])
    T = twist_space(*ball_in_socket(center=c))
    assert T.shape == (6, 3)
    expected = np.stack([rotation_about(c, e) for e in np.eye(3)], axis=1)
    assert same_span(T, expected)


def test_single_point_contact_has_five_free_directions():
    p, n = np.array([[0.3, -0.1, 0.2]]), np.array([[0.0, 0.6, 0.8]])
    cs = contact_spaces(p, n)
    assert cs.dim == 5 and cs.length_scale == 0.0
    assert np.allclose(contact_wrenches(p, n).T @ cs.T, 0.0, atol=TOL)


def test_wrench_lines_not_points_count():
    # two coaxial opposite contacts on one line: one wrench line, 5 free directions
    p = np.array([[0.0, 0.0, 0.0], [0.0, 0.0, 0.05]])
    n = np.array([[0.0, 0.0, 1.0], [0.0, 0.0, -1.0]])
    assert twist_space(p, n).shape == (6, 5)
    # three contacts along the same line of action: still one
    p3 = np.array([[0.1, 0.2, z] for z in (0.0, 0.3, -0.7)])
    assert twist_space(p3, np.tile([0.0, 0.0, 1.0], (3, 1))).shape == (6, 5)
    # the same contact repeated: one
    assert twist_space(np.tile([[1.0, 2.0, 3.0]], (4, 1)), np.tile([[0.0, 1.0, 0.0]], (4, 1))).shape == (6, 5)
    # two parallel normals on different lines: force and a moment, 4 free
    p2 = np.array([[0.0, 0.0, 0.0], [0.1, 0.0, 0.0]])
    assert twist_space(p2, np.tile([0.0, 0.0, 1.0], (2, 1))).shape == (6, 4)
    # two non-parallel normals through one point: 4 free
    assert twist_space(np.zeros((2, 3)), np.array([[1.0, 0, 0], [0, 1.0, 0]])).shape == (6, 4)


def test_generic_contacts_remove_one_freedom_each():
    rng = np.random.default_rng(2)
    for K in range(0, 9):
        pts, nrm = rng.uniform(-0.1, 0.1, size=(K, 3)), rng.normal(size=(K, 3))
        cs = contact_spaces(pts, nrm)
        assert cs.rank == min(K, 6)
        assert cs.T.shape == (6, 6 - min(K, 6))


def test_empty_contact_set_is_free():
    for pts, nrm in [(np.zeros((0, 3)), np.zeros((0, 3))), ([], [])]:
        cs = contact_spaces(pts, nrm)
        assert cs.rank == 0 and cs.dim == 6
        np.testing.assert_array_equal(cs.T, np.eye(6))
        assert cs.W.shape == (6, 0)
        assert contact_wrenches(pts, nrm).shape == (6, 0)
    np.testing.assert_allclose(twist_filter(np.eye(6)), np.eye(6), atol=1e-14)


def test_sign_and_length_of_normals_do_not_matter():
    pts, nrm = square_peg()
    T1 = twist_space(pts, nrm)
    scale = np.linspace(0.1, 7.0, len(nrm))[:, None] * np.where(np.arange(len(nrm)) % 2, 1, -1)[:, None]
    T2 = twist_space(pts, nrm * scale)
    assert same_span(T1, T2)


def test_bases_are_orthonormal_and_complementary():
    for pts, nrm in [round_peg(), square_peg(), box_on_plane(), ball_in_socket()]:
        cs = contact_spaces(pts, nrm)
        np.testing.assert_allclose(cs.T.T @ cs.T, np.eye(cs.dim), atol=1e-12)
        np.testing.assert_allclose(cs.W.T @ cs.W, np.eye(cs.rank), atol=1e-12)
        np.testing.assert_allclose(cs.T.T @ cs.W, 0.0, atol=1e-12)  # reciprocal bases
        assert np.linalg.matrix_rank(np.hstack([cs.W, cs.T])) == 6
        assert same_span(cs.W, contact_wrenches(pts, nrm))
        assert cs.singular_values.shape == (min(6, len(pts)),)
        assert np.all(np.diff(cs.singular_values) <= 0)
        np.testing.assert_allclose(wrench_space(pts, nrm), cs.W)
        np.testing.assert_allclose(twist_space(pts, nrm), cs.T)
        assert isinstance(cs, ContactSpaces)


def test_tolerance_decides_near_degenerate_sets():
    # round peg whose radial normals are tilted by 1e-4 rad, alternating up/down:
    # nearly round, rank 5 at the default tolerance, rank 4 (round) at tol 1e-2
    pts, nrm = round_peg(n_around=12)
    tilt = 1e-4 * np.where(np.arange(len(nrm)) % 2, 1.0, -1.0)
    nrm = nrm + tilt[:, None] * np.array([0.0, 0.0, 1.0])
    assert twist_space(pts, nrm).shape[1] == 1  # s_5 / s_1 ~ 1.4e-4: a fifth constraint
    assert twist_space(pts, nrm, tol=1e-2).shape[1] == 2


# ------------------------------------------------------------- invariance


@pytest.mark.parametrize("make", [round_peg, square_peg, box_on_plane, ball_in_socket])
def test_dimension_invariant_to_unit_and_frame(make):
    pts, nrm = make()
    cs = contact_spaces(pts, nrm)
    # millimetres
    cs_mm = contact_spaces(pts * 1000.0, nrm)
    assert cs_mm.dim == cs.dim
    np.testing.assert_allclose(cs_mm.singular_values, cs.singular_values, atol=1e-12)
    assert same_span(cs_mm.T, unit_map(1000.0) @ cs.T, atol=1e-8)
    # a rigid motion far from the origin
    H_CD = rigid([0.4, 2.0, -0.9], [1.5, -3.0, 0.8])
    cs_C = contact_spaces(*transform_set(H_CD, pts, nrm))
    assert cs_C.dim == cs.dim
    np.testing.assert_allclose(cs_C.singular_values, cs.singular_values, atol=1e-12)
    assert same_span(cs_C.T, se3.adjoint(H_CD) @ cs.T, atol=1e-8)
    assert same_span(cs_C.W, se3.wrench_adjoint(H_CD) @ cs.W, atol=1e-8)
    # both at once, in millimetres
    H_mm = H_CD.copy()
    H_mm[:3, 3] *= 1000.0
    pts_C, nrm_C = transform_set(H_mm, pts * 1000.0, nrm)
    assert twist_space(pts_C, nrm_C).shape[1] == cs.dim


def test_raw_svd_would_depend_on_the_unit():
    # why the rank is decided on normalised wrenches: in a large unit the moments
    # of a small part look like noise next to its forces, in a small unit the forces do
    pts, nrm = box_on_plane(a=0.01, b=0.01)
    for s in (1e-6, 1e-3, 1.0, 1e3, 1e6, 1e9):
        assert twist_space(pts * s, nrm).shape[1] == 3
    sv = np.linalg.svd(contact_wrenches(pts * 1e-6, nrm), compute_uv=False)
    assert sv[1] < 1e-6 * sv[0]  # a naive relative threshold would miss two constraints


coord = st.integers(-20, 20).map(lambda i: 0.01 * i)  # points on a 1 cm grid
normal_c = st.integers(-2, 2).map(float)


@st.composite
def contact_sets(draw):
    K = draw(st.integers(0, 8))
    pts = np.array([[draw(coord) for _ in range(3)] for _ in range(K)]).reshape(K, 3)
    nrm = []
    for _ in range(K):
        n = [draw(normal_c) for _ in range(3)]
        if not any(n):
            n[draw(st.integers(0, 2))] = 1.0
        nrm.append(n)
    return pts, np.array(nrm).reshape(K, 3)


@SETTINGS
@given(
    cset=contact_sets(),
    rotvec=st.lists(st.floats(-3.0, 3.0), min_size=3, max_size=3),
    shift=st.lists(st.floats(-2.0, 2.0), min_size=3, max_size=3),
    unit=st.sampled_from([1.0, 1000.0, 1e-3, 39.37]),
)
def test_random_sets_invariance_and_reciprocity(cset, rotvec, shift, unit):
    pts, nrm = cset
    cs = contact_spaces(pts, nrm)
    # reciprocity: zero power of every basis twist with every contact wrench
    assert np.allclose(contact_wrenches(pts, nrm).T @ cs.T, 0.0, atol=TOL)
    assert cs.T.shape == (6, 6 - cs.rank)
    # oracle for the rank on this well-scaled grid: numpy's default matrix_rank
    if len(pts):
        assert cs.rank == np.linalg.matrix_rank(contact_wrenches(pts, nrm))
    # the same set in another frame and unit
    H_CD = rigid(rotvec, shift)
    pts_C, nrm_C = transform_set(H_CD, pts, nrm)
    cs_C = contact_spaces(pts_C * unit, nrm_C)
    assert cs_C.dim == cs.dim
    T_mapped = unit_map(unit) @ se3.adjoint(H_CD) @ cs.T
    assert same_span(cs_C.T, T_mapped, atol=1e-7)
    assert np.allclose(contact_wrenches(pts_C * unit, nrm_C).T @ cs_C.T, 0.0, atol=1e-8 * max(unit, 1.0))


# ------------------------------------------------------------- twist filter


def _filters_for(T, M=None):
    P = twist_filter(T, M)
    C = constraint_filter(T, M)
    return P, C


@pytest.mark.parametrize("make", [round_peg, square_peg, box_on_plane, ball_in_socket])
def test_orthogonal_filter_is_projector_onto_twist_space(make):
    pts, nrm = make()
    T = twist_space(pts, nrm)
    P, C = _filters_for(T)
    np.testing.assert_allclose(P @ P, P, atol=1e-12)  # idempotent
    np.testing.assert_allclose(P, P.T, atol=1e-12)  # orthogonal
    np.testing.assert_allclose(P @ T, T, atol=1e-12)  # identity on span(T)
    assert np.linalg.matrix_rank(P, tol=1e-9) == T.shape[1]  # range is span(T)
    assert same_span(P, T)
    np.testing.assert_allclose(C, np.eye(6) - P, atol=1e-15)
    np.testing.assert_allclose(C @ T, 0.0, atol=1e-12)
    # filtered twists keep every contact: zero power with every contact wrench
    rng = np.random.default_rng(3)
    t = rng.normal(size=(6, 5))
    np.testing.assert_allclose(contact_wrenches(pts, nrm).T @ (P @ t), 0.0, atol=1e-12)
    # the orthogonal projector with a non-orthonormal basis of the same space is the same
    B = T @ rng.normal(size=(T.shape[1], T.shape[1]))
    np.testing.assert_allclose(twist_filter(B), P, atol=1e-9)


def _physical_inertia(rng):
    masses = rng.uniform(0.2, 2.0, size=6)
    points = rng.uniform(-0.15, 0.15, size=(6, 3)) + np.array([0.05, 0.0, 0.1])
    return point_mass_inertia(masses, points)


@pytest.mark.parametrize("make", [round_peg, square_peg, box_on_plane, ball_in_socket])
def test_mass_weighted_filter(make):
    rng = np.random.default_rng(4)
    M = _physical_inertia(rng)
    T = twist_space(*make())
    P, C = _filters_for(T, M)
    n = T.shape[1]
    np.testing.assert_allclose(P @ P, P, atol=1e-10)
    np.testing.assert_allclose(P @ T, T, atol=1e-10)
    assert np.linalg.matrix_rank(P, tol=1e-8) == n and same_span(P, T, atol=1e-8)
    np.testing.assert_allclose(M @ P, P.T @ M, atol=1e-10)  # self-adjoint in the M metric
    t = rng.normal(size=(6, 8))
    t_par, t_perp = P @ t, C @ t
    np.testing.assert_allclose(t_perp.T @ M @ t_par, 0.0, atol=1e-10)  # M-orthogonal split
    np.testing.assert_allclose(t_perp.T @ M @ T, 0.0, atol=1e-10)
    # oracle: P t is the twist in span(T) nearest to t in kinetic energy
    Lm = scipy.linalg.cholesky(M, lower=False)  # M = Lm^T Lm
    a, *_ = scipy.linalg.lstsq(Lm @ T, Lm @ t)
    np.testing.assert_allclose(T @ a, t_par, atol=1e-10)


def test_mass_weighted_filter_is_frame_and_unit_covariant():
    rng = np.random.default_rng(5)
    M_D = _physical_inertia(rng)
    pts, nrm = square_peg()
    T_D = twist_space(pts, nrm)
    P_D = twist_filter(T_D, M_D)
    H_CD = rigid([0.5, -0.3, 1.2], [0.4, 0.9, -0.6])
    unit = 1000.0
    A = unit_map(unit) @ se3.adjoint(H_CD)  # twists in D, SI -> twists in C, mm
    A_inv = np.linalg.inv(A)
    M_C = A_inv.T @ M_D @ A_inv  # same kinetic energy in both descriptions
    pts_C, nrm_C = transform_set(H_CD, pts, nrm)
    T_C = twist_space(pts_C * unit, nrm_C)
    P_C = twist_filter(T_C, M_C)
    np.testing.assert_allclose(P_C, A @ P_D @ A_inv, atol=1e-8 * unit)
    # the unweighted projector is not covariant (the Euclidean metric mixes m/s and rad/s)
    assert not np.allclose(twist_filter(T_C), A @ twist_filter(T_D) @ A_inv, atol=1e-3)


def test_constraint_based_propagation_round_peg():
    # Publication 3, eq. 25: a round peg pushing its hole sideways while rotating
    # about the hole axis moves the hole only sideways; the rotation is free.
    pts, nrm = round_peg()
    T = twist_space(pts, nrm)
    t_k = np.array([0.0, 0.01, 0.002, 0.0, 0.0, 0.1])  # y push, z slide, z spin
    C = constraint_filter(T)
    np.testing.assert_allclose(C @ t_k, [0.0, 0.01, 0.0, 0.0, 0.0, 0.0], atol=1e-12)
    # with a mass matrix that is axially symmetric about the peg axis, the same
    M = point_mass_inertia([1.0] * 4, [[0.1, 0, 0.05], [-0.1, 0, 0.05], [0, 0.1, 0.05], [0, -0.1, 0.05]])
    np.testing.assert_allclose(constraint_filter(T, M) @ t_k, [0.0, 0.01, 0.0, 0.0, 0.0, 0.0], atol=1e-12)


def test_filter_with_no_free_direction_and_full_freedom():
    T0 = np.zeros((6, 0))
    np.testing.assert_array_equal(twist_filter(T0), np.zeros((6, 6)))
    np.testing.assert_array_equal(constraint_filter(T0, np.eye(6)), np.eye(6))
    M = _physical_inertia(np.random.default_rng(6))
    np.testing.assert_allclose(twist_filter(np.eye(6), M), np.eye(6), atol=1e-10)


# ------------------------------------------------------------- validation


def test_bad_inputs_raise():
    pts, nrm = box_on_plane()
    with pytest.raises(ValueError, match=r"points must have shape \(K, 3\)"):
        contact_spaces(pts[:, :2], nrm)
    with pytest.raises(ValueError, match=r"normals must have shape \(K, 3\)"):
        contact_wrenches(pts, nrm.ravel())
    with pytest.raises(ValueError, match="same number of rows"):
        twist_space(pts, nrm[:3])
    bad = nrm.copy()
    bad[2] = 0.0
    with pytest.raises(ValueError, match="zero normal at contact index 2"):
        twist_space(pts, bad)
    bad[2] = np.nan
    with pytest.raises(ValueError, match="finite"):
        wrench_space(pts, bad)
    p_nan = pts.copy()
    p_nan[0, 0] = np.inf
    with pytest.raises(ValueError, match="finite"):
        contact_wrenches(p_nan, nrm)
    for tol in (0.0, -1e-3, 1.0, np.nan):
        with pytest.raises(ValueError, match="tol"):
            contact_spaces(pts, nrm, tol=tol)


def test_bad_filter_inputs_raise():
    T = twist_space(*box_on_plane())
    with pytest.raises(ValueError, match=r"T must have shape \(6, n\)"):
        twist_filter(T.T)
    with pytest.raises(ValueError, match=r"M must have shape \(6, 6\)"):
        twist_filter(T, np.eye(3))
    A = np.eye(6)
    A[0, 1] = 0.5
    with pytest.raises(ValueError, match="not symmetric"):
        twist_filter(T, A)
    with pytest.raises(ValueError, match="not positive definite"):
        twist_filter(T, np.diag([1.0, 1, 1, 1, 1, -1]))
    with pytest.raises(ValueError, match="full column rank"):
        twist_filter(np.stack([VX, VX], axis=1), np.eye(6))
