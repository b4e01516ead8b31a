"""`ReplayRobot`: a recording played back through `RobotInterface`.

The estimator, motion generation and skills run on a replayed log exactly as
on the simulator or a real arm, which is how the publications evaluated their
filters offline. The log cannot react: commands are accepted and kept (so a
caller can compare them with what was recorded) but have no effect.

End of the log: `status` is `RobotStatus.OK` while measurements remain and
turns `RobotStatus.ENDED` as soon as the last one has been returned, so
``while robot.status is RobotStatus.OK: robot.measure()`` reads every
measurement once. A further `measure()` raises `EOFError`.
"""

from __future__ import annotations

import math
import os
from collections.abc import Iterator

import numpy as np

from flexasm.robot.interface import ImpedanceCommand, Measurement, RobotStatus
from flexasm.robot.recording import Recording


class ReplayRobot:
    """A read-only robot that returns the measurements of a recording in order.

    `recording` is a loaded `Recording` or the path of a recording directory.
    `len(robot)` is the number of measurements in the log; iterating over the
    robot yields the remaining ones (advancing it, like `measure()`).
    """

    def __init__(self, recording: Recording | str | os.PathLike):
        if not isinstance(recording, Recording):
            recording = Recording.load(recording)
        self.recording = recording
        self._measurements = recording.measurements
        self._next = 0
        self._H_AD = np.array(recording.meta.H_AD, dtype=float)
        self._H_AD.setflags(write=False)
        self.received_commands: list[tuple[float, ImpedanceCommand]] = []

    # -- RobotInterface --------------------------------------------------------

    @property
    def n_joints(self) -> int:
        return self.recording.meta.n_joints

    @property
    def H_AD(self) -> np.ndarray:
        """(4, 4) grasp from the recording's meta.json (read-only)."""
        return self._H_AD

    @property
    def status(self) -> RobotStatus:
        return RobotStatus.OK if self._next < len(self._measurements) else RobotStatus.ENDED

    def measure(self) -> Measurement:
        """The next recorded measurement; `EOFError` once the log is exhausted."""
        if self._next >= len(self._measurements):
            raise EOFError(f"{self.recording.path}: end of recording after {len(self._measurements)} measurements")
        m = self._measurements[self._next]
        self._next += 1
        return m

    def command(self, cmd: ImpedanceCommand) -> None:
        """Keep the command with the time of the last measurement (NaN before the first); no effect."""
        if not isinstance(cmd, ImpedanceCommand):
            raise TypeError(f"expected an ImpedanceCommand, got {type(cmd).__name__}")
        t = float(self.recording.t[self._next - 1]) if self._next > 0 else math.nan
        self.received_commands.append((t, cmd))

    # -- log access ------------------------------------------------------------

    @property
    def time(self) -> float:
        """Time of the last measurement returned (NaN before the first)."""
        return float(self.recording.t[self._next - 1]) if self._next > 0 else math.nan

    @property
    def recorded_commands(self) -> list[tuple[float, ImpedanceCommand]] | None:
        """What was commanded when the log was recorded (commands.parquet), or None."""
        return self.recording.commands

    @property
    def remaining(self) -> int:
        return len(self._measurements) - self._next

    def rewind(self) -> None:
        """Start again from the first measurement (received commands are kept)."""
        self._next = 0

    def __len__(self) -> int:
        return len(self._measurements)

    def __iter__(self) -> Iterator[Measurement]:
        while self._next < len(self._measurements):
            yield self.measure()

    def __repr__(self) -> str:
        return f"ReplayRobot({str(self.recording.path)!r}, {self._next}/{len(self)} measured, {self.status.name})"
