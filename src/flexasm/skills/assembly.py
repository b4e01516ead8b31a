"""Object- and application-level skills (Publication 1 Fig. 7 and 11): pick a group from storage, place it on
the assembly, put an angle bracket, place a slot nut into a profile and move it along the slot, pick up and
put down a tool, pick up a screw and drive it; and one application-level skill per task type, whose children
are the task type's skill sequence of `flexasm/planning/task_patterns.yaml`.

Each object-level skill computes its targets when it starts, from the world state (the believed poses of the
parts, the base part's pose giving the product's), and chains device skills. Guarded motions end each joining
on contact, so an error along the joining direction is taken up where the parts meet, and the world state
takes the part's pose where it was released.
"""

from __future__ import annotations

import numpy as np

from flexasm.errors import ConfigError
from flexasm.motion.ik import solve_ik
from flexasm.planning.kit import SCREW_HEAD_HEIGHT
from flexasm.robot import scene as S
from flexasm.skills import moves
from flexasm.skills.base import SkillMode, SkillOutcome
from flexasm.skills.cell import inv, pose
from flexasm.skills.device import (Clamp, Grip, LockTool, Magnet, MoveFree, MoveLinear, Release, Tighten, UnlockTool,
                                   link_contacts)
from flexasm.skills.engine import CellSkill, SkillContext, SkillSequence
from flexasm.world.state import ObjectState, WorldStateError

APPROACH = 0.05  # m, pre-poses lie this far back along the joining direction
LIFT = 0.08  # m, picks lift the part this far
OPEN_MARGIN = 0.02  # m, the fingers open this much wider than the part before a grasp
GUARD_FORCE = 8.0  # N, a guarded motion's contact threshold (above the force estimate's noise of ~1-2 N)
OVERSHOOT = 0.01  # m, a guarded motion aims this far past the expected contact
SHORT = 0.001  # m, simulate mode checks a guarded motion this far short of its contact (the IK's tolerance)


def _shift(H: np.ndarray, d: np.ndarray) -> np.ndarray:
    H = H.copy()
    H[:3, 3] += d
    return H


def _direction_B(ctx: SkillContext, step, ref: str | None = None) -> np.ndarray:
    """The step's joining direction (product frame) in B, the product frame placed by the believed pose of
    the part `ref` (default the base part)."""
    r = ctx.cell.parts[ref] if ref is not None else ctx.cell.product.parts[ctx.cell.product.base]
    R_BW = (ctx.world.by_part(r.name).H_WO @ inv(r.H_WP))[:3, :3]
    d = R_BW @ np.asarray(step.direction, float)
    return d / np.linalg.norm(d)


class Take(CellSkill):
    """World-state bookkeeping of a pick: `holder` (gripper or tool) now carries the object at H_AP."""

    name = "Take"
    changes_load = True

    def __init__(self, obj: str, holder: str, H_AP: np.ndarray):
        self.obj, self.holder, self.H_AP = obj, holder, H_AP

    def params(self) -> dict:
        return {"object": self.obj, "holder": self.holder}

    def check(self, ctx):
        return None if ctx.world.grippers.get(self.holder, "missing") is None else f"{self.holder} is not free"

    def simulate(self, ctx, path):
        return self._result(SkillMode.SIMULATE, SkillOutcome.SUCCEEDED, "taken", 0.0)

    execute = simulate

    def effects(self, ctx, result):
        ctx.world.grasp(self.obj, self.holder)
        H_OW = inv(ctx.world.get(self.obj).H_WO)
        for m in ctx.world.group_members(self.obj):  # its group rides along (a profile's slot nuts)
            ctx.in_hand[m.id] = self.H_AP @ H_OW @ m.H_WO


class Leave(CellSkill):
    """World-state bookkeeping of a release: the object is in `state` at the pose where it was let go (the
    task frame where the last motion ended, or the planned one), joined to `join_to` if given."""

    name = "Leave"
    changes_load = True

    def __init__(self, obj: str, state: ObjectState, H_BT_planned: np.ndarray, join_to: str | None = None,
                 holder: str | None = None):
        self.obj, self.state, self.H_BT, self.join_to, self.holder = obj, state, H_BT_planned, join_to, holder

    def params(self) -> dict:
        return {"object": self.obj, "state": self.state.value, "join_to": self.join_to}

    def simulate(self, ctx, path):
        return self._result(SkillMode.SIMULATE, SkillOutcome.SUCCEEDED, "left", 0.0)

    execute = simulate

    def effects(self, ctx, result):
        H_AP = ctx.in_hand.pop(self.obj)
        for m in ctx.world.group_members(self.obj):
            ctx.in_hand.pop(m.id, None)
        H_BT = ctx.last_H_BT if (ctx.robot is not None and ctx.last_H_BT is not None) else self.H_BT
        H_AT = ctx.cell.H_A_task(ctx.tool)
        ctx.world.release(self.obj, self.state, self.holder)
        ctx.world.set_pose(self.obj, H_BT @ inv(H_AT) @ H_AP)
        if self.join_to is not None and ctx.world.get(self.obj).group != ctx.world.get(self.join_to).group:
            ctx.world.join(self.join_to, self.obj)


# Turns about a part's own z (the tool's axis) that leave it the same: the slot nut (16 x 15 mm block with a
# square hole) a half turn, the screw (square head and shank) a quarter turn.
SYMMETRY = {"slot_nut": 2, "screw": 4}


def _rot_z(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return pose(np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]))




LIMIT_MARGIN = 0.15  # rad, a target whose joints come this near a limit is taken only when no other is found
HINT_SEEDS = 24  # the validation's transfer targets near a candidate tried as its IK seeds by _best_of
HINT_RADIUS = 0.05  # m, a hint's task frame this near a candidate target seeds its IK
HINT_MATCH = 0.1  # rad, an IK solution this near a hint is the validation's own target


def _best_of(ctx: SkillContext, cands: list[np.ndarray], then: np.ndarray | None = None) -> np.ndarray:
    """Of equivalent task-frame targets, the one whose inverse kinematics (believed scene, seeded from the
    current joints) keeps the arm's links clear of the parts, lands clear of the joint limits and nearest the
    current joints; the first if none is reachable (the motion skill then says why). `then` (3,): the motion
    goes on by this translation from the target (a slot nut's slide along its slot), whose end is judged too."""
    ctx.target_seeds = []
    if len(cands) == 1:
        return cands[0]
    arm = ctx.cell.arm_scene(ctx.world, ctx.tool, ctx.in_hand, ctx.finger_width)
    q0 = ctx.robot.measure().q if ctx.robot is not None else ctx.q
    hints = list(ctx.q_hints.values())
    hint_at = [arm.fk(h)[:3, 3] for h in hints]
    best, cost, q_best = cands[0], np.inf, None
    for H in cands:
        # seeds: where the validation reached targets near this one (a target at the edge of the workspace is
        # found from there when random restarts miss it), then the present joints
        near = [h for h, p in zip(hints, hint_at) if np.linalg.norm(p - H[:3, 3]) < HINT_RADIUS][-HINT_SEEDS:]
        seeds = near[::-1] + [q0]  # the latest hints first: a target the validation took is found on its branch
        for seed in seeds:
            r = solve_ik(arm, H, seed, collision_margin=0.0)
            if r.success:
                break
        else:
            r = solve_ik(arm, H, q0, collision_margin=0.0, restarts=4, rng=ctx.rng)
        if not r.success:
            continue
        qs = [r.q]
        if then is not None:  # the end of the motion that follows, from here
            r2 = solve_ik(arm, _shift(H, then), r.q, collision_margin=0.0)
            qs.append(r2.q if r2.success else None)
        if any(q is None for q in qs):
            continue
        near_limit = any(np.any((q - arm.q_min < LIMIT_MARGIN) | (arm.q_max - q < LIMIT_MARGIN)) for q in qs)
        # in execution, the target the validation took (its joints are a hint): its transfer and the motions
        # after it were checked on that branch, whatever its margins
        validated = any(np.max(np.abs(r.q - h)) < HINT_MATCH for h in near)
        c = (float(np.abs(r.q - q0).sum()) + (100.0 if near_limit else 0.0)
             + (200.0 if any(link_contacts(arm, q) for q in qs) else 0.0) - (1000.0 if validated else 0.0))
        if c < cost:
            best, cost, q_best = H, c, r.q
    ctx.target_seeds = [] if q_best is None else [q_best]  # the transfer to it starts its IK from these joints
    return best


def _reachable_turn(ctx: SkillContext, H_BP: np.ndarray, H_PT: np.ndarray, part_type: str,
                    then: np.ndarray | None = None) -> np.ndarray:
    """The task frame for a part at H_BP over the part's symmetric turns about its own z (`_best_of`)."""
    m = SYMMETRY.get(part_type, 1)
    return _best_of(ctx, [H_BP @ _rot_z(2 * np.pi * k / m) @ H_PT for k in range(m)], then)


def _gripper_turn(ctx: SkillContext, H_BT: np.ndarray) -> np.ndarray:
    """A finger grasp or its twin: the parallel gripper turned half about its approach holds the part alike."""
    return _best_of(ctx, [H_BT, H_BT @ _rot_z(np.pi)])


def _H_PT(ctx: SkillContext, obj: str) -> np.ndarray:
    """The task frame in the carried object's frame."""
    if obj not in ctx.in_hand:
        raise WorldStateError(f"object {obj!r}: not carried (nothing to place; pick it up first)")
    return inv(ctx.in_hand[obj]) @ ctx.cell.H_A_task(ctx.tool)


# ---------------------------------------------------------------------------------------------- tools
class PickUpTool(SkillSequence):
    name = "PickUpTool"

    def __init__(self, tool: str):
        self.tool = tool

    def params(self):
        return {"tool": self.tool}

    def check(self, ctx):
        if ctx.world.grippers.get("gripper"):
            return f"the gripper holds {ctx.world.grippers['gripper']}; put it down before taking {self.tool}"
        return None

    def children(self, ctx, mode):
        if ctx.tool == self.tool:
            return []
        kids = [PutDownTool(ctx.tool)] if ctx.tool else []
        # with no tool coupled the task frame is the gripper's TCP: aim the coupling K at the tool's plate
        H_BK = ctx.cell.tool_rest[self.tool]
        H_BT = H_BK @ inv(ctx.cell.H_AK) @ ctx.cell.H_A_tcp
        back = -H_BK[:3, 2] * APPROACH  # the plate lies along +z_K from the coupling
        return kids + [Release(0.0), MoveFree(_shift(H_BT, back), what=f"the {self.tool}'s plate"),
                       MoveLinear(H_BT, speed=moves.CONTACT_SPEED, what=f"{self.tool} coupling"),
                       LockTool(self.tool), _ToolState(self.tool, taken=True),
                       MoveLinear(_shift(H_BK @ S.tool_tip_pose_K(self.tool), np.array([0.0, 0.0, LIFT])),
                                  what="the tool up out of the rack")]


class PutDownTool(SkillSequence):
    name = "PutDownTool"

    def __init__(self, tool: str | None = None):
        self.tool = tool

    def params(self):
        return {"tool": self.tool}

    def children(self, ctx, mode):
        tool = self.tool or ctx.tool
        if tool is None or ctx.tool != tool:
            return []
        H_BK = ctx.cell.tool_rest[tool]
        H_BT = H_BK @ inv(ctx.cell.H_AK) @ ctx.cell.H_A_tcp
        back = -H_BK[:3, 2] * APPROACH
        H_Btip = H_BK @ S.tool_tip_pose_K(tool)
        return [MoveFree(_shift(H_Btip, np.array([0.0, 0.0, LIFT])), what=f"above the {tool}'s rack place"),
                MoveLinear(H_Btip, speed=moves.CONTACT_SPEED, what=f"the {tool}'s rack place"),
                UnlockTool(), _ToolState(tool, taken=False),
                MoveLinear(_shift(H_BT, back), what="clear of the rack")]


class _ToolState(CellSkill):
    name = "ToolState"

    def __init__(self, tool: str, taken: bool):
        self.tool, self.taken = tool, taken

    def simulate(self, ctx, path):
        return self._result(SkillMode.SIMULATE, SkillOutcome.SUCCEEDED, "", 0.0)

    execute = simulate

    def effects(self, ctx, result):
        o = ctx.world.get(self.tool)
        o.state, o.holder = (ObjectState.GRASPED, "changer") if self.taken else (ObjectState.IN_STORAGE, "rack")


# ---------------------------------------------------------------------------------------------- picking
class PickUpGroupFromStorage(SkillSequence):
    """Take the step's moving part from storage: a top-down finger grasp at its planned grasp, or the nut tool's
    magnetic blade on a slot nut's top face."""

    name = "PickUpGroupFromStorage"

    def __init__(self, step, side: str = "moving"):
        self.step, self.side = step, side

    def params(self):
        return {"step": self.step.step, "part": self.step.moving[0], "side": self.side}

    def children(self, ctx, mode):
        if self.side == "fixed":
            # the fixed side of a first slot nut: a profile in a fixture stays there, one in storage is taken
            if _in_fixture(ctx, self.step.fixed):
                return []
            part = _nut_profile(ctx, self.step.moving[0])
            if part not in ctx.cell.grasps:
                raise WorldStateError(f"{part}: no planned finger grasp takes it to the nut fixture")
        else:
            part = self.step.grasp.get("part", self.step.moving[0])
        o = ctx.world.by_part(part)
        if o.type == "slot_nut":
            if ctx.tool != "nut_tool":
                return [PickUpTool("nut_tool"), PickUpGroupFromStorage(self.step)]
            # the blade's tip on the nut's top face: tip frame = nut frame, up to the nut's symmetric turn
            H_BT = _reachable_turn(ctx, o.H_WO, np.eye(4), o.type)
            up = np.array([0.0, 0.0, LIFT])
            H_AP = ctx.cell.H_A_task("nut_tool") @ inv(inv(o.H_WO) @ H_BT)
            kids = []
            return kids + [MoveFree(_shift(H_BT, up / 2), what=f"above {part}"),
                           MoveLinear(_shift(H_BT, np.array([0.0, 0.0, -0.002])), speed=moves.CONTACT_SPEED,
                                      guard_force=GUARD_FORCE, H_BT_check=_shift(H_BT, up * SHORT / LIFT),
                                      what=f"{part}'s top face"),
                           Magnet(True), Take(o.id, "nut_tool", H_AP), MoveLinear(_shift(H_BT, up), what="lift")]
        if o.type == "screw":
            return [PickUpScrew(part)]
        if ctx.tool:  # the fingers: the tool back into the rack first, then this skill from there
            return [PutDownTool(ctx.tool), PickUpGroupFromStorage(self.step, self.side)]
        g = ctx.cell.grasps[part]
        H_BT = _gripper_turn(ctx, o.H_WO @ g.H_PT)
        up = np.array([0.0, 0.0, LIFT])
        H_AP = ctx.cell.H_A_tcp @ inv(inv(o.H_WO) @ H_BT)
        # a profile clamped in a fixture (not the base) is let go by the clamp once the fingers hold it
        unclamp = [Clamp(part, False)] if o.holder in FIXTURES and o.type == "profile" else []
        return [Release(min(g.width + OPEN_MARGIN, 0.11)), MoveFree(_shift(H_BT, up), what=f"above {part}"),
                MoveLinear(H_BT, speed=0.05, what=f"{part}'s grasp"),
                Grip(max(g.width - 0.01, 0.0), opening=g.width), *unclamp,
                Take(o.id, "gripper", H_AP), MoveLinear(_shift(H_BT, up), what="lift")]


class PickUpScrew(SkillSequence):
    name = "PickUpScrew"

    def __init__(self, step_or_part):
        self.part = step_or_part if isinstance(step_or_part, str) else step_or_part.moving[0]

    def params(self):
        return {"part": self.part}

    def children(self, ctx, mode):
        o = ctx.world.by_part(self.part)
        if ctx.tool != "screwdriver":
            return [PickUpTool("screwdriver"), PickUpScrew(self.part)]
        # the bit on the head's top, tip z = screw z, up to the screw's symmetric turn
        H_BT = _reachable_turn(ctx, o.H_WO, pose(p=(0.0, 0.0, -SCREW_HEAD_HEIGHT)), o.type)
        up = np.array([0.0, 0.0, LIFT])
        H_AP = ctx.cell.H_A_task("screwdriver") @ inv(inv(o.H_WO) @ H_BT)
        kids = []
        return kids + [MoveFree(_shift(H_BT, up / 2), what=f"above {self.part}"),
                       MoveLinear(_shift(H_BT, np.array([0.0, 0.0, -0.002])), speed=moves.CONTACT_SPEED,
                                  guard_force=GUARD_FORCE, H_BT_check=_shift(H_BT, up * SHORT / LIFT),
                                  what=f"{self.part}'s head"),
                       Magnet(True), Take(o.id, "screwdriver", H_AP), MoveLinear(_shift(H_BT, up), what="lift")]


# ---------------------------------------------------------------------------------------------- joining
class StepSkill(SkillSequence):
    """An object-level skill of one planned step (`flexasm.planning.planner.Step`)."""

    def __init__(self, step):
        self.step = step

    def params(self):
        return {"step": self.step.step, "moving": list(self.step.moving), "fixed": list(self.step.fixed)}


class PlaceGroupOnAssembly(StepSkill):
    """Bring the carried part to its goal on the assembly along the joining direction, stop on contact,
    let go, back off."""

    name = "PlaceGroupOnAssembly"
    state = ObjectState.PLACED


    def children(self, ctx, mode):
        part = self.step.grasp.get("part", self.step.moving[0])
        o = ctx.world.by_part(part)
        d = _direction_B(ctx, self.step)
        H_BT = ctx.cell.goal_pose(part, ctx.world) @ _H_PT(ctx, o.id)
        g = ctx.cell.grasps[part]
        back = -H_BT[:3, 2] * APPROACH  # out along the approach, away from the part
        # a profile on the assembly: the assembly fixture clamps it (nothing holds it but its screws, later)
        clamp = [Clamp(part, True)] if o.type == "profile" else []
        return [MoveFree(_shift(H_BT, -d * APPROACH), what=f"{part} before its goal"),
                MoveLinear(_shift(H_BT, d * OVERSHOOT), speed=moves.CONTACT_SPEED, guard_force=GUARD_FORCE,
                           contact="required", stiffness=moves.SOFT, H_BT_check=_shift(H_BT, -d * SHORT),
                           what=f"{part} onto the assembly"),
                *clamp, Release(min(g.width + OPEN_MARGIN, 0.11)),
                Leave(o.id, self.state, H_BT, holder="fixture" if clamp else None),
                MoveLinear(_shift(H_BT, back), what="back off")]


class PutAngleBracket(PlaceGroupOnAssembly):
    name = "PutAngleBracket"


FIXTURES = ("fixture", "nut_fixture")  # holders that clamp: the assembly fixture and the nut fixture


def _in_fixture(ctx: SkillContext, parts) -> bool:
    """Some part of the group is held by a fixture."""
    return any(m.holder in FIXTURES for p in parts for m in ctx.world.group_members(ctx.world.by_part(p).id))


def _nut_profile(ctx: SkillContext, nut: str) -> str:
    """The profile whose slot holds `nut` in the product."""
    return next(c.profile for c in ctx.cell.product.connections if c.nut == nut)


class PlacePegInHole(StepSkill):
    """A first slot nut's profile, carried from storage, into the nut fixture (Publication 1 Fig. 11): lowered
    onto the pedestal, guarded, clamped, let go, then located by touch (a finger grasp centres it across the
    fingers only: along its length it is as far off as it lay in storage). Nothing to do for a profile in a
    fixture already."""

    name = "PlacePegInHole"

    def check(self, ctx):
        if _in_fixture(ctx, self.step.fixed):
            return None
        held = [o.part for o in ctx.world.objects.values() if o.holder == "nut_fixture"]
        if held:
            return f"the nut fixture holds {held[0]} (it waits there for its joining)"
        return None

    def children(self, ctx, mode):
        if _in_fixture(ctx, self.step.fixed):
            return []
        nut = self.step.moving[0]
        part = _nut_profile(ctx, nut)
        o = ctx.world.by_part(part)
        try:
            H_BP = ctx.cell.nut_fixture_pose(part, nut, self.step.direction)
        except ConfigError as e:  # the nut's slot would face the pedestal
            raise WorldStateError(str(e)) from None
        H_BT = H_BP @ _H_PT(ctx, o.id)
        down = np.array([0.0, 0.0, -1.0])
        g = ctx.cell.grasps[part]
        return [MoveFree(_shift(H_BT, -down * APPROACH), what=f"{part} above the nut fixture"),
                MoveLinear(_shift(H_BT, down * OVERSHOOT), speed=moves.CONTACT_SPEED, guard_force=GUARD_FORCE,
                           contact="required", stiffness=moves.SOFT, H_BT_check=_shift(H_BT, -down * SHORT),
                           what=f"{part} onto the nut fixture"),
                Clamp(part, True), Release(min(g.width + OPEN_MARGIN, 0.11)),
                Leave(o.id, ObjectState.IN_FIXTURE, H_BT, holder="nut_fixture"),
                MoveLinear(_shift(H_BT, -H_BT[:3, 2] * APPROACH), what="back off"), LocateByTouch(part)]


class PickUpAndPlaceGroupInAssemblyFixture(StepSkill):
    """The last skill of a first slot nut (Publication 1 Fig. 11): the base part lies in the assembly fixture
    already, and another profile with its nut waits in the nut fixture for the joining that takes it to the
    assembly (`position_two_profiles`): nothing to move here."""

    name = "PickUpAndPlaceGroupInAssemblyFixture"

    def children(self, ctx, mode):
        return []


def _slot_entry(ctx: SkillContext, step, nut: str) -> tuple[np.ndarray, float, np.ndarray]:
    """The nut's goal H_BN in its profile (as believed, wherever the profile is), how far back along the
    joining direction it is outside the profile, and that direction d in B."""
    profile = _nut_profile(ctx, nut)
    H_BN = ctx.cell.goal_pose(nut, ctx.world, ref=profile)
    prof = ctx.cell.parts[profile]
    H_BPr = ctx.world.by_part(profile).H_WO
    lo, hi = prof.geom.mesh.bounds
    corners = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])
    w = corners @ H_BPr[:3, :3].T + H_BPr[:3, 3]
    d = _direction_B(ctx, step, ref=profile)
    out = float(H_BN[:3, 3] @ d - (w @ d).min()) + 0.010 + 0.005  # the nut's half length and a clearance
    return H_BN, out, d


def _nut_entry(ctx: SkillContext, step) -> tuple[np.ndarray, np.ndarray, float]:
    """(H_BT at the slot's end, the slot's direction d in B, the slide's length): the nut's symmetric turn
    chosen for the entry and the slide's end together (a long slide can carry the wrist into its limit)."""
    nut = step.moving[0]
    H_BN, out, d = _slot_entry(ctx, step, nut)
    o = ctx.world.by_part(nut)
    return _reachable_turn(ctx, _shift(H_BN, -d * out), _H_PT(ctx, o.id), o.type, then=d * out), d, out


class PlaceSlotNutIntoProfile(StepSkill):
    """Bring the nut on the blade to its slot's end, in line with the slot."""

    name = "PlaceSlotNutIntoProfile"

    def check(self, ctx):
        # the slot entry's search pushes across and along the slot (Publication 4's oscillation, a jam force):
        # a profile that only stands on another slides away under it
        conn = next(c for c in ctx.cell.product.connections if c.nut == self.step.moving[0])
        if not _in_fixture(ctx, [conn.profile]):
            return (f"{conn.profile} is neither in a fixture nor joined to the part there: the slot entry would "
                    "push it away (its nut goes in first, in the nut fixture, Publication 1 Fig. 11)")
        return None

    def children(self, ctx, mode):
        H_BT, _, _ = _nut_entry(ctx, self.step)
        return [MoveFree(H_BT, what=f"{self.step.moving[0]} at its slot's end")]


def _search_grid(step: float, rings: int) -> list[tuple[float, float]]:
    """A guarded search's offsets in a plane: the (2 rings + 1)^2 grid points `step` apart, nearest first."""
    g = [(i * step, j * step) for i in range(-rings, rings + 1) for j in range(-rings, rings + 1)]
    return sorted(g, key=lambda o: (o[0] ** 2 + o[1] ** 2, o))


class EnterSlot(CellSkill):
    """Push the nut on the blade into its slot's end, guarded: where it meets the profile's end face instead of
    the cavity (a jam), back off and try the next offset across the slot (a search over the clearance)."""

    name = "EnterSlot"
    level = "device"
    STEP = 0.4e-3  # m, the search's step across the slot: below the nut's 0.5 mm clearance in the cavity
    DEPTH = 0.012  # m, past the end face: the nut is in the cavity
    JAM_FORCE = 15.0  # N, along the slot: the nut stands on the end face

    def __init__(self, H_BT_entry: np.ndarray, d: np.ndarray, out: float):
        self.H, self.d, self.out = H_BT_entry, d, out

    def params(self):
        return {"entry": np.round(self.H[:3, 3], 4).tolist(), "depth_m": self.DEPTH}

    def _offsets(self):
        """Offsets across the slot (tip y, z), out to 3 steps: the nut's pocket clearance and the base's
        localisation error together."""
        return _search_grid(self.STEP, 3)

    def simulate(self, ctx, path):
        return self._result(SkillMode.SIMULATE, SkillOutcome.SUCCEEDED, "entry",
                            (self.out + self.DEPTH) / moves.CONTACT_SPEED)

    def execute(self, ctx, path):
        H_AT, model = ctx.cell.H_A_task(ctx.tool), ctx.cell.robot_model
        y, z = self.H[:3, 1], self.H[:3, 2]  # across the slot: the tip's y and z (x lies along it)
        total = 0.0
        for k, (dy, dz) in enumerate(self._offsets()):
            start = _shift(self.H, dy * y + dz * z)
            m = moves.move_linear(ctx.robot, model, H_AT, start, speed=moves.CONTACT_SPEED)
            total += m.duration_s
            inside = _shift(start, self.d * (self.out + self.DEPTH))
            m = moves.move_linear(ctx.robot, model, H_AT, inside, speed=moves.CONTACT_SPEED, stiffness=moves.SLIDE,
                                  guard_force=self.JAM_FORCE, direction=self.d, oscillation=moves.SLIDE_OSCILLATION)
            total += m.duration_s
            if m.ok and not m.contact:
                return self._result(SkillMode.EXECUTE, SkillOutcome.SUCCEEDED,
                                    f"in the slot at try {k + 1} ({dy * 1e3:+.1f}, {dz * 1e3:+.1f} mm)", total)
            if not m.ok:
                ctx.robot.reset_status()
        return self._result(SkillMode.EXECUTE, SkillOutcome.NO_PROGRESS,
                            f"the nut did not enter its slot in {len(self._offsets())} tries", total)


class MoveSlotNutInProfile(StepSkill):
    """Slide the nut into and along the slot to its goal, leave it there (a spring-ball nut stays), lift the
    blade out through the slot opening."""

    name = "MoveSlotNutInProfile"


    def children(self, ctx, mode):
        nut = self.step.moving[0]
        o = ctx.world.by_part(nut)
        # the same turn as at the slot's end (where PlaceSlotNutIntoProfile brought it): along the slot from there
        H_entry, d, out = _nut_entry(ctx, self.step)
        H_BT = _shift(H_entry, d * out)
        conn = next(c for c in ctx.cell.product.connections if c.nut == nut)
        out_of_slot = -H_BT[:3, 2] * APPROACH  # the blade leaves through the opening, against the nut's z
        return [EnterSlot(H_entry, d, 0.005),  # the entry leaves 5 mm to the end face (_slot_entry)
                MoveLinear(H_BT, speed=moves.CONTACT_SPEED, stiffness=moves.SLIDE, oscillation=moves.SLIDE_OSCILLATION,
                           what=f"{nut} along the slot"),
                MoveLinear(H_BT, speed=moves.CONTACT_SPEED, what=f"{nut} at its place"),
                Magnet(False), Leave(o.id, ObjectState.JOINED, H_BT, join_to=ctx.world.by_part(conn.profile).id),
                MoveLinear(_shift(H_BT, out_of_slot), what="the blade out of the slot")]


class DriveScrew(StepSkill):
    """Bring the screw on the bit in line with its hole, push it in until it seats, tighten it."""

    name = "DriveScrew"


    def children(self, ctx, mode):
        screw = self.step.moving[0]
        o = ctx.world.by_part(screw)
        d = _direction_B(ctx, self.step)
        H_BT = _reachable_turn(ctx, ctx.cell.goal_pose(screw, ctx.world), _H_PT(ctx, o.id), o.type)
        conn = next(c for c in ctx.cell.product.connections if c.screw == screw)
        into = ctx.world.by_part(conn.bracket).id
        return [MoveFree(_shift(H_BT, -d * (0.016 + APPROACH)), what=f"{screw} before its hole"),
                MoveLinear(_shift(H_BT, d * 0.002), speed=moves.CONTACT_SPEED, guard_force=GUARD_FORCE * 2,
                           stiffness=moves.SOFT, H_BT_check=_shift(H_BT, -d * SHORT), what=f"{screw} into its hole"),
                SeatScrew(H_BT, d), Tighten(), Magnet(False), Leave(o.id, ObjectState.JOINED, H_BT, join_to=into),
                _JoinGroups(conn), MoveLinear(_shift(H_BT, -d * APPROACH), what="the bit out")]


class SeatScrew(CellSkill):
    """Where the screw's tip stands on its nut instead of in the nut's hole (the nut's hole has 0.3 mm of
    clearance around the shank; the nut lies up to its slot's play and its localisation off), search across
    the screw axis: lift the tip clear of the nut, shift, push in guarded; seated when the push gets within
    SEATED of the seat. Nothing to do when the first push seated it."""

    name = "SeatScrew"
    level = "device"
    STEP = 0.2e-3  # m, below the 0.3 mm the nut's square hole leaves the shank on each side
    RINGS = 4  # out to 0.8 mm: the nut's pick and slide and the screw's pick together
    SEATED = 0.5e-3  # m, a push that ends this near the seat has the screw in the nut (half the drive's 1 mm)
    CLEAR = 1.5e-3  # m, the tip lifted this far above where it stood

    def __init__(self, H_BT: np.ndarray, d: np.ndarray):
        self.H, self.d = H_BT, d

    def _offsets(self):
        return _search_grid(self.STEP, self.RINGS)

    def simulate(self, ctx, path):
        return self._result(SkillMode.SIMULATE, SkillOutcome.SUCCEEDED, "seated", 0.5)

    def execute(self, ctx, path):
        H_AT, model = ctx.cell.H_A_task(ctx.tool), ctx.cell.robot_model
        H_now = ctx.last_H_BT if ctx.last_H_BT is not None else model.fk(ctx.robot.measure().q, H_AF=H_AT)
        short = float((self.H[:3, 3] - H_now[:3, 3]) @ self.d)
        if short <= self.SEATED:
            return self._result(SkillMode.EXECUTE, SkillOutcome.SUCCEEDED, f"seated ({short * 1e3:.1f} mm)", 0.0)
        x, y = self.H[:3, 0], self.H[:3, 1]  # across the screw axis (the tip's z)
        above = _shift(self.H, -self.d * (short + self.CLEAR))
        total = 0.0
        for k, (dx, dy) in enumerate(self._offsets()):
            start = _shift(above, dx * x + dy * y)
            m = moves.move_linear(ctx.robot, model, H_AT, start, speed=moves.CONTACT_SPEED, stiffness=moves.SOFT)
            total += m.duration_s
            m = moves.move_linear(ctx.robot, model, H_AT, _shift(self.H, dx * x + dy * y + self.d * 0.002),
                                  speed=moves.CONTACT_SPEED, stiffness=moves.SOFT, guard_force=GUARD_FORCE * 2)
            total += m.duration_s
            if not m.ok:
                ctx.robot.reset_status()
                continue
            left = float((self.H[:3, 3] - m.H_BT[:3, 3]) @ self.d)
            if left <= self.SEATED:
                ctx.last_H_BT = m.H_BT
                return self._result(SkillMode.EXECUTE, SkillOutcome.SUCCEEDED,
                                    f"seated at try {k + 1} ({dx * 1e3:+.1f}, {dy * 1e3:+.1f} mm)", total)
        return self._result(SkillMode.EXECUTE, SkillOutcome.NO_PROGRESS,
                            f"the screw stayed {short * 1e3:.1f} mm above its seat in {len(self._offsets())} tries",
                            total)


class _JoinGroups(CellSkill):
    """A tightened screw clamps its bracket, nut and profile: one group from now on."""

    name = "JoinGroups"

    def __init__(self, conn):
        self.conn = conn

    def simulate(self, ctx, path):
        return self._result(SkillMode.SIMULATE, SkillOutcome.SUCCEEDED, "", 0.0)

    execute = simulate

    def effects(self, ctx, result):
        w = ctx.world
        ids = [w.by_part(p).id for p in (self.conn.screw, self.conn.bracket, self.conn.nut, self.conn.profile)]
        for other in ids[1:]:
            if w.get(other).group != w.get(ids[0]).group:
                w.join(ids[0], other)


# ---------------------------------------------------------------------------------------------- tasks
OBJECT_SKILLS = {c.name: c for c in (PickUpGroupFromStorage, PlaceGroupOnAssembly, PutAngleBracket, PlacePegInHole,
                                     PickUpAndPlaceGroupInAssemblyFixture, PlaceSlotNutIntoProfile,
                                     MoveSlotNutInProfile, PickUpScrew, DriveScrew)}


class TaskSkill(SkillSequence):
    """The application-level skill of one planned step: its task type's skill sequence."""

    level = "application"

    def __init__(self, step):
        self.step = step
        self.name = step.task_type or "unclassified"

    def params(self):
        return {"step": self.step.step, "moving": list(self.step.moving), "fixed": list(self.step.fixed),
                "task_type": self.step.task_type, "skills": list(self.step.skills)}

    def check(self, ctx):
        missing = [s for s in self.step.skills if s not in OBJECT_SKILLS and s not in ("PickUpTool", "PutDownTool")]
        if not self.step.skills:
            return f"step {self.step.step}: no task type covers it (the pattern matrix has no row)"
        if missing:
            return f"step {self.step.step}: the skill library has no {', '.join(missing)} for this cell"
        return None

    def children(self, ctx, mode):
        kids = []
        picks = self.step.skills.count("PickUpGroupFromStorage")
        for name in self.step.skills:
            if name == "PickUpGroupFromStorage" and picks == 2 and not any(
                    isinstance(k, PickUpGroupFromStorage) for k in kids):
                kids.append(PickUpGroupFromStorage(self.step, side="fixed"))  # first slot nut: the profile first
            elif name == "PickUpTool":
                kids.append(PickUpTool(self.step.tool))
            elif name == "PutDownTool":
                kids.append(PutDownTool(self.step.tool))
            else:
                kids.append(OBJECT_SKILLS[name](self.step))
        return kids



# ---------------------------------------------------------------------------------------------- localisation
TOUCH_FORCE = 8.0  # N, the contact threshold of a touch (as GUARD_FORCE)
FINGER_HALF = 0.010  # m, the closed fingers' block reaches this far from the TCP across and below it (scene.py)


class _Touch(CellSkill):
    """One touch: a guarded motion of the closed fingers against a face (outward normal u) expected at p;
    records the face's measured offset along u."""

    name = "Touch"

    def __init__(self, key: str, p: np.ndarray, u: np.ndarray, reach: float, sink: dict):
        self.key, self.p, self.u, self.reach, self.sink = key, p, u, reach, sink

    def params(self):
        return {"touch": self.key, "p": np.round(self.p, 4).tolist(), "u": np.round(self.u, 3).tolist()}

    def _H(self, d: float) -> np.ndarray:
        """The TCP pointing down, y_T along u (a side face) or x_T along x_B, d beyond the face."""
        z = np.array([0.0, 0.0, -1.0])
        y = self.u if abs(self.u[2]) < 0.5 else np.array([0.0, 1.0, 0.0])
        x = np.cross(y, z)
        return pose(np.column_stack([x, y, z]), self.p + self.u * (FINGER_HALF + d))

    def simulate(self, ctx, path):
        return self._result(SkillMode.SIMULATE, SkillOutcome.SUCCEEDED, "touch", 2 * self.reach / moves.CONTACT_SPEED)

    def execute(self, ctx, path):
        m = moves.move_linear(ctx.robot, ctx.cell.robot_model, ctx.cell.H_A_tcp, self._H(-self.reach),
                              speed=moves.CONTACT_SPEED, stiffness=moves.SOFT, guard_force=TOUCH_FORCE,
                              direction=-self.u)
        if not m.ok or not m.contact:
            return self._result(SkillMode.EXECUTE, SkillOutcome.NO_CONTACT,
                                f"no face within {self.reach * 1e3:.0f} mm of where {self.key} was expected",
                                m.duration_s)
        face = m.H_BT[:3, 3] - self.u * FINGER_HALF
        self.sink[self.key] = float((face - self.p) @ self.u)
        return self._result(SkillMode.EXECUTE, SkillOutcome.SUCCEEDED, f"offset {self.sink[self.key] * 1e3:+.2f} mm",
                            m.duration_s)


class _Update(CellSkill):
    """The located pose into the world state: the shift from the end and side touches, the yaw from the two
    on the side."""

    name = "UpdatePose"

    def __init__(self, obj: str, sink: dict, span: float, centre: np.ndarray, e_long: np.ndarray, u_side: np.ndarray):
        self.obj, self.sink, self.span, self.centre = obj, sink, span, centre
        self.e_long, self.u_side = e_long, u_side

    def simulate(self, ctx, path):
        return self._result(SkillMode.SIMULATE, SkillOutcome.SUCCEEDED, "", 0.0)

    def execute(self, ctx, path):
        return self._result(SkillMode.EXECUTE, SkillOutcome.SUCCEEDED,
                            ", ".join(f"{k} {v * 1e3:+.2f} mm" for k, v in self.sink.items()), 0.0)

    def effects(self, ctx, result):
        if ctx.robot is None:
            return
        k = self.sink
        # a turn by yaw moves the side's touch points, +-span/2 along e_long, by +-yaw span/2 (z x e_long).u_side
        yaw = (k["side2"] - k["side1"]) / self.span / float(np.cross([0.0, 0.0, 1.0], self.e_long) @ self.u_side)
        shift = -k["end"] * self.e_long + 0.5 * (k["side1"] + k["side2"]) * self.u_side  # the end face: u = -e_long
        R = np.array([[np.cos(yaw), -np.sin(yaw), 0.0], [np.sin(yaw), np.cos(yaw), 0.0], [0.0, 0.0, 1.0]])
        o = ctx.world.get(self.obj)
        H = pose(p=shift) @ pose(R, self.centre - R @ self.centre) @ o.H_WO  # z: it rests on the fixture plate
        cov = np.diag([0.3e-3 ** 2, 0.3e-3 ** 2, 0.3e-3 ** 2, 1e-6, 1e-6, (0.3e-3 / self.span) ** 2])
        ctx.world.set_pose(self.obj, H, cov)


class LocateByTouch(SkillSequence):
    """Locate a part lying in the fixture by touching it with the closed fingers, from its joint torques alone:
    the end face of its long axis nearer the robot's side, and the side facing the robot at two places along it
    (the yaw), each from past the bound of its offset; the world state takes the located pose with a
    covariance of the touches' resolution."""

    name = "LocateByTouch"

    def __init__(self, part: str):
        self.part = part

    def params(self):
        return {"part": self.part}

    def children(self, ctx, mode):
        o = ctx.world.by_part(self.part)
        lo, hi = ctx.cell.parts[self.part].geom.mesh.bounds
        corners = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])
        w = corners @ o.H_WO[:3, :3].T + o.H_WO[:3, 3]
        blo, bhi = w.min(axis=0), w.max(axis=0)
        c = 0.5 * (blo + bhi)
        ext = bhi - blo
        i_long = 0 if ext[0] >= ext[1] else 1
        e_long = np.eye(3)[i_long]
        if np.linalg.norm((c + e_long * 0.5 * ext[i_long])[:2]) < np.linalg.norm((c - e_long * 0.5 * ext[i_long])[:2]):
            e_long = -e_long  # the end touched (at -e_long) is the one nearer the arm's base axis
        # the side facing the arm's base (at the origin of B), or +y when the part lies across it
        u_side = -np.sign(c[1 - i_long]) * np.eye(3)[1 - i_long] if abs(c[1 - i_long]) > 1e-3 else np.eye(3)[1]
        if i_long == 1 and abs(c[0]) > 1e-3:
            u_side = -np.sign(c[0]) * np.eye(3)[0]
        z_touch = blo[2] + min(0.02, 0.5 * ext[2])  # low on the side, the fingertips clear of the plate
        reach = float(np.sqrt(3.0 * o.cov[0, 0])) + 0.005  # m: past the uniform offset's bound
        span = 0.6 * ext[i_long]
        side = c + u_side * (0.5 * ext[1 - i_long])
        sink: dict = {}
        touches = [("end", c - e_long * 0.5 * ext[i_long], -e_long),
                   ("side1", side - e_long * span / 2, u_side), ("side2", side + e_long * span / 2, u_side)]
        kids = [PutDownTool(ctx.tool)] if ctx.tool else []
        kids.append(Release(0.0))
        for key, p, u in touches:
            p = np.array([p[0], p[1], z_touch])
            t = _Touch(key, p, u, reach, sink)
            start = t._H(reach + 0.005)
            kids += [MoveFree(start, what=f"beside {self.part} ({key})"), t,
                     MoveLinear(start, speed=moves.CONTACT_SPEED, what="off the face")]
        return kids + [_Update(o.id, sink, span, c, e_long, u_side)]
