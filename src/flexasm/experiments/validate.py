"""Validate a plan in simulate mode before it is executed (Publication 1 Sec. 6.2; issue: "simulate mode
validates the plan").

Every planned step's application-level skill runs in simulate mode on the workcell as believed (nominal
storage and fixture poses): each transfer is planned collision-free (OMPL on MuJoCo's collision checks), each
straight or guarded motion is checked by inverse kinematics (mink), and each skill's duration is predicted from
its timing. The product is tried in the fixture's two turns (0 and 180 deg about the vertical). A step that no
turn can do goes back to the planner, excluded (`plan(exclude=...)`), and the planner proposes the next
sequence; this repeats until a plan validates, no plan is left, or `max_replans` is spent.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from flexasm.planning.planner import grasp_key, plan
from flexasm.planning.spec import Product
from flexasm.skills.assembly import LocateByTouch, TaskSkill
from flexasm.skills.base import SkillMode
from flexasm.skills.cell import CellModel
from flexasm.skills.engine import SkillContext
from flexasm.world.cell import CellLayout

HOME_Q = np.array([0.0, -0.35, 0.0, -1.9, 0.0, 0.85, 0.0])  # rad, the iiwa's start posture: flange down
FIXTURE_TURNS = (0.0, np.pi, np.pi / 2, -np.pi / 2)  # rad, tried in this order


@dataclass
class Validation:
    product: str
    valid: bool
    replans: int
    fixture_yaw: float | None
    tasks: list[dict]  # the validated (or last tried) plan's tasks, each with outcome and predicted time
    excluded: list[tuple[list[str], list[str]]] = field(default_factory=list)
    reason: str = ""
    wall_s: float = 0.0
    why_excluded: list[str] = field(default_factory=list)  # each exclusion's reason: the failing skill's
    steps: list = field(default_factory=list)  # the validated (or last tried) plan's steps (planner.Step)
    q_hints: dict = field(default_factory=dict)  # skill path -> the joints its transfer's target was reached with
    grasps_refused: list = field(default_factory=list)  # grasps sent back to the planner: step, grasp, reason

    def to_json(self) -> dict:
        predicted = sum(t["predicted_s"] for t in self.tasks)
        n = max(len(self.tasks), 1)
        return {"product": self.product, "valid": self.valid, "replans": self.replans,
                "fixture_yaw_deg": None if self.fixture_yaw is None else round(float(np.degrees(self.fixture_yaw)), 1),
                "tasks": self.tasks, "tasks_valid": sum(t["outcome"] == "succeeded" for t in self.tasks),
                "predicted_time_s": round(predicted, 1), "per_joining_operation_s": round(predicted / n, 1),
                "grasps_refused": self.grasps_refused,
                "excluded": [{"moving": m, "fixed": f, "reason": w} for (m, f), w in
                             zip(self.excluded, self.why_excluded + [""] * len(self.excluded))],
                "reason": self.reason,
                "wall_s": round(self.wall_s, 2)}


def _try(product: Product, steps, layout: CellLayout, yaw: float, seed: int,
         hints: dict) -> tuple[list[dict], int | None]:
    """Simulate every task with the product turned by `yaw`; (task rows, index of the failing step, -1 for the
    base's localisation, or None);
    `hints` takes the joints of each transfer's target."""
    cell = CellModel(product, steps, layout, fixture_yaw=yaw)
    ctx = SkillContext(world=cell.initial_world(), cell=cell, rng=np.random.default_rng(seed), q=HOME_Q.copy(),
                       q_hints=hints)
    rows = []
    loc = LocateByTouch(product.parts[product.base].name).run(ctx, SkillMode.SIMULATE, "0")
    if not loc.succeeded:
        return [{"step": 0, "task_type": "locate_base", "moving": [], "skills": ["LocateByTouch"],
                 "outcome": loc.outcome.value, "reason": loc.reason, "predicted_s": 0.0}], -1
    for k, s in enumerate(steps):
        r = TaskSkill(s).run(ctx, SkillMode.SIMULATE, str(s.step))
        rows.append({"step": s.step, "task_type": s.task_type, "moving": list(s.moving), "skills": list(s.skills),
                     "outcome": r.outcome.value, "reason": r.reason, "predicted_s": round(r.duration_s, 2)})
        if not r.succeeded:
            return rows, k
    return rows, None


def validate(product: Product, layout: CellLayout = CellLayout(), *, max_replans: int = 8, seed: int = 0,
             exclude=()) -> Validation:
    t0 = time.perf_counter()
    excluded = [(sorted(m), sorted(f)) for m, f in exclude]
    why: list[str] = ["given"] * len(excluded)
    refused_grasps: list = []
    grasps_refused: list[dict] = []
    last = ([], None, [], {})  # the furthest-reaching try so far: rows, fixture turn, steps, hints

    def result(valid: bool, attempt: int, reason: str) -> Validation:
        rows, yaw, steps, hints = last
        return Validation(product.name, valid, attempt, yaw, rows, excluded, reason, time.perf_counter() - t0, why,
                          steps, hints, grasps_refused)

    for attempt in range(max_replans + 1):
        r = plan(product, exclude=excluded, exclude_grasps=refused_grasps)
        if not r.feasible:
            return result(False, attempt, "no assembly sequence is left without the excluded joinings")
        best = None
        for yaw in FIXTURE_TURNS:
            hints: dict = {}
            rows, failed = _try(product, r.steps, layout, yaw, seed, hints)
            if failed is None:
                last = (rows, yaw, list(r.steps), hints)
                return result(True, attempt, "")
            if best is None or failed > best[1]:
                best = (rows, failed, yaw, hints)
        rows, failed, yaw, hints = best
        last = (rows, yaw, list(r.steps), hints)
        if failed < 0:
            return result(False, attempt, f"the base part cannot be located: {rows[0]['reason']}")
        s = r.steps[failed]
        reason = f"{rows[failed]['outcome']}: {rows[failed]['reason']}"
        if "centre_m" in s.grasp and rows[failed]["outcome"] == "unreachable":
            refused_grasps.append(grasp_key(s.grasp))  # the joining again, with its next grasp
            grasps_refused.append({"step": s.step, "grasp": s.grasp, "reason": reason})
            continue
        excluded.append((sorted(s.moving), sorted(s.fixed)))
        why.append(reason)
    return result(False, max_replans, f"no valid plan within {max_replans} replans")
