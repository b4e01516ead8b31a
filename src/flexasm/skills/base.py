"""Skill base: one object-centric robot skill, run in one of three modes (DESIGN.md).

- execute: on a robot (real or simulated) through `RobotInterface`, commands sent;
- simulate: the same loop on a simulated robot, so a plan can be validated first; results are
  labelled as simulated (the simulated robot keeps the clock: `flexasm.sim.robot.TimingMode`);
- observe: the estimator follows what someone else does with the arm; no command is sent;
- predict: the expected outcome and duration from the skill's parameters and the world state alone,
  nothing moved and nothing checked (Publication 1 Sec. 6.2).

A skill ends with a typed outcome (an Enum) and a result carrying the reason.
"""

from __future__ import annotations

import enum
from abc import ABC, abstractmethod
from dataclasses import dataclass, field

from flexasm.robot.interface import RobotInterface


class SkillMode(enum.Enum):
    EXECUTE = "execute"
    SIMULATE = "simulate"
    OBSERVE = "observe"
    PREDICT = "predict"


class SkillOutcome(enum.Enum):
    SUCCEEDED = "succeeded"  # the stop criterion was met
    ROBOT_STOPPED = "robot_stopped"  # the arm stopped on a force or torque limit
    NO_PROGRESS = "no_progress"  # the estimated distance to the goal did not shrink for a set time
    ESTIMATOR_COLLAPSED = "estimator_collapsed"  # no particle explains the measurements any more
    TIMEOUT = "timeout"  # the time budget of the skill ran out
    LIMIT_REACHED = "limit_reached"  # the skill stopped before a force, torque or joint limit (its safety settings)
    SENSOR_FAULT = "sensor_fault"  # the robot's measurements were refused too long (the measurement gate)
    OBSERVED = "observed"  # observe mode: the measurements ended or the budget ran out
    PRECONDITION_FAILED = "precondition_failed"  # the world state does not allow the skill (what and why)
    UNREACHABLE = "unreachable"  # no collision-free joint configuration or transfer reaches the target
    GRASP_FAILED = "grasp_failed"  # the fingers closed on nothing, or the tool found nothing to take
    NO_CONTACT = "no_contact"  # a guarded motion ended without the contact it expected
    JOIN_FAILED = "join_failed"  # the joining did not take (a screw that did not tighten)


@dataclass
class SkillResult:
    skill: str
    mode: SkillMode
    outcome: SkillOutcome
    reason: str
    duration_s: float  # robot time from the first to the last measurement
    details: dict = field(default_factory=dict)

    @property
    def succeeded(self) -> bool:
        return self.outcome is SkillOutcome.SUCCEEDED


class Skill(ABC):
    name: str = "skill"

    @abstractmethod
    def run(self, robot: RobotInterface, mode: SkillMode = SkillMode.EXECUTE) -> SkillResult:
        """Run the skill on `robot` in `mode`."""
