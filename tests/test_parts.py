"""Parts library: meshes, frames, collision geoms, fits; mesh loading and its errors.

Oracles: analytic volumes (the publications' dimensions written out here, not
taken from the code), point sampling against trimesh's inside test, and exact
box/circle geometry for the fits.
"""

from __future__ import annotations

import logging
import math
from pathlib import Path

import numpy as np
import pytest
import trimesh
from scipy.spatial import ConvexHull

from flexasm.errors import ConfigError, MeshError, UnknownNameError
from flexasm.geometry.mesh import load_mesh, mesh_hash
from flexasm.geometry.parts import (
    PARTS,
    CollisionGeom,
    Part,
    aluminium_profile,
    get_part,
    mesh_part,
    profile_fixture,
    round_hole,
    round_peg,
    square_peg,
    translation,
)

DATA = Path(__file__).resolve().parents[1] / ".." / "shared" / "data"
PLUG = DATA / "automate" / "00004" / "asset_plug.obj"

PEGS = ["aluminium_profile", "round_peg", "square_peg"]
HOLES = ["profile_fixture", "round_hole", "square_hole"]


@pytest.fixture(scope="module")
def parts() -> dict[str, Part]:
    return {name: get_part(name) for name in PARTS}


# --------------------------------------------------------------------------- analytic values


def union_area(rects) -> float:
    """Area of a union of axis-aligned rectangles by coordinate compression (exact)."""
    xs = sorted({x for (x0, _), (x1, _) in rects for x in (x0, x1)})
    ys = sorted({y for (_, y0), (_, y1) in rects for y in (y0, y1)})
    area = 0.0
    for i in range(len(xs) - 1):
        for j in range(len(ys) - 1):
            cx, cy = (xs[i] + xs[i + 1]) / 2, (ys[j] + ys[j + 1]) / 2
            if any(x0 < cx < x1 and y0 < cy < y1 for (x0, y0), (x1, y1) in rects):
                area += (xs[i + 1] - xs[i]) * (ys[j + 1] - ys[j])
    return area


def profile_rects_mm():
    """The brief's layout: core 19x19, 4 corner blocks [8, 20]^2, 2 lips per side."""
    r = [((-9.5, -9.5), (9.5, 9.5))]
    for sx in (-1, 1):
        for sy in (-1, 1):
            r.append(((min(8 * sx, 20 * sx), min(8 * sy, 20 * sy)), (max(8 * sx, 20 * sx), max(8 * sy, 20 * sy))))
    for a, b in ((4.1, 8.5), (-8.5, -4.1)):
        r += [((15.5, a), (20, b)), ((-20, a), (-15.5, b)), ((a, 15.5), (b, 20)), ((a, -20), (b, -15.5))]
    return r


def frustum(a1, a2, h):
    """Volume of a frustum between similar faces of areas a1, a2, height h."""
    return h / 3 * (a1 + math.sqrt(a1 * a2) + a2)


def test_profile_cross_section_area():
    # 19^2 + 4 (144 - 1.5^2) + 8 (4.5 * 4.4 - 4.5 * 0.5) = 1068.4 mm^2
    assert union_area(profile_rects_mm()) == pytest.approx(1068.4, abs=1e-9)


@pytest.mark.parametrize(
    "name, volume, rtol",
    [
        ("aluminium_profile", 1068.4e-6 * 0.200, 1e-9),
        # plate 120 x 120 x 15, two walls 15 x 80 x 100, two ridges 3 x 7.2 x 100 (mm)
        ("profile_fixture", 0.120 * 0.120 * 0.015 + 2 * 0.015 * 0.080 * 0.100 + 2 * 0.003 * 0.0072 * 0.100, 1e-9),
        # round: the ideal shape; the 128-gon mesh is 4e-4 smaller
        ("round_peg", math.pi * 0.03945**2 * 0.098 + frustum(math.pi * 0.03745**2, math.pi * 0.03945**2, 0.002), 1e-3),
        ("square_peg", 0.0798**2 * 0.098 + frustum(0.0758**2, 0.0798**2, 0.002), 1e-9),
        ("round_hole", 0.140**2 * 0.080 - math.pi * 0.03955**2 * 0.060, 1e-3),
        ("square_hole", 0.140**2 * 0.080 - 0.080**2 * 0.060, 1e-9),
    ],
)
def test_volume_matches_analytic(parts, name, volume, rtol):
    part = parts[name]
    assert part.mesh.is_watertight
    assert part.mesh.is_winding_consistent
    assert len(part.mesh.split(only_watertight=False)) == 1  # a single body
    assert part.volume == pytest.approx(volume, rel=rtol)
    assert part.mass == pytest.approx(volume * 2700, rel=rtol)


def test_round_meshes_match_their_polygons_exactly(parts):
    n = 128
    inscribed = lambda r: n / 2 * r**2 * math.sin(2 * math.pi / n)  # polygon with vertices on r
    peg = inscribed(0.03945) * 0.098 + frustum(inscribed(0.03745), inscribed(0.03945), 0.002)
    assert parts["round_peg"].volume == pytest.approx(peg, rel=1e-9)
    circumscribed = n * 0.03955**2 * math.tan(math.pi / n)  # polygon with flats on R: the hole is never narrower
    assert parts["round_hole"].volume == pytest.approx(0.140**2 * 0.080 - circumscribed * 0.060, rel=1e-9)


def test_profile_cross_section_has_four_t_slots(parts):
    p = parts["aluminium_profile"]
    z = 0.1
    for ang in (0.0, np.pi / 2, np.pi, 3 * np.pi / 2):
        c, s = np.cos(ang), np.sin(ang)
        rot = lambda n, t: [n * c - t * s, n * s + t * c, z]
        solid = [rot(0.005, 0.0), rot(0.018, 0.006), rot(0.018, -0.006), rot(0.014, 0.0095), rot(0.0195, 0.0195)]
        empty = [rot(0.018, 0.0), rot(0.012, 0.0), rot(0.012, 0.0075), rot(0.012, -0.0075), rot(0.0215, 0.0)]
        assert inside(p.mesh, solid).all()  # core, lips, corner block
        assert not inside(p.mesh, empty).any()  # slot opening, cavity behind the lips, outside


def test_profile_collision_is_the_13_boxes(parts):
    p = parts["aluminium_profile"]
    assert len(p.collision) == 13 and all(g.type == "box" for g in p.collision)
    rects = sorted(
        (tuple(np.round((g.H_PG[:2, 3] - g.size[:2]) * 1e3, 9)), tuple(np.round((g.H_PG[:2, 3] + g.size[:2]) * 1e3, 9)))
        for g in p.collision
    )
    assert rects == sorted((tuple(map(float, a)), tuple(map(float, b))) for a, b in profile_rects_mm())


# --------------------------------------------------------------------------- frames


@pytest.mark.parametrize("name, length", [("aluminium_profile", 0.200), ("round_peg", 0.100), ("square_peg", 0.100)])
def test_peg_frame_is_D_at_the_bottom_face(parts, name, length):
    p = parts[name]
    assert p.kind == "peg"
    np.testing.assert_array_equal(p.frames["D"], np.eye(4))
    lo, hi = p.mesh.bounds
    assert lo[2] == pytest.approx(0.0, abs=1e-12) and hi[2] == pytest.approx(length, abs=1e-12)
    np.testing.assert_allclose(lo[:2], -hi[:2], atol=1e-12)  # axis through the origin
    assert p.mesh.contains([[0, 0, 0.3 * length]])[0]


@pytest.mark.parametrize("name, depth, size", [("profile_fixture", 0.100, 0.040), ("round_hole", 0.060, 0.0791),
                                               ("square_hole", 0.060, 0.0800)])
def test_hole_frame_is_C_at_the_entrance_and_T_at_the_bottom(parts, name, depth, size):
    p = parts[name]
    assert p.kind == "hole"
    np.testing.assert_array_equal(p.frames["C"], np.eye(4))
    T = np.eye(4)
    T[2, 3] = -depth
    np.testing.assert_array_equal(p.frames["T"], T)
    assert p.mesh.bounds[1][2] == pytest.approx(0.0, abs=1e-12)  # the top surface is z = 0
    # the hole is empty from the entrance to T, and solid below T
    z = np.linspace(-depth + 1e-4, -1e-4, 7)
    assert not p.mesh.contains(np.column_stack([np.zeros(7), np.zeros(7), z])).any()
    assert not p.mesh.contains([[0.3 * size, 0.3 * size, -depth / 2], [-0.3 * size, 0.3 * size, -depth / 2]]).any()
    assert p.mesh.contains([[0, 0, -depth - 1e-3]])[0]


# --------------------------------------------------------------------------- collision covers the solid


def inside(mesh, points, chunk=256):
    """(N,) bool by the generalised winding number (solid angles, Van Oosterom-Strackee).

    Exact for closed meshes and vectorised: trimesh's ray test without embree
    takes ~2 ms a point on a 5k-face mesh.
    """
    tri = np.asarray(mesh.triangles)  # (F, 3, 3)
    points = np.asarray(points, float)
    out = np.empty(len(points), dtype=bool)
    for s in range(0, len(points), chunk):
        p = points[s:s + chunk, None, None, :]  # (k, 1, 1, 3)
        v = tri[None] - p  # (k, F, 3, 3)
        a, b, c = v[:, :, 0], v[:, :, 1], v[:, :, 2]
        la, lb, lc = (np.linalg.norm(x, axis=-1) for x in (a, b, c))
        det = np.einsum("kfi,kfi->kf", a, np.cross(b, c))
        den = la * lb * lc + np.einsum("kfi,kfi->kf", a, b) * lc + np.einsum("kfi,kfi->kf", b, c) * la \
            + np.einsum("kfi,kfi->kf", c, a) * lb
        w = np.arctan2(det, den).sum(axis=1) / (2 * np.pi)  # winding number
        out[s:s + chunk] = w > 0.5
    return out


def sample_in_mesh(mesh, n, rng, oversample=2.0):
    lo, hi = mesh.bounds
    pts = rng.uniform(lo, hi, size=(int(n * oversample), 3))
    pts = pts[inside(mesh, pts)]
    assert len(pts) >= n // 4
    return pts[:n]


def sample_in_geoms(part, n, rng):
    vols, samplers = [], []
    for g in part.collision:
        if g.type == "box":
            vols.append(8 * np.prod(g.size))
            samplers.append(lambda k, g=g: rng.uniform(-1, 1, (k, 3)) * g.size)
        elif g.type == "cylinder":
            r, h = g.size
            vols.append(math.pi * r * r * 2 * h)

            def cyl(k, r=r, h=h):
                rad, ang = r * np.sqrt(rng.uniform(size=k)), rng.uniform(0, 2 * np.pi, k)
                return np.column_stack([rad * np.cos(ang), rad * np.sin(ang), rng.uniform(-h, h, k)])

            samplers.append(cyl)
        else:
            hull = trimesh.convex.convex_hull(g.vertices)
            vols.append(hull.volume)

            def msh(k, hull=hull):
                lo, hi = hull.bounds
                p = rng.uniform(lo, hi, (k * 20, 3))
                eq = ConvexHull(hull.vertices).equations
                return p[np.all(p @ eq[:, :3].T + eq[:, 3] <= 0, axis=1)][:k]

            samplers.append(msh)
    vols = np.array(vols)
    counts = rng.multinomial(n, vols / vols.sum())
    out = []
    for g, k, s in zip(part.collision, counts, samplers):
        if k:
            p = s(k)
            out.append(p @ g.H_PG[:3, :3].T + g.H_PG[:3, 3])
    return np.vstack(out)


@pytest.mark.parametrize("name", list(PARTS))
def test_collision_geoms_cover_the_solid_and_only_it(parts, name):
    rng = np.random.default_rng(7)
    p = parts[name]
    in_mesh = sample_in_mesh(p.mesh, 4000, rng)
    assert p.collision_contains(in_mesh).mean() >= 0.99
    in_geoms = sample_in_geoms(p, 4000, rng)
    assert inside(p.mesh, in_geoms).mean() >= 0.99
    assert p.collision_note


def test_round_hole_collision_inscribed_radius_is_exactly_R(parts):
    p = parts["round_hole"]
    R, depth = 0.0791 / 2, 0.060
    walls = [g for g in p.collision if g.H_PG[2, 3] + g.size[2] > -depth + 1e-9]  # all but the floor
    assert len(walls) == 32 + 4 and len(p.collision) == 37
    dists = []
    for g in walls:
        assert g.type == "box"
        np.testing.assert_allclose(g.H_PG[2, :3], [0, 0, 1], atol=1e-12)  # rotated about z only
        assert g.H_PG[2, 3] + g.size[2] == pytest.approx(0.0, abs=1e-12)  # walls up to the top
        assert g.H_PG[2, 3] - g.size[2] == pytest.approx(-depth, abs=1e-12)  # and down to the floor
        o = -g.H_PG[:3, :3].T @ g.H_PG[:3, 3]  # the hole axis in the box frame
        dists.append(np.linalg.norm(np.maximum(np.abs(o[:2]) - np.asarray(g.size[:2]), 0.0)))
    # no geom reaches into the open cylinder of radius R - 1e-6; the closest ones touch R
    assert min(dists) >= R - 1e-6
    assert min(dists) == pytest.approx(R, abs=1e-12)
    # the gap at every angle is closed at R + 0.2 mm, at every height of the hole
    ang = np.linspace(0, 2 * np.pi, 3600, endpoint=False)
    for z in (-depth + 1e-4, -depth / 2, -1e-4):
        ring = lambda r: np.column_stack([r * np.cos(ang), r * np.sin(ang), np.full_like(ang, z)])
        assert p.collision_contains(ring(R + 0.2e-3)).all()
        assert not p.collision_contains(ring(R - 1e-6)).any()
        # the deviation at the joins is the documented one: R (1 / cos(pi / 32) - 1) = 0.19 mm
        dev = R * (1 / math.cos(math.pi / 32) - 1)
        assert not p.collision_contains(ring(R + 0.99 * dev)).all()
        assert p.collision_contains(ring(R + 1.0001 * dev)).all()
    assert f"{dev * 1e3:.2f} mm" in p.collision_note


def test_square_hole_walls_and_fixture_walls_are_exact_boxes(parts):
    for name in ("square_hole", "profile_fixture"):
        for g in parts[name].collision:
            assert g.type == "box"
            np.testing.assert_array_equal(g.H_PG[:3, :3], np.eye(3))


# --------------------------------------------------------------------------- fits


def boxes_world(part, H):
    """Axis-aligned boxes (lo, hi) of a part's box geoms, part placed at H (translation only)."""
    out = []
    for g in part.collision:
        assert g.type == "box" and np.allclose(g.H_PG[:3, :3], np.eye(3))
        c = g.H_PG[:3, 3] + H[:3, 3]
        out.append((c - g.size, c + g.size))
    return out


def overlap(a, b, tol=1e-9):
    (alo, ahi), (blo, bhi) = a, b
    return bool(np.all(np.minimum(ahi, bhi) - np.maximum(alo, blo) > tol))


def any_overlap(A, B):
    return any(overlap(a, b) for a in A for b in B)


def test_round_peg_fits_round_hole_with_0_2_mm(parts):
    peg, hole = parts["round_peg"], parts["round_hole"]
    cyl = [g for g in peg.collision if g.type == "cylinder"][0]
    slab = [g for g in peg.collision if g.type == "mesh"][0]
    assert cyl.size[0] == pytest.approx(0.0789 / 2)
    assert np.hypot(slab.vertices[:, 0], slab.vertices[:, 1]).max() <= cyl.size[0] + 1e-12
    assert np.hypot(peg.mesh.vertices[:, 0], peg.mesh.vertices[:, 1]).max() <= cyl.size[0] + 1e-12
    R_hole = hole.params["diameter"] / 2
    assert 2 * (R_hole - cyl.size[0]) == pytest.approx(0.2e-3, abs=1e-12)


@pytest.mark.parametrize("peg_name", ["square_peg", "round_peg"])
def test_pegs_fit_square_hole(parts, peg_name):
    peg, hole = parts[peg_name], parts["square_hole"]
    # distance of each wall's inner face from the axis
    wall_min = [max(abs(g.H_PG[0, 3]) - g.size[0], abs(g.H_PG[1, 3]) - g.size[1]) for g in hole.collision[:4]]
    assert min(wall_min) == pytest.approx(0.040, abs=1e-12)
    main = peg.collision[0]
    half = main.size[0]  # box half-side or cylinder radius
    clearance = {"square_peg": 0.2e-3, "round_peg": 1.1e-3}[peg_name]
    assert 2 * (min(wall_min) - half) == pytest.approx(clearance, abs=1e-12)


def test_profile_fits_fixture_with_the_clearance(parts):
    profile, fixture = parts["aluminium_profile"], parts["profile_fixture"]
    c = fixture.params["clearance"]
    H_CD = fixture.frames["T"]
    P, F = boxes_world(profile, H_CD), boxes_world(fixture, np.eye(4))
    assert not any_overlap(P, F)
    for dx, dy in [(0.99 * c, 0), (-0.99 * c, 0), (0, 0.99 * c), (0, -0.99 * c)]:  # the play is c either way
        H = H_CD.copy()
        H[:2, 3] = (dx, dy)
        assert not any_overlap(boxes_world(profile, H), F)
    for dx, dy in [(2 * c, 0), (-2 * c, 0), (0, 2 * c), (0, -2 * c)]:
        H = H_CD.copy()
        H[:2, 3] = (dx, dy)
        assert any_overlap(boxes_world(profile, H), F), (dx, dy)
    # the ridges sit in the slot necks, short of the cavity (x in [9.5, 15.5] mm)
    ridges = [b for b in F if b[1][1] - b[0][1] < 0.01 and b[1][2] - b[0][2] > 0.05]
    assert len(ridges) == 2
    for lo, hi in ridges:
        assert hi[1] - lo[1] == pytest.approx(8.2e-3 - 2 * c)
        assert min(abs(lo[0]), abs(hi[0])) == pytest.approx(0.020 + c - 3.0e-3)
        assert min(abs(lo[0]), abs(hi[0])) > 0.0155


def test_fixture_clearance_is_a_parameter():
    f = profile_fixture(clearance=0.2e-3, depth=0.05)
    P = boxes_world(aluminium_profile(0.1), f.frames["T"])
    assert not any_overlap(P, boxes_world(f, np.eye(4)))
    H = f.frames["T"].copy()
    H[0, 3] = 0.4e-3
    assert any_overlap(boxes_world(aluminium_profile(0.1), H), boxes_world(f, np.eye(4)))


# --------------------------------------------------------------------------- dataclasses, registry, errors


def test_parts_are_immutable(parts):
    import dataclasses

    p = parts["round_peg"]
    with pytest.raises(dataclasses.FrozenInstanceError):
        p.name = "x"
    with pytest.raises(ValueError):
        p.frames["D"][0, 3] = 1.0
    with pytest.raises(TypeError):
        p.frames["X"] = np.eye(4)
    with pytest.raises(ValueError):
        p.collision[0].H_PG[0, 0] = 2.0


def test_mesh_hash_is_stable_and_sensitive(parts):
    a, b = round_peg(), round_peg()
    assert a.mesh_hash == b.mesh_hash == mesh_hash(a.mesh)
    assert len(a.mesh_hash) == 64
    assert round_peg(diameter=0.0790).mesh_hash != a.mesh_hash
    m = a.mesh.copy()
    m.apply_translation([1e-6, 0, 0])
    assert mesh_hash(m) != a.mesh_hash
    m = a.mesh.copy()
    m.apply_translation([1e-12, 0, 0])  # below the 1 nm rounding
    assert mesh_hash(m) == a.mesh_hash


def test_registry_and_unknown_names():
    assert set(PARTS) == {"aluminium_profile", "profile_fixture", "round_peg", "square_peg", "round_hole",
                          "square_hole"}
    assert get_part("round_hole", diameter=0.05).params["diameter"] == 0.05
    with pytest.raises(UnknownNameError, match="unknown part 'round_pge'.*round_peg"):
        get_part("round_pge")


def test_bad_parameters_are_config_errors():
    with pytest.raises(ConfigError, match="round_peg.diameter"):
        round_peg(diameter=-1)
    with pytest.raises(ConfigError, match="chamfer"):
        square_peg(chamfer=0.2)
    with pytest.raises(ConfigError, match="outer"):
        round_hole(diameter=0.15)
    with pytest.raises(ConfigError, match="outer"):
        round_hole(diameter=0.12, outer=0.125)  # walls too thin for the ring of boxes
    with pytest.raises(ConfigError, match="clearance"):
        profile_fixture(clearance=5e-3)
    with pytest.raises(ConfigError, match="size"):
        CollisionGeom("box", (1.0, 1.0), np.eye(4))
    with pytest.raises(ConfigError, match="type"):
        CollisionGeom("sphere", (1.0,), np.eye(4))
    with pytest.raises(ConfigError, match="rigid"):
        CollisionGeom("box", (1.0, 1.0, 1.0), 2 * np.eye(4))


# --------------------------------------------------------------------------- load_mesh


def test_load_mesh_missing_file(tmp_path):
    path = tmp_path / "nope.stl"
    with pytest.raises(MeshError, match="file not found") as e:
        load_mesh(path)
    assert e.value.path == str(path) and str(path) in str(e.value)


def test_load_mesh_unreadable_and_empty(tmp_path):
    bad = tmp_path / "bad.stl"
    bad.write_bytes(b"solid nothing\x00\x01 this is not an stl")
    with pytest.raises(MeshError, match="bad.stl"):
        load_mesh(bad)
    empty = tmp_path / "empty.obj"
    empty.write_text("# no faces\nv 0 0 0\nv 1 0 0\nv 0 1 0\n")
    with pytest.raises(MeshError, match="empty|no triangle"):
        load_mesh(empty)


def test_load_mesh_reads_a_good_stl_and_obj(tmp_path):
    box = trimesh.creation.box((0.05, 0.06, 0.03))
    for ext in ("stl", "obj"):
        path = tmp_path / f"box.{ext}"
        box.export(path)
        m = load_mesh(path)
        assert m.is_watertight and m.volume == pytest.approx(0.05 * 0.06 * 0.03)
        assert mesh_hash(m) == mesh_hash(load_mesh(path))


def test_load_mesh_refuses_millimetres(tmp_path):
    box = trimesh.creation.box((0.05, 0.06, 0.03))
    box.apply_scale(1000.0)
    path = tmp_path / "mm.stl"
    box.export(path)
    diag = math.sqrt(50**2 + 60**2 + 30**2) * 1e-3 * 1000  # 83.7 m
    with pytest.raises(MeshError, match=rf"looks like millimetres read as metres \(diagonal {diag:.1f} m\)"):
        load_mesh(path)


def test_load_mesh_refuses_too_small(tmp_path):
    box = trimesh.creation.box((0.05, 0.06, 0.03))
    box.apply_scale(1e-3)  # metres read as kilometres, or scaled twice
    path = tmp_path / "tiny.stl"
    box.export(path)
    with pytest.raises(MeshError, match="too small"):
        load_mesh(path)


def test_load_mesh_repairs_a_missing_face_with_a_warning(tmp_path, caplog):
    cyl = trimesh.creation.cylinder(radius=0.02, height=0.05, sections=32)
    keep = np.ones(len(cyl.faces), bool)
    keep[5] = False
    path = tmp_path / "one_face_missing.stl"
    trimesh.Trimesh(cyl.vertices, cyl.faces[keep]).export(path)
    with caplog.at_level(logging.WARNING, logger="flexasm.geometry.mesh"):
        m = load_mesh(path)
    assert m.is_watertight and m.is_winding_consistent
    assert m.volume == pytest.approx(cyl.volume, rel=1e-6)
    assert any("repaired" in r.getMessage() and "one_face_missing.stl" in r.getMessage() for r in caplog.records)


def test_load_mesh_refuses_a_large_hole(tmp_path):
    cyl = trimesh.creation.cylinder(radius=0.02, height=0.05, sections=32)
    keep = cyl.triangles_center[:, 2] < 0.02  # the top cap is gone: a 32-edge hole
    path = tmp_path / "open.stl"
    trimesh.Trimesh(cyl.vertices, cyl.faces[keep]).export(path)
    with pytest.raises(MeshError, match="not watertight .*32 open edges") as e:
        load_mesh(path)
    assert "open.stl" in str(e.value)


def test_load_mesh_fixes_flipped_faces(tmp_path, caplog):
    cyl = trimesh.creation.cylinder(radius=0.02, height=0.05, sections=32)
    faces = cyl.faces.copy()
    faces[:10] = faces[:10, ::-1]
    path = tmp_path / "flipped.obj"
    trimesh.Trimesh(cyl.vertices, faces, process=False).export(path)
    with caplog.at_level(logging.WARNING, logger="flexasm.geometry.mesh"):
        m = load_mesh(path)
    assert m.is_winding_consistent and m.volume == pytest.approx(cyl.volume, rel=1e-6)
    assert caplog.records


# --------------------------------------------------------------------------- user meshes


def test_mesh_part_frames_are_reexpressed(tmp_path):
    box = trimesh.creation.box((0.02, 0.02, 0.05))
    box.apply_translation([0.1, 0.0, 0.025])  # bottom face centred at (0.1, 0, 0)
    path = tmp_path / "peg.stl"
    box.export(path)
    H_mesh_D = np.eye(4)
    H_mesh_D[0, 3] = 0.1
    tip = np.eye(4)
    tip[:3, 3] = (0.1, 0.0, 0.05)
    p = mesh_part(path, "peg", frames={"D": H_mesh_D, "tip": tip}, collision="convex_hull")
    np.testing.assert_allclose(p.mesh.bounds, [[-0.01, -0.01, 0.0], [0.01, 0.01, 0.05]], atol=1e-8)  # STL: float32
    np.testing.assert_allclose(p.frames["tip"][:3, 3], [0, 0, 0.05], atol=1e-12)
    np.testing.assert_array_equal(p.frames["D"], np.eye(4))
    assert p.name == "peg" and p.collision_note.startswith("one convex hull")
    assert p.collision_contains(np.array([[0.0, 0.0, 0.025], [0.009, 0.009, 0.001]])).all()
    with pytest.raises(ConfigError, match="collision"):
        mesh_part(path, "peg", collision="vhacd")


@pytest.mark.skipif(not PLUG.exists(), reason="shared data folder absent")
def test_real_mesh_loads_and_gets_a_coacd_decomposition(tmp_path):
    pytest.importorskip("coacd")
    p = mesh_part(PLUG, "peg", collision="coacd", cache_dir=tmp_path)
    assert p.mesh.is_watertight and p.name == "asset_plug"
    assert 0.05 < np.linalg.norm(p.mesh.extents) < 0.1  # metres: a 7 x 7 x 75 mm plug
    assert len(p.collision) >= 1 and all(g.type == "mesh" for g in p.collision)
    assert "CoACD" in p.collision_note
    rng = np.random.default_rng(3)
    assert p.collision_contains(sample_in_mesh(p.mesh, 1000, rng, oversample=1.5), tol=1e-5).mean() >= 0.99
    # cached: the second call reads the same pieces back
    assert list(tmp_path.glob("coacd_*.npz"))
    q = mesh_part(PLUG, "peg", collision="coacd", cache_dir=tmp_path)
    assert len(q.collision) == len(p.collision)
    for a, b in zip(p.collision, q.collision):
        np.testing.assert_array_equal(a.vertices, b.vertices)


# --------------------------------------------------------------------------- rotational symmetry


def test_axisymmetry_is_found_from_the_mesh():
    """A round peg maps onto itself turned about its axis; a square peg, a profile, a peg whose axis is not D's z,
    and a round peg with a 0.5 mm flat do not (the oracle: the shapes as built)."""
    from flexasm.geometry.symmetry import is_axisymmetric

    assert is_axisymmetric(round_peg().mesh)
    assert is_axisymmetric(round_peg(diameter=0.079).mesh)
    assert not is_axisymmetric(square_peg().mesh)
    assert not is_axisymmetric(aluminium_profile().mesh)
    off_axis = round_peg().mesh.copy().apply_translation([2e-3, 0.0, 0.0])
    assert not is_axisymmetric(off_axis)
    assert is_axisymmetric(off_axis, translation(2e-3, 0.0, 0.0))  # ... about its own axis it is
    a = np.linspace(0, 2 * np.pi, 256, endpoint=False)
    ring = np.c_[np.minimum(0.03 * np.cos(a), 0.0295), 0.03 * np.sin(a)]  # a 30 mm circle, cut 0.5 mm flat at +x
    flat = trimesh.convex.convex_hull(np.vstack([np.c_[ring, np.zeros(256)], np.c_[ring, np.full(256, 0.05)]]))
    assert not is_axisymmetric(flat)
    with pytest.raises(ConfigError, match="tol"):
        is_axisymmetric(round_peg().mesh, tol=0.0)


def test_tilt_and_turn_split_a_rotation():
    from flexasm.geometry.se3 import exp_so3
    from flexasm.geometry.symmetry import tilt_and_turn

    Rz = exp_so3(np.array([0.0, 0.0, np.deg2rad(30.0)]))
    Rx = exp_so3(np.array([np.deg2rad(2.0), 0.0, 0.0]))
    tilt, turn = tilt_and_turn(Rx @ Rz)
    assert np.rad2deg(tilt) == pytest.approx(2.0, abs=1e-9) and np.rad2deg(turn) == pytest.approx(30.0, abs=1e-6)
    tilt, turn = tilt_and_turn(Rz)
    assert tilt == pytest.approx(0.0, abs=1e-7) and np.rad2deg(turn) == pytest.approx(30.0, abs=1e-6)
    tilt, turn = tilt_and_turn(np.diag([1.0, -1.0, -1.0]))  # upside down
    assert np.rad2deg(tilt) == pytest.approx(180.0)


def test_a_round_pegs_turn_about_its_axis_is_no_assembly_error():
    from flexasm.geometry.se3 import exp_so3, make_pose
    from flexasm.experiments.scripted_run import pose_error

    H_BD = make_pose(exp_so3(np.array([np.deg2rad(0.5), 0.0, 0.0])) @ exp_so3(np.array([0.0, 0.0, np.deg2rad(20.0)])),
                     np.array([0.0, 0.0, 0.001]))
    e_p, e_r = pose_error(np.eye(4), np.eye(4), H_BD, axisymmetric=True)
    assert e_p == pytest.approx(1.0) and e_r == pytest.approx(0.5, abs=1e-6)  # the tilt alone
    assert pose_error(np.eye(4), np.eye(4), H_BD)[1] > 20.0  # the whole rotation otherwise
