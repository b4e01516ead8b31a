"""The build cell's layout and scene: the storage rule, the fixture pose, and MuJoCo's own word that the parts
rest where the layout puts them (no penetration over 0.5 mm, no part moving over 1 mm in 0.5 s)."""

import mujoco
import numpy as np
import pytest

from flexasm.errors import ConfigError
from flexasm.planning.spec import load_product
from flexasm.robot.scene import GRIPPER, PART, SceneObject, build_scene
from flexasm.sim.build_cell import planned_approaches, stored_parts
from flexasm.world.cell import CellLayout, fixture_pose, nut_fixture_pose, storage_poses


@pytest.fixture(scope="module")
def lshape():
    product = load_product("l-shape")
    parts = stored_parts(product, planned_approaches(product))
    base = product.parts[product.base].name
    layout = CellLayout()
    poses = storage_poses(layout, [p for p in parts if p.name != base])
    base_part = next(p for p in parts if p.name == base)
    poses[base] = fixture_pose(layout, base_part) @ base_part.H_WP
    return product, parts, layout, poses


def _world_bounds(part, H):
    w = part.corners() @ H[:3, :3].T + H[:3, 3]
    return w.min(axis=0), w.max(axis=0)


def test_storage_rule(lshape):
    product, parts, layout, poses = lshape
    for p in parts:
        H = poses[p.name]
        lo, hi = _world_bounds(p, H)
        if p.n is not None and p.name != "P1":  # approach straight down
            assert np.allclose(H[:3, :3] @ p.n, [0, 0, -1], atol=1e-9)
        if p.type == "slot_nut":  # top face (nut z = 0) up: the nut's z points down, resting on the tray
            assert np.allclose(H[:3, 2], [0, 0, -1])
            assert lo[2] == pytest.approx(layout.table_top_z + layout.nut_tray_height, abs=1e-9)
        elif p.type == "screw":  # head up, bearing face on the holder
            assert np.allclose(H[:3, 2], [0, 0, -1])
            assert H[2, 3] == pytest.approx(layout.table_top_z + layout.screw_holder_height, abs=1e-9)
        elif p.name != "P1":
            assert lo[2] == pytest.approx(layout.table_top_z, abs=1e-9)
        r = np.hypot(*H[:2, 3])
        assert layout.reach_min <= r <= layout.reach_max
    # parts in the storage area keep the gap between their footprints
    stored = [p for p in parts if p.type in ("profile", "angle_bracket") and p.name != "P1"]
    for i, a in enumerate(stored):
        for b in stored[i + 1:]:
            (la, ha), (lb, hb) = _world_bounds(a, poses[a.name]), _world_bounds(b, poses[b.name])
            gap = np.max(np.maximum(lb[:2] - ha[:2], la[:2] - hb[:2]))
            assert gap >= layout.gap - 1e-9, (a.name, b.name, gap)


def test_fixture_pose(lshape):
    _, parts, layout, poses = lshape
    base = next(p for p in parts if p.name == "P1")
    H = fixture_pose(layout, base)
    assert np.allclose(H[:3, 2], [0, 0, 1])  # product z = world z
    lo, hi = _world_bounds(base, poses["P1"])
    assert lo[2] == pytest.approx(layout.fixture_top_z, abs=1e-9)
    assert np.allclose(0.5 * (lo[:2] + hi[:2]), layout.fixture_centre_xy, atol=1e-9)


def test_nut_fixture_pose(lshape):
    """The upright of the l-shape in the nut fixture: its grasp's approach down (the grasp that placed it takes
    it out), along y over the pedestal, on its top; its nut's side slot faces the arm's base; a slot that would
    face the pedestal is a ConfigError."""
    product, parts, layout, _ = lshape
    P2 = next(p for p in parts if p.name == "P2")
    H_WP, H_WN = product.parts[product.index("P2")].H_WP, product.parts[product.index("N1b")].H_WP
    n_slot = -(H_WP[:3, :3].T @ H_WN[:3, 2])  # outward, against the nut's z
    entry = (np.linalg.inv(H_WP) @ H_WN)[:3, 3]
    H = nut_fixture_pose(layout, P2, n_slot, entry)
    assert np.allclose(H[:3, :3] @ P2.n, [0, 0, -1], atol=1e-9)
    lo, hi = _world_bounds(P2, H)
    assert lo[2] == pytest.approx(layout.nut_fixture_top_z, abs=1e-9)
    assert hi[1] - lo[1] > hi[0] - lo[0]  # along y
    assert np.allclose(0.5 * (lo[:2] + hi[:2]), layout.nut_fixture_centre_xy, atol=1e-9)
    n = H[:3, :3] @ n_slot
    toward_base = -n[:2] @ H[:2, 3] / np.linalg.norm(H[:2, 3])
    assert max(n[2], toward_base) > 0.9
    R_down = np.linalg.inv(H[:3, :3]) @ np.array([0.0, 0.0, -1.0])  # the slot normal the pedestal would face
    with pytest.raises(ConfigError, match="face the pedestal"):
        nut_fixture_pose(layout, P2, R_down, entry)


def test_storage_too_small_is_a_config_error(lshape):
    _, parts, _, _ = lshape
    tiny = CellLayout(storage_lo_xy=(0.3, 0.3), storage_hi_xy=(0.4, 0.4))
    with pytest.raises(ConfigError, match="too small"):
        storage_poses(tiny, [p for p in parts if p.name != "P1"])


def _objects(product, parts, poses):
    return [SceneObject(p.name, poses[p.name], q.geom.mass, boxes=p.boxes, com=p.com)
            for p, q in zip(parts, product.parts)]


def test_parts_settle_where_the_layout_puts_them(lshape):
    product, parts, layout, poses = lshape
    m = build_scene(layout, _objects(product, parts, poses), free=True).compile()
    d = mujoco.MjData(m)
    for t in ("nut_tool", "screwdriver"):  # the rack's weld is the simulator's (BuildCell): float them here
        m.body_gravcomp[m.body(t).id] = 1.0
    mujoco.mj_forward(m, d)
    ids = {p.name: m.body(p.name).id for p in parts}
    x0 = {n: d.xpos[b].copy() for n, b in ids.items()}
    arm_dofs = [m.jnt_dofadr[m.joint(f"arm/iiwa_joint_{i}").id] for i in range(1, 8)]
    arm_acts = [m.actuator(f"arm/iiwa_motor_{i}").id for i in range(1, 8)]
    for _ in range(500):  # 0.5 s, the arm held by gravity compensation and damping
        mujoco.mj_step1(m, d)
        d.ctrl[arm_acts] = d.qfrc_bias[arm_dofs] - 20.0 * d.qvel[arm_dofs]
        mujoco.mj_step2(m, d)
    deepest = max([-c.dist for c in d.contact[: d.ncon]] + [0.0])
    assert deepest < 0.5e-3
    for n, b in ids.items():
        assert np.linalg.norm(d.xpos[b] - x0[n]) < 1e-3, n


def test_static_scene_for_validation(lshape):
    product, parts, layout, poses = lshape
    m = build_scene(layout, _objects(product, parts, poses), free=False).compile()
    assert m.nq == 7 + 2  # the arm and the two fingers only
    assert m.site("tcp").id >= 0 and m.site("coupling").id >= 0
    assert m.site("nut_tool/tip").id >= 0 and m.site("screwdriver/tip").id >= 0
    finger = m.geom("finger_right").id
    part = m.geom("P2/box0").id
    # the fingers collide with parts, parts with each other
    assert m.geom_contype[finger] & m.geom_conaffinity[part] == GRIPPER
    assert m.geom_contype[part] & m.geom_conaffinity[part] == PART


@pytest.mark.parametrize("name", ["flat-frame", "frame-3d", "s-shape", "t-shape"])
def test_every_shipped_kit_product_finds_its_places(name):
    product = load_product(name)
    parts = stored_parts(product, planned_approaches(product))
    base = product.parts[product.base].name
    layout = CellLayout()
    poses = storage_poses(layout, [p for p in parts if p.name != base])
    assert len(poses) == len(parts) - 1
    fixture_pose(layout, next(p for p in parts if p.name == base))


def test_a_part_that_would_tip_is_a_config_error():
    from flexasm.world.cell import StoredPart

    box = np.array([[[0.0, 0.0, 0.0], [0.02, 0.02, 0.005]]])
    tipping = StoredPart("X", "mesh", box, n=np.array([0.0, 0.0, 1.0]), com=np.array([0.0195, 0.0, 0.0]))
    with pytest.raises(ConfigError, match="not rest stably"):
        storage_poses(CellLayout(), [tipping])
    resting = StoredPart("X", "mesh", box, n=np.array([0.0, 0.0, 1.0]), com=np.array([0.01, 0.0, 0.0]))
    H = storage_poses(CellLayout(), [resting])["X"]
    assert np.allclose(H[:3, :3] @ resting.n, [0, 0, -1])


def test_tools_tray_holder_and_fixture_within_reach():
    from flexasm.world.cell import nut_slot_xy, screw_hole_xy, tool_rest_poses

    lay = CellLayout()
    xy = [nut_slot_xy(lay, i) for i in range(int(np.prod(lay.nut_tray_grid)))]
    xy += [screw_hole_xy(lay, i) for i in range(int(np.prod(lay.screw_holder_grid)))]
    xy += [H[:2, 3] for H in tool_rest_poses(lay).values()] + [np.asarray(lay.fixture_centre_xy)]
    r = np.hypot(*np.array(xy).T)
    assert np.all((r >= lay.reach_min) & (r <= lay.reach_max))


def test_a_coupled_tool_rides_on_the_gripper_in_the_validation_scene(lshape):
    product, parts, layout, poses = lshape
    m = build_scene(layout, _objects(product, parts, poses), free=False, coupled_tool="screwdriver").compile()
    d = mujoco.MjData(m)
    mujoco.mj_forward(m, d)
    assert m.body_parentid[m.body("screwdriver").id] == m.body("gripper").id
    K, tool = d.site("coupling"), d.body("screwdriver")
    assert np.allclose(K.xpos, tool.xpos) and np.allclose(K.xmat, tool.xmat)
