"""From a product to its chosen assembly sequence (Publication 1 Sec. 5.3).

`plan(product)` runs the disassembly analysis, generates the AND/OR graph and searches it for the
cheapest assembly tree: every joining needs a feasible grasp of its moving side (nodes without one
are discarded); the cost of a tree, linearised as "build the fixed side, build the moving side,
join", is

    reorientation_cost * (joinings not from above) + tool_change_cost * (tool changes)
    + difficulty_cost * sum(blocked fraction of the directions of each joining)

found exactly by dynamic programming over the graph with the first and the last tool of each
subtree as state. The result is one task per joining operation, each classified (`TASKS`) and
mapped to a skill.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from flexasm.planning import grasps as G
from flexasm.planning.config import PlanSettings
from flexasm.planning.disassembly import DisassemblyMaps, MapCache, _pieces, analyse
from flexasm.planning.graph import AndOrGraph, Cut, blocking_pairs, build_graph
from flexasm.planning.spec import Product
from flexasm.planning.tasks import TaskPatterns, UnclassifiedTask

# Task classes and the skill that carries each out: "insert" is the tactile insertion skill
# (flexasm.skills.insert), the rest are device primitives of the skill engine.
TASKS = {"screw": "screw_in", "insert": "insert", "place": "pick_and_place"}


@dataclass(frozen=True)
class Step:
    step: int
    moving: tuple[str, ...]
    fixed: tuple[str, ...]
    direction: tuple[float, float, float]  # unit assembly motion of the moving side (product frame)
    free_directions: int  # how many sampled directions were free for this cut
    tool: str
    grasp: dict
    task: str
    skill: str
    upright: bool  # joined from above (no turn of the fixture)
    # the task type of the pattern matrix (`tasks.TaskPatterns`, Publication 1 Fig. 10) and its skill sequence;
    # None and () where no row covers the joining
    task_type: str | None = None
    skills: tuple[str, ...] = ()

    def to_json(self) -> dict:
        return {"step": self.step, "moving": list(self.moving), "fixed": list(self.fixed),
                "direction": [round(v, 4) for v in self.direction], "free_directions": self.free_directions,
                "tool": self.tool, "grasp": self.grasp, "task": self.task, "skill": self.skill,
                "upright": self.upright, "task_type": self.task_type, "skills": list(self.skills)}


@dataclass
class PlanResult:
    product: Product
    maps: DisassemblyMaps
    graph: AndOrGraph
    steps: list[Step]
    feasible: bool
    blocking: list[dict]  # when not feasible: which parts hold which
    timings: dict = field(default_factory=dict)
    reorientations: int = 0
    tool_changes: int = 0

    def to_json(self) -> dict:
        return {"product": self.product.name, "parts": len(self.product.parts),
                "and_or_nodes": len(self.graph.nodes), "and_or_edges": self.graph.n_edges,
                "sequences": self.graph.count_sequences(), "trees": self.graph.count_trees(),
                "feasible": self.feasible, "blocking_pairs": self.blocking,
                "plan": [s.to_json() for s in self.steps],
                "reorientations": self.reorientations, "tool_changes": self.tool_changes,
                "directions": len(self.maps.D), "resolution_deg": round(self.maps.resolution_deg, 2),
                "graph_truncated": self.graph.truncated,
                "planning_time_s": round(sum(self.timings.values()), 4),
                "timings_s": {k: round(v, 4) for k, v in self.timings.items()}}


def _task(product: Product, cut: Cut, maps: DisassemblyMaps, k: int) -> str:
    """screw: a screw alone; insert: no other free direction next to the chosen one (a narrow
    passage: a peg in its hole, a slot nut along its slot); place: a cone of free directions."""
    if len(cut.moving) == 1 and product.parts[next(iter(cut.moving))].type == "screw":
        return "screw"
    near = np.cos(np.radians(1.5 * maps.resolution_deg))
    neighbours = int(np.sum(maps.D[list(cut.free)] @ maps.D[k] >= near)) - 1
    return "insert" if neighbours == 0 else "place"


class _Search:
    def __init__(self, product: Product, maps: DisassemblyMaps, graph: AndOrGraph, settings: PlanSettings,
                 exclude: frozenset = frozenset(), exclude_grasps: frozenset = frozenset()):
        self.p, self.maps, self.graph, self.s = product, maps, graph, settings
        self.exclude = exclude  # {(moving names, fixed names)}: joinings the validation refused
        self.exclude_grasps = exclude_grasps  # {grasp_key(...)}: grasps the validation refused
        self.e = settings.evaluation
        self.up = -product.gravity
        self.boxes = []
        for part in product.parts:
            if part.geom.boxes is not None:
                pc = _pieces(part, 0.0)
                self.boxes.append((pc.lo, pc.hi))
            else:
                self.boxes.append(G.part_boxes(part))
        self.table = G.GraspTable(product.parts, self.boxes, settings.gripper)
        self.com = np.array([pt.H_WP[:3, :3] @ pt.geom.centre_of_mass + pt.H_WP[:3, 3] for pt in product.parts])
        self.mass = np.array([pt.geom.mass for pt in product.parts])
        self.joins: dict = {}
        self.memo: dict = {}

    def join(self, cut: Cut):
        """(tool, direction index, grasp or None, cost) of a joining, or None without a grasp."""
        if cut in self.joins:
            return self.joins[cut]
        names = self.p.names
        if (frozenset(names[i] for i in cut.moving), frozenset(names[i] for i in cut.fixed)) in self.exclude:
            self.joins[cut] = None
            return None
        D = self.maps.D
        free = np.array(cut.free)
        order = free[np.lexsort((-(D[free] @ self.up), ~self._inside(free)))]
        mv = sorted(cut.moving)
        types = {self.p.parts[i].type for i in mv}
        out = None
        cos = np.cos(np.radians(self.e.upright_cone_deg))
        if len(mv) == 1 and types <= set(G.TOOLS):
            i = mv[0]
            for k in order[: self.e.directions_tried]:
                if self.table.tool_clear(i, self.p.parts[i], sorted(cut.fixed), D[k]):
                    out = (G.tool(types.pop()), int(k), None)
                    break
        else:
            com = (self.mass[mv] @ self.com[mv]) / self.mass[mv].sum()
            for k in order[: self.e.directions_tried]:
                gs = self.table.feasible(mv, sorted(cut.fixed), int(k), D[k], com)
                gs = [g for g in gs if grasp_key(g.to_json(self.p.names)) not in self.exclude_grasps]
                if gs:
                    out = ("gripper", int(k), gs[0])
                    break
        if out is not None:
            tool, k, grasp = out
            cost = (self.e.reorientation_cost * float(D[k] @ self.up < cos)
                    + self.e.difficulty_cost * (1.0 - len(cut.free) / len(D)))
            out = (tool, k, grasp, cost)
        self.joins[cut] = out
        return out

    def _inside(self, free: np.ndarray) -> np.ndarray:
        """(len(free),) bool: no blocked direction within 1.5 grid steps. A direction on the free set's edge
        slides the part along a face it touches (a bracket down an upright's side), so the interior ones are
        tried first, most upright first, and the edge ones after them (an insertion has only those)."""
        D = self.maps.D
        blocked = np.setdiff1d(np.arange(len(D)), free)
        if blocked.size == 0:
            return np.ones(len(free), dtype=bool)
        near = np.cos(np.radians(1.5 * self.maps.resolution_deg))
        return (D[free] @ D[blocked].T).max(axis=1) < near

    def best(self, s: frozenset) -> dict:
        """{(first tool, last tool): (cost, cut or None)} of the cheapest trees below s."""
        if len(s) == 1:
            return {(None, None): (0.0, None)}
        if s in self.memo:
            return self.memo[s]
        opts: dict = {}
        tc = self.e.tool_change_cost
        for cut in self.graph.cuts.get(s, []):
            j = self.join(cut)
            if j is None:
                continue
            tool, _, _, jcost = j
            F, M = self.best(cut.fixed), self.best(cut.moving)
            for (f1, fl), (cf, _) in F.items():
                for (m1, ml), (cm, _) in M.items():
                    changes = int(fl is not None and m1 is not None and fl != m1)
                    before = ml if ml is not None else fl
                    changes += int(before is not None and before != tool)
                    first = f1 if f1 is not None else (m1 if m1 is not None else tool)
                    cost = cf + cm + jcost + tc * changes
                    key = (first, tool)
                    if key not in opts or cost < opts[key][0]:
                        opts[key] = (cost, (cut, (f1, fl), (m1, ml)))
        self.memo[s] = opts
        return opts

    def linearise(self, s: frozenset, key) -> list:
        if len(s) == 1:
            return []
        _, (cut, fkey, mkey) = self.memo[s][key]
        return self.linearise(cut.fixed, fkey) + self.linearise(cut.moving, mkey) + [cut]


def grasp_key(grasp: dict) -> tuple:
    """A planned grasp's identity (a step's `grasp`): part, pad centre (mm) and approach, rounded."""
    return (grasp["part"], tuple(np.round(np.asarray(grasp["centre_m"]) * 1e3, 1)),
            tuple(np.round(grasp["approach"], 3)))


def plan(product: Product, settings: PlanSettings = PlanSettings(), rng: np.random.Generator | None = None,
         cache: MapCache | None = None, exclude=(), exclude_grasps=()) -> PlanResult:
    """Plan `product`: maps, AND/OR graph, grasps, the chosen sequence (see the module doc).

    exclude: joinings the plan must not use, as (moving part names, fixed part names) pairs: the steps the
    validation in simulate mode refused (`flexasm.experiments.validate`); exclude_grasps: grasps it refused
    (`grasp_key` of a step's grasp), so that the joining is tried with its next grasp."""
    t0 = time.perf_counter()
    maps = analyse(product, settings.disassembly, cache)
    t1 = time.perf_counter()
    graph = build_graph(product, maps, settings.graph, rng)
    t2 = time.perf_counter()
    search = _Search(product, maps, graph, settings, frozenset((frozenset(m), frozenset(f)) for m, f in exclude),
                     frozenset(exclude_grasps))
    root = graph.root
    opts = search.best(root) if len(root) > 1 else {(None, None): (0.0, None)}
    t3 = time.perf_counter()
    timings = {"disassembly_maps": t1 - t0, "and_or_graph": t2 - t1, "grasps_and_search": t3 - t2}
    if len(root) == 1:
        return PlanResult(product, maps, graph, [], True, [], timings)
    if not opts:
        blocking = blocking_pairs(product, maps)
        return PlanResult(product, maps, graph, [], False, blocking, timings)
    key = min(opts, key=lambda k: opts[k][0])
    cuts = search.linearise(root, key)
    patterns = TaskPatterns.load()
    names = product.names
    steps = []
    for n, cut in enumerate(cuts, start=1):
        tool, k, grasp, _ = search.join(cut)
        d = -maps.D[k]  # the moving side comes in against its disassembly direction
        task = _task(product, cut, maps, k)
        held = grasp.to_json(names) if grasp is not None else {"tool": tool, "axis": [round(v, 4) for v in d]}
        upright = bool(maps.D[k] @ search.up >= np.cos(np.radians(settings.evaluation.upright_cone_deg)))
        moving, fixed = sorted(cut.moving), sorted(cut.fixed)
        try:
            typed = patterns.classify([product.parts[i].type for i in moving], [product.parts[i].type for i in fixed])
            task_type, skills = typed.type, typed.skills
        except UnclassifiedTask:
            task_type, skills = None, ()
        steps.append(Step(n, tuple(names[i] for i in moving), tuple(names[i] for i in fixed),
                          tuple(float(v) for v in d), len(cut.free), tool, held, task, TASKS[task], upright,
                          task_type, skills))
    reorient = _turns(steps, maps, search.up)
    tool_changes = sum(a.tool != b.tool for a, b in zip(steps, steps[1:]))
    return PlanResult(product, maps, graph, steps, True, [], timings, reorient, tool_changes)


def _turns(steps: list[Step], maps: DisassemblyMaps, up: np.ndarray) -> int:
    """Changes of the side that must face up (the joining's reverse direction, or up when upright)."""
    turns, facing = 0, tuple(np.round(up, 3))
    for s in steps:
        want = tuple(np.round(up, 3)) if s.upright else tuple(np.round(-np.asarray(s.direction), 3))
        if want != facing:
            turns, facing = turns + 1, want
    return turns
