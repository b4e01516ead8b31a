"""What a robot gives and takes: the `Measurement` record and the `RobotInterface` protocol.

This is the honesty boundary of DESIGN.md. The estimator, motion generation and
skills see a robot only through these types, so the same code runs on the
MuJoCo workcell, on a recorded log (`ReplayRobot`) or on a real arm.

Conventions: frames as in the dissertation (`B` base, `A` flange, `D` held
part); spatial vectors linear-first, so a wrench is `(f, m)` and a twist `(v, w)`.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass, field
from typing import Protocol, runtime_checkable

import numpy as np

from flexasm.errors import ConfigError


@dataclass(frozen=True)
class CameraDetection:
    """One blob detection of a feature in a camera image (pixels)."""

    t: float  # s, time the image was taken
    u: float  # px, image column
    v: float  # px, image row
    label: str = "hole"
    fallback: bool = False  # True if produced by projection, not by a rendered image


@dataclass(frozen=True)
class Measurement:
    """What a torque-controlled arm reports at one sample time.

    `tau_ext` is the estimate of the external joint torques (the joint-space
    effect of contacts), with the arm's own sensor noise and bias; the true pose
    of anything in the environment is never part of a measurement.
    """

    t: float  # s
    q: np.ndarray  # (n,) rad
    dq: np.ndarray  # (n,) rad/s
    tau_ext: np.ndarray  # (n,) Nm
    detections: tuple[CameraDetection, ...] = ()
    # s: time of the camera image evaluated with this sample, whether or not anything was found in it;
    # None: no image. An image with no detection is information too (the hole is not where it would
    # have been seen).
    frame_t: float | None = None

    @property
    def n_joints(self) -> int:
        return int(self.q.shape[0])

    def is_finite(self) -> bool:
        return bool(
            np.isfinite(self.t)
            and np.all(np.isfinite(self.q))
            and np.all(np.isfinite(self.dq))
            and np.all(np.isfinite(self.tau_ext))
        )


@dataclass(frozen=True)
class Oscillation:
    """Sinusoidal wrench overlay in the task frame (Publication 4, Table 1).

    Linear-first: amplitudes `(fx, fy, fz, mx, my, mz)` in N and Nm, frequencies in Hz.
    """

    amplitude: tuple[float, ...] = (3.0, 3.0, 0.0, 0.5, 0.5, 0.0)  # N, Nm; Pub. 4 Table 1
    frequency: tuple[float, ...] = (1.5, 2.0, 0.0, 1.5, 1.4, 0.0)  # Hz; Pub. 4 Table 1

    def __post_init__(self):
        for name in ("amplitude", "frequency"):
            v = getattr(self, name)
            try:
                a = np.asarray(v, dtype=float)
            except (TypeError, ValueError):
                a = None
            if a is None or a.shape != (6,) or not np.all(np.isfinite(a)) or np.any(a < 0):
                raise ConfigError(f"oscillation.{name}", v, "must be 6 finite numbers >= 0 (fx, fy, fz in N or Hz, "
                                  "mx, my, mz in Nm or Hz)")
            object.__setattr__(self, name, tuple(float(x) for x in a))

    def wrench(self, t: float) -> np.ndarray:
        a = np.asarray(self.amplitude, dtype=float)
        f = np.asarray(self.frequency, dtype=float)
        return a * np.sin(2.0 * np.pi * f * t)


NO_OSCILLATION = Oscillation(amplitude=(0.0,) * 6, frequency=(0.0,) * 6)


@dataclass(frozen=True)
class ImpedanceCommand:
    """A Cartesian impedance target for the task frame `D` (the held part).

    The controller moves its set-point towards `H_BD` at no more than the given
    velocities (the robot's own trajectory generator), and renders the stiffness
    in the task frame `D`.
    """

    H_BD: np.ndarray  # (4, 4) target pose of D in B
    stiffness: tuple[float, ...] = (5000.0, 5000.0, 3000.0, 300.0, 300.0, 50.0)  # N/m, Nm/rad; Pub. 4 Table 1
    damping_ratio: float = 0.7
    oscillation: Oscillation = field(default_factory=Oscillation)
    max_linear_velocity: float = 0.02  # m/s; Pub. 4 Table 1 "cartesian velocity 20 mm/s"
    max_angular_velocity: float = np.deg2rad(20.0)  # rad/s; not given in the papers

    def __post_init__(self):
        H = np.asarray(self.H_BD, dtype=float)
        if H.shape != (4, 4) or not np.all(np.isfinite(H)):
            raise ConfigError("H_BD", H.shape, "must be a finite 4x4 pose")
        R = H[:3, :3]
        if not np.allclose(R @ R.T, np.eye(3), atol=1e-6) or np.linalg.det(R) < 0:
            raise ConfigError("H_BD", "rotation", "is not a rotation matrix")
        object.__setattr__(self, "H_BD", H)
        k = np.asarray(self.stiffness, dtype=float)
        if k.shape != (6,) or np.any(k < 0) or not np.all(np.isfinite(k)):
            raise ConfigError("stiffness", self.stiffness, "needs 6 finite values >= 0")
        if not 0.0 <= self.damping_ratio <= 5.0:
            raise ConfigError("damping_ratio", self.damping_ratio, "must lie in [0, 5]")
        if self.max_linear_velocity <= 0 or self.max_angular_velocity <= 0:
            raise ConfigError("max_velocity", (self.max_linear_velocity, self.max_angular_velocity), "must be > 0")


class RobotStatus(enum.Enum):
    """State of the robot's controller."""

    OK = "ok"
    FORCE_LIMIT = "force_limit"  # contact force above the configured limit: motion stopped
    TORQUE_LIMIT = "torque_limit"  # a joint torque limit was exceeded: motion stopped
    ENDED = "ended"  # a replayed log has no more measurements


@runtime_checkable
class RobotInterface(Protocol):
    """A torque-controlled arm under Cartesian impedance control.

    `measure()` blocks until the next measurement is available and returns it
    (on a simulated arm this advances the simulation to the next sample time).
    `command()` sets a new impedance target; it returns at once.
    """

    @property
    def n_joints(self) -> int: ...

    @property
    def H_AD(self) -> np.ndarray:
        """(4, 4) grasp: pose of the held part D in the flange A, known to the robot."""
        ...

    @property
    def status(self) -> RobotStatus: ...

    def measure(self) -> Measurement: ...

    def command(self, cmd: ImpedanceCommand) -> None: ...


@dataclass(frozen=True)
class JointCommand:
    """A joint impedance target: the set-point moves towards `q` at no more than `max_velocity` per joint
    (the robot's own trajectory generator, as for `ImpedanceCommand`), and each joint renders `stiffness`
    with damping `damping_ratio` of the critical value for its own inertia (a KUKA iiwa's joint impedance
    mode)."""

    q: np.ndarray  # (n,) rad
    stiffness: tuple[float, ...] = (1000.0,) * 7  # Nm/rad; flexasm's choice (KUKA allows up to 5000 Nm/rad)
    damping_ratio: float = 0.7
    max_velocity: float = 0.5  # rad/s, of the set-point on each joint

    def __post_init__(self):
        q = np.asarray(self.q, dtype=float)
        if q.ndim != 1 or not np.all(np.isfinite(q)):
            raise ConfigError("JointCommand.q", q.shape, "must be a finite vector of joint angles (rad)")
        object.__setattr__(self, "q", q)
        k = np.asarray(self.stiffness, dtype=float)
        if k.shape != q.shape or np.any(k < 0) or not np.all(np.isfinite(k)):
            raise ConfigError("JointCommand.stiffness", self.stiffness, f"needs {q.shape[0]} finite values >= 0")
        if not 0.0 <= self.damping_ratio <= 5.0:
            raise ConfigError("JointCommand.damping_ratio", self.damping_ratio, "must lie in [0, 5]")
        if not self.max_velocity > 0:
            raise ConfigError("JointCommand.max_velocity", self.max_velocity, "must be > 0 rad/s")


@runtime_checkable
class Gripper(Protocol):
    """A two-finger parallel gripper as a Schunk / Weiss Robotics WSG 50 offers it (its command set: GRIP with
    a nominal width and a force limit, RELEASE to an opening, the measured opening, and the GRASPED state).

    `grip(width, force)` closes towards `width` (m, the opening) and holds the part it meets with `force`
    (N); `release(width)` opens to `width`. Both return at once; the motion goes on while the arm is
    measured. `grasped` is True when the fingers stopped on a part before reaching the commanded width.
    """

    def grip(self, width: float, force: float) -> None: ...

    def release(self, width: float) -> None: ...

    @property
    def width(self) -> float:
        """m, the measured opening between the fingers."""
        ...

    @property
    def grasped(self) -> bool: ...


@runtime_checkable
class ToolChanger(Protocol):
    """A pneumatic tool changer with an ID chip in each tool plate: `lock()` couples the tool whose plate
    lies within the changer's alignment tolerance of the flange coupling and returns the tool's id read from
    its chip (None: no tool there, nothing coupled); `unlock()` releases it (in its rack, the rack holds it);
    `tool` is the id of the coupled tool or None."""

    def lock(self) -> str | None: ...

    def unlock(self) -> None: ...

    @property
    def tool(self) -> str | None: ...
