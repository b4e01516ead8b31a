"""The parts in MuJoCo, the physics oracle: pegs dropped into their holes.

A small world per case: the hole part fixed in the world, the peg a free body
released 5 mm above the entrance, axis aligned, under gravity at dt = 1 ms.
It must slide in and rest at the bottom (D within 0.5 mm of T, tilt < 1 deg);
an offset beyond the chamfer must keep it out.
"""

from __future__ import annotations

import functools

import mujoco
import numpy as np
import pytest

from flexasm.geometry.parts import Part, get_part
from flexasm.sim.part_geoms import (
    CONTACT,
    RECOMMENDED_OPTION,
    add_part_geoms,
    apply_world_option,
    part_inertial,
    set_body_inertial,
)

LIFT = 0.005  # m, release height of D above the entrance


@functools.cache
def part(name: str) -> Part:
    return get_part(name)


def build(peg: Part, hole: Part, offset=(0.0, 0.0), upright: bool = False, explicit_inertia: bool = False):
    """World: `hole` fixed with C at the origin; `peg` with D at (offset, LIFT), axis up."""
    spec = mujoco.MjSpec()
    apply_world_option(spec)
    spec.option.gravity = [0.0, 0.0, -9.81]
    hole_body = spec.worldbody.add_body(name="hole")
    add_part_geoms(spec, hole_body, hole, prefix="hole_")
    peg_body = spec.worldbody.add_body(name="peg", pos=[offset[0], offset[1], LIFT])
    if upright:  # translation only: a peg held upright, free to slide in x, y, z
        for axis in np.eye(3):
            peg_body.add_joint(type=mujoco.mjtJoint.mjJNT_SLIDE, axis=axis)
    else:
        peg_body.add_freejoint()
    names = add_part_geoms(spec, peg_body, peg, prefix="peg_", rgba=(0.3, 0.5, 0.8, 1))
    if explicit_inertia:
        set_body_inertial(peg_body, peg)
    model = spec.compile()
    return model, mujoco.MjData(model), names


def drop(peg: Part, hole: Part, seconds: float = 1.5, **kw):
    """Simulate; return (H_CD (4, 4) at the end, tilt deg, speed, data, model)."""
    model, data, _ = build(peg, hole, **kw)
    for _ in range(int(round(seconds / model.opt.timestep))):
        mujoco.mj_step(model, data)
    b = model.body("peg").id
    H_CD = np.eye(4)
    H_CD[:3, :3] = data.xmat[b].reshape(3, 3)
    H_CD[:3, 3] = data.xpos[b]
    tilt = np.degrees(np.arccos(np.clip(H_CD[2, 2], -1.0, 1.0)))
    return H_CD, tilt, float(np.linalg.norm(data.qvel)), data, model


CASES = [
    ("round_peg", "round_hole", (0.0, 0.0)),
    ("square_peg", "square_hole", (0.0, 0.0)),
    ("round_peg", "square_hole", (0.0, 0.0)),
    ("aluminium_profile", "profile_fixture", (0.0, 0.0)),
    # inside the clearance the peg still drops freely: the collision holes are not narrower than the parts
    ("round_peg", "round_hole", (0.07e-3, 0.0)),
    ("round_peg", "round_hole", (0.05e-3, 0.05e-3)),
    ("square_peg", "square_hole", (0.08e-3, -0.08e-3)),
    ("aluminium_profile", "profile_fixture", (0.4e-3, -0.4e-3)),
]


@pytest.mark.parametrize("peg_name, hole_name, offset", CASES)
def test_peg_slides_in_and_rests_at_the_bottom(peg_name, hole_name, offset):
    peg, hole = part(peg_name), part(hole_name)
    H_CD, tilt, speed, data, _ = drop(peg, hole, offset=offset)
    T = hole.frames["T"]
    assert np.linalg.norm(H_CD[:3, 3] - T[:3, 3] - [*offset, 0.0]) < 0.5e-3, H_CD[:3, 3]  # dropped straight
    assert np.linalg.norm(H_CD[:2, 3]) < 0.6e-3  # and within the clearance of T
    assert tilt < 1.0
    assert speed < 1e-3  # at rest
    # stiff contacts: the peg sinks less than 5 micrometres into the floor
    assert H_CD[2, 3] - T[2, 3] > -5e-6
    assert data.ncon > 0


@pytest.mark.parametrize("peg_name, hole_name", [("round_peg", "round_hole"), ("square_peg", "square_hole")])
def test_free_peg_offset_3mm_does_not_fall_in(peg_name, hole_name):
    """3 mm is beyond the 2 mm chamfer plus 0.1 mm clearance: the bottom face lands on the rim.

    A free peg then tips over the rim (its centre of mass is over the hole) and
    wedges, tilted, in the entrance; it never reaches the bottom.
    """
    peg, hole = part(peg_name), part(hole_name)
    H_CD, tilt, _, _, _ = drop(peg, hole, offset=(3e-3, 0.0), seconds=1.5)
    depth = -hole.frames["T"][2, 3]
    assert H_CD[2, 3] > -depth / 2  # D stays above half depth
    assert np.linalg.norm(H_CD[:3, 3] - hole.frames["T"][:3, 3]) > 0.02
    assert tilt > 10.0  # it is jammed, not inserted


@pytest.mark.parametrize("peg_name, hole_name", [("round_peg", "round_hole"), ("square_peg", "square_hole")])
def test_upright_peg_offset_3mm_rests_on_the_top_surface(peg_name, hole_name):
    peg, hole = part(peg_name), part(hole_name)
    H_CD, tilt, speed, _, _ = drop(peg, hole, offset=(3e-3, 0.0), upright=True, seconds=0.5)
    assert H_CD[2, 3] == pytest.approx(0.0, abs=5e-6)  # D on the entrance plane z = 0
    assert H_CD[0, 3] > 2.5e-3  # it did not slide into the hole
    assert speed < 1e-3


@pytest.mark.parametrize("peg_name, hole_name, offset", [("round_peg", "round_hole", (1.5e-3, 0.0)),
                                                          ("round_peg", "round_hole", (1.0e-3, 1.0e-3)),
                                                          ("square_peg", "square_hole", (1.5e-3, 0.0))])
def test_upright_peg_within_the_chamfer_is_guided_in(peg_name, hole_name, offset):
    peg, hole = part(peg_name), part(hole_name)
    H_CD, _, speed, _, _ = drop(peg, hole, offset=offset, upright=True)
    T = hole.frames["T"]
    assert np.linalg.norm(H_CD[:3, 3] - T[:3, 3]) < 0.5e-3
    assert np.hypot(*H_CD[:2, 3]) <= 0.1e-3 + 1e-6  # centred within the radial clearance
    assert speed < 1e-3


@pytest.mark.parametrize("name", ["round_peg", "square_peg", "aluminium_profile"])
def test_mujoco_mass_and_inertia_match_the_mesh(name):
    """The visual mesh carries the mass: MuJoCo's exact mesh inertia equals trimesh's mass properties."""
    peg = part(name)
    mass, com, inertia = part_inertial(peg)
    assert mass == pytest.approx(peg.mass, rel=1e-9)
    for explicit in (False, True):
        model, data, names = build(peg, part("square_hole"), explicit_inertia=explicit)
        b = model.body("peg").id
        assert model.body_mass[b] == pytest.approx(mass, rel=1e-5)
        mujoco.mj_forward(model, data)
        np.testing.assert_allclose(data.xipos[b] - data.xpos[b], com, atol=1e-7)
        R = data.ximat[b].reshape(3, 3)
        I_world = R @ np.diag(model.body_inertia[b]) @ R.T
        np.testing.assert_allclose(I_world, inertia, rtol=1e-4, atol=1e-9 * np.abs(inertia).max())
    assert len(names) == len(peg.collision) + 1 and names[-1].endswith("/visual")


def test_geoms_carry_the_contact_parameters():
    peg, hole = part("round_peg"), part("round_hole")
    model, _, names = build(peg, hole)
    for name in names[:-1]:
        g = model.geom(name)
        np.testing.assert_allclose(g.solref, CONTACT.solref)
        np.testing.assert_allclose(g.solimp, CONTACT.solimp)
        np.testing.assert_allclose(g.friction, CONTACT.friction)
        assert g.margin[0] == 0.0 and g.contype[0] == 1 and g.conaffinity[0] == 1
    visual = model.geom(names[-1])
    assert visual.contype[0] == 0 and visual.conaffinity[0] == 0 and visual.group[0] == 1
    assert model.opt.timestep == RECOMMENDED_OPTION.timestep == 1e-3
    # the slab mesh geom sits where the part says (MuJoCo recentres meshes; the pose must compensate)
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    slab = model.geom(names[1])
    mesh_id = model.geom_dataid[slab.id]
    v0, nv = model.mesh_vertadr[mesh_id], model.mesh_vertnum[mesh_id]
    verts = model.mesh_vert[v0:v0 + nv] @ data.geom_xmat[slab.id].reshape(3, 3).T + data.geom_xpos[slab.id]
    b = model.body("peg").id
    verts_P = (verts - data.xpos[b]) @ data.xmat[b].reshape(3, 3)
    assert verts_P[:, 2].min() == pytest.approx(0.0, abs=1e-7)
    assert verts_P[:, 2].max() == pytest.approx(peg.params["chamfer"], abs=1e-7)


def test_geom_poses_follow_H_bodyP():
    hole = part("round_hole")
    c, s = np.cos(0.5), np.sin(0.5)
    H_bodyP = np.array([[c, -s, 0, 0.1], [s, c, 0, -0.2], [0, 0, 1, 0.3], [0, 0, 0, 1.0]])
    spec = mujoco.MjSpec()
    body = spec.worldbody.add_body(name="b", pos=[0.0, 0.0, 1.0])
    names = add_part_geoms(spec, body, hole, H_bodyP=H_bodyP, prefix="x_")
    model = spec.compile()
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    H_wb = np.eye(4)
    H_wb[2, 3] = 1.0
    for name, g in zip(names, hole.collision):
        H = H_wb @ H_bodyP @ g.H_PG
        np.testing.assert_allclose(data.geom(name).xpos, H[:3, 3], atol=1e-9)
        np.testing.assert_allclose(data.geom(name).xmat.reshape(3, 3), H[:3, :3], atol=1e-9)
        np.testing.assert_allclose(model.geom(name).size[:3], list(g.size) + [0.0] * (3 - len(g.size)), atol=1e-12)
    assert model.body("b").mass[0] == pytest.approx(hole.mass, rel=1e-5)
