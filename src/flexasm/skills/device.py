"""Device-level skills (Publication 1 Fig. 7, lowest level): move collision-free, move straight (optionally
guarded), grip, release, lock and unlock a tool, switch the tool's magnet, clamp a profile in a fixture, tighten a
screw.

In simulate mode a motion is planned on the believed scene (`CellModel.arm_scene`: mink IK, OMPL transfers)
and its duration estimated from its timing; the robot is not touched. In execute mode the same plan is made
from the measured joints and followed (`flexasm.skills.moves`).
"""

from __future__ import annotations

import numpy as np

from flexasm.motion.ik import solve_ik
from flexasm.motion.transfer import time_parametrize, transfer_via
from flexasm.robot.scene import ARM_PREFIX
from flexasm.skills import moves
from flexasm.skills.base import SkillMode, SkillOutcome, SkillResult
from flexasm.skills.engine import CellSkill, SkillContext

GRIP_FORCE = 40.0  # N, half the WSG 50's 80 N: holds the kit's parts (< 0.5 kg) with friction 1 (x4 margin)
GRIPPER_S = 0.6  # s, a grip or release (WSG 50: 110 mm stroke at 420 mm/s, plus the settling)
GRASP_SETTLE_S = 0.5  # s, the most a grip waits, after its fingers stop, for the gripper to report GRASPED


# m: in straight motions the gripper, the tool and the carried part may touch (they are meant to), the arm's
# links keep this from everything: straight motions run at <= 0.1 m/s, where the Cartesian impedance tracks
# within about a millimetre (transfers, faster, keep the planner's 5 mm)
LINK_CLEARANCE = 0.002


def link_contacts(arm, q) -> list:
    """The believed scene's contacts within LINK_CLEARANCE that involve an arm link."""
    return [c for c in arm.contacts(q, LINK_CLEARANCE) if c[0].startswith(ARM_PREFIX) or c[1].startswith(ARM_PREFIX)]


def _q(ctx: SkillContext) -> np.ndarray:
    """The joints the motion starts from: measured in execute mode, the last planned end otherwise."""
    if ctx.robot is not None:
        return ctx.robot.measure().q
    return ctx.q


class MoveFree(CellSkill):
    """A collision-free transfer of the task frame to `H_BT` (lift, free segment, approach)."""

    name = "MoveFree"

    def __init__(self, H_BT: np.ndarray, lift: float = 0.08, what: str = ""):
        self.H_BT, self.lift, self.what = np.asarray(H_BT, float), lift, what

    def params(self) -> dict:
        return {"H_BT": np.round(self.H_BT, 5).tolist(), "lift_m": self.lift, "to": self.what}

    def _plan(self, ctx: SkillContext, q0: np.ndarray, path: str):
        arm = ctx.cell.arm_scene(ctx.world, ctx.tool, ctx.in_hand, ctx.finger_width)
        hint = ctx.q_hints.get(path)  # where the validation reached this target
        # then the joints the skill found this target at when it chose it (a part's symmetric turn)
        seeds = ([] if hint is None else [hint]) + list(ctx.target_seeds)
        ctx.target_seeds = []
        ik_kw = {"restarts": 40, "rng": ctx.rng}
        return transfer_via(arm, q0, self.H_BT, lift=self.lift, rng=ctx.rng, ik_kw=ik_kw, goal_seeds=tuple(seeds))

    def simulate(self, ctx: SkillContext, path: str) -> SkillResult:
        r = self._plan(ctx, ctx.q, path)
        if not r.success:
            return self._result(SkillMode.SIMULATE, SkillOutcome.UNREACHABLE,
                                f"no transfer to {self.what or 'the target'}: {r.reason} {r.detail}"[:300], 0.0)
        t, _ = time_parametrize(r.path, moves.TRANSFER_DQ_MAX, moves.TRANSFER_DDQ_MAX)
        ctx.q = r.path[-1]
        ctx.q_hints[path] = r.path[-1]
        return self._result(SkillMode.SIMULATE, SkillOutcome.SUCCEEDED, f"{len(r.path)} waypoints ({r.planner})",
                            float(t[-1]), {"planning_s": round(r.planning_time_s, 3)})

    def execute(self, ctx: SkillContext, path: str) -> SkillResult:
        r = self._plan(ctx, _q(ctx), path)
        if not r.success:
            return self._result(SkillMode.EXECUTE, SkillOutcome.UNREACHABLE,
                                f"no transfer to {self.what or 'the target'}: {r.reason} {r.detail}"[:300], 0.0)
        ctx.robot.set_tcp(ctx.cell.H_A_task(ctx.tool))
        m = moves.follow_joint_path(ctx.robot, r.path)
        out = SkillOutcome.SUCCEEDED if m.ok else SkillOutcome.ROBOT_STOPPED
        return self._result(SkillMode.EXECUTE, out, m.reason, m.duration_s)


class MoveLinear(CellSkill):
    """A straight motion of the task frame to `H_BT`. With `guard_force` it stops on contact: `contact`
    "required" fails with NO_CONTACT when the target is reached without one. `H_BT_check` is the pose the
    simulate mode checks for reachability (the expected contact pose, short of a guarded motion's overshoot)."""

    name = "MoveLinear"

    def __init__(self, H_BT, speed: float = moves.LINEAR_SPEED, guard_force: float | None = None,
                 contact: str = "none", stiffness=moves.STIFF, H_BT_check=None, what: str = "",
                 oscillation=moves.NO_OSCILLATION):
        self.H_BT = np.asarray(H_BT, float)
        self.speed, self.guard_force, self.contact, self.stiffness = speed, guard_force, contact, stiffness
        self.H_BT_check = self.H_BT if H_BT_check is None else np.asarray(H_BT_check, float)
        self.what, self.oscillation = what, oscillation

    def params(self) -> dict:
        return {"H_BT": np.round(self.H_BT, 5).tolist(), "speed_m_s": self.speed, "guard_force_N": self.guard_force,
                "contact": self.contact, "to": self.what}

    def simulate(self, ctx: SkillContext, path: str) -> SkillResult:
        arm = ctx.cell.arm_scene(ctx.world, ctx.tool, ctx.in_hand, ctx.finger_width)
        H0 = arm.fk(ctx.q)
        qs = [ctx.q]
        dist = float(np.linalg.norm(self.H_BT_check[:3, 3] - H0[:3, 3]))
        for s in np.linspace(0.0, 1.0, 2 + int(dist / 0.01))[1:]:  # a check every centimetre
            H = self.H_BT_check.copy()
            H[:3, 3] = (1 - s) * H0[:3, 3] + s * self.H_BT_check[:3, 3]
            r = solve_ik(arm, H, qs[-1], collision_margin=0.0)
            near = link_contacts(arm, r.q) if r.success else []
            if not r.success or near or np.max(np.abs(r.q - qs[-1])) > 0.5:
                why = (f"{r.reason} {list(r.contacts[:2])}" if not r.success else
                       f"an arm link within {LINK_CLEARANCE * 1e3:.0f} mm {near[:2]}" if near else
                       "the IK branch jumps")
                return self._result(SkillMode.SIMULATE, SkillOutcome.UNREACHABLE,
                                    f"straight motion to {self.what or 'the target'} at {s:.2f}: {why}"[:300], 0.0)
            qs.append(r.q)
        ctx.q = qs[-1]
        return self._result(SkillMode.SIMULATE, SkillOutcome.SUCCEEDED, "reachable", dist / self.speed + 0.3)

    def execute(self, ctx: SkillContext, path: str) -> SkillResult:
        m = moves.move_linear(ctx.robot, ctx.cell.robot_model, ctx.cell.H_A_task(ctx.tool), self.H_BT,
                              speed=self.speed, stiffness=self.stiffness, guard_force=self.guard_force,
                              oscillation=self.oscillation)
        details = {"H_BT_end": None if m.H_BT is None else np.round(m.H_BT, 5).tolist(), "contact": m.contact,
                   "force_N": round(m.force, 2)}
        if not m.ok:
            return self._result(SkillMode.EXECUTE, SkillOutcome.ROBOT_STOPPED, m.reason, m.duration_s, details)
        if self.contact == "required" and not m.contact:
            return self._result(SkillMode.EXECUTE, SkillOutcome.NO_CONTACT,
                                f"no contact on the way to {self.what or 'the target'} ({m.reason})", m.duration_s,
                                details)
        ctx.last_H_BT = m.H_BT
        return self._result(SkillMode.EXECUTE, SkillOutcome.SUCCEEDED, m.reason, m.duration_s, details)


class Grip(CellSkill):
    """Close the fingers towards `width` with `force`; succeeds when they stop on a part (GRASPED)."""

    name = "Grip"

    def __init__(self, width: float, force: float = GRIP_FORCE, opening: float | None = None):
        """opening: m, where the fingers are expected to stop (the part's width; default `width`)."""
        self.width, self.force = width, force
        self.opening = width if opening is None else opening

    def params(self) -> dict:
        return {"width_m": self.width, "force_N": self.force}

    def expected_duration(self, ctx) -> float:
        return GRIPPER_S

    def simulate(self, ctx: SkillContext, path: str) -> SkillResult:
        ctx.finger_width = self.opening
        return self._result(SkillMode.SIMULATE, SkillOutcome.SUCCEEDED, "gripper command", GRIPPER_S)

    def execute(self, ctx: SkillContext, path: str) -> SkillResult:
        ctx.robot.gripper.grip(self.width, self.force)
        dt = moves.wait_gripper(ctx.robot)
        t_end = dt + GRASP_SETTLE_S  # fingers stopped on a part still creep while its contacts settle
        while not ctx.robot.gripper.grasped and dt < t_end:
            dt += moves.wait(ctx.robot, 0.05)
        w = ctx.finger_width = ctx.robot.gripper.width
        if not ctx.robot.gripper.grasped:
            return self._result(SkillMode.EXECUTE, SkillOutcome.GRASP_FAILED,
                                f"the fingers closed to {w * 1e3:.1f} mm on nothing", dt, {"width_m": w})
        return self._result(SkillMode.EXECUTE, SkillOutcome.SUCCEEDED, f"grasped at {w * 1e3:.1f} mm", dt,
                            {"width_m": w})


class Release(CellSkill):
    name = "Release"

    def __init__(self, width: float):
        self.width = width

    def params(self) -> dict:
        return {"width_m": self.width}

    def expected_duration(self, ctx) -> float:
        return GRIPPER_S

    def simulate(self, ctx: SkillContext, path: str) -> SkillResult:
        ctx.finger_width = self.width
        return self._result(SkillMode.SIMULATE, SkillOutcome.SUCCEEDED, "gripper command", GRIPPER_S)

    def execute(self, ctx: SkillContext, path: str) -> SkillResult:
        ctx.robot.gripper.release(self.width)
        dt = moves.wait_gripper(ctx.robot)
        ctx.finger_width = ctx.robot.gripper.width
        return self._result(SkillMode.EXECUTE, SkillOutcome.SUCCEEDED,
                            f"open at {ctx.robot.gripper.width * 1e3:.1f} mm", dt)


class LockTool(CellSkill):
    """Couple the tool at the flange; succeeds when the changer reads the expected tool's id."""

    name = "LockTool"
    changes_load = True

    def __init__(self, tool: str):
        self.tool = tool

    def params(self) -> dict:
        return {"tool": self.tool}

    def simulate(self, ctx: SkillContext, path: str) -> SkillResult:
        ctx.tool = self.tool
        return self._result(SkillMode.SIMULATE, SkillOutcome.SUCCEEDED, "tool changer command", 0.5)

    def execute(self, ctx: SkillContext, path: str) -> SkillResult:
        got = ctx.robot.changer.lock()
        dt = moves.wait(ctx.robot, 0.3)
        if got != self.tool:
            return self._result(SkillMode.EXECUTE, SkillOutcome.GRASP_FAILED,
                                f"the changer found {got or 'no tool'}, not {self.tool}", dt)
        ctx.tool = self.tool
        return self._result(SkillMode.EXECUTE, SkillOutcome.SUCCEEDED, f"{got} locked", dt)


class UnlockTool(CellSkill):
    name = "UnlockTool"
    changes_load = True

    def simulate(self, ctx: SkillContext, path: str) -> SkillResult:
        ctx.tool = None
        return self._result(SkillMode.SIMULATE, SkillOutcome.SUCCEEDED, "tool changer command", 0.5)

    def execute(self, ctx: SkillContext, path: str) -> SkillResult:
        ctx.robot.changer.unlock()
        dt = moves.wait(ctx.robot, 0.3)
        ctx.tool = None
        return self._result(SkillMode.EXECUTE, SkillOutcome.SUCCEEDED, "unlocked", dt)


class Magnet(CellSkill):
    """Switch the mounted tool's magnetic tip on (take the nut or screw at the tip) or off (leave it)."""

    name = "Magnet"

    def __init__(self, on: bool):
        self.on = on

    def params(self) -> dict:
        return {"on": self.on}

    def simulate(self, ctx: SkillContext, path: str) -> SkillResult:
        return self._result(SkillMode.SIMULATE, SkillOutcome.SUCCEEDED, "magnet", 0.2)

    def execute(self, ctx: SkillContext, path: str) -> SkillResult:
        ctx.robot.magnet(self.on)
        dt = moves.wait(ctx.robot, 0.2)
        return self._result(SkillMode.EXECUTE, SkillOutcome.SUCCEEDED, "on" if self.on else "off", dt)


class Clamp(CellSkill):
    """Close (or open) a fixture's clamp on a profile: the nut fixture's, or the assembly fixture's on a
    profile placed on the assembly."""

    name = "Clamp"
    CLAMP_S = 0.5  # s, a pneumatic clamp closing or opening, modelled

    def __init__(self, part: str, on: bool):
        self.part, self.on = part, on

    def params(self) -> dict:
        return {"part": self.part, "on": self.on}

    def simulate(self, ctx: SkillContext, path: str) -> SkillResult:
        return self._result(SkillMode.SIMULATE, SkillOutcome.SUCCEEDED, "clamp", self.CLAMP_S)

    def execute(self, ctx: SkillContext, path: str) -> SkillResult:
        ctx.robot.clamp(self.part, self.on)
        dt = moves.wait(ctx.robot, self.CLAMP_S)
        return self._result(SkillMode.EXECUTE, SkillOutcome.SUCCEEDED, "closed" if self.on else "open", dt)


class Tighten(CellSkill):
    """Drive the screw on the bit: succeeds when the screwdriver reaches its torque (the thread took)."""

    name = "Tighten"
    DRIVE_S = 2.0  # s, an M8x16 driven in at 8 turns/s (16 mm at 1.25 mm pitch is 13 turns), modelled

    def simulate(self, ctx: SkillContext, path: str) -> SkillResult:
        return self._result(SkillMode.SIMULATE, SkillOutcome.SUCCEEDED, "screwdriver", self.DRIVE_S)

    def execute(self, ctx: SkillContext, path: str) -> SkillResult:
        ok = ctx.robot.drive_screw()
        dt = moves.wait(ctx.robot, self.DRIVE_S)
        if not ok:
            return self._result(SkillMode.EXECUTE, SkillOutcome.JOIN_FAILED,
                                "the screwdriver did not reach its torque: the screw is not in its nut", dt)
        return self._result(SkillMode.EXECUTE, SkillOutcome.SUCCEEDED, "tightened", dt)
