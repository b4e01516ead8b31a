"""Execute mode in the simulated build cell: the skills build the first tasks of the l-shape from parts at
offsets they are not told, and the ground truth (MuJoCo) judges the result."""

from __future__ import annotations

import numpy as np
import pytest

from flexasm.experiments.build import GOAL_POS_TOL, execute
from flexasm.experiments.validate import validate
from flexasm.planning.spec import load_product
from flexasm.world.cell import CellLayout


@pytest.fixture(scope="module")
def lshape():
    p = load_product("l-shape")
    return p, validate(p)


def test_the_first_tasks_are_built_and_the_truth_agrees(lshape):
    """The base located by touch, a slot nut slid into its slot and the upright profile placed: both within
    1 mm of their goal relative to the base, by the ground truth; no task reports a success the truth
    refutes (offsets of seed 2)."""
    p, v = lshape
    assert [t["outcome"] for t in v.tasks[:2]] == ["succeeded", "succeeded"]
    r = execute(p, v, CellLayout(), seed=2, max_tasks=2)
    assert r.located["outcome"] == "succeeded"
    assert [t["outcome"] for t in r.tasks] == ["succeeded", "succeeded"], r.failures
    assert set(r.parts_at_goal) == {"N1a", "P2"}
    for name, (dp_mm, da_deg) in r.goal_errors_mm.items():
        assert dp_mm <= GOAL_POS_TOL * 1e3 and da_deg <= 2.0, (name, dp_mm, da_deg)
    assert not r.false_success
    assert not r.success  # two of six tasks are not a built product
    assert 10.0 < r.execution_time_s < 200.0


def test_a_failing_task_ends_typed_and_the_truth_is_told(lshape):
    """Offsets of up to 20 mm, four times what the cell is laid out for: the base's touches find no face where
    they look, or meet it early, the run ends with that typed outcome naming the skill, and no task is run or
    claimed."""
    p, v = lshape
    r = execute(p, v, CellLayout(), seed=1, max_tasks=2, offset_max=0.02)
    assert not r.success and r.failures and r.tasks == []
    f = r.failures[0]
    assert f["task_type"] == "locate_base" and f["outcome"] in {"no_contact", "robot_stopped", "unreachable"}
    assert f["skill"].startswith("0/LocateByTouch/") and f["reason"]
    assert not r.false_success


def test_a_nut_is_not_slid_into_a_profile_that_only_stands(lshape):
    """The upright of the l-shape stands on the base, loose until its bracket is screwed: the validation refuses
    to slide its slot nut in there (the search would push it away), and the plan goes back to the planner."""
    _, v = lshape
    assert any(w.startswith("precondition_failed") and "P2 is neither in a fixture" in w for w in v.why_excluded)


def test_an_invalid_plan_is_not_executed(lshape):
    p, v = lshape
    from flexasm.experiments.build import build

    r = build(p, max_replans=0)
    assert not r.success and r.tasks == [] and r.failures[0]["stage"] == "validation"
    assert np.isfinite(r.wall_s)
