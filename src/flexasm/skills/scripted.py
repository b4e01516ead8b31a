"""Open-loop tilt-and-align insertion along an object-centric path (no estimator).

The path is placed at the *assumed* pose of the environment part; the Cartesian
impedance controller absorbs what is wrong with that assumption, as the robot of
Publication 2 did. It talks to the arm only through `RobotInterface`.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from flexasm.errors import ConfigError
from flexasm.motion.path import ObjectCentricPath
from flexasm.robot.interface import ImpedanceCommand, Measurement, Oscillation, RobotInterface, RobotStatus


class InsertionOutcome(enum.Enum):
    COMPLETED = "completed"  # the whole path was commanded and the arm settled
    ROBOT_STOPPED = "robot_stopped"  # the arm stopped on a force or torque limit


@dataclass(frozen=True)
class ScriptedInsertionConfig:
    command_rate_hz: float = 5.0  # Pub. 4 Table 1
    points_per_mm: float = 0.5  # Pub. 4 Table 1
    points_per_deg: float = 1.0  # Pub. 4 Table 1
    settle_s: float = 2.0  # s at the last point before the skill ends
    stiffness: tuple[float, ...] = (5000.0, 5000.0, 3000.0, 300.0, 300.0, 50.0)  # Pub. 4 Table 1
    oscillation: Oscillation = field(default_factory=Oscillation)

    def __post_init__(self):
        if not self.command_rate_hz > 0:
            raise ConfigError("command_rate_hz", self.command_rate_hz, "must be > 0")
        if self.settle_s < 0:
            raise ConfigError("settle_s", self.settle_s, "must be >= 0")


@dataclass(frozen=True)
class InsertionResult:
    outcome: InsertionOutcome
    reason: str
    n_commands: int
    duration_s: float
    measurements: list[Measurement]


def run_scripted_insertion(robot: RobotInterface, path: ObjectCentricPath, H_BC_assumed: np.ndarray,
                           config: ScriptedInsertionConfig = ScriptedInsertionConfig(),
                           on_command: Callable[[int, int, Measurement], None] | None = None) -> InsertionResult:
    """Command the interpolated path relative to `H_BC_assumed` at the command rate, then settle."""
    targets = path.interpolated(config.points_per_mm, config.points_per_deg).in_base(H_BC_assumed)
    period = 1.0 / config.command_rate_hz
    log: list[Measurement] = []
    m = robot.measure()
    log.append(m)
    t0 = m.t
    n_cmd = 0
    for i, H_BD in enumerate(targets):
        robot.command(ImpedanceCommand(H_BD=H_BD, stiffness=config.stiffness, oscillation=config.oscillation))
        n_cmd += 1
        t_next = m.t + period
        while m.t + 1e-9 < t_next:
            m = robot.measure()
            log.append(m)
        if on_command is not None:
            on_command(i, len(targets), m)
        if robot.status is not RobotStatus.OK:
            return InsertionResult(InsertionOutcome.ROBOT_STOPPED, robot.status.value, n_cmd, m.t - t0, log)
    t_end = m.t + config.settle_s
    while m.t + 1e-9 < t_end:
        m = robot.measure()
        log.append(m)
    if robot.status is not RobotStatus.OK:
        return InsertionResult(InsertionOutcome.ROBOT_STOPPED, robot.status.value, n_cmd, m.t - t0, log)
    return InsertionResult(InsertionOutcome.COMPLETED, "", n_cmd, m.t - t0, log)
