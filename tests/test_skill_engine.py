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


def _ctx(p, r, **kw):
    cell = CellModel(p, r.steps)
    return SkillContext(world=cell.initial_world(), cell=cell, rng=np.random.default_rng(0), q=HOME_Q.copy(), **kw)


def test_position_two_profiles_validates_and_leaves_the_profile_at_its_goal(lshape):
    p, r = lshape
    events = []
    ctx = _ctx(p, r, on_event=events.append)
    step = r.steps[0]
    assert step.task_type == "position_two_profiles"
    res = TaskSkill(step).run(ctx, SkillMode.SIMULATE)
    assert res.outcome is SkillOutcome.SUCCEEDED, res.reason
    assert res.duration_s > 1.0  # the transfers' predicted time
    P2, P1 = ctx.world.by_part("P2"), ctx.world.by_part("P1")
    assert P2.state is ObjectState.PLACED and ctx.world.grippers["gripper"] is None and not ctx.in_hand
    # P2 sits where the product puts it relative to P1 (the world state's belief)
    H_rel = inv(P1.H_WO) @ P2.H_WO
    H_goal = inv(p.parts[p.index("P1")].H_WP) @ p.parts[p.index("P2")].H_WP
    assert np.allclose(H_rel, H_goal, atol=1e-6)
    names = [e[2] for e in events if e[0] == "end"]
    assert "MoveFree" in names and "Grip" in names and "Release" in names
    assert events[-1][1] == "position_two_profiles"


def test_skills_are_recorded_with_world_snapshots(lshape, tmp_path):
    p, r = lshape
    store = ProductStore(f"sqlite:///{tmp_path / 'flexasm.db'}")
    store.add_product(p.name, {"name": p.name})
    run = store.start_run(p.name, None, mode="simulate")
    ctx = _ctx(p, r, store=store, run_id=run)
    assert TaskSkill(r.steps[0]).run(ctx, SkillMode.SIMULATE).succeeded
    rows = store.skills(run)
    assert rows[0]["path"] == "position_two_profiles"  # in the order they started
    assert rows[1]["path"] == "position_two_profiles/PickUpGroupFromStorage"
    assert all(row["outcome"] == "succeeded" for row in rows)
    resume = store.resume_point(run)
    assert resume.world is not None and resume.world.by_part("P2").state is ObjectState.PLACED


def test_placing_what_is_not_carried_is_a_typed_failure(lshape):
    p, r = lshape
    ctx = _ctx(p, r)
    res = PlaceGroupOnAssembly(r.steps[0]).run(ctx, SkillMode.SIMULATE)
    assert res.outcome is SkillOutcome.PRECONDITION_FAILED
    assert "not carried" in res.reason


def test_a_refused_step_goes_back_to_the_planner(lshape):
    """Validation refuses a step (here: a slot nut the arm cannot bring to its slot's end with the side-mounted
    nut tool), the planner is asked again without that joining and proposes a different sequence."""
    p, _ = lshape
    v = validate(p, max_replans=1)
    assert v.excluded, "the first plan is refused in this layout"
    moving, fixed = v.excluded[0]
    second = plan(p, exclude=v.excluded[:1])
    assert second.feasible
    assert all((sorted(s.moving), sorted(s.fixed)) != (moving, fixed) for s in second.steps)
    j = v.to_json()
    assert j["excluded"][0]["reason"].startswith(("unreachable", "precondition_failed"))
    assert all(t["outcome"] in {o.value for o in SkillOutcome} for t in j["tasks"])
