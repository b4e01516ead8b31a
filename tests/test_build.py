"""Execute mode in the simulated build cell: the skills build a product from parts at offsets they are not
told, and the ground truth (MuJoCo) judges the result."""

from __future__ import annotations

import csv
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from flexasm.experiments.build import GOAL_POS_TOL, execute
from flexasm.experiments.build_report import SkillLog, write_report
from flexasm.experiments.validate import validate
from flexasm.planning.planner import plan
from flexasm.planning.spec import load_product
from flexasm.skills.assembly import PlaceSlotNutIntoProfile
from flexasm.skills.cell import CellModel
from flexasm.skills.engine import SkillContext
from flexasm.world.cell import CellLayout

EXE = str(Path(sys.executable).parent / "flexasm")

@pytest.fixture(scope="module")
def bracket():
    p = load_product("profile-bracket")
    return p, validate(p)


def test_a_bracket_is_screwed_onto_a_profile_and_the_truth_agrees(bracket, tmp_path):
    """The base located by touch, a slot nut slid into its slot, the bracket put over it, the screw seated by
    a search across its axis and tightened: every part within 1 mm and 2 deg of its goal relative to the base
    by the ground truth, the screw fastened, no success the truth refutes (offsets of seed 3)."""
    p, v = bracket
    assert v.valid and [t["task_type"] for t in v.tasks] == ["insert_first_slot_nut", "add_angle_bracket",
                                                             "add_screw"]
    log = SkillLog()
    r = execute(p, v, CellLayout(), seed=3, on_event=log)
    assert r.located["outcome"] == "succeeded"
    assert [t["outcome"] for t in r.tasks] == ["succeeded"] * 3, r.failures
    assert set(r.parts_at_goal) == {"N1", "B1", "S1"} and r.fastened == {"S1": True}
    for name, (dp_mm, da_deg) in r.goal_errors_mm.items():
        assert dp_mm <= GOAL_POS_TOL * 1e3 and da_deg <= 2.0, (name, dp_mm, da_deg)
    assert r.success and not r.false_success
    assert 30.0 < r.execution_time_s < 400.0
    # the report: the result as --json prints it, the plan, every skill that ended, the tasks' times
    files = write_report(r, log, tmp_path)
    assert json.loads((tmp_path / "build.json").read_text())["success"] is True
    assert [s["task_type"] for s in json.loads((tmp_path / "plan.json").read_text())["steps"]] == \
        [t["task_type"] for t in v.tasks]
    rows = list(csv.DictReader(open(tmp_path / "skills.csv")))
    assert rows[-1]["path"] == "3/add_screw" and rows[-1]["outcome"] == "succeeded"
    assert {"LocateByTouch", "EnterSlot", "SeatScrew", "Tighten"} <= {row["skill"] for row in rows}
    assert abs(sum(float(row["time_s"]) for row in rows if row["path"].count("/") == 1
                   and not row["path"].startswith("0/")) -
               sum(t["time_s"] for t in r.tasks)) < 0.05 * r.execution_time_s
    assert all(f.stat().st_size > 0 for f in files) and (tmp_path / "tasks.png").stat().st_size > 5000


def test_a_failing_task_ends_typed_and_the_truth_is_told(bracket):
    """Offsets of up to 20 mm, four times what the cell is laid out for: the base's touches find no face where
    they look, or meet it early, the run ends with that typed outcome naming the skill, and no task is run or
    claimed."""
    p, v = bracket
    r = execute(p, v, CellLayout(), seed=1, offset_max=0.02)
    assert not r.success and r.failures and r.tasks == []
    f = r.failures[0]
    assert f["task_type"] == "locate_base" and f["outcome"] in {"no_contact", "robot_stopped", "unreachable"}
    assert f["skill"].startswith("0/LocateByTouch/") and f["reason"]
    assert not r.false_success


def test_a_nut_is_not_slid_into_a_profile_that_only_stands():
    """The l-shape's upright in storage takes its nut only in a fixture: lying loose, the slot entry's search
    would push it away (a precondition the skill checks); in the assembly fixture's profile the same skill has
    nothing against it."""
    p = load_product("l-shape")
    r = plan(p)
    cell = CellModel(p, r.steps, CellLayout())
    ctx = SkillContext(world=cell.initial_world(), cell=cell)
    by_nut = {s.moving[0]: s for s in r.steps if s.task_type in ("insert_first_slot_nut",
                                                                 "insert_additional_slot_nut")}
    assert "P2 is neither in a fixture" in PlaceSlotNutIntoProfile(by_nut["N1b"]).check(ctx)
    assert PlaceSlotNutIntoProfile(by_nut["N1a"]).check(ctx) is None


def test_a_refused_step_goes_back_to_the_planner_and_an_invalid_plan_is_not_executed(tmp_path):
    """A failure injected in simulate mode: the nut fixture moved out of the arm's reach. The upright's first
    nut is refused (excluded with its reason), the planner is asked again without that joining and its next
    sequence avoids it; no plan validates, nothing is executed, the report holds the validation's reason."""
    p = load_product("l-shape")
    from flexasm.experiments.build import build

    log = SkillLog()
    r = build(p, CellLayout(nut_fixture_centre_xy=(0.9, -0.6)), max_replans=1, on_event=log)
    assert not r.success and r.tasks == [] and r.failures[0]["stage"] == "validation"
    assert np.isfinite(r.wall_s)
    v = r.validation
    assert (["N1b"], ["P2"]) in v.excluded and v.replans == 1  # the planner was asked again, and refused again
    why = next(e["reason"] for e in v.to_json()["excluded"] if e["moving"] == ["N1b"] and e["fixed"] == ["P2"])
    assert why.startswith(("unreachable", "precondition_failed")), why
    second = plan(p, exclude=v.excluded[:1])
    assert second.feasible
    assert all((sorted(s.moving), sorted(s.fixed)) != tuple(v.excluded[0]) for s in second.steps)
    write_report(r, log, tmp_path)
    j = json.loads((tmp_path / "build.json").read_text())
    assert j["success"] is False and j["failures"][0]["reason"]
    assert (tmp_path / "tasks.png").stat().st_size > 5000


def test_build_refuses_a_report_folder_it_would_overwrite(tmp_path):
    """`flexasm build --out DIR` into a non-empty folder: one line naming the option, exit code 2, before any
    planning; the folder's files are kept."""
    out = tmp_path / "report"
    out.mkdir()
    (out / "mine.txt").write_text("keep")
    r = subprocess.run([EXE, "build", "l-shape", "--out", str(out)], capture_output=True, text=True, timeout=300)
    assert r.returncode == 2, (r.stdout, r.stderr)
    lines = [ln for ln in r.stderr.strip().splitlines() if ln.strip()]
    assert len(lines) == 1 and "--out" in lines[0] and "--overwrite" in lines[0], r.stderr
    assert (out / "mine.txt").read_text() == "keep"
