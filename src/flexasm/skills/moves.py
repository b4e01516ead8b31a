"""Motions on the robot (execute mode): a joint path followed in joint impedance, a straight Cartesian motion
in Cartesian impedance, a guarded motion that stops on contact, and waits for the gripper.

Everything reads the robot's measurements only: the contact force at the task frame is estimated from the
external joint torques, `f = pinv(J_T(q)^T) tau_ext` (linear-first wrench (f, m) in B), as a real arm's
Cartesian force estimate does.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from flexasm.motion.transfer import time_parametrize
from flexasm.robot.interface import NO_OSCILLATION, ImpedanceCommand, JointCommand, Oscillation, RobotStatus
from flexasm.robot.kinematics import RobotModel

# Motion settings (flexasm's choices for the build cell; the iiwa 14's joint speed limits are 1.48-3.14 rad/s)
TRANSFER_DQ_MAX = 1.0  # rad/s per joint on transfers
TRANSFER_DDQ_MAX = 2.0  # rad/s^2
JOINT_TOL = 5e-3  # rad, a joint path's end is reached within this
SETTLE_S = 3.0  # s, the most a motion waits past its planned end
LINEAR_SPEED = 0.10  # m/s, free Cartesian motions (approach, lift)
CONTACT_SPEED = 0.02  # m/s, guarded motions into contact (Publication 4 Table 1: 20 mm/s)
POS_TOL = 1.0e-3  # m, a Cartesian target is reached within this
LIMIT_NEAR = 0.01  # rad, a joint this near its limit is at it (a motion that stops short says so)
GUARD_SAMPLES = 3  # consecutive samples above a guard's force make a contact (90 ms at 33 Hz): not a spike
STIFF = (3000.0, 3000.0, 3000.0, 200.0, 200.0, 200.0)  # N/m, Nm/rad: carrying and placing
SOFT = (800.0, 800.0, 800.0, 60.0, 60.0, 60.0)  # N/m, Nm/rad: guarded motions, compliant on contact
# sliding along the task frame's x (a slot nut along its slot): stiff along, compliant across, with the
# oscillation overlay of Publication 4 (Table 1's frequencies) across the motion, so that a part meeting an
# edge finds the opening
SLIDE = (2500.0, 500.0, 500.0, 30.0, 30.0, 30.0)  # N/m, Nm/rad
SLIDE_OSCILLATION = Oscillation(amplitude=(0.0, 3.0, 3.0, 0.15, 0.15, 0.15), frequency=(0.0, 1.5, 2.0, 1.5, 1.4, 1.1))


@dataclass
class MoveResult:
    ok: bool
    reason: str
    duration_s: float
    contact: bool = False
    force: float = 0.0  # N, the estimated contact force along the motion at the end
    H_BT: np.ndarray | None = None  # the task frame at the end (forward kinematics of the measured q)


def tcp_force(model: RobotModel, q: np.ndarray, tau_ext: np.ndarray, H_AT: np.ndarray) -> np.ndarray:
    """(6,) estimated external wrench (f, m) at the task frame, in B, from tau_ext (least squares)."""
    J = model.jacobian(q, H_AF=H_AT)  # (6, n), linear-first, B
    return np.linalg.lstsq(J.T, tau_ext, rcond=None)[0]


def _stopped(robot) -> str | None:
    if robot.status is not RobotStatus.OK:
        return f"the robot stopped: {getattr(robot, 'status_reason', robot.status.value)}"
    return None


def follow_joint_path(robot, path: np.ndarray, *, dq_max: float = TRANSFER_DQ_MAX,
                      ddq_max: float = TRANSFER_DDQ_MAX) -> MoveResult:
    """Follow the joint waypoints (k, n) on their synchronised trapezoid timing.

    Each command is the path's point one measurement period ahead, so that the robot's set-point moves on
    between commands instead of waiting at the present point (half the tracking error at the TCP)."""
    m = robot.measure()
    t0 = t_prev = m.t
    t, Q = time_parametrize(path, dq_max, ddq_max)
    n = Q.shape[1]
    stiff = (1500.0,) * 4 + (500.0,) * (n - 4) if n > 4 else (1500.0,) * n
    period = 0.0
    while True:
        why = _stopped(robot)
        if why:
            return MoveResult(False, why, m.t - t0)
        s = m.t - t0
        period, t_prev = (m.t - t_prev if m.t > t_prev else period), m.t
        i = min(int(np.searchsorted(t, s + period)), len(t) - 1)
        robot.command(JointCommand(Q[i], stiffness=stiff, max_velocity=1.5 * dq_max))
        if s > t[-1] and np.max(np.abs(m.q - Q[-1])) < JOINT_TOL:
            return MoveResult(True, "reached", m.t - t0)
        if s > t[-1] + SETTLE_S:
            return MoveResult(False, f"the path's end not reached within {SETTLE_S} s "
                              f"(off by {np.max(np.abs(m.q - Q[-1])):.3f} rad)", m.t - t0)
        m = robot.measure()


def move_linear(robot, model: RobotModel, H_AT: np.ndarray, H_BT: np.ndarray, *, speed: float = LINEAR_SPEED,
                stiffness=STIFF, guard_force: float | None = None, direction: np.ndarray | None = None,
                pos_tol: float = POS_TOL, oscillation: Oscillation = NO_OSCILLATION) -> MoveResult:
    """Move the task frame T straight to H_BT under Cartesian impedance.

    guard_force: stop when the estimated contact force along `direction` (unit, B; default the motion's)
    opposing the motion exceeds it (N): the motion ends there with `contact` True; reaching the target first
    is then a NO_CONTACT for the caller to judge.
    """
    robot.set_tcp(H_AT)
    m = robot.measure()
    t0 = m.t
    H0 = model.fk(m.q, H_AF=H_AT)
    dist = float(np.linalg.norm(H_BT[:3, 3] - H0[:3, 3]))
    u = direction if direction is not None else (H_BT[:3, 3] - H0[:3, 3]) / max(dist, 1e-9)
    cmd = ImpedanceCommand(H_BT, stiffness=tuple(stiffness), oscillation=oscillation,
                           max_linear_velocity=speed, max_angular_velocity=np.deg2rad(45.0))
    robot.command(cmd)
    budget = dist / speed + SETTLE_S
    f_along, above = 0.0, 0
    while True:
        why = _stopped(robot)
        H = model.fk(m.q, H_AF=H_AT)
        if why:
            return MoveResult(False, why, m.t - t0, H_BT=H)
        if guard_force is not None:
            f = tcp_force(model, m.q, m.tau_ext, H_AT)[:3]
            f_along = float(-(f @ u))  # the contact pushes back against the motion
            above = above + 1 if f_along > guard_force else 0
            if above >= GUARD_SAMPLES and m.t - t0 > 0.1:
                robot.command(ImpedanceCommand(H, stiffness=tuple(stiffness), oscillation=NO_OSCILLATION,
                                               max_linear_velocity=speed))
                return MoveResult(True, f"contact {f_along:.1f} N", m.t - t0, True, f_along, H)
        if np.linalg.norm(H[:3, 3] - H_BT[:3, 3]) < pos_tol and m.t - t0 > dist / speed:
            return MoveResult(True, "reached", m.t - t0, False, f_along, H)
        if m.t - t0 > budget:
            off = np.linalg.norm(H[:3, 3] - H_BT[:3, 3])
            at_limit = np.flatnonzero((m.q - model.q_min < LIMIT_NEAR) | (model.q_max - m.q < LIMIT_NEAR))
            why = f" (joint {', '.join(str(j + 1) for j in at_limit)} at its limit)" if at_limit.size else ""
            return MoveResult(guard_force is not None, f"stopped {off * 1e3:.1f} mm before the target{why}",
                              m.t - t0, guard_force is not None and off > 2 * pos_tol, f_along, H)
        m = robot.measure()


def wait(robot, seconds: float) -> float:
    """Let the robot hold its last command for `seconds` of robot time; returns the time waited."""
    m = robot.measure()
    t0 = m.t
    while m.t - t0 < seconds:
        m = robot.measure()
    return m.t - t0


def wait_gripper(robot, timeout: float = 2.0, settle: float = 0.15) -> float:
    """Wait until the fingers stop (opening steady to 0.1 mm for `settle` s); returns the time waited."""
    m = robot.measure()
    t0, last, still = m.t, robot.gripper.width, m.t
    while m.t - t0 < timeout:
        m = robot.measure()
        w = robot.gripper.width
        if abs(w - last) > 1e-4:
            last, still = w, m.t
        elif m.t - still >= settle:
            break
    return m.t - t0
