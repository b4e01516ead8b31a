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

from flexasm.planning.planner import plan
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

    def to_json(self) -> dict:
        predicted = sum(t["predicted_s"] for t in self.tasks)
        n = max(len(self.tasks), 1)
        return {"product": self.product, "valid": self.valid, "replans": self.replans,
                "fixture_yaw_deg": None if self.fixture_yaw is None else round(float(np.degrees(self.fixture_yaw)), 1),
                "tasks": self.tasks, "tasks_valid": sum(t["outcome"] == "succeeded" for t in self.tasks),
                "predicted_time_s": round(predicted, 1), "per_joining_operation_s": round(predicted / n, 1),
                "excluded": [{"moving": m, "fixed": f, "reason": w} for (m, f), w in
                             zip(self.excluded, self.why_excluded + [""] * len(self.excluded))],
                "reason": self.reason,
                "wall_s": round(self.wall_s, 2)}


def _try(product: Product, steps, layout: CellLayout, yaw: float, seed: int) -> tuple[list[dict], int | None]:
    """Simulate every task with the product turned by `yaw`; (task rows, index of the failing step or None)."""
    cell = CellModel(product, steps, layout, fixture_yaw=yaw)
    ctx = SkillContext(world=cell.initial_world(), cell=cell, rng=np.random.default_rng(seed), q=HOME_Q.copy())
    rows = []
    loc = LocateByTouch(product.parts[product.base].name).run(ctx, SkillMode.SIMULATE)
    if not loc.succeeded:
        return [{"step": 0, "task_type": "locate_base", "moving": [], "skills": ["LocateByTouch"],
                 "outcome": loc.outcome.value, "reason": loc.reason, "predicted_s": 0.0}], 0
    for k, s in enumerate(steps):
        r = TaskSkill(s).run(ctx, SkillMode.SIMULATE)
        rows.append({"step": s.step, "task_type": s.task_type, "moving": list(s.moving), "skills": list(s.skills),
                     "outcome": r.outcome.value, "reason": r.reason, "predicted_s": round(r.duration_s, 2)})
        if not r.succeeded:
            return rows, k
    return rows, None


def validate(product: Product, layout: CellLayout = CellLayout(), *, max_replans: int = 5, seed: int = 0,
             exclude=()) -> Validation:
    t0 = time.perf_counter()
    excluded = [(sorted(m), sorted(f)) for m, f in exclude]
    last_rows: list[dict] = []
    last_steps: list = []
    last_yaw = None
    why: list[str] = ["given"] * len(excluded)
    for attempt in range(max_replans + 1):
        r = plan(product, exclude=excluded)
        if not r.feasible:
            return Validation(product.name, False, attempt, last_yaw, last_rows, excluded,
                              "no assembly sequence is left without the excluded joinings", time.perf_counter() - t0,
                              why, last_steps)
        best = None
        for yaw in FIXTURE_TURNS:
            rows, failed = _try(product, r.steps, layout, yaw, seed)
            if failed is None:
                return Validation(product.name, True, attempt, yaw, rows, excluded, "", time.perf_counter() - t0,
                                  why, list(r.steps))
            if best is None or failed > best[1]:
                best = (rows, failed, yaw)
        last_rows, failed, last_yaw = best
        last_steps = list(r.steps)
        s = r.steps[failed]
        excluded.append((sorted(s.moving), sorted(s.fixed)))
        why.append(f"{last_rows[failed]['outcome']}: {last_rows[failed]['reason']}")
    return Validation(product.name, False, max_replans, last_yaw, last_rows, excluded,
                      f"no valid plan within {max_replans} replans", time.perf_counter() - t0, why, last_steps)
