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
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np

from flexasm.geometry import se3
from flexasm.robot.interface import ImpedanceCommand


@dataclass(frozen=True)
class ControllerConfig:
    nullspace_stiffness: float = 10.0  # Nm/rad, posture task; flexasm's choice
    nullspace_damping: float = 2.0  # Nms/rad
    force_limit: float = 200.0  # N, contact force that stops the motion (KUKA-style collision stop)
    inertia_update_every: int = 10  # physics steps between task-inertia updates


class CartesianImpedanceController:
    """Cartesian impedance control of the frame `D` (a site on the held part)."""

    def __init__(self, model: mujoco.MjModel, site_D: int, dof_ids: np.ndarray, q_null: np.ndarray,
                 config: ControllerConfig = ControllerConfig()):
        self.m = model
        self.site = site_D
        self.dofs = np.asarray(dof_ids)
        self.q_null = np.asarray(q_null, dtype=float)
        self.cfg = config
        self.cmd: ImpedanceCommand | None = None
        self.H_BD_sp: np.ndarray | None = None  # moving set-point (robot-side trajectory generator)
        self._jacp = np.zeros((3, model.nv))
        self._jacr = np.zeros((3, model.nv))
        self._lambda_diag = np.ones(6)
        self._steps = 0
        self.frozen = False  # set after a limit was hit: hold the current pose

    def set_command(self, cmd: ImpedanceCommand) -> None:
        self.cmd = cmd

    def hold(self, H_BD: np.ndarray) -> None:
        """Stop the motion: the set-point stays at `H_BD`."""
        self.H_BD_sp = H_BD.copy()
        self.frozen = True

    def current_H_BD(self, d: mujoco.MjData) -> np.ndarray:
        return se3.make_pose(d.site_xmat[self.site].reshape(3, 3), d.site_xpos[self.site])

    def _advance_setpoint(self, H_BD: np.ndarray, dt: float) -> None:
        if self.H_BD_sp is None:
            self.H_BD_sp = H_BD.copy()
        if self.frozen or self.cmd is None:
            return
        H_tgt = self.cmd.H_BD
        dp = H_tgt[:3, 3] - self.H_BD_sp[:3, 3]
        dr = se3.log_so3(H_tgt[:3, :3] @ self.H_BD_sp[:3, :3].T)  # rotation still to go, in B
        # One step of a constant-speed profile; both parts arrive together.
        s_lin = np.linalg.norm(dp) / (self.cmd.max_linear_velocity * dt)
        s_ang = np.linalg.norm(dr) / (self.cmd.max_angular_velocity * dt)
        s = max(s_lin, s_ang, 1.0)
        self.H_BD_sp[:3, 3] += dp / s
        self.H_BD_sp[:3, :3] = se3.exp_so3(dr / s) @ self.H_BD_sp[:3, :3]

    def torque(self, d: mujoco.MjData, t: float) -> np.ndarray:
        """Joint torques for the arm's dofs; call after `mj_step1` (kinematics and bias forces are fresh)."""
        m, dofs = self.m, self.dofs
        H_BD = self.current_H_BD(d)
        self._advance_setpoint(H_BD, m.opt.timestep)
        mujoco.mj_jacSite(m, d, self._jacp, self._jacr, self.site)
        J = np.vstack([self._jacp[:, dofs], self._jacr[:, dofs]])  # (6, n) linear-first, in B
        dq = d.qvel[dofs]
        R = H_BD[:3, :3]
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
        e_p = R.T @ (self.H_BD_sp[:3, 3] - H_BD[:3, 3])
        e_r = se3.log_so3(R.T @ self.H_BD_sp[:3, :3])
        v_B = J @ dq
        v_D = np.concatenate([R.T @ v_B[:3], R.T @ v_B[3:]])
        damping = 2.0 * zeta * np.sqrt(stiffness * self._lambda_diag)
        w_D = stiffness * np.concatenate([e_p, e_r]) - damping * v_D + w_osc
        w_B = np.concatenate([R @ w_D[:3], R @ w_D[3:]])
        tau = J.T @ w_B + d.qfrc_bias[dofs]
        # Posture task in the dynamically consistent null space (N^T = I - J^T Jbar^T).
        q = d.qpos[dofs]
        tau0 = self.cfg.nullspace_stiffness * (self.q_null - q) - self.cfg.nullspace_damping * dq
        tau += tau0 - J.T @ (self._Jbar.T @ tau0)
        return tau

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
