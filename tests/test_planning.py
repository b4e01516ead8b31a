"""Assembly planning: product files, disassembly maps, the AND/OR graph, the chosen sequence.

Oracles: geometry whose free directions are known by hand (a profile slides off its slot nut only
along its axis, a peg leaves its hole only along the hole's axis, a part sealed in a shell cannot
leave at all), the Catalan number of assembly trees of a stack, and the order rules of a screwed
joint (the nut, the bracket and the profile are there before the screw goes in).
"""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import manifold3d
import numpy as np
import pytest
import trimesh
import yaml

from flexasm.errors import InputFileError, UnknownNameError
from flexasm.planning.config import GraphSettings, PlanSettings
from flexasm.planning.disassembly import PlanningInputError, analyse, directions, resolution_deg
from flexasm.planning.graph import build_graph
from flexasm.planning.planner import plan
from flexasm.planning.spec import example_names, load_product

KIT_EXAMPLES = ["l-shape", "t-shape", "s-shape", "flat-frame"]


def _free(maps, i, others):
    return ~maps.blocked[i, others].any(axis=0)


def _dir_index(D, v):
    return int(np.argmax(D @ np.asarray(v, float)))


def _write(tmp_path: Path, data: dict, name="product.yaml") -> Path:
    path = tmp_path / name
    path.write_text(yaml.safe_dump(data))
    return path


def _stack(tmp_path, n, table=True, base="P1"):
    """n 200 mm profiles along x stacked in z on the table."""
    parts = [{"name": f"P{k + 1}", "type": "profile", "length_mm": 200.0,
              "pose": {"xyz_m": [0.0, 0.0, 0.04 * k], "rpy_deg": [0.0, 90.0, 0.0]}} for k in range(n)]
    return _write(tmp_path, {"version": 1, "name": "stack", "base": base, "table": table, "parts": parts})


# ------------------------------------------------------------------------------------------ directions


@pytest.mark.parametrize("n", [1, 3, 5, 7])
def test_directions_hold_the_axes_and_their_antipodes(n):
    D, anti = directions(n)
    assert D.shape == (6 * n * n, 3)
    assert np.allclose(np.linalg.norm(D, axis=1), 1.0)
    assert np.allclose(D[anti], -D)
    for axis in np.vstack([np.eye(3), -np.eye(3)]):
        assert np.isclose((D @ axis).max(), 1.0)


# ------------------------------------------------------------------------------------------ kit maps


def test_l_shape_free_directions_by_hand():
    """The L's screws leave only along their axes, P1 slides off its slot nut only along its own
    axis, P2 (upright, on P1's end, its nut in its slot) only upwards; bracket and nuts are locked."""
    p = load_product("l-shape")
    m = analyse(p)
    D = m.D
    idx = {nm: k for k, nm in enumerate(p.names)}
    n = len(p.parts)

    def free_of(name):
        i = idx[name]
        return {tuple(np.round(D[k], 6)) for k in np.flatnonzero(_free(m, i, [j for j in range(n) if j != i]))}

    assert free_of("P1") == {(1.0, 0.0, 0.0), (-1.0, 0.0, 0.0)}
    assert free_of("P2") == {(0.0, 0.0, 1.0)}
    # each screw: exactly the direction opposite its axis (out of its nut)
    for c in p.connections:
        s = p.parts[idx[c.screw]]
        axis = s.H_WP[:3, 2]
        assert free_of(c.screw) == {tuple(np.round(-axis, 6) + 0.0)}
        assert free_of(c.nut) == set()
    assert free_of("B1") == set()


def test_maps_are_antipodally_symmetric():
    p = load_product("t-shape")
    m = analyse(p)
    assert np.array_equal(m.blocked[1, 0], m.blocked[0, 1][m.antipode])


# ------------------------------------------------------------------------------------------ mesh maps


def _box_mesh(lo, hi):
    return trimesh.creation.box(bounds=np.array([lo, hi], float))


def _peg_in_hole(tmp_path) -> Path:
    block = manifold3d.Manifold.cube((0.06, 0.06, 0.04)).translate((-0.03, -0.03, 0.0))
    hole = manifold3d.Manifold.cube((0.0205, 0.0205, 0.03)).translate((-0.01025, -0.01025, 0.0101))
    mm = (block - hole).to_mesh64()
    trimesh.Trimesh(np.asarray(mm.vert_properties)[:, :3], np.asarray(mm.tri_verts)).export(tmp_path / "hole.stl")
    _box_mesh((-0.01, -0.01, 0.0102), (0.01, 0.01, 0.07)).export(tmp_path / "peg.stl")
    return _write(tmp_path, {"version": 1, "name": "peg-in-hole", "base": "hole", "parts": [
        {"name": "hole", "type": "mesh", "file": "hole.stl"},
        {"name": "peg", "type": "mesh", "file": "peg.stl"}]})


def test_peg_leaves_its_hole_only_along_the_hole_axis(tmp_path):
    """A 20 mm square peg 30 mm deep in a 20.5 mm hole: the one free direction of the map is +z
    (the nearest other directions, 21.8 deg away, move it 12 mm sideways over its depth)."""
    p = load_product(_peg_in_hole(tmp_path))
    m = analyse(p)
    free = np.flatnonzero(~m.blocked[1, 0])
    assert free.tolist() == [_dir_index(m.D, (0, 0, 1))]
    r = plan(p)
    assert r.feasible and len(r.steps) == 1
    assert r.steps[0].moving == ("peg",) and np.allclose(r.steps[0].direction, (0, 0, -1))
    assert r.steps[0].task == "insert"


def test_a_part_sealed_in_a_shell_cannot_be_planned(tmp_path):
    shell = manifold3d.Manifold.cube((0.06, 0.06, 0.06)) - manifold3d.Manifold.cube((0.04, 0.04, 0.04)).translate(
        (0.01, 0.01, 0.01))
    mm = shell.to_mesh64()
    trimesh.Trimesh(np.asarray(mm.vert_properties)[:, :3], np.asarray(mm.tri_verts)).export(tmp_path / "shell.stl")
    _box_mesh((0.015, 0.015, 0.015), (0.045, 0.045, 0.045)).export(tmp_path / "core.stl")
    path = _write(tmp_path, {"version": 1, "name": "sealed", "parts": [
        {"name": "shell", "type": "mesh", "file": "shell.stl"}, {"name": "core", "type": "mesh", "file": "core.stl"}]})
    r = plan(load_product(path))
    assert not r.feasible and r.steps == []
    assert {b["part"] for b in r.blocking} == {"shell", "core"}
    assert r.to_json()["sequences"] == 0


# ------------------------------------------------------------------------------------------ graph


@pytest.mark.parametrize("n", [2, 3, 4, 5])
def test_a_stack_has_catalan_many_trees(tmp_path, n):
    """n profiles stacked on the table, contacts a path: every cut into two contiguous stacks is
    feasible, so the trees are Catalan(n - 1) and the sequences follow the interleaving recursion."""
    p = load_product(_stack(tmp_path, n))
    g = build_graph(p, analyse(p), GraphSettings(full_below=8))
    assert g.count_trees() == math.comb(2 * (n - 1), n - 1) // n

    seq = {1: 1}
    for k in range(2, n + 1):
        seq[k] = sum(seq[j] * seq[k - j] * math.comb(k - 2, j - 1) for j in range(1, k))
    assert g.count_sequences() == seq[n]


def test_gravity_prunes_a_hanging_part(tmp_path):
    """Three stacked profiles held at the top one (no table): a state with P2 hanging under P3 is
    not valid, so P1 and P2 must come together: one tree."""
    p = load_product(_stack(tmp_path, 3, table=False, base="P3"))
    g = build_graph(p, analyse(p))
    assert g.count_trees() == 1
    (cut,) = g.cuts[g.root]
    assert {p.names[i] for i in cut.fixed} == {"P3"}


def test_a_carried_profile_takes_its_nut_not_a_loose_bracket():
    """l-shape: the upright with its slot nut is a subassembly (the gripper holds the profile, the spring nut
    holds itself), joined to the base as a group; with its bracket not yet screwed it is not one (nothing
    presses a carried bracket: it would fall)."""
    p = load_product("l-shape")
    g = build_graph(p, analyse(p))
    idx = {n: i for i, n in enumerate(p.names)}
    moving = {frozenset(p.names[i] for i in c.moving) for cuts in g.cuts.values() for c in cuts}
    assert frozenset({"P2", "N1b"}) in moving
    assert frozenset({"P2", "N1b", "B1"}) not in moving
    assert frozenset({idx["P2"], idx["N1b"]}) in g.cuts


# ------------------------------------------------------------------------------------------ plans


@pytest.mark.parametrize("name", KIT_EXAMPLES)
def test_kit_plans_respect_the_joint_order(name):
    """Every example is planned; each screw goes in alone, along its axis, into a fixed side that
    already holds its bracket, its slot nut and the profile of its nut; each part joins once."""
    p = load_product(name)
    r = plan(p)
    assert r.feasible, r.blocking
    assert len(r.steps) == len(p.parts) - 1
    by_screw = {c.screw: c for c in p.connections}
    idx = {nm: k for k, nm in enumerate(p.names)}
    for s in r.steps:
        if s.moving[0] in by_screw and len(s.moving) == 1:
            c = by_screw[s.moving[0]]
            assert {c.bracket, c.nut, c.profile} <= set(s.fixed), (s.step, c)
            axis = p.parts[idx[c.screw]].H_WP[:3, 2]
            assert np.allclose(s.direction, axis, atol=1e-6)
            assert s.task == "screw" and s.tool == "screwdriver"
        else:
            assert not any(m in by_screw for m in s.moving), "screws join alone"
    # the final step leaves the whole product
    last = r.steps[-1]
    assert set(last.moving) | set(last.fixed) == set(p.names)
    assert r.to_json()["sequences"] > 0


def test_plan_json_has_the_documented_keys():
    j = plan(load_product("l-shape")).to_json()
    for key in ("product", "parts", "and_or_nodes", "and_or_edges", "sequences", "plan", "planning_time_s"):
        assert key in j
    assert set(j["plan"][0]) >= {"step", "moving", "fixed", "direction", "grasp"}
    json.dumps(j)


def test_same_seed_same_plan():
    p = load_product("t-shape")
    a = plan(p, rng=np.random.default_rng(3)).to_json()
    b = plan(p, rng=np.random.default_rng(3)).to_json()
    assert a["plan"] == b["plan"] and a["and_or_nodes"] == b["and_or_nodes"]


def test_gripper_grasps_clear_the_other_parts():
    """Grasps chosen for held parts keep the opening within the stroke and the fingers off the
    fixed side: with a stroke narrower than a profile, no profile is taken by itself (a group with a
    profile is carried by its screwed bracket)."""
    p = load_product("l-shape")
    r = plan(p)
    for s in r.steps:
        if s.tool == "gripper":
            assert 0 < s.grasp["opening_mm"] <= 110
    narrow = PlanSettings(gripper={"stroke_mm": 30.0})
    r2 = plan(p, narrow)
    held = [s.grasp for s in r2.steps if s.tool == "gripper"]
    assert held and all(g["opening_mm"] <= 30.0 and p.parts[p.index(g["part"])].type != "profile" for g in held)


# ------------------------------------------------------------------------------------------ bad input


def test_overlapping_parts_are_named(tmp_path):
    parts = [{"name": "A", "type": "profile", "length_mm": 100.0},
             {"name": "B", "type": "profile", "length_mm": 100.0, "pose": {"xyz_m": [0.01, 0.0, 0.0]}}]
    path = _write(tmp_path, {"version": 1, "name": "bad", "parts": parts})
    with pytest.raises(PlanningInputError, match="A and B overlap"):
        analyse(load_product(path))


def test_a_connection_to_a_missing_part_is_named(tmp_path):
    parts = [{"name": "P", "type": "profile", "length_mm": 100.0}]
    conn = [{"screw": "S9", "bracket": "B", "nut": "N", "profile": "P"}]
    path = _write(tmp_path, {"version": 1, "name": "bad", "parts": parts, "connections": conn})
    with pytest.raises(InputFileError, match=r"connections\[0\]\.screw='S9': no part of that name"):
        load_product(path)


def test_bad_fields_and_names(tmp_path):
    with pytest.raises(InputFileError, match="version"):
        load_product(_write(tmp_path, {"version": 7, "name": "x", "parts": []}))
    with pytest.raises(InputFileError, match="parts.0.type"):
        load_product(_write(tmp_path, {"version": 1, "name": "x", "parts": [{"name": "a", "type": "gear"}]}))
    with pytest.raises(InputFileError, match="overlap in cell"):
        load_product(_write(tmp_path, {"version": 1, "name": "x", "kit": {"profiles": [
            {"name": "A", "cells": [[0, 0, 0], [3, 0, 0]]}, {"name": "B", "cells": [[2, 0, 0], [2, 0, 2]]}]}}))
    with pytest.raises(UnknownNameError):
        load_product("no-such-product")


def test_examples_are_shipped():
    assert set(KIT_EXAMPLES) | {"frame-3d", "asap-beam"} <= set(example_names())


def test_plan_cli(tmp_path):
    exe = [sys.executable, "-c", "from flexasm.cli.main import main; main()"]
    r = subprocess.run(exe + ["plan", "l-shape", "--json", "--out", str(tmp_path / "o"),
                              "--graph", str(tmp_path / "g.dot")], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    j = json.loads(r.stdout)
    assert j["product"] == "l-shape" and j["plan"]
    assert (tmp_path / "g.dot").read_text().startswith("digraph")
    for f in ("plan.json", "and_or_graph.json", "assembly_tree.json", "grasps.json"):
        assert (tmp_path / "o" / f).exists()
    bad = subprocess.run(exe + ["plan", str(tmp_path / "missing.yaml")], capture_output=True, text=True, timeout=60)
    assert bad.returncode == 2 and bad.stderr.startswith("error:") and "Traceback" not in bad.stderr


def test_bench_plan_smoke():
    from flexasm.experiments.bench_plan import bench_plan, chain_spec

    spec = chain_spec(4)
    assert [p["cells"] for p in spec["kit"]["profiles"]][:2] == [[[0, 0, 0], [4, 0, 0]], [[4, 1, 0], [4, 5, 0]]]
    r = bench_plan([2], examples=())
    (case,) = r["cases"]
    assert case["parts"] == 7 and case["feasible"] and case["steps"] == 6
    assert case["cpu_s"] > 0 and case["planning_time_s"] > 0


@pytest.mark.slow
def test_frame_3d_plan_respects_the_joint_order():
    test_kit_plans_respect_the_joint_order("frame-3d")


ASAP = Path(__file__).resolve().parents[1] / ".." / "shared" / "data" / "asap-beam" / "config.json"


@pytest.mark.slow
@pytest.mark.skipif(not ASAP.exists(), reason="ASAP beam meshes not at ../shared/data/asap-beam")
def test_asap_beam_has_a_feasible_sequence():
    """The beam stacks vertically: every joining comes from above, and a cross-piece (0 on 2,
    1 on 3) never joins a subassembly without the upright it rests on."""
    p = load_product("asap-beam")
    r = plan(p)
    assert r.feasible and len(r.steps) == 4
    for s in r.steps:
        assert np.allclose(s.direction, (0, 0, -1), atol=1e-6)
        node = set(s.moving) | set(s.fixed)
        for cross, upright in (("0", "2"), ("1", "3")):
            assert cross not in node or upright in node


@pytest.mark.parametrize("name", ["l-shape", "t-shape"])
def test_slot_nuts_go_in_before_the_bracket_over_their_slot(name):
    """The nut tool's blade leaves the slot through its opening, where the bracket's foot lies once it is
    placed: each nut joins while its connection's bracket is not yet on the fixed side; the tool's
    volume along the joining motion is clear of the fixed side (grasps.TOOL_BOXES)."""
    p = load_product(name)
    r = plan(p)
    assert r.feasible, r.blocking
    bracket_of = {c.nut: c.bracket for c in p.connections}
    nut_steps = [s for s in r.steps if s.moving[0] in bracket_of]
    assert nut_steps
    for s in nut_steps:
        assert bracket_of[s.moving[0]] not in s.fixed, (s.step, s.moving, s.fixed)
        assert s.tool == "nut_tool"


def test_an_excluded_joining_is_planned_around():
    """The validation's refusals (simulate mode) reach the planner as excluded joinings."""
    p = load_product("l-shape")
    first = plan(p)
    s = first.steps[1]
    again = plan(p, exclude=[(s.moving, s.fixed)])
    assert again.feasible
    assert all((set(t.moving), set(t.fixed)) != (set(s.moving), set(s.fixed)) for t in again.steps)


def test_a_bracket_comes_in_from_inside_its_free_cone():
    """The l-shape's bracket could slide straight down the upright's face (that direction grazes it, on the
    free set's edge); the planner takes the most upright direction inside the free set instead: down and one
    grid step towards the upright (-x), so that the bracket keeps clear of that face until it lands."""
    p = load_product("l-shape")
    s = next(s for s in plan(p).steps if s.moving == ("B1",))
    d = np.asarray(s.direction)
    step = math.radians(resolution_deg(PlanSettings().disassembly.grid_per_face))
    assert d[2] < -math.cos(1.5 * step) and d[0] < -0.2 and abs(d[1]) < 1e-9


def test_leant_bracket_grasps_keep_the_fingertips_off_the_face():
    """A grasp of a bracket's foot leant by 30 or 45 deg: the finger boxes' lowest corner stays the gripper's
    clearance above the face the foot lies on (the foot's underside, z = 0 in the bracket's frame)."""
    from flexasm.planning.config import GripperSettings
    from flexasm.planning.grasps import finger_boxes, part_grasps
    from flexasm.planning.kit import BRACKET_LEG

    p = load_product("l-shape")
    i = p.names.index("B1")
    part = p.parts[i]
    g = GripperSettings()
    R, o = part.H_WP[:3, :3], part.H_WP[:3, 3]
    leant = [gr for gr in part_grasps(i, part, g) if 0.05 < abs((R.T @ gr.n)[0]) < 0.95]
    assert len(leant) == 4
    for gr in leant:
        corners = (finger_boxes(gr, g)[:2].reshape(-1, 3) - o) @ R  # the two fingers, bracket frame
        foot_x = (R.T @ (gr.c - o))[0] > BRACKET_LEG / 2  # the foot along x: its face is z = 0
        low = corners[:, 2].min() if foot_x else corners[:, 0].min()
        assert low >= g.clearance_mm * 1e-3 - 1e-9, (gr.n, low)
