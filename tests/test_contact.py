"""Contact model (voxelmap + pointshell, eq. 3.18 and 3.19).

Oracles no one here wrote: libigl's winding-number signed distance for the
grid, analytic penetration depths and normals of boxes and cylinders,
MuJoCo's collision detection for the round peg in the round hole. The numba
kernels are compared with the plain-numpy reference (no culling) on random
near-contact poses.
"""

from __future__ import annotations

import logging
import math
import os
import pickle
from pathlib import Path

import igl
import mujoco
import numba
import numpy as np
import pytest
import trimesh

from flexasm.contact import ContactModel, ContactState, PointShell, VoxelMap, kernels, reference, threads
from flexasm.contact.automate_report import DEFAULT_ROOT, build as build_automate
from flexasm.errors import ConfigError, MeshError
from flexasm.geometry.parts import aluminium_profile, profile_fixture, round_hole, round_peg, translation
from flexasm.geometry.se3 import exp_so3
from flexasm.sim.part_geoms import add_part_geoms

K = 25000.0  # N/m, the default stiffness
MM = 1e-3


def rot_y(theta: float) -> np.ndarray:
    H = np.eye(4)
    H[:3, :3] = exp_so3(np.array([0.0, theta, 0.0]))
    return H


def peg_poses(rng, n, rim_share=0.5, rim_xy=3 * MM, rim_tilt=2.0, in_xy=0.3 * MM, in_tilt=0.5, depth=30 * MM):
    """Poses H_CD near the hole: half at the rim (z in +-3 mm), half inside (down to `depth`)."""
    H = np.tile(np.eye(4), (n, 1, 1))
    rim = rng.random(n) < rim_share
    tilt = np.deg2rad(np.where(rim, rim_tilt, in_tilt)) * rng.uniform(0, 1, n)
    axis = rng.normal(size=(n, 3))
    axis[:, 2] = 0.0
    axis /= np.linalg.norm(axis, axis=1, keepdims=True)
    yaw = np.c_[np.zeros((n, 2)), rng.uniform(-np.pi, np.pi, n)]
    H[:, :3, :3] = exp_so3(yaw) @ exp_so3(axis * tilt[:, None])
    ang = rng.uniform(0, 2 * np.pi, n)
    rad = np.where(rim, rng.uniform(0, rim_xy, n), rng.uniform(0, in_xy, n))
    H[:, 0, 3], H[:, 1, 3] = rad * np.cos(ang), rad * np.sin(ang)
    H[:, 2, 3] = np.where(rim, rng.uniform(-3 * MM, 3 * MM, n), rng.uniform(-depth, -1 * MM, n))
    return H


@pytest.fixture(scope="module")
def cache_dir(tmp_path_factory) -> Path:
    return tmp_path_factory.mktemp("voxelmaps")


@pytest.fixture(scope="module")
def round_model(cache_dir) -> ContactModel:
    # 1 mm voxels (Publication 4 Table 1): the MuJoCo comparison needs them at the rim
    vm = VoxelMap.from_part(round_hole(), 1 * MM, cache_dir=cache_dir)
    return ContactModel(vm, PointShell.from_part(round_peg(), 3 * MM))


@pytest.fixture(scope="module")
def profile_model(cache_dir) -> ContactModel:
    vm = VoxelMap.from_part(profile_fixture(), 2 * MM, cache_dir=cache_dir)  # coarse: kernel-vs-reference only
    return ContactModel(vm, PointShell.from_part(aluminium_profile(), 3.32 * MM))


def ref_query(model: ContactModel, H):
    vm, ps = model.voxelmap, model.pointshell
    return reference.query(H, vm.values, vm.origin, vm.spacing, ps.points, ps.normals, model.stiffness,
                           model.deepest_tol, model.application)


# --------------------------------------------------------------------------- kernels vs reference


def check_against_reference(model: ContactModel, H):
    res = model.query(H)
    d, w, q = ref_query(model, H)
    exact = d >= -model.cull_margin
    np.testing.assert_allclose(res.distance[exact], d[exact], rtol=0, atol=1e-9)
    # below the margin the kernel reports a bound: >= the true value, still below -margin
    assert np.all(res.distance[~exact] >= d[~exact] - 1e-9)
    assert np.all(res.distance[~exact] < -model.cull_margin)
    state = np.where(d < 0, 0, np.where(d <= model.d_t, 1, 2))
    np.testing.assert_array_equal(res.state, state)
    np.testing.assert_allclose(res.wrench_D, w, rtol=1e-7, atol=1e-6)
    np.testing.assert_allclose(res.deepest_point[exact], q[exact], rtol=0, atol=1e-9)
    return res, d


@pytest.mark.parametrize("application", ["deepest", "pressure"])
@pytest.mark.parametrize("which", ["round", "profile"])
def test_kernel_matches_reference(which, application, round_model, profile_model):
    model = round_model if which == "round" else profile_model
    model = ContactModel(model.voxelmap, model.pointshell, application=application)
    rng = np.random.default_rng(1)
    if which == "round":
        H = peg_poses(rng, 300)
    else:  # the profile at the fixture's entrance and inside it (0.5 mm clearance)
        H = peg_poses(rng, 300, in_xy=0.8 * MM, in_tilt=0.4, depth=90 * MM)
    res, d = check_against_reference(model, H)
    states = np.bincount(res.state, minlength=3)
    assert states[0] > 30 and states[1] > 30, states  # both sides of the contact decision are exercised
    n = len(model.pointshell)
    in_band = np.abs(d) <= model.d_t
    assert in_band.sum() > 100
    # culling skipped most points, also for poses within the band, without changing the result (checked above)
    assert np.median(res.evaluated[in_band]) < 0.5 * n


def test_culling_exact_within_a_wider_margin(round_model):
    """With cull_margin = d_t the free distances down to -d_t are exact too."""
    wide = ContactModel(round_model.voxelmap, round_model.pointshell, cull_margin=2 * MM)
    H = peg_poses(np.random.default_rng(2), 200)
    res = wide.query(H)
    d, _, _ = ref_query(wide, H)
    sel = d >= -2 * MM
    np.testing.assert_allclose(res.distance[sel], d[sel], atol=1e-9)
    assert np.all(res.evaluated < len(wide.pointshell))


def test_serial_parallel_and_thread_counts_agree(round_model):
    H = peg_poses(np.random.default_rng(3), 64)
    before = numba.get_num_threads()
    with threads(1):
        assert numba.get_num_threads() == 1
        a = round_model.query(H)
    assert numba.get_num_threads() == before
    with threads(numba.config.NUMBA_NUM_THREADS):
        b = round_model.query(H)
    small = [round_model.query(H[i:i + 5]) for i in range(0, 15, 5)]  # < 16 poses: the serial kernel
    np.testing.assert_array_equal(a.distance, b.distance)
    np.testing.assert_array_equal(a.wrench_D, b.wrench_D)
    np.testing.assert_array_equal(np.concatenate([s.distance for s in small]), a.distance[:15])
    one = round_model.query(H[0])  # a single (4, 4): no leading axis
    assert one.distance.shape == () and one.wrench_D.shape == (6,) and one.deepest_point.shape == (3,)
    assert one.distance == a.distance[0]


def test_sdf_lookup_matches_reference(round_model):
    vm = round_model.voxelmap
    rng = np.random.default_rng(4)
    lo, hi = vm.bounds
    P = rng.uniform(lo - 10 * MM, hi + 10 * MM, size=(5000, 3))  # some outside the grid
    np.testing.assert_allclose(vm.distance(P), reference.sdf(vm.values, vm.origin, vm.spacing, P), atol=1e-9)
    outside = np.any((P < lo) | (P > hi), axis=1)
    assert outside.any() and np.all(vm.distance(P[outside]) < -vm.band + 1e-9)  # "far outside", a bound


def test_kernel_arguments_are_built_once_and_read_only(round_model):
    """The voxel map's `Grid` is made once, a view of its values; a pickled map leaves it out and answers the
    same; the settings the model's kernel tuples hold cannot be changed behind them."""
    vm = round_model.voxelmap
    assert vm.kernel_grid is vm.kernel_grid and np.shares_memory(vm.kernel_grid.values, vm.values)
    assert (vm.kernel_grid.n0, vm.kernel_grid.n1, vm.kernel_grid.n2) == vm.shape
    P = np.random.default_rng(6).uniform(*vm.bounds, size=(100, 3))
    copy = pickle.loads(pickle.dumps(vm))
    assert "kernel_grid" not in copy.__dict__
    np.testing.assert_array_equal(copy.distance(P), vm.distance(P))
    for name in ("stiffness", "d_t", "cull_margin", "deepest_tol", "application"):
        with pytest.raises(AttributeError):
            setattr(round_model, name, getattr(round_model, name))


def test_contact_set_matches_reference(round_model):
    vm, ps = round_model.voxelmap, round_model.pointshell
    H = translation(0.3 * MM, 0, -10 * MM) @ rot_y(np.deg2rad(0.3))
    pts, nrm, depth = round_model.contact_set(H, band=0.5 * MM)
    rp, rn, rd = reference.contact_set(H, vm.values, vm.origin, vm.spacing, ps.points, ps.normals, 0.5 * MM)
    assert len(pts) > 20 and (depth > 0).any()
    np.testing.assert_allclose(pts, rp)
    np.testing.assert_allclose(nrm, rn)
    np.testing.assert_allclose(depth, rd, atol=1e-9)


def test_pose_check_and_thinning_kernels_match_reference():
    rng = np.random.default_rng(5)
    H = np.tile(np.eye(4), (50, 1, 1))
    H[:, :3, :3] = exp_so3(rng.normal(size=(50, 3)))
    for bad, value in ((7, np.nan), (3, 1.001), (11, -1.0)):
        G = H.copy()
        G[bad, 0, 0] = value
        assert kernels.first_bad_pose(G, 1e-6) == reference.first_bad_pose(G, 1e-6)
    G = H.copy()
    G[20, :3, :3] *= -1  # a reflection: orthonormal but det -1
    assert kernels.first_bad_pose(G, 1e-6) == reference.first_bad_pose(G, 1e-6) == (20, 2)
    assert kernels.first_bad_pose(H, 1e-6) == reference.first_bad_pose(H, 1e-6) == (-1, 0)
    cand = rng.uniform(0, 0.02, size=(3000, 3))
    np.testing.assert_array_equal(kernels.poisson_thin(cand, 1.5 * MM, cand.min(axis=0)),
                                  reference.poisson_thin(cand, 1.5 * MM))


# --------------------------------------------------------------------------- classify: the state alone


def bridge_poses(rng, n, depth=(20 * MM, 90 * MM), sigma=6 * MM, tilt_deg=0.0):
    """Candidates of a bridge test (Publication 2: Sigma_b = 6 mm) about true poses inserted `depth` deep:
    (true + Gaussian noise in x, y, z, most of them deep inside the walls, and their midpoints with the true pose)."""
    true = np.tile(np.eye(4), (n, 1, 1))
    true[:, 2, 3] = -rng.uniform(*depth, n)
    noisy = true.copy()
    noisy[:, :3, 3] += rng.normal(0.0, sigma, (n, 3))
    if tilt_deg:
        noisy[:, :3, :3] = exp_so3(rng.normal(0.0, np.deg2rad(tilt_deg), (n, 3)))
    mid = noisy.copy()
    mid[:, :3, 3] = 0.5 * (true[:, :3, 3] + noisy[:, :3, 3])
    mid[:, :3, :3] = exp_so3(0.5 * rng.normal(0.0, np.deg2rad(tilt_deg), (n, 3))) if tilt_deg else np.eye(3)
    return np.concatenate([noisy, mid])


def classify_poses(which, rng):
    """Near contact (rim, entrance, inserted) and bridge-test candidates (deep inside, midpoints)."""
    if which == "round":
        near = peg_poses(rng, 1000)
        deep = bridge_poses(rng, 500, depth=(5 * MM, 50 * MM), tilt_deg=0.5)
    else:
        near = peg_poses(rng, 1000, in_xy=0.8 * MM, in_tilt=0.4, depth=90 * MM)
        deep = bridge_poses(rng, 500, tilt_deg=0.3)
    return np.concatenate([near, deep])


@pytest.mark.parametrize("which", ["round", "profile"])
def test_classify_matches_reference_and_query(which, round_model, profile_model):
    """The state of every pose, from the early-exit kernel, equals the reference's (all points) and query's."""
    model = round_model if which == "round" else profile_model
    vm, ps = model.voxelmap, model.pointshell
    H = classify_poses(which, np.random.default_rng(11))
    state, evaluated = model._classify(H)
    ref = reference.classify(H, vm.values, vm.origin, vm.spacing, ps.points, model.d_t)
    np.testing.assert_array_equal(state, ref)
    res = model.query(H)
    np.testing.assert_array_equal(state, res.state)
    assert state.dtype == np.int8 and state.shape == (len(H),)
    counts = np.bincount(state, minlength=3)
    assert counts.min() > 150, counts  # every state well represented, INVALID deep ones included
    # early exit: an INVALID pose needs a small share of the points query looks up
    inv = state == ContactState.INVALID
    assert np.median(evaluated[inv]) < 0.25 * np.median(res.evaluated[inv])
    # each point at most once in phase 2, plus the representatives and the hints of phases 1 and 0
    assert np.all(evaluated <= len(ps) + ps.n_clusters + kernels.N_HINTS)


@pytest.mark.parametrize("which", ["round", "profile"])
def test_classify_matches_query_on_many_poses(which, round_model, profile_model):
    """Ten thousand more poses against query (cheap), in shuffled order (the search order adapts; the states
    must not), on 1 thread, on all, and in batches below the serial threshold."""
    model = round_model if which == "round" else profile_model
    rng = np.random.default_rng(12)
    H = np.concatenate([classify_poses(which, rng) for _ in range(5)])
    expected = model.query(H).state
    with threads(1):
        np.testing.assert_array_equal(model.classify(H), expected)
    perm = rng.permutation(len(H))
    with threads(numba.config.NUMBA_NUM_THREADS):
        np.testing.assert_array_equal(model.classify(H[perm]), expected[perm])
    small = np.concatenate([model.classify(H[i:i + 7]) for i in range(0, 700, 7)])
    np.testing.assert_array_equal(small, expected[:700])
    one = model.classify(H[0])
    assert one.shape == () and one == expected[0]


def test_classify_refuses_bad_poses(round_model):
    H = np.tile(np.eye(4), (3, 1, 1))
    H[1, 0, 0] = np.inf
    with pytest.raises(ConfigError, match=r"H_CD\[1\].*NaN"):
        round_model.classify(H)
    with pytest.raises(ConfigError, match="shape"):
        round_model.classify(np.zeros((0, 4, 4)))


# --------------------------------------------------------------------------- the data structures


def test_voxelmap_holds_libigl_winding_number_distances(round_model):
    vm = round_model.voxelmap
    mesh = round_hole().mesh
    rng = np.random.default_rng(6)
    idx = np.unravel_index(rng.integers(0, vm.n_voxels, 20000), vm.shape)
    P = vm.origin + vm.spacing * np.column_stack(idx)
    S = igl.signed_distance(P, np.asarray(mesh.vertices, float), np.asarray(mesh.faces, np.int64),
                            sign_type=igl.SIGNED_DISTANCE_TYPE_WINDING_NUMBER)[0]
    np.testing.assert_allclose(vm.values[idx], -S, atol=1e-7)  # positive inside; float32
    assert (vm.values > 0).any() and (vm.values < 0).any()
    assert 1.0 <= vm.lipschitz <= math.sqrt(3) * (1 + 1e-5)
    assert np.all(vm.bounds[0] <= mesh.bounds[0] - vm.band + 1e-12)
    assert np.all(vm.bounds[1] >= mesh.bounds[1] + vm.band - 1e-12)


def test_voxelmap_disk_cache(tmp_path, caplog):
    mesh = trimesh.creation.box((0.02, 0.03, 0.01))
    a = VoxelMap.from_mesh(mesh, 1 * MM, cache_dir=tmp_path)
    files = list(tmp_path.iterdir())
    assert len(files) == 1 and files[0].suffix == ".npz"  # no temp file left behind
    b = VoxelMap.from_mesh(mesh, 1 * MM, cache_dir=tmp_path)
    np.testing.assert_array_equal(a.values, b.values)
    assert b.build_seconds == a.build_seconds  # read back, not rebuilt
    c = VoxelMap.from_mesh(mesh, 1 * MM, band=10 * MM, cache_dir=tmp_path)  # another key
    assert c.shape != a.shape and len(list(tmp_path.iterdir())) == 2
    files[0].write_bytes(b"not an npz")
    with caplog.at_level(logging.WARNING):
        d = VoxelMap.from_mesh(mesh, 1 * MM, cache_dir=tmp_path)
    assert "unreadable" in caplog.text
    np.testing.assert_array_equal(a.values, d.values)


def test_pointshell_spacing_normals_and_clusters():
    profile = aluminium_profile()
    ps = PointShell.from_part(profile, 3.32 * MM)  # the spacing that gives Publication 2's 5666 points
    assert abs(len(ps) - 5666) <= 0.03 * 5666
    assert abs(len(ps) - profile.mesh.area / (3.32 * MM) ** 2) <= 0.02 * len(ps)
    np.testing.assert_allclose(np.linalg.norm(ps.normals, axis=1), 1.0)
    V, F = np.asarray(profile.mesh.vertices, float), np.asarray(profile.mesh.faces, np.int64)
    out = igl.winding_number(V, F, ps.points + 0.1 * MM * ps.normals)
    inside = igl.winding_number(V, F, ps.points - 0.1 * MM * ps.normals)
    assert np.mean(out < 0.5) > 0.99 and np.mean(inside > 0.5) > 0.99  # outward normals
    for k in range(ps.n_clusters):
        lo, hi = ps.cluster_leaves[k], ps.cluster_leaves[k + 1]
        p = ps.points[ps.leaf_start[lo]:ps.leaf_start[hi]]
        assert np.linalg.norm(p - ps.cluster_centres[k], axis=1).max() <= ps.cluster_radii[k] + 1e-12
    for leaf in range(ps.n_leaves):
        p = ps.points[ps.leaf_start[leaf]:ps.leaf_start[leaf + 1]]
        assert len(p) <= 8 and np.linalg.norm(p - ps.leaf_centres[leaf], axis=1).max() <= ps.leaf_radii[leaf] + 1e-12
    again = PointShell.from_part(profile, 3.32 * MM)  # fixed seed: same shell
    np.testing.assert_array_equal(again.points, ps.points)


# --------------------------------------------------------------------------- analytic geometry


@pytest.fixture(scope="module")
def slab(cache_dir) -> VoxelMap:
    """A 60 x 60 x 30 mm block with its top face at z = 0 of C; 1 mm voxels."""
    return VoxelMap.from_mesh(trimesh.creation.box((0.06, 0.06, 0.03), translation(0, 0, -0.015)), 1 * MM,
                              cache_dir=cache_dir)


def angle_deg(a, b) -> float:
    return math.degrees(math.acos(np.clip(np.dot(a, b) / np.linalg.norm(a) / np.linalg.norm(b), -1, 1)))


@pytest.mark.parametrize("centre_mm", [(0.0, 0.0), (10.0, 5.0)])
def test_box_pressed_flat_into_a_face(slab, centre_mm):
    """A 20 x 20 x 10 mm box pressed 1 mm into the block's top: d = 1 mm, f = k d along +z, m = r_DQ x f."""
    cx, cy = centre_mm[0] * MM, centre_mm[1] * MM
    box = trimesh.creation.box((0.02, 0.02, 0.01), translation(cx, cy, 0.005))  # D at (0, 0, 0); bottom face z = 0
    model = ContactModel(slab, PointShell.from_mesh(box, 1 * MM))
    res = model.query(translation(0.003, -0.002, -1 * MM))
    assert abs(res.distance - 1 * MM) <= 0.5 * slab.spacing
    assert res.state == ContactState.CONTACT
    f, m = res.wrench_D[:3], res.wrench_D[3:]
    assert angle_deg(f, [0, 0, 1]) < 5.0  # pushes D up, out of C
    assert np.linalg.norm(f) == pytest.approx(K * res.distance)
    # the whole bottom face is equally deep: Q is its centroid
    np.testing.assert_allclose(res.deepest_point, [cx, cy, 0.0], atol=0.5 * MM)
    np.testing.assert_allclose(m, np.cross([cx, cy, 0.0], [0, 0, K * 1 * MM]), atol=0.015)
    deeper = model.query(translation(0, 0, -3 * MM))
    assert deeper.state == ContactState.INVALID  # d > d_t = 2 mm
    free = model.query(translation(0, 0, 0.5 * MM))
    assert free.state == ContactState.FREE and np.all(free.wrench_D == 0)
    for z, state in ((-1, ContactState.CONTACT), (-3, ContactState.INVALID), (0.5, ContactState.FREE), (300, 0)):
        assert model.classify(translation(0.003, -0.002, z * MM)) == state
    assert free.distance == pytest.approx(-0.5 * MM, abs=1e-6)  # within the culling margin: exact
    for z in (3, 6, 9, 30, 300):  # beyond the margin (some clusters kept, all leaves culled; all culled)
        far = model.query(translation(0, 0, z * MM))
        assert far.state == ContactState.FREE and -z * MM - 1e-9 <= far.distance < -model.cull_margin
        assert np.all(np.isfinite(far.deepest_point)) and np.all(far.wrench_D == 0)


def test_tilted_box_edge_contact(slab):
    theta = np.deg2rad(10.0)
    box = trimesh.creation.box((0.02, 0.02, 0.01), translation(0, 0, 0.005))
    model = ContactModel(slab, PointShell.from_mesh(box, 1 * MM))
    # Ry(theta) lowers the edge x = +10 mm by 10 sin(theta); put it 1 mm deep
    H = translation(0, 0, 0.01 * math.sin(theta) - 1 * MM) @ rot_y(theta)
    res = model.query(H)
    assert abs(res.distance - 1 * MM) <= 0.5 * slab.spacing
    f_C = H[:3, :3] @ res.wrench_D[:3]
    assert angle_deg(f_C, [0, 0, 1]) < 5.0  # buoyancy: the weighted normals of the immersed wedge sum to +z
    Q = res.deepest_point
    assert abs(Q[0] - 0.01) < 1 * MM and abs(Q[2]) < 1 * MM  # on the lowest edge
    np.testing.assert_allclose(res.wrench_D[3:], np.cross(Q, res.wrench_D[:3]), atol=1e-12)


def test_tilted_cylinder_rim_contact_moment(slab):
    """A 20 mm cylinder tilted 5 deg: its lowest rim point 1 mm deep carries f; m = r_DQ x f about D."""
    r, theta = 0.01, np.deg2rad(5.0)
    cyl = trimesh.creation.cylinder(radius=r, height=0.01, sections=128, transform=translation(0, 0, 0.005))
    model = ContactModel(slab, PointShell.from_mesh(cyl, 0.5 * MM))
    H = translation(0, 0, r * math.sin(theta) - 1 * MM) @ rot_y(theta)
    res = model.query(H)
    assert abs(res.distance - 1 * MM) <= 0.5 * slab.spacing
    f_dir_D = H[:3, :3].T @ [0, 0, 1]  # +z of C, in D
    assert angle_deg(res.wrench_D[:3], f_dir_D) < 5.0
    np.testing.assert_allclose(res.deepest_point, [r, 0, 0], atol=0.7 * MM)
    m_analytic = np.cross([r, 0, 0], K * 1 * MM * f_dir_D)  # (0, -0.25, 0) Nm, about D
    assert np.linalg.norm(m_analytic) == pytest.approx(0.25, rel=0.01)
    np.testing.assert_allclose(res.wrench_D[3:], m_analytic, atol=0.03)


def test_pressure_centre_of_a_face_half_over_an_edge(slab):
    """A 20 x 20 mm face pressed 1 mm onto the block, 15 of its 20 mm in x over the block (x in [15, 30] mm of C),
    tilted 0.2 deg so that its overhanging side is the lower. The block holds it up where they overlap:
    the pressure centre is the overlap's centroid (x = 22.5 mm, -2.5 mm in D), the deepest point lies
    at the block's edge; the force is the same either way."""
    box = trimesh.creation.box((0.02, 0.02, 0.01), translation(0, 0, 0.005))
    shell = PointShell.from_mesh(box, 1 * MM)
    H = translation(0.025, 0.0, -1 * MM) @ rot_y(np.deg2rad(0.2))
    deepest = ContactModel(slab, shell).query(H)
    pressure = ContactModel(slab, shell, application="pressure").query(H)
    np.testing.assert_allclose(pressure.wrench_D[:3], deepest.wrench_D[:3], atol=1e-12)
    assert pressure.distance == deepest.distance and pressure.state == ContactState.CONTACT
    assert deepest.deepest_point[0] > 2 * MM  # beside the block's edge (x = 30 mm of C, +5 mm in D)
    np.testing.assert_allclose(pressure.deepest_point[:2], [-2.5 * MM, 0.0], atol=0.7 * MM)
    for res in (deepest, pressure):
        np.testing.assert_allclose(res.wrench_D[3:], np.cross(res.deepest_point, res.wrench_D[:3]), atol=1e-12)
    free = ContactModel(slab, shell, application="pressure").query(translation(0.025, 0.0, 0.5 * MM))
    assert free.state == ContactState.FREE and np.all(free.wrench_D == 0)  # free: as before


def test_support_of_a_face_half_over_an_edge_is_the_overlap(slab):
    """The 20 x 20 mm face pressed 0.5 mm onto the block with 15 of its 20 mm over it: the penetrating points
    cover a 15 x 20 mm rectangle, whose covariance is diag(15^2, 20^2) / 12 mm^2 (a uniform rectangle); centred,
    20^2 / 12 both ways; free, none. The same with either point of application."""
    box = trimesh.creation.box((0.02, 0.02, 0.01), translation(0, 0, 0.005))
    shell = PointShell.from_mesh(box, 1 * MM)
    for application in ("deepest", "pressure"):
        model = ContactModel(slab, shell, application=application)
        S = model.query(translation(0.025, 0.0, -0.5 * MM)).support / MM**2
        np.testing.assert_allclose(np.diag(S), [15**2 / 12, 20**2 / 12, 0.0], atol=2.0)
        assert abs(S[0, 1]) < 1.0
        S = model.query(translation(0.0, 0.0, -0.5 * MM)).support / MM**2
        np.testing.assert_allclose(np.diag(S), [20**2 / 12, 20**2 / 12, 0.0], atol=2.0)
        S = model.query(np.stack([translation(0.0, 0.0, 0.5 * MM), translation(0.025, 0.0, -0.5 * MM)])).support
        assert np.all(S[0] == 0) and S[1, 0, 0] > 0


def test_box_pressed_into_a_cylinder_side(cache_dir):
    """A box face 1 mm inside a vertical 30 mm-radius cylinder: d = 1 mm, force radial (+x)."""
    cyl = trimesh.creation.cylinder(radius=0.03, height=0.04, sections=256, transform=translation(0, 0, -0.02))
    vm = VoxelMap.from_mesh(cyl, 1 * MM, cache_dir=cache_dir)
    box = trimesh.creation.box((0.01, 0.01, 0.01), translation(0.005, 0, 0))  # D at the centre of its -x face
    model = ContactModel(vm, PointShell.from_mesh(box, 0.5 * MM))
    res = model.query(translation(0.029, 0, -0.02))
    assert abs(res.distance - 1 * MM) <= 0.5 * vm.spacing
    assert angle_deg(res.wrench_D[:3], [1, 0, 0]) < 5.0
    assert abs(res.deepest_point[0]) < 1e-9 and abs(res.deepest_point[1]) < 1 * MM


# --------------------------------------------------------------------------- MuJoCo


def test_free_contact_decision_agrees_with_mujoco(round_model):
    hole, peg = round_hole(), round_peg()
    spec = mujoco.MjSpec()
    add_part_geoms(spec, spec.worldbody, hole)  # C = world
    body = spec.worldbody.add_body(name="peg")
    body.add_freejoint()
    add_part_geoms(spec, body, peg)  # D = the peg body's frame
    m = spec.compile()
    data = mujoco.MjData(m)
    H = peg_poses(np.random.default_rng(7), 1000)
    vps = round_model.query(H).distance
    mj_contact = np.zeros(len(H), dtype=bool)
    quat = np.zeros(4)
    for i, Hi in enumerate(H):
        data.qpos[:3] = Hi[:3, 3]
        mujoco.mju_mat2Quat(quat, Hi[:3, :3].flatten())
        data.qpos[3:7] = quat
        mujoco.mj_fwdPosition(m, data)
        mj_contact[i] = data.ncon > 0  # margin 0: contacts only at penetration (dist < 0)
    # Where the decisions may differ: MuJoCo's hole is a ring of 32 tangent boxes (up to 0.19 mm off the
    # circle at the joins), the point shell has 3 mm spacing (a tilted edge between points reads
    # ~0.05 mm shallow), and trilinear interpolation errs by up to ~h/3 at the sharp rim.
    tol = 0.2 * MM
    vps_contact = vps >= 0
    agree = (vps_contact == mj_contact) | (np.abs(vps) <= tol)
    assert 0.3 < vps_contact.mean() < 0.7 and 0.3 < mj_contact.mean() < 0.7
    assert agree.mean() >= 0.98, f"{agree.mean():.3f}; disagreeing |d| mm: {np.sort(np.abs(vps[~agree]) * 1e3)}"


# --------------------------------------------------------------------------- AutoMate meshes

AUTOMATE_DEFAULT = ["00014", "00016", "00213", "00649", "01125"]  # 5 quick ones; the rest: @slow, or the report


def _automate_ok(folder: Path):
    row = build_automate(folder)
    assert row["finite"] and row["state"] in ("FREE", "CONTACT"), row
    assert row["voxels"] > 0 and row["shell_points"] > 100


@pytest.mark.parametrize("name", AUTOMATE_DEFAULT)
def test_automate_pair_builds_and_answers(name):
    folder = DEFAULT_ROOT / name
    if not folder.exists():
        pytest.skip(f"AutoMate data not found at {folder}")
    _automate_ok(folder)


@pytest.mark.slow
@pytest.mark.skipif(not os.environ.get("FLEXASM_AUTOMATE_ALL"),
                    reason="all 100 take minutes: set FLEXASM_AUTOMATE_ALL=1 "
                    "(or run python -m flexasm.contact.automate_report)")
def test_every_automate_pair_builds_and_answers():
    from flexasm.contact.automate_report import assemblies

    for folder in assemblies():
        _automate_ok(folder)


# --------------------------------------------------------------------------- bad input


def test_bad_poses_are_refused_naming_the_pose(round_model):
    H = np.tile(np.eye(4), (5, 1, 1))
    H[3, 1, 2] = np.nan
    with pytest.raises(ConfigError, match=r"H_CD\[3\].*NaN"):
        round_model.query(H)
    H = np.tile(np.eye(4), (5, 1, 1))
    H[2, :3, :3] *= 1.01  # scaled, not rigid
    with pytest.raises(ConfigError, match=r"H_CD\[2\].*not a rigid transform"):
        round_model.query(H)
    H = np.tile(np.eye(4), (5, 1, 1))
    H[4, 3, 0] = 0.5
    with pytest.raises(ConfigError, match=r"H_CD\[4\]"):
        round_model.query(H)
    for shape in ((4, 3), (2, 3, 4), (0, 4, 4)):
        with pytest.raises(ConfigError, match="shape"):
            round_model.query(np.zeros(shape))
    with pytest.raises(ConfigError, match="one pose"):
        round_model.contact_set(np.tile(np.eye(4), (2, 1, 1)))


def test_impossible_parameters_are_refused(round_model):
    vm, ps = round_model.voxelmap, round_model.pointshell
    for kw in ({"stiffness": 0.0}, {"stiffness": -1.0}, {"d_t": 0.0}, {"d_t": float("nan")}, {"cull_margin": -1e-3}):
        with pytest.raises(ConfigError, match=list(kw)[0]):
            ContactModel(vm, ps, **kw)
    with pytest.raises(ConfigError, match="resolution"):
        VoxelMap.from_mesh(trimesh.creation.box((0.01, 0.01, 0.01)), 0.0, cache=False)
    with pytest.raises(ConfigError, match="spacing"):
        PointShell.from_mesh(trimesh.creation.box((0.01, 0.01, 0.01)), -1.0)
    with pytest.raises(ConfigError, match="voxelmap_C"):
        ContactModel(ps, ps)
    with pytest.raises(ConfigError, match="application"):
        ContactModel(vm, ps, application="centroid")


def test_coarse_resolution_warning(round_model, caplog):
    with caplog.at_level(logging.WARNING, logger="flexasm.contact.model"):
        ContactModel(round_model.voxelmap, round_model.pointshell, expected_clearance=0.1 * MM)
    assert "1 mm" in caplog.text and "0.1 mm" in caplog.text and "too coarse" in caplog.text
    caplog.clear()
    with caplog.at_level(logging.WARNING, logger="flexasm.contact.model"):
        ContactModel(round_model.voxelmap, round_model.pointshell, expected_clearance=0.5 * MM)
    assert caplog.text == ""


def test_open_meshes_refused_or_repaired(tmp_path, caplog):
    sphere = trimesh.creation.icosphere(subdivisions=3, radius=0.01)
    cap = sphere.triangles_center[:, 2] > 0.008
    open_mesh = trimesh.Trimesh(sphere.vertices, sphere.faces[~cap], process=False)  # a hole of > 16 edges
    with pytest.raises(MeshError, match="not watertight"):
        VoxelMap.from_mesh(open_mesh, 1 * MM, cache=False)
    with pytest.raises(MeshError, match="not watertight"):
        PointShell.from_mesh(open_mesh, 1 * MM)
    with caplog.at_level(logging.WARNING):
        vm = VoxelMap.from_mesh(open_mesh, 1 * MM, cache=False, allow_open=True)
    assert "allow_open" in caplog.text and not vm.watertight
    P = np.zeros((1, 3))  # the centre: still inside (winding number ~0.9), at libigl's distance to the open mesh
    S = igl.signed_distance(P, np.asarray(open_mesh.vertices, float), np.asarray(open_mesh.faces, np.int64),
                            sign_type=igl.SIGNED_DISTANCE_TYPE_WINDING_NUMBER)[0]
    assert S[0] < 0 and vm.distance(P)[0] == pytest.approx(-S[0], abs=1e-6)
    box = trimesh.creation.box((0.02, 0.02, 0.02))
    holed = trimesh.Trimesh(box.vertices, box.faces[1:], process=False)  # one triangle missing: repairable
    caplog.clear()
    with caplog.at_level(logging.WARNING):
        vm = VoxelMap.from_mesh(holed, 1 * MM, cache=False)
    assert "repaired" in caplog.text and vm.watertight
    assert vm.distance(np.zeros((1, 3)))[0] == pytest.approx(0.01, abs=1e-6)
