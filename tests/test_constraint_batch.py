"""Batched twist spaces, contact sets and constraint-based propagation (issue 5) against the per-sample code.

Oracles: `contact_spaces` (SVD per set) for the batched twist spaces, a plain-numpy Gram matrix for the
`wrench_grams` kernel, `ContactModel.contact_set` and `reference.contact_set` (no culling) per pose for the
batched contact sets, and `ConstraintBased._propagate_reference` (one contact set and twist space per
sample, the unbatched reference) for `ConstraintBased.propagate`.
"""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from flexasm.contact import ContactModel, PointShell, VoxelMap, kernels, reference
from flexasm.contact.twist_space import (
    _NOISE_MARGIN,
    constraint_filter,
    constraint_filter_batch,
    contact_spaces,
    contact_spaces_batch,
)
from flexasm.estimation.moving import ConstraintBased, spatial_inertia
from flexasm.estimation.state_space import PoseState
from flexasm.estimation.tactile import ContactEvaluator
from flexasm.geometry import parts, se3
from flexasm.robot.interface import Measurement
from flexasm.robot.kinematics import RobotModel
from flexasm.sim.part_geoms import part_inertial

# ------------------------------------------------------------- (a) twist spaces of many contact sets


def _random_sets(rng):
    """Contact sets of every kind: empty, single, coincident, collinear, coplanar, analytic pegs, random."""
    sets = [(np.zeros((0, 3)), np.zeros((0, 3)))]
    unit = lambda a: a / np.linalg.norm(a, axis=-1, keepdims=True)  # noqa: E731
    sets.append((rng.normal(size=(1, 3)), rng.normal(size=(1, 3))))  # one contact: rank 1
    p = rng.normal(size=3)
    sets.append((np.repeat(p[None], 4, 0), rng.normal(size=(4, 3))))  # coincident points: rank <= 3
    for k in (2, 3, 7):  # points on a line, normals across it
        a, u = rng.normal(size=3), unit(rng.normal(size=3))
        sets.append((a + rng.uniform(-0.05, 0.05, (k, 1)) * u, rng.normal(size=(k, 3))))
        sets.append((a + rng.uniform(-0.05, 0.05, (k, 1)) * u, np.repeat(rng.normal(size=(1, 3)), k, 0)))
    for k in (3, 5, 12):  # points on a plane: with its normal (a box on a table, rank 3) and with any normal
        R = Rotation.random(random_state=rng).as_matrix()
        q = np.c_[rng.uniform(-0.1, 0.1, (k, 2)), np.zeros(k)] @ R.T + rng.normal(size=3)
        sets.append((q, np.repeat(R[:, 2][None], k, 0) * rng.choice([-1, 1], (k, 1))))
        sets.append((q, rng.normal(size=(k, 3))))
    th = np.linspace(0, 2 * np.pi, 8, endpoint=False)  # round peg in a round hole: rank 4
    ring = np.c_[0.02 * np.cos(th), 0.02 * np.sin(th), np.zeros(8)]
    peg = np.concatenate([ring, ring + [0, 0, 0.01]])
    sets.append((peg, -np.c_[np.cos(th), np.sin(th), np.zeros(8)][np.r_[0:8, 0:8]]))
    sets.append((peg * 1e3 + 500.0, sets[-1][1]))  # in mm, far from the origin
    for _ in range(12):
        k = int(rng.integers(1, 15))
        sets.append((rng.normal(scale=0.05, size=(k, 3)), rng.normal(size=(k, 3))))
    order = rng.permutation(len(sets))
    return [sets[i] for i in order]


def _flat(sets):
    P = np.concatenate([s[0] for s in sets])
    N = np.concatenate([s[1] for s in sets])
    return P, N, np.r_[0, np.cumsum([len(s[0]) for s in sets])]


def _spd(rng):
    A = rng.normal(size=(6, 6))
    return A @ A.T + 0.5 * np.eye(6)


@pytest.mark.parametrize("tol", [1e-6, 1e-3, 0.1])
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_batched_twist_spaces_equal_contact_spaces_set_by_set(tol, seed):
    rng = np.random.default_rng(seed)
    sets = _random_sets(rng)
    P, N, off = _flat(sets)
    batch = contact_spaces_batch(P, N, off, tol)
    M = _spd(rng)
    C_batch = batch.constraint_filter(M)
    C_eucl = batch.constraint_filter()
    assert batch.basis.shape == (len(sets), 6, 6)
    for i, (p, n) in enumerate(sets):
        ref = contact_spaces(p, n, tol)
        assert batch.rank[i] == ref.rank, i
        Q = batch.basis[i]
        assert np.allclose(Q.T @ Q, np.eye(6), atol=1e-12)
        T, W = batch.T(i), batch.W(i)
        assert T.shape == ref.T.shape and W.shape == ref.W.shape
        assert np.allclose(T @ T.T, ref.T @ ref.T.T, atol=1e-9), i  # same spaces
        assert np.allclose(W @ W.T, ref.W @ ref.W.T, atol=1e-9), i
        assert np.allclose(C_batch[i], constraint_filter(ref.T, M), atol=1e-9), i  # eq. 23-24
        assert np.allclose(C_eucl[i], constraint_filter(ref.T), atol=1e-9), i
        sv = ref.singular_values
        assert np.allclose(batch.singular_values[i, : sv.size], sv, rtol=0, atol=1e-7 * max(sv.max(initial=0), 1))
        assert np.all(batch.singular_values[i, sv.size:] == 0)
        assert batch.length_scale[i] == pytest.approx(ref.length_scale, rel=1e-12, abs=0)
        assert np.allclose(batch.centroid[i], ref.centroid, rtol=1e-12, atol=1e-14)
    assert (batch.rank == 0).sum() >= 1 and set(batch.rank.tolist()) >= {0, 1, 3, 4, 6}


def test_a_singular_value_at_the_tolerance_is_decided_as_contact_spaces_decides():
    """A set whose s_j / s_max is the tolerance itself: squaring could flip it, so contact_spaces decides."""
    rng = np.random.default_rng(5)
    p, n = rng.normal(size=(4, 3)), rng.normal(size=(4, 3))
    sv = contact_spaces(p, n, 0.5).singular_values
    for tol in (sv[2] / sv[0], np.nextafter(sv[2] / sv[0], 0), np.nextafter(sv[2] / sv[0], 1)):
        sets = [(p, n), (rng.normal(size=(9, 3)), rng.normal(size=(9, 3)))]
        batch = contact_spaces_batch(*_flat(sets), tol)
        ref = contact_spaces(p, n, tol)
        assert batch.rank[0] == ref.rank
        assert np.allclose(batch.T(0) @ batch.T(0).T, ref.T @ ref.T.T, atol=1e-9)


def test_no_sets_and_only_empty_sets():
    b = contact_spaces_batch(np.zeros((0, 3)), np.zeros((0, 3)), np.zeros(1, int))
    assert b.basis.shape == (0, 6, 6) and b.constraint_filter().shape == (0, 6, 6)
    b = contact_spaces_batch(np.zeros((0, 3)), np.zeros((0, 3)), np.zeros(4, int))
    assert np.array_equal(b.rank, np.zeros(3)) and np.array_equal(b.basis, np.broadcast_to(np.eye(6), (3, 6, 6)))
    assert np.allclose(b.constraint_filter(np.eye(6)), 0.0)  # everything free: nothing to compensate


@pytest.mark.parametrize("offsets", [[1, 3], [0, 2], [0, 3, 2, 3], [0.0, 3.0]])
def test_bad_offsets_raise(offsets):
    with pytest.raises(ValueError, match="offsets"):
        contact_spaces_batch(np.zeros((3, 3)), np.ones((3, 3)), np.asarray(offsets))


def test_wrench_grams_kernel_against_numpy():
    rng = np.random.default_rng(3)
    sets = _random_sets(rng)
    P, N, off = _flat(sets)
    N = N / np.linalg.norm(N, axis=1, keepdims=True)
    tol = 1e-6
    c, L, maxabs, floor, G = kernels.wrench_grams(P, N, off, tol, _NOISE_MARGIN)
    for i in range(len(sets)):
        p, n = P[off[i]:off[i + 1]], N[off[i]:off[i + 1]]
        if len(p) == 0:
            assert L[i] == 0 and np.all(G[i] == 0)
            continue
        ci = p.mean(axis=0)
        Li = np.sqrt(np.mean(np.sum((p - ci) ** 2, axis=1)))
        fl = _NOISE_MARGIN * np.finfo(float).eps * np.abs(p).max() / tol
        moments = np.cross(p - ci, n) / Li if Li > fl else np.zeros_like(n)
        Wn = np.c_[n, moments].T
        assert np.allclose(c[i], ci, rtol=1e-13, atol=1e-15) and L[i] == pytest.approx(Li, rel=1e-12, abs=1e-300)
        assert maxabs[i] == np.abs(p).max() and floor[i] == pytest.approx(fl, rel=1e-15)
        assert np.allclose(G[i], Wn @ Wn.T, rtol=1e-12, atol=1e-12 * len(p))


def test_constraint_filter_batch_takes_one_weight_per_set():
    rng = np.random.default_rng(4)
    sets = _random_sets(rng)[:6]
    batch = contact_spaces_batch(*_flat(sets), 1e-3)
    Ms = np.array([_spd(rng) for _ in sets])
    C = constraint_filter_batch(batch.basis, batch.dim, Ms)
    for i in range(len(sets)):
        assert np.allclose(C[i], constraint_filter(batch.T(i), Ms[i]), atol=1e-10)
    with pytest.raises(ValueError, match="M must"):
        constraint_filter_batch(batch.basis, batch.dim, Ms[:2])


# ------------------------------------------------------------- (b) contact sets of many poses


@pytest.fixture(scope="module")
def round_model():
    hole = parts.round_hole()
    return hole, ContactModel(VoxelMap.from_part(hole, resolution=1e-3), PointShell.from_part(parts.round_peg()))


def _poses_near_contact(n, seed):
    """The round peg half inserted, shifted and tilted about the centred pose: touching, pressed, free."""
    rng = np.random.default_rng(seed)
    X = rng.normal(0.0, [3e-4, 3e-4, 2e-3, 5e-3, 5e-3, 5e-3], size=(n, 6))
    R = Rotation.from_euler("ZYX", X[:, 3:]).as_matrix()
    return np.array([se3.make_pose(R[i], X[i, :3] + [0.0, 0.0, -0.03]) for i in range(n)])


@pytest.mark.parametrize("n, band", [(50, 3e-4), (50, None), (5, 3e-4), (20, 0.0)])
def test_batched_contact_sets_equal_contact_set_per_pose(round_model, n, band):
    _, model = round_model
    H = _poses_near_contact(n, seed=n)
    points, normals, depth, offsets = model.contact_sets(H, band=band)
    assert offsets.shape == (n + 1,) and offsets[0] == 0 and offsets[-1] == len(points) == len(depth)
    sizes = np.diff(offsets)
    assert sizes.max() > 0
    b = model.d_t if band is None else band
    vm, ps = model.voxelmap, model.pointshell
    for i in range(n):
        p, nn, d = model.contact_set(H[i], band=band)
        sl = slice(offsets[i], offsets[i + 1])
        assert np.array_equal(points[sl], p) and np.array_equal(normals[sl], nn), i
        assert np.allclose(depth[sl], d, rtol=0, atol=1e-12), i
        assert np.all(depth[sl] > -b)
        if i < 5:  # and the plain-numpy reference, which culls nothing
            p_ref, _, d_ref = reference.contact_set(H[i], vm.values, vm.origin, vm.spacing, ps.points, ps.normals, b)
            assert np.array_equal(points[sl], p_ref) and np.allclose(depth[sl], d_ref, rtol=0, atol=1e-9)


def test_batched_contact_sets_of_free_poses_are_empty(round_model):
    _, model = round_model
    H = np.repeat(np.eye(4)[None], 20, 0)
    H[:, 2, 3] = 0.05  # 5 cm above the hole
    _, _, _, offsets = model.contact_sets(H)
    assert np.array_equal(offsets, np.zeros(21))


# ------------------------------------------------------------- (c) the batched propagation


Q0 = np.array([0.0, 0.9, 0.0, -1.3, 0.0, 0.9, 0.0])
H_AD = se3.make_pose(np.diag([1.0, -1.0, -1.0]), np.array([0.0, 0.0, 0.1]))


@pytest.mark.parametrize("t_D", [[0.01, 0.0, -0.01, 0.0, 0.0, 0.2], [-0.004, 0.006, -0.02, 0.1, -0.05, 0.0]])
def test_batched_propagation_equals_the_per_sample_reference(round_model, t_D):
    hole, model = round_model
    robot = RobotModel.iiwa14()
    mass, com, I = part_inertial(hole)
    H_CD = se3.make_pose(np.eye(3), np.array([0.0002, 0.0, -0.03]))
    ev = ContactEvaluator(robot, H_AD, robot.fk(Q0, H_AD) @ se3.inv(H_CD), PoseState(), model)
    t_D = np.asarray(t_D)
    dq = np.linalg.pinv(robot.body_jacobian(Q0, H_AD)) @ t_D
    m0 = Measurement(t=0.0, q=Q0, dq=dq, tau_ext=np.zeros(7))
    m1 = Measurement(t=0.002, q=Q0 + dq * 0.002, dq=dq, tau_ext=np.zeros(7))
    X = np.random.default_rng(1).normal(0, [2e-4, 2e-4, 2e-4, 3e-3, 3e-3, 3e-3], size=(40, 6))
    out = {}
    for name in ("propagate", "_propagate_reference"):
        prop = ConstraintBased(ev, np.full(6, 1e-5), spatial_inertia(mass, com, I))
        f = getattr(prop, name)
        f(X, m0, np.random.default_rng(7))
        out[name] = (f(X, m1, np.random.default_rng(7)), prop.n_compensated)
    (X_b, n_b), (X_r, n_r) = out["propagate"], out["_propagate_reference"]
    assert n_b == n_r and 5 <= n_b < len(X)  # some samples compensated, some not
    assert np.allclose(X_b, X_r, rtol=0, atol=1e-9)
    assert np.abs(X_b - X).max() > 1e-6


def test_a_compensation_twist_is_capped_at_the_held_parts_own_twist():
    """Eq. 25's factor grows without bound as C t turns orthogonal to w; a pushed part moves no faster than
    what pushes it (measured: samples thrown 0.1-0.5 m away without the cap)."""
    from flexasm.estimation.moving import TWIST_LENGTH, _capped

    t_D = np.array([0.01, 0.0, 0.0, 0.0, 0.0, 0.1])  # 10 mm/s and 0.1 rad/s
    norm = np.hypot(0.01, TWIST_LENGTH * 0.1)
    big, small = 100.0 * np.array([0.0, 0.01, 0.0, 0.0, 0.0, 0.0]), np.array([0.0, 0.005, 0.0, 0.0, 0.0, 0.0])
    out = _capped(np.stack([big, small]), t_D)
    assert np.isclose(np.linalg.norm(out[0]), norm) and np.allclose(out[0] / np.linalg.norm(out[0]), [0, 1, 0, 0, 0, 0])
    assert np.allclose(out[1], small)
