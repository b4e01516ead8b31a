"""The skill engine: skills on three levels, four modes, synchronised with the world state (Publication 1
Sec. 6.1-6.2, Fig. 7-8).

A `CellSkill` is one object-centric skill with typed parameters. `run(ctx, mode)`:

1. records its start in the product store (parameters and the world state as it finds it);
2. checks its preconditions on the world state (`check`); a failed one ends it with PRECONDITION_FAILED;
3. runs the mode: `execute` on the robot, `simulate` on the believed workcell (inverse kinematics and
   collision-free transfers, nothing moves), `observe` (the robot is moved by someone else; the skill
   watches the measurements for its postcondition), `predict` (the expected duration, nothing checked);
4. on success applies its effects to the world state (`effects`), so the next skill finds what it left;
5. records its typed outcome, the reason and the world state it leaves.

Composite skills (`SkillSequence`: object and application level) build their children when they start,
from the world state of that moment, and stop at the first child that fails; the failure's outcome and
reason travel up unchanged, with the child's path, to the planner (`flexasm.experiments.build`).
"""

from __future__ import annotations

import time
from abc import ABC, abstractmethod
from dataclasses import dataclass, field
from typing import Any, Callable

from flexasm.skills.base import SkillMode, SkillOutcome, SkillResult
from flexasm.world.state import WorldState, WorldStateError

# An event for a live display or a log: (kind, path, skill name, detail dict); kind is "start" or "end".
Event = tuple[str, str, str, dict]


@dataclass
class SkillContext:
    """What a skill runs with: the robot (execute, observe), the world state it keeps in step, the cell
    it plans in, the store it reports to, and the run's random generator."""

    world: WorldState
    cell: Any  # flexasm.skills.cell.CellModel: layout, robot model, tools, the believed scene
    robot: Any = None  # a cell robot (RobotInterface with gripper and tool changer); None in simulate/predict
    store: Any = None  # flexasm.world.store.ProductStore or None
    run_id: int | None = None
    rng: Any = None  # numpy.random.Generator
    on_event: Callable[[Event], None] | None = None
    results: list[SkillResult] = field(default_factory=list)  # every skill's result, in the order they ended
    clock: float = 0.0  # s, robot time in execute/observe, predicted time in simulate/predict
    # the skills' local state, kept in step with the world state at each skill's start and end
    q: Any = None  # (n,) rad: the joints at the last planned motion's end (simulate mode)
    tool: str | None = None  # the tool coupled at the flange
    in_hand: dict = field(default_factory=dict)  # object id -> H_AP, its believed pose in the flange
    finger_width: float | None = None  # m, the gripper's opening as last commanded or measured; None: fully open
    last_H_BT: Any = None  # the task frame where the last straight motion ended (execute mode)
    q_hints: dict = field(default_factory=dict)  # skill path -> joints the validation reached its target with
    target_seeds: list = field(default_factory=list)  # joints a skill found its chosen target at (transfer's IK seeds)

    def emit(self, kind: str, path: str, name: str, detail: dict) -> None:
        if self.on_event is not None:
            self.on_event((kind, path, name, detail))


class CellSkill(ABC):
    """One skill. Subclasses set `name` and `level`, implement `execute` and `simulate`, and may override
    `check`, `effects`, `observe` and `predict`."""

    name: str = "skill"
    level: str = "device"  # "device", "object" or "application" (Publication 1 Fig. 7)
    changes_load: bool = False  # the load on the flange changes with it: the robot's load data follow

    def params(self) -> dict:
        """The skill's parameters as JSON data (stored with its start)."""
        return {}

    def check(self, ctx: SkillContext) -> str | None:
        """None when the preconditions hold on the world state, else why not."""
        return None

    def effects(self, ctx: SkillContext, result: SkillResult) -> None:
        """The symbolic and geometric changes of a successful run (on `ctx.world`, `ctx.in_hand`)."""

    @abstractmethod
    def execute(self, ctx: SkillContext, path: str) -> SkillResult: ...

    @abstractmethod
    def simulate(self, ctx: SkillContext, path: str) -> SkillResult: ...

    def observe(self, ctx: SkillContext, path: str) -> SkillResult:
        return self._result(SkillMode.OBSERVE, SkillOutcome.PRECONDITION_FAILED,
                            f"{self.name} cannot be observed: it has no postcondition to watch for", 0.0)

    def predict(self, ctx: SkillContext, path: str) -> SkillResult:
        return self._result(SkillMode.PREDICT, SkillOutcome.SUCCEEDED, "predicted", self.expected_duration(ctx))

    def expected_duration(self, ctx: SkillContext) -> float:
        """s, the skill's expected duration (predict mode); device skills know theirs."""
        return 0.0

    # ------------------------------------------------------------------ the run
    def run(self, ctx: SkillContext, mode: SkillMode = SkillMode.EXECUTE, path: str = "", tag: str = "") -> SkillResult:
        """tag: told apart from a sibling of the same name (`#2`, `#3`, ...) in its path."""
        path = f"{path}/{self.name}{tag}" if path else f"{self.name}{tag}"
        sid = None
        if ctx.store is not None and ctx.run_id is not None and mode in (SkillMode.EXECUTE, SkillMode.SIMULATE):
            sid = ctx.store.skill_started(ctx.run_id, path, self.name, self.params(), ctx.world)
        ctx.emit("start", path, self.name, {"mode": mode.value, "level": self.level})
        t0 = time.perf_counter()
        why = self.check(ctx)
        if why is not None:
            result = self._result(mode, SkillOutcome.PRECONDITION_FAILED, why, 0.0)
        else:
            result = {SkillMode.EXECUTE: self.execute, SkillMode.SIMULATE: self.simulate,
                      SkillMode.OBSERVE: self.observe, SkillMode.PREDICT: self.predict}[mode](ctx, path)
        result.details.setdefault("path", path)
        result.details["wall_s"] = round(time.perf_counter() - t0, 3)
        if result.succeeded:
            try:
                self.effects(ctx, result)
            except WorldStateError as e:  # the world state refuses: the skill did not do what it claims
                result = self._result(mode, SkillOutcome.PRECONDITION_FAILED, f"world state: {e}",
                                      result.duration_s, result.details)
        if result.succeeded and self.changes_load and ctx.robot is not None and mode is SkillMode.EXECUTE:
            ctx.robot.set_payload(*ctx.cell.payload(ctx.world, ctx.tool, ctx.in_hand))
        if mode in (SkillMode.SIMULATE, SkillMode.PREDICT):
            ctx.clock += result.duration_s if self.level == "device" else 0.0
        if sid is not None:
            ctx.store.skill_ended(sid, result.outcome.value, result.reason, ctx.world)
        ctx.results.append(result)
        ctx.emit("end", path, self.name, {"outcome": result.outcome.value, "reason": result.reason,
                                          "duration_s": round(result.duration_s, 3)})
        return result

    def _result(self, mode: SkillMode, outcome: SkillOutcome, reason: str, duration: float,
                details: dict | None = None) -> SkillResult:
        return SkillResult(self.name, mode, outcome, reason, float(duration), dict(details or {}))


class SkillSequence(CellSkill):
    """A skill made of skills: its children are built at its start from the world state (`children`)."""

    level = "object"

    @abstractmethod
    def children(self, ctx: SkillContext, mode: SkillMode) -> list[CellSkill]: ...

    def _run_children(self, ctx: SkillContext, mode: SkillMode, path: str) -> SkillResult:
        total = 0.0
        done = []
        try:
            kids = self.children(ctx, mode)
        except WorldStateError as e:
            return self._result(mode, SkillOutcome.PRECONDITION_FAILED, f"world state: {e}", 0.0)
        seen: dict[str, int] = {}
        for kid in kids:
            seen[kid.name] = seen.get(kid.name, 0) + 1
            r = kid.run(ctx, mode, path, f"#{seen[kid.name]}" if seen[kid.name] > 1 else "")
            total += r.duration_s
            done.append(kid.name)
            if not r.succeeded:
                return self._result(mode, r.outcome, f"{r.details.get('path', kid.name)}: {r.reason}", total,
                                    {"failed": r.details.get("path", kid.name), "done": done[:-1],
                                     **{k: v for k, v in r.details.items() if k != "path"}})
        return self._result(mode, SkillOutcome.SUCCEEDED, f"{len(kids)} skills", total, {"done": done})

    def execute(self, ctx: SkillContext, path: str) -> SkillResult:
        return self._run_children(ctx, SkillMode.EXECUTE, path)

    def simulate(self, ctx: SkillContext, path: str) -> SkillResult:
        return self._run_children(ctx, SkillMode.SIMULATE, path)

    def observe(self, ctx: SkillContext, path: str) -> SkillResult:
        return self._run_children(ctx, SkillMode.OBSERVE, path)

    def predict(self, ctx: SkillContext, path: str) -> SkillResult:
        return self._run_children(ctx, SkillMode.PREDICT, path)
