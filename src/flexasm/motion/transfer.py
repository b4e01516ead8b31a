"""Collision-free transfer motions in joint space: plan, time-parametrise, and the pick-place transfer.

* `plan_transfer`: the straight joint line when it is free, else OMPL's RRTConnect and OMPL's path
  simplifier; every returned segment is checked collision-free at `resolution` (max-norm, rad).
* `time_parametrize`: a synchronised trapezoidal profile per segment (all joints start and stop
  together, at rest at every waypoint), so the timed path passes every waypoint and stays on the
  straight segments that were checked.
* `transfer_via`: lift by `lift` along +z of `B` (or by a multiple of it where the arm is not yet clear),
  a free segment, and the approach from as high above the goal; the Cartesian segments are IK at a few
  points, each joint segment checked.

Repeatability with OMPL: OMPL draws from per-object generators whose seeds come from one process-wide
seed generator. `ompl.util.RNG.setSeed` fixes that generator's first seed once per process (this module
does so at import, before any OMPL object exists); every later call to it restarts the seed sequence
from that first seed (OMPL logs an error and resets). `plan_transfer` restarts the sequence, then skips
a number of seeds drawn from the caller's `rng`, then builds its planner: the same `rng` state gives the
same path, a different one a different path. The planner's time limit only bounds the search; a path
found before it is the same path, and the simplifier runs to convergence (`simplifyMax`), not for a time.
"""

from __future__ import annotations

import enum
import time
from dataclasses import dataclass, field

import numpy as np

from flexasm.errors import ConfigError
from flexasm.motion.ik import ArmInScene, solve_ik

__all__ = ["PathResult", "PathReason", "plan_transfer", "time_parametrize", "transfer_via"]

_OMPL_FIRST_SEED = 1  # any fixed value > 0: makes OMPL's seed sequence the same in every process
_OMPL_SKIP_MAX = 4096  # seeds skipped per plan: drawn from the caller's rng in [0, _OMPL_SKIP_MAX)


def _ompl():
    from ompl import base as ob
    from ompl import geometric as og
    from ompl import util as ou

    return ob, og, ou


def _init_ompl() -> None:
    try:
        _, _, ou = _ompl()
    except ImportError:  # pragma: no cover - ompl is a dependency; a broken install shows at plan time
        return
    ou.setLogLevel(ou.LOG_NONE)
    ou.RNG.setSeed(_OMPL_FIRST_SEED)
    ou.setLogLevel(ou.LOG_WARN)


_init_ompl()


class PathReason(enum.StrEnum):
    OK = "ok"
    START_INVALID = "start_invalid"  # start out of limits or in collision
    GOAL_INVALID = "goal_invalid"
    NO_PATH = "no_path"  # the planner found no path within the time limit
    PATH_INVALID = "path_invalid"  # a simplified segment failed the final check (not expected)
    IK_GOAL = "ik_goal"  # transfer_via: no collision-free IK for the goal or the pose above it
    LIFT = "lift"  # transfer_via: the lift from the start is blocked or not reachable
    APPROACH = "approach"  # transfer_via: the descent to the goal is blocked or not reachable


@dataclass(frozen=True)
class PathResult:
    path: np.ndarray  # (k, n) joint waypoints, start to goal; (0, n) on failure
    success: bool
    reason: PathReason
    planning_time_s: float
    detail: str = ""  # for messages: the contacts or the failing stage's IK result
    planner: str = ""  # "straight", "RRTConnect", "" when nothing was planned
    stages: dict = field(default_factory=dict)  # transfer_via: index ranges of lift / free / approach in path


def _fail(n: int, reason: PathReason, t0: float, detail: str = "") -> PathResult:
    return PathResult(np.zeros((0, n)), False, reason, time.perf_counter() - t0, detail)


def _path_free(arm: ArmInScene, path: np.ndarray, resolution: float, margin: float | None = None) -> bool:
    return all(arm.segment_free(path[i], path[i + 1], resolution, margin) for i in range(len(path) - 1))


def _endpoint_problem(arm: ArmInScene, q: np.ndarray, margin: float | None) -> str:
    if not arm.within_limits(q):
        return "out of joint limits"
    hits = arm.contacts(q, margin)
    return f"in collision: {hits[:3]}" if hits else ""


def plan_transfer(arm: ArmInScene, q_start, q_goal, *, rng: np.random.Generator, time_limit: float = 2.0,
                  resolution: float = 0.01, margin: float | None = None, range_: float | None = None) -> PathResult:
    """A collision-free joint path q_start -> q_goal (endpoints exactly these).

    resolution: rad (m for slides), the largest joint step between collision checks.
    margin: m, clearance that counts as collision (default arm.margin).
    range_: RRTConnect's step (L2 in joint space, rad); default OMPL's (a fraction of the space's extent).
    """
    t0 = time.perf_counter()
    q_start = arm._check_q(q_start)
    q_goal = arm._check_q(q_goal)
    if not (np.isfinite(resolution) and resolution > 0):
        raise ConfigError("resolution", resolution, "must be a finite joint step > 0 in rad")
    if not (np.isfinite(time_limit) and time_limit > 0):
        raise ConfigError("time_limit", time_limit, "must be a finite time > 0 in s")
    n = arm.n
    for q, reason in ((q_start, PathReason.START_INVALID), (q_goal, PathReason.GOAL_INVALID)):
        problem = _endpoint_problem(arm, q, margin)
        if problem:
            return _fail(n, reason, t0, problem)
    if arm.segment_free(q_start, q_goal, resolution, margin):
        return PathResult(np.stack([q_start, q_goal]), True, PathReason.OK, time.perf_counter() - t0,
                          planner="straight")
    path = _rrt_connect(arm, q_start, q_goal, rng, time_limit, resolution, margin, range_)
    if path is None:
        return _fail(n, PathReason.NO_PATH, t0, f"RRTConnect found no path in {time_limit} s")
    path[0], path[-1] = q_start, q_goal
    if not _path_free(arm, path, resolution, margin):
        return _fail(n, PathReason.PATH_INVALID, t0, "a segment of the simplified path collides")
    return PathResult(path, True, PathReason.OK, time.perf_counter() - t0, planner="RRTConnect")


def _rrt_connect(arm, q_start, q_goal, rng, time_limit, resolution, margin, range_):
    ob, og, ou = _ompl()
    n = arm.n
    ou.setLogLevel(ou.LOG_NONE)
    ou.RNG.setSeed(_OMPL_FIRST_SEED)  # restarts OMPL's seed sequence (see the module docstring)
    ou.setLogLevel(ou.LOG_WARN)
    for _ in range(int(rng.integers(0, _OMPL_SKIP_MAX))):
        ou.RNG()
    space = ob.RealVectorStateSpace(n)
    bounds = ob.RealVectorBounds(n)
    lo = np.where(np.isfinite(arm.q_min), arm.q_min, -np.pi)  # unlimited hinges: one turn
    hi = np.where(np.isfinite(arm.q_max), arm.q_max, np.pi)
    for i in range(n):
        bounds.setLow(i, float(lo[i]))
        bounds.setHigh(i, float(hi[i]))
    space.setBounds(bounds)
    ss = og.SimpleSetup(space)
    buf = np.empty(n)

    def valid(state) -> bool:
        for i in range(n):
            buf[i] = state[i]
        return not arm.collides(buf, margin)

    ss.setStateValidityChecker(valid)
    si = ss.getSpaceInformation()
    # OMPL's motion check steps by a fraction of the space's extent in L2; an L2 step of `resolution`
    # bounds every joint's step by it.
    si.setStateValidityCheckingResolution(resolution / space.getMaximumExtent())
    start, goal = space.allocState(), space.allocState()
    for i in range(n):
        start[i] = float(q_start[i])
        goal[i] = float(q_goal[i])
    ss.setStartAndGoalStates(start, goal)
    planner = og.RRTConnect(si)
    if range_ is not None:
        planner.setRange(float(range_))
    ss.setPlanner(planner)
    ss.setup()
    status = ss.solve(float(time_limit))
    if not ss.haveExactSolutionPath():
        del status
        return None
    p = ss.getSolutionPath()
    og.PathSimplifier(si).simplifyMax(p)
    return np.array([[p.getState(k)[i] for i in range(n)] for k in range(p.getStateCount())])


# --------------------------------------------------------------------------- time parametrisation


def _unit_trapezoid(v: float, a: float) -> tuple[float, float]:
    """Duration T and acceleration time ta of a rest-to-rest move over distance 1 under |s'| <= v, |s''| <= a."""
    if v * v / a >= 1.0:  # triangle: the speed limit is never reached
        ta = np.sqrt(1.0 / a)
        return 2.0 * ta, ta
    ta = v / a
    return 1.0 / v + ta, ta


def _unit_profile(t: np.ndarray, T: float, ta: float) -> np.ndarray:
    """s(t) in [0, 1] of the symmetric trapezoid with duration T and acceleration time ta."""
    vp = 1.0 / (T - ta)  # peak speed: the area under the trapezoid is 1
    a = vp / ta
    s = np.where(t < ta, 0.5 * a * t**2,
                 np.where(t <= T - ta, 0.5 * a * ta**2 + vp * (t - ta), 1.0 - 0.5 * a * (T - t) ** 2))
    return np.clip(s, 0.0, 1.0)


def time_parametrize(path, dq_max, ddq_max, *, dt: float = 0.01) -> tuple[np.ndarray, np.ndarray]:
    """Times and samples of `path` (k, n) under joint speed `dq_max` (n,) and acceleration `ddq_max` (n,).

    Each segment is a synchronised trapezoid: the joints move along the straight segment with one
    scalar profile s(t), as fast as the most limiting joint allows, at rest at every waypoint.
    Returns (t (m,), Q (m, n)) sampled at most `dt` s apart within each segment, every waypoint among
    the samples (t[0] = 0, Q[0] = path[0], Q[-1] = path[-1]).
    """
    path = np.asarray(path, dtype=float)
    if path.ndim != 2 or len(path) < 1:
        raise ConfigError("path", path.shape, "needs shape (k, n) with k >= 1")
    n = path.shape[1]
    dq_max = np.broadcast_to(np.asarray(dq_max, dtype=float), (n,))
    ddq_max = np.broadcast_to(np.asarray(ddq_max, dtype=float), (n,))
    if not (np.all(np.isfinite(dq_max)) and np.all(dq_max > 0)):
        raise ConfigError("dq_max", dq_max, "must be finite joint speeds > 0")
    if not (np.all(np.isfinite(ddq_max)) and np.all(ddq_max > 0)):
        raise ConfigError("ddq_max", ddq_max, "must be finite joint accelerations > 0")
    if not (np.isfinite(dt) and dt > 0):
        raise ConfigError("dt", dt, "must be a finite time step > 0 in s")
    ts, Qs = [np.zeros(1)], [path[:1]]
    t_end = 0.0
    for q_a, q_b in zip(path[:-1], path[1:]):
        d = q_b - q_a  # (n,)
        ad = np.abs(d)
        if np.max(ad) == 0.0:
            continue
        moving = ad > 0
        v = float(np.min(dq_max[moving] / ad[moving]))  # limit on s' (1/s)
        a = float(np.min(ddq_max[moving] / ad[moving]))  # limit on s'' (1/s^2)
        T, ta = _unit_trapezoid(v, a)
        steps = max(1, int(np.ceil(T / dt)))
        tau = np.linspace(0.0, T, steps + 1)[1:]
        s = _unit_profile(tau, T, ta)
        s[-1] = 1.0
        ts.append(t_end + tau)
        Qs.append(q_a + s[:, None] * d)
        t_end += T
    return np.concatenate(ts), np.concatenate(Qs)


# --------------------------------------------------------------------------- pick-place transfer


def _lifted(H_BT: np.ndarray, dz: float) -> np.ndarray:
    H = H_BT.copy()
    H[2, 3] += dz
    return H


def _once(ik_kw: dict) -> dict:
    """The IK options without the random restarts: one try from the given seed."""
    return {k: v for k, v in ik_kw.items() if k not in ("restarts", "rng")}


def _cartesian(arm: ArmInScene, q_from: np.ndarray, H_from: np.ndarray, H_to: np.ndarray, points: int,
               resolution: float, ik_kw: dict) -> tuple[np.ndarray | None, str]:
    """Joint waypoints (points + 1, n) along the straight TCP line H_from -> H_to (same orientation),
    starting at q_from; each IK seeded from the previous, each joint segment checked penetration-free."""
    qs = [q_from]
    ik_kw = _once(ik_kw)  # a random restart leaves the branch
    for s in np.linspace(0.0, 1.0, points + 1)[1:]:
        H = H_from.copy()
        H[:3, 3] = (1.0 - s) * H_from[:3, 3] + s * H_to[:3, 3]
        r = solve_ik(arm, H, qs[-1], collision_margin=0.0, **ik_kw)
        if not r.success:
            return None, f"IK at s={s:.2f}: {r.reason} (pos_err {r.pos_err:.2e} m) {list(r.contacts[:3])}"
        if np.max(np.abs(r.q - qs[-1])) > 0.5:  # rad: a jump to another IK branch is no Cartesian motion
            return None, f"IK at s={s:.2f} jumps {np.max(np.abs(r.q - qs[-1])):.2f} rad"
        if not arm.segment_free(qs[-1], r.q, resolution, margin=0.0):
            return None, f"segment to s={s:.2f} collides"
        qs.append(r.q)
    return np.stack(qs), ""


LIFT_STEPS = 4  # a lift or approach line grows to this many times `lift` until its upper end is clear


def _rise(arm: ArmInScene, q_from: np.ndarray, H_from: np.ndarray, lift: float, points: int, resolution: float,
          ik_kw: dict) -> tuple[np.ndarray | None, str]:
    """The straight line up from H_from by `lift`, or by a multiple of it up to LIFT_STEPS where the upper
    end is still within the arm's margin of something (beside an upright profile, say): the free segment
    starts only where the margin holds."""
    why = ""
    qs = np.asarray(q_from, float)[None]
    for k in range(1, LIFT_STEPS + 1):  # each growth goes on from the last line's upper end
        more, why = _cartesian(arm, qs[-1], _lifted(H_from, (k - 1) * lift), _lifted(H_from, k * lift), points,
                               resolution, ik_kw)
        if more is None:
            return None, why
        qs = np.concatenate([qs, more[1:]])
        problem = _endpoint_problem(arm, qs[-1], None)
        if not problem:
            return qs, ""
        why = f"{k * lift:.2f} m up still {problem}"
    return None, why


def transfer_via(arm: ArmInScene, q_start, H_BT_goal, *, lift: float = 0.10, rng: np.random.Generator,
                 time_limit: float = 2.0, resolution: float = 0.01, cartesian_points: int = 5,
                 ik_kw: dict | None = None, goal_seeds=()) -> PathResult:
    """The pick-place transfer from q_start to the TCP pose H_BT_goal: lift, free segment, approach.

    lift: m along +z of B, from the start pose up and from above the goal down.
    goal_seeds: IK seeds for the goal, tried in order before the start's seed (and its restarts).
    The lift and approach are straight TCP lines (IK at `cartesian_points` points each, orientation held)
    checked for penetration only (the gripper starts and ends near surfaces); the free segment keeps the
    arm's margin. Returns the whole joint path; `stages` gives each stage's index range in it.
    """
    t0 = time.perf_counter()
    ik_kw = dict(ik_kw or {})
    q_start = arm._check_q(q_start)
    H_BT_goal = np.asarray(H_BT_goal, dtype=float)
    n = arm.n
    H_start = arm.fk(q_start)
    # The goal's IK seeded from the given seeds first (where the validation found the goal: the branch its
    # straight motions were checked on), then from the start with the random restarts.
    goal = None
    for seed in goal_seeds:
        goal = solve_ik(arm, H_BT_goal, seed, collision_margin=0.0, **_once(ik_kw))
        if goal.success:
            break
    if goal is None or not goal.success:
        goal = solve_ik(arm, H_BT_goal, q_start, collision_margin=0.0, **ik_kw)
    if not goal.success:
        return _fail(n, PathReason.IK_GOAL, t0, f"goal: {goal.reason} (pos_err {goal.pos_err:.2e} m)")
    up, why = _rise(arm, q_start, H_start, lift, cartesian_points, resolution, ik_kw)
    if up is None:
        return _fail(n, PathReason.LIFT, t0, why)
    # The approach is traced up from the goal's solution and run backwards, so it ends on the goal's branch
    # (an IK above the goal solved on its own may land on another branch of the redundant arm).
    rise, why = _rise(arm, goal.q, H_BT_goal, lift, cartesian_points, resolution, ik_kw)
    if rise is None:
        return _fail(n, PathReason.APPROACH, t0, why)
    down = rise[::-1]
    free = plan_transfer(arm, up[-1], down[0], rng=rng, time_limit=time_limit, resolution=resolution)
    if not free.success:
        return PathResult(np.zeros((0, n)), False, free.reason, time.perf_counter() - t0,
                          f"free segment: {free.detail}", free.planner)
    path = np.concatenate([up, free.path[1:], down[1:]])
    i_free, i_down = len(up) - 1, len(up) + len(free.path) - 2
    stages = {"lift": (0, i_free), "free": (i_free, i_down), "approach": (i_down, len(path) - 1)}
    return PathResult(path, True, PathReason.OK, time.perf_counter() - t0, planner=free.planner, stages=stages)
