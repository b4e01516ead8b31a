"""The simulated arm's own Cartesian impedance controller (its "firmware").

It runs at the physics rate (1 kHz) inside the simulated robot and uses the
simulator's dynamics model, as a real torque-controlled arm uses its own model
for gravity compensation. Nothing outside `flexasm.sim` sees it; skills talk to
it only through `ImpedanceCommand`s.

Control law (task frame D, linear-first wrenches):
    w_D   = K (e_D) - D (v_D) + w_osc(t)          Cartesian spring-damper in D
    tau   = J_D^T w_B + tau_bias + tau_null        J_D: geometric Jacobian at D in B
    tau_null = N^T (k_n (q_n - q) - d_n dq)        dynamically consistent null space
with damping per axis D_i = 2 zeta sqrt(K_i Lambda_ii) (Lambda: task-space inertia).

Given the joints' torque limits, the controller saturates its task wrench: where J_D^T w_B would take a
joint beyond `torque_share` of its limit (after bias and posture torques), w_B is scaled down as a whole
(its direction kept), as a torque-controlled arm's own controller saturates its command. A strong arm
(the iiwa in flexasm's tasks) never reaches it; a weak wrist (the Panda's 12 Nm joints 5-7, with a part
held 0.3 m below them) yields in contact instead of exceeding its limits.
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np

from flexasm.errors import ConfigError
from flexasm.geometry import se3
from flexasm.robot.interface import ImpedanceCommand


@dataclass(frozen=True)
class ControllerConfig:
    nullspace_stiffness: float = 10.0  # Nm/rad, posture task; flexasm's choice
    nullspace_damping: float = 2.0  # Nms/rad
    force_limit: float = 200.0  # N, contact force that stops the motion (KUKA-style collision stop)
    # Hz, the stop watches the contact force low-passed at this cut-off (first order; None: each 1 ms
    # physics step). A collision stop acts on filtered force estimates, and MuJoCo's stiff contacts give
    # single-step impact spikes (251 N for 1 ms, between 18 N before and 0 N after, when the profile's edge
    # drops off the fixture's top face) that would stop the motion. flexasm's choice (docs/decisions.md,
    # "Force limit on the filtered force").
    force_limit_hz: float | None = 50.0

    def __post_init__(self):
        if not (np.isfinite(self.force_limit) and self.force_limit > 0):
            raise ConfigError("controller.force_limit", self.force_limit, "must be a finite force > 0 in N")
        if self.force_limit_hz is not None and not (np.isfinite(self.force_limit_hz) and self.force_limit_hz > 0):
            raise ConfigError("controller.force_limit_hz", self.force_limit_hz, "must be null or a frequency > 0 in Hz")
    inertia_update_every: int = 10  # physics steps between task-inertia updates
    # share of each joint's torque limit the task wrench may use (above it: scaled down); flexasm's choice,
    # a margin under the robot's torque-limit stop (`SimRobot`) for the damping and the oscillation
    # (docs/decisions.md, "Wrench saturation within the torque limits")
    torque_share: float = 0.9


class CartesianImpedanceController:
    """Cartesian impedance control of the frame `D` (a site on the held part)."""

    def __init__(self, model: mujoco.MjModel, site_D: int, dof_ids: np.ndarray, qpos_ids: np.ndarray,
                 q_null: np.ndarray, config: ControllerConfig = ControllerConfig(),
                 tau_max: np.ndarray | None = None):
        self.m = model
        # (n,) joint torque limits for the wrench saturation; None: none
        self.tau_max = None if tau_max is None else np.asarray(tau_max, dtype=float)
        self.saturated_steps = 0  # physics steps in which the task wrench was scaled down
        self.site = site_D
        self.dofs = np.asarray(dof_ids)
        self.q_null = np.asarray(q_null, dtype=float)
        self.cfg = config
        self.qpos = np.asarray(qpos_ids)
        self.cmd: ImpedanceCommand | None = None
        # Moving set-point (the robot's own trajectory generator): position and quaternion.
        self._p_sp: np.ndarray | None = None
        self._q_sp: np.ndarray | None = None
        self._q_tgt: np.ndarray | None = None
        self._jacp = np.zeros((3, model.nv))
        self._jacr = np.zeros((3, model.nv))
        self._lambda_diag = np.ones(6)
        self._steps = 0
        self.frozen = False  # set after a limit was hit: hold the current pose

    def set_command(self, cmd: ImpedanceCommand) -> None:
        self.cmd = cmd
        self._q_tgt = _quat(cmd.H_BD[:3, :3])

    def hold(self, H_BD: np.ndarray) -> None:
        """Stop the motion: the set-point stays at `H_BD`."""
        self._p_sp, self._q_sp = H_BD[:3, 3].copy(), _quat(H_BD[:3, :3])
        self.frozen = True

    def current_H_BD(self, d: mujoco.MjData) -> np.ndarray:
        return se3.make_pose(d.site_xmat[self.site].reshape(3, 3), d.site_xpos[self.site])

    @property
    def H_BD_setpoint(self) -> np.ndarray | None:
        if self._p_sp is None:
            return None
        R = np.zeros(9)
        mujoco.mju_quat2Mat(R, self._q_sp)
        return se3.make_pose(R.reshape(3, 3), self._p_sp)

    def _advance_setpoint(self, p: np.ndarray, q: np.ndarray, dt: float) -> None:
        """Move the set-point towards the target at the command's maximal velocities (quaternions: fast)."""
        if self._p_sp is None:
            self._p_sp, self._q_sp = p.copy(), q.copy()
        if self.frozen or self.cmd is None:
            return
        dp = self.cmd.H_BD[:3, 3] - self._p_sp
        dr = np.zeros(3)
        mujoco.mju_subQuat(dr, self._q_tgt, self._q_sp)  # rotation still to go, in set-point coordinates
        # One step of a constant-speed profile; translation and rotation arrive together.
        s = max(np.sqrt(dp @ dp) / (self.cmd.max_linear_velocity * dt),
                np.sqrt(dr @ dr) / (self.cmd.max_angular_velocity * dt), 1.0)
        self._p_sp += dp / s
        mujoco.mju_quatIntegrate(self._q_sp, dr, 1.0 / s)

    def torque(self, d: mujoco.MjData, t: float) -> np.ndarray:
        """Joint torques for the arm's dofs; call after `mj_step1` (kinematics and bias forces are fresh)."""
        m, dofs = self.m, self.dofs
        p = d.site_xpos[self.site]
        R = d.site_xmat[self.site].reshape(3, 3)
        q_cur = _quat(R)
        self._advance_setpoint(p, q_cur, m.opt.timestep)
        mujoco.mj_jacSite(m, d, self._jacp, self._jacr, self.site)
        J = np.vstack([self._jacp[:, dofs], self._jacr[:, dofs]])  # (6, n) linear-first, in B
        dq = d.qvel[dofs]
        if self._steps % self.cfg.inertia_update_every == 0:
            self._update_task_inertia(d, J, R)
        self._steps += 1
        cmd = self.cmd
        if cmd is None:
            stiffness, zeta, w_osc = np.zeros(6), 1.0, np.zeros(6)
        else:
            stiffness = np.asarray(cmd.stiffness)
            zeta = cmd.damping_ratio
            w_osc = cmd.oscillation.wrench(t)
        # Errors in D's coordinates (the task frame of Pub. 4 Table 1).
        e = np.zeros(6)
        e[:3] = R.T @ (self._p_sp - p)
        mujoco.mju_subQuat(e[3:], self._q_sp, q_cur)  # R_sp = R exp([e_r]): e_r in D
        v_B = J @ dq
        v_D = np.concatenate([R.T @ v_B[:3], R.T @ v_B[3:]])
        damping = 2.0 * zeta * np.sqrt(stiffness * self._lambda_diag)
        w_D = stiffness * e - damping * v_D + w_osc
        w_B = np.concatenate([R @ w_D[:3], R @ w_D[3:]])
        # Posture task in the dynamically consistent null space (N^T = I - J^T Jbar^T).
        tau0 = self.cfg.nullspace_stiffness * (self.q_null - d.qpos[self.qpos]) - self.cfg.nullspace_damping * dq
        tau_rest = d.qfrc_bias[dofs] + tau0 - J.T @ (self._Jbar.T @ tau0)
        tau_task = J.T @ w_B
        if self.tau_max is not None:
            tau_task = tau_task * self._wrench_scale(tau_task, tau_rest)
        return tau_task + tau_rest

    def _wrench_scale(self, tau_task: np.ndarray, tau_rest: np.ndarray) -> float:
        """The largest s <= 1 with |s tau_task + tau_rest| <= torque_share tau_max on every joint (0 if the
        rest alone is beyond it)."""
        room = self.cfg.torque_share * self.tau_max
        over = np.abs(tau_task + tau_rest) > room
        if not np.any(over):
            return 1.0
        self.saturated_steps += 1
        # per joint: s tau_task + tau_rest stays within [-room, room]
        with np.errstate(divide="ignore", invalid="ignore"):
            bound = np.where(tau_task > 0, room - tau_rest, -room - tau_rest) / tau_task
        hi = np.where(tau_task != 0, bound, np.inf)
        return float(np.clip(np.min(hi), 0.0, 1.0))

    def _update_task_inertia(self, d: mujoco.MjData, J: np.ndarray, R: np.ndarray) -> None:
        m, dofs = self.m, self.dofs
        M = np.zeros((m.nv, m.nv))
        mujoco.mj_fullM(m, d, M)
        M = M[np.ix_(dofs, dofs)]
        Minv = np.linalg.inv(M)
        Lambda_inv = J @ Minv @ J.T
        Lambda = np.linalg.inv(Lambda_inv + 1e-6 * np.eye(6))  # damped near singularities
        self._Jbar = Minv @ J.T @ Lambda  # dynamically consistent pseudo-inverse (n, 6)
        # Diagonal of Lambda in D's coordinates, for per-axis damping.
        Ad = np.zeros((6, 6))
        Ad[:3, :3] = R
        Ad[3:, 3:] = R
        self._lambda_diag = np.clip(np.diag(Ad.T @ Lambda @ Ad), 1e-3, None)


def _quat(R: np.ndarray) -> np.ndarray:
    q = np.zeros(4)
    mujoco.mju_mat2Quat(q, np.ascontiguousarray(R, dtype=float).ravel())
    return q


# s: the set-point velocity the damping refers to is low-passed over about one command period (33 Hz), so
# that the set-point's chase of each new command (at up to max_velocity) does not reach the torques as a spike
SETPOINT_VELOCITY_TAU = 0.01


class JointImpedanceController:
    """Joint impedance control of the arm's dofs (a `JointCommand`):

        tau = K (q_sp - q) + D (dq_sp - dq) + tau_bias,   D_i = 2 zeta sqrt(K_i M_ii)

    with the set-point `q_sp` moving towards the command's `q` at no more than its `max_velocity` on any
    joint (all joints arriving together), `dq_sp` its velocity, low-passed (the damping acts on the tracking
    error: on dq alone it lags a moving set-point by 2 zeta sqrt(M_ii / K_i) dq, centimetres at the TCP),
    `M_ii` the joint-space inertia's diagonal and `tau_bias` the simulator's gravity and Coriolis torques
    (the arm's own dynamics model)."""

    def __init__(self, model: mujoco.MjModel, dof_ids: np.ndarray, qpos_ids: np.ndarray,
                 inertia_update_every: int = 10):
        self.m = model
        self.dofs = np.asarray(dof_ids)
        self.qpos = np.asarray(qpos_ids)
        self.cmd = None
        self.q_sp: np.ndarray | None = None
        self.dq_sp: np.ndarray | None = None  # the set-point's velocity, low-passed
        self.frozen = False
        self._every = inertia_update_every
        self._steps = 0
        self._M_diag = np.ones(len(self.dofs))

    def set_command(self, cmd) -> None:
        if np.shape(cmd.q) != (len(self.dofs),):
            raise ConfigError("JointCommand.q", np.shape(cmd.q), f"needs {len(self.dofs)} joint angles")
        self.cmd = cmd

    def reset(self, q: np.ndarray) -> None:
        """Start the set-point at `q` (the present joints), as on taking over from another controller."""
        self.q_sp = np.array(q, dtype=float)
        self.dq_sp = None

    def hold(self, q: np.ndarray) -> None:
        """Stop the motion: the set-point stays at `q`."""
        self.q_sp = np.array(q, dtype=float)
        self.frozen = True

    def torque(self, d: mujoco.MjData, t: float) -> np.ndarray:
        """Joint torques for the arm's dofs; call after `mj_step1`."""
        m, dofs = self.m, self.dofs
        q, dq = d.qpos[self.qpos], d.qvel[dofs]
        if self.q_sp is None:
            self.q_sp = q.copy()
        if self._steps % self._every == 0:
            M = np.zeros((m.nv, m.nv))
            mujoco.mj_fullM(m, d, M)
            self._M_diag = np.clip(np.diag(M)[dofs], 1e-4, None)
        self._steps += 1
        cmd = self.cmd
        if cmd is None:
            return d.qfrc_bias[dofs].copy()
        dq_sp = np.zeros(len(dofs))
        if not self.frozen:
            step = cmd.q - self.q_sp
            s = max(np.max(np.abs(step)) / (cmd.max_velocity * m.opt.timestep), 1.0)
            dq_sp = step / s / m.opt.timestep
            self.q_sp = self.q_sp + step / s
        a = m.opt.timestep / (SETPOINT_VELOCITY_TAU + m.opt.timestep)
        self.dq_sp = dq_sp if self.dq_sp is None else self.dq_sp + a * (dq_sp - self.dq_sp)
        k = np.asarray(cmd.stiffness, dtype=float)
        damping = 2.0 * cmd.damping_ratio * np.sqrt(k * self._M_diag)
        return k * (self.q_sp - q) + damping * (self.dq_sp - dq) + d.qfrc_bias[dofs]
