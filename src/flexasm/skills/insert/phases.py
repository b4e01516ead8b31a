"""The phases of an insertion: follow the path (or the local step), retreat (a retry or a camera recovery),
check by feel. Each phase says where the arm goes next (`target`) and, once per cycle, whether it is over
(`advance` at the start of a cycle, `conclude` after the command)."""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from flexasm.geometry import se3
from flexasm.skills.insert.feel import FeelCheck

if TYPE_CHECKING:
    from flexasm.skills.insert.state import RunState


class Phase:
    label = ""

    def advance(self, s: RunState) -> Phase:
        """At the start of a cycle: the phase that runs it (self, or the next one)."""
        return self

    def before_command(self, s: RunState) -> None:
        """After the estimate is updated, before a command is due."""

    def target(self, s: RunState) -> np.ndarray:
        """H_BD of the next impedance set-point."""
        raise NotImplementedError

    def conclude(self, s: RunState) -> None:
        """After the command: a check reaches its verdict here."""


class Follow(Phase):
    """The adaptive path executor (Alg. 6), or the locally guided step (Alg. 7), towards the estimated goal.

    Locally guided, the part first approaches the estimated goal straight until the measured contact force
    exceeds `approach_force` (Publication 5: "the peg moves down ... before contacting")."""

    def __init__(self, s: RunState):
        s.exe = s.new_executor()
        cfg = s.cfg
        self.approaching = cfg.strategy == "locally-guided" and cfg.local.approach_force is not None

    @property
    def label(self) -> str:
        return "path point"

    def end_approach(self, s: RunState) -> None:
        if self.approaching and s.contact_force() > s.cfg.local.approach_force:
            self.approaching = False

    def advance(self, s: RunState) -> Phase:
        self.end_approach(s)
        return self

    def before_command(self, s: RunState) -> None:
        if s.near_goal() and not s.exe.at_last_point:
            s.exe.press()  # at the estimated goal: what is left of the path is the press below the bottom

    def target(self, s: RunState) -> np.ndarray:
        cfg = s.cfg
        free = cfg.path.free_force is not None and s.contact_force() < cfg.path.free_force
        H_BC_i = s.est.H_BC_particles() if s.local is not None else None
        return s.exe.next_target(s.H_BC_hat, s.H_BD, H_BC_i, s.m.t, approach=self.approaching, free=free)


class Retreat(Phase):
    """Away from a failed attempt through `targets`, each held at least until it is reached (within d_T_max)
    or 4 retreat_s have passed; then the estimate is spread again and a new attempt follows the path.

    recovery: after an estimator collapse with a camera; the next detection's ray starts the cloud again."""

    def __init__(self, s: RunState, targets: list[np.ndarray], recovery: bool = False):
        self.targets = targets
        self.until = s.m.t + s.cfg.retry.retreat_s
        self.recovery = recovery
        s.next_cmd = s.m.t

    @property
    def label(self) -> str:
        return "going back to the camera's view" if self.recovery else "lifting to retry"

    def advance(self, s: RunState) -> Phase:
        cfg = s.cfg
        if s.m.t >= self.until:
            reached = np.linalg.norm(s.fk(s.m.q)[:3, 3] - self.targets[0][:3, 3]) < cfg.path.d_T_max
            if reached or s.m.t >= self.until + 4 * cfg.retry.retreat_s:
                self.targets.pop(0)
                self.until = s.m.t
        if self.targets:
            return self
        s.start_over()
        follow = Follow(s)
        follow.end_approach(s)
        return follow

    def target(self, s: RunState) -> np.ndarray:
        return self.targets[0]


class Check(Phase):
    """The check by feel (`FeelCheck`) at the estimated goal, or at a stall near it; then back to `follow`."""

    label = "checking the part is in the hole"

    def __init__(self, s: RunState, follow: Follow):
        cfg = s.cfg
        H_CB_hat = se3.inv(s.H_BC_hat)
        H_press = s.trace.cmd_H_BD[-1] if s.trace.cmd_H_BD else s.H_BD
        self.feel = FeelCheck(s.m.t, H_CB_hat @ s.H_BD, H_CB_hat @ H_press, cfg.feel.lateral, cfg.feel.dwell_s,
                              s.H_BC_hat, cfg.feel.sink, cfg.path.overshoot, tilt_limit=cfg.goal.rotation_tolerance,
                              H_CT=s.skill.H_CT, axisymmetric=s.skill.axisymmetric)
        self.follow = follow
        s.next_cmd = s.m.t

    def advance(self, s: RunState) -> Phase:
        self.follow.end_approach(s)
        return self

    def _H_BC(self, s: RunState) -> np.ndarray:
        """A static hole: the estimate the goal was reached with (the pushes' contacts move the estimate);
        a moving one: where it is estimated now."""
        return s.H_BC_hat if s.exe.stall_relative else self.feel.H_BC0

    def target(self, s: RunState) -> np.ndarray:
        return self.feel.target(s.m.t, self._H_BC(s))

    def conclude(self, s: RunState) -> None:
        feel = self.feel
        feel.observe(s.m.t, se3.inv(self._H_BC(s)) @ s.H_BD)
        if not feel.done(s.m.t):
            return
        s.phase = self.follow
        if feel.sank or feel.tilted:  # in the hole but not at the bottom, or wedged: go on
            s.counts.jams_found += 1
            s.counts.wedged_found += int(feel.tilted and not feel.sank)
            s.est.respread(s.cfg.retry.keep, s.rng)
            s.reset_progress()
        elif feel.passed:
            s.check_passed = (f"moved {1e3 * feel.moved:.2f} mm when pushed sideways at the estimated goal, "
                              f"{1e3 * feel.deepest:.2f} mm deeper when pressed")
        else:
            s.check_failed = (f"at the estimated goal the part moved {1e3 * feel.moved:.1f} mm when pushed "
                              f"{1e3 * feel.step:.0f} mm sideways: it is not in the hole")
            s.counts.failed_checks += 1
