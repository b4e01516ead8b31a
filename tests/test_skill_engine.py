"""The skill engine in simulate mode on the build cell as believed: typed outcomes, world-state effects,
store records, and the validation loop that sends a refused step back to the planner.

Oracles: MuJoCo's collision checks and mink's IK inside the motion planner (flexasm.motion), the product's
own goal poses, and the store's snapshots."""

from __future__ import annotations

import numpy as np
import pytest

from flexasm.experiments.validate import HOME_Q, validate
from flexasm.planning.planner import plan
from flexasm.planning.spec import load_product
from flexasm.skills.assembly import PlaceGroupOnAssembly, TaskSkill
from flexasm.skills.base import SkillMode, SkillOutcome
from flexasm.skills.cell import CellModel, inv
from flexasm.skills.engine import SkillContext
from flexasm.world.state import ObjectState
from flexasm.world.store import ProductStore


@pytest.fixture(scope="module")
def lshape():
    p = load_product("l-shape")
    return p, plan(p)


@pytest.fixture(scope="module")
def lshape_valid():
    p = load_product("l-shape")
    return p, validate(p)


def _ctx(p, r, **kw):
    cell = CellModel(p, r.steps)
    return SkillContext(world=cell.initial_world(), cell=cell, rng=np.random.default_rng(0), q=HOME_Q.copy(), **kw)


def _run_until(p, v, task_type, **kw):
    """The validated plan's tasks in simulate mode up to the first of `task_type`; (ctx, results)."""
    cell = CellModel(p, v.steps, fixture_yaw=v.fixture_yaw)
    ctx = SkillContext(world=cell.initial_world(), cell=cell, rng=np.random.default_rng(0), q=HOME_Q.copy(),
                       q_hints=dict(v.q_hints), **kw)
    results = []
    for step in v.steps:
        results.append((step, TaskSkill(step).run(ctx, SkillMode.SIMULATE, str(step.step))))
        if step.task_type == task_type:
            break
    return ctx, results


def test_the_upright_takes_its_nut_in_the_nut_fixture_and_joins_the_base_as_a_group(lshape_valid, tmp_path):
    """l-shape, simulate mode: the upright goes from storage into the nut fixture, is located by touch, takes its
    slot nut there, and is carried with it onto the base, where the assembly fixture clamps it; the world state
    and the store follow every skill."""
    p, v = lshape_valid
    assert v.valid, v.reason
    store = ProductStore(f"sqlite:///{tmp_path / 'flexasm.db'}")
    store.add_product(p.name, {"name": p.name})
    run = store.start_run(p.name, None, mode="simulate")
    events = []
    ctx, results = _run_until(p, v, "position_two_profiles", store=store, run_id=run, on_event=events.append)
    assert [s.task_type for s, _ in results][-1] == "position_two_profiles"
    for step, res in results:
        assert res.outcome is SkillOutcome.SUCCEEDED, (step.step, res.reason)
    first_nut = next(s for s, _ in results if s.task_type == "insert_first_slot_nut" and "P2" in s.fixed)
    names = [e[2] for e in events if e[0] == "end"]
    assert {"PlacePegInHole", "LocateByTouch", "Clamp", "MoveFree", "Grip", "Release"} <= set(names)
    P2, P1, N = (ctx.world.by_part(n) for n in ("P2", "P1", first_nut.moving[0]))
    assert P2.state is ObjectState.PLACED and P2.holder == "fixture"  # clamped on the assembly
    assert ctx.world.grippers["gripper"] is None and not ctx.in_hand
    assert N.group == P2.group != P1.group  # carried as a group; joined to the base only by its screws
    # the upright sits where the product puts it relative to the base, its nut in it as planned
    part = {q.name: q for q in p.parts}
    assert np.allclose(inv(P1.H_WO) @ P2.H_WO, inv(part["P1"].H_WP) @ part["P2"].H_WP, atol=1e-6)
    H_nut, H_goal = inv(P2.H_WO) @ N.H_WO, inv(part["P2"].H_WP) @ part[N.part].H_WP
    assert np.allclose(H_nut[:3, 3], H_goal[:3, 3], atol=1e-6)  # up to the nut's half turn about its z
    assert np.allclose(H_nut[:3, 2], H_goal[:3, 2], atol=1e-6)
    rows = store.skills(run)
    assert rows[0]["path"] == "1/insert_first_slot_nut"  # in the order they started
    assert rows[1]["path"].startswith("1/insert_first_slot_nut/")
    assert all(row["outcome"] == "succeeded" for row in rows)
    resume = store.resume_point(run)
    assert resume.world is not None and resume.world.by_part("P2").state is ObjectState.PLACED


def test_placing_what_is_not_carried_is_a_typed_failure(lshape):
    p, r = lshape
    ctx = _ctx(p, r)
    step = next(s for s in r.steps if s.task_type == "position_two_profiles")
    res = PlaceGroupOnAssembly(step).run(ctx, SkillMode.SIMULATE)
    assert res.outcome is SkillOutcome.PRECONDITION_FAILED
    assert "not carried" in res.reason
