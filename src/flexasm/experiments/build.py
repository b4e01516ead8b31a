"""Build a product in the simulated build cell: plan, validate in simulate mode, execute every task's skills on
the simulated robot, and judge the result against the ground truth (Publication 1 Sec. 6-7).

The skills see the robot only through its interface (joints, external torques, gripper, tool changer) and the
world state; the parts lie in storage and the base part in the fixture at offsets the skills are not told
(`BuildCell`). After the last task (or the first that fails) the truth is asked: each part's pose relative to
the base part against the product, and whether each screw is fastened. A build succeeded only when every task
reported success and the truth agrees; a task that reports success on a part the truth finds off its goal is a
false success.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from flexasm.experiments.validate import Validation, validate
from flexasm.planning.spec import Product
from flexasm.skills.assembly import SYMMETRY, LocateByTouch, TaskSkill
from flexasm.skills.base import SkillMode
from flexasm.skills.cell import CellModel, inv
from flexasm.skills.engine import SkillContext
from flexasm.world.cell import CellLayout

# A part counts as at its goal within these of the product's pose relative to the base part: the clearance
# of a slot nut in its slot (0.5 mm) and of a screw in its bracket's hole (0.6 mm), rounded up.
GOAL_POS_TOL = 1.0e-3  # m
GOAL_ANG_TOL = np.deg2rad(2.0)  # rad


@dataclass
class BuildResult:
    product: str
    success: bool
    tasks: list[dict]
    execution_time_s: float  # s, robot time of the executed tasks
    replans: int
    failures: list[dict]
    validation: Validation | None
    parts_at_goal: dict[str, bool] = field(default_factory=dict)
    goal_errors_mm: dict[str, list[float]] = field(default_factory=dict)  # per part: (position mm, angle deg)
    fastened: dict[str, bool] = field(default_factory=dict)
    false_success: bool = False
    wall_s: float = 0.0
    located: dict = field(default_factory=dict)  # the base part's localisation by touch

    def to_json(self) -> dict:
        n = max(len(self.tasks), 1)
        return {"product": self.product, "success": self.success, "tasks": len(self.tasks),
                "tasks_succeeded": sum(t["outcome"] == "succeeded" for t in self.tasks),
                "execution_time_s": round(self.execution_time_s, 1),
                "per_joining_operation_s": round(self.execution_time_s / n, 1), "replans": self.replans,
                "failures": self.failures, "false_success": self.false_success,
                "parts_at_goal": self.parts_at_goal, "goal_errors": self.goal_errors_mm, "fastened": self.fastened,
                "task_log": self.tasks, "located": self.located,
                "validation": None if self.validation is None else self.validation.to_json(),
                "wall_s": round(self.wall_s, 1)}


def _goal_errors(sim, product: Product, refs: dict[str, str] | None = None) -> dict[str, tuple[float, float]]:
    """Ground truth: each part's (position m, angle rad) error relative to the base part (or to `refs[part]`,
    the part its group is held by: a slot nut in a profile still waiting in the nut fixture) against the
    product, the angle taken over the part's symmetric turns about its own z (a slot nut turned by half a turn
    is the same nut in the same place)."""
    parts = {p.name: p for p in product.parts}
    out = {}
    for part in product.parts:
        ref = parts[(refs or {}).get(part.name, product.parts[product.base].name)]
        H_goal = sim.true_pose(ref.name) @ inv(ref.H_WP) @ part.H_WP
        E = inv(H_goal) @ sim.true_pose(part.name)
        m = SYMMETRY.get(part.type, 1)
        angles = []
        for k in range(m):
            c, s = np.cos(2 * np.pi * k / m), np.sin(2 * np.pi * k / m)
            R = E[:3, :3] @ np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
            angles.append(float(np.arccos(np.clip((np.trace(R) - 1.0) / 2.0, -1.0, 1.0))))
        out[part.name] = (float(np.linalg.norm(E[:3, 3])), min(angles))
    return out


def execute(product: Product, validation: Validation, layout: CellLayout, *, seed: int = 0,
            offset_max: float | None = None, store=None, run_id: int | None = None, on_event=None,
            max_tasks: int | None = None) -> BuildResult:
    """Execute a validated plan in a fresh simulated cell (parts at random offsets drawn from `seed`)."""
    from flexasm.sim.build_cell import BuildCell  # the simulator: only experiments and the command line know it

    t0 = time.perf_counter()
    steps = validation.steps[:max_tasks] if max_tasks is not None else validation.steps
    cell = CellModel(product, validation.steps, layout, fixture_yaw=validation.fixture_yaw)
    sim = BuildCell(product, layout, np.random.default_rng(seed), offset_max,
                    approaches={k: g.n for k, g in cell.grasps.items()}, nominal=cell.nominal,
                    H_B_product=cell.H_BW)
    robot = sim.robot
    ctx = SkillContext(world=cell.initial_world(), cell=cell, robot=robot, store=store, run_id=run_id,
                       rng=np.random.default_rng(seed + 1), on_event=on_event, q_hints=dict(validation.q_hints),
                       finger_width=robot.gripper.width)
    t_robot0 = robot.measure().t
    rows, failures = [], []
    base = product.parts[product.base].name
    loc = LocateByTouch(base).run(ctx, SkillMode.EXECUTE, "0")
    if not loc.succeeded:
        failures.append({"step": 0, "task_type": "locate_base", "outcome": loc.outcome.value,
                         "skill": loc.details.get("failed", ""), "reason": loc.reason})
        steps = []
    for s in steps:
        t_start = robot.measure().t
        r = TaskSkill(s).run(ctx, SkillMode.EXECUTE, str(s.step))
        rows.append({"step": s.step, "task_type": s.task_type, "moving": list(s.moving), "outcome": r.outcome.value,
                     "reason": r.reason, "time_s": round(robot.measure().t - t_start, 2)})
        if not r.succeeded:
            failures.append({"step": s.step, "task_type": s.task_type, "outcome": r.outcome.value,
                             "skill": r.details.get("failed", ""), "reason": r.reason})
            break
    # a part whose group has not reached the assembly yet is judged in its group (a nut in its profile that
    # waits in the nut fixture)
    base_group = ctx.world.by_part(base).group
    refs = {}
    for o in ctx.world.objects.values():
        members = ctx.world.group_members(o.id)
        if o.part is None or o.group == base_group or any(m.holder == "fixture" for m in members):
            continue
        held = [m.part for m in members if m.type == "profile" and m.part != o.part]
        if held:
            refs[o.part] = held[0]
    errors = _goal_errors(sim, product, refs)
    done = {p for row in rows if row["outcome"] == "succeeded" for p in row["moving"]}
    at_goal = {name: bool(dp <= GOAL_POS_TOL and da <= GOAL_ANG_TOL) for name, (dp, da) in errors.items()
               if name in done}
    fastened = {name: sim.fastened(name) for name in sim.parts_of_type("screw") if name in done}
    all_tasks = not failures and len(rows) == len(validation.steps)
    located = {"base": base, "outcome": loc.outcome.value, "reason": loc.reason}
    truth_ok = all(at_goal.values()) and all(fastened.values())
    false_success = any(row["outcome"] == "succeeded" for row in rows) and not truth_ok
    errs = {name: [round(dp * 1e3, 2), round(float(np.degrees(da)), 2)] for name, (dp, da) in errors.items()
            if name in done}
    return BuildResult(product.name, all_tasks and truth_ok, rows, robot.measure().t - t_robot0,
                       validation.replans, failures, validation, at_goal, errs, fastened, false_success,
                       time.perf_counter() - t0, located)


def build(product: Product, layout: CellLayout = CellLayout(), *, seed: int = 0, offset_max: float | None = None,
          store=None, on_event=None, max_replans: int = 8) -> BuildResult:
    """Plan, validate and execute `product`; a plan that does not validate is not executed."""
    t0 = time.perf_counter()
    v = validate(product, layout, max_replans=max_replans, seed=seed)
    if not v.valid:
        last = next((t for t in v.tasks if t["outcome"] != "succeeded"), None)
        failures = [{"step": None if last is None else last["step"], "stage": "validation",
                     "outcome": "not_valid", "reason": v.reason,
                     "excluded": [f"{' '.join(m)} onto {' '.join(f)}" for m, f in v.excluded]}]
        return BuildResult(product.name, False, [], 0.0, v.replans, failures, v, wall_s=time.perf_counter() - t0)
    run_id = None
    if store is not None:
        store.add_product(product.name, {"name": product.name, "source": str(product.source)}, overwrite=True)
        plan_id = store.add_plan(product.name, {"steps": [s.to_json() for s in v.steps],
                                                "fixture_yaw_deg": float(np.degrees(v.fixture_yaw))})
        run_id = store.start_run(product.name, plan_id, mode="execute")
    r = execute(product, v, layout, seed=seed, offset_max=offset_max, store=store, run_id=run_id, on_event=on_event)
    if store is not None:
        store.end_run(run_id, "succeeded" if r.success else "failed")
    r.wall_s = time.perf_counter() - t0
    return r
