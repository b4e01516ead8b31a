"""Closing the kinematic chain for every particle and asking the contact model (eq. 3.48),
and the intrinsic tactile likelihood (eq. 3.52-3.55).

Only the measurement (q, tau_ext), the robot's own kinematic model, the grasp
`H_AD`, the nominal pose `H_BCbar` and the contact model enter here.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from flexasm.errors import ConfigError, check_nonnegative, check_optional_positive, check_positive
from flexasm.robot.interface import Measurement
from flexasm.robot.kinematics import RobotModel


class ContactEvaluator:
    """`H_CD(q, x) = H_CCbar(x) H_CbarB H_BA(q) H_AD` for a batch of particles, and its contact query.

    The part of the chain that depends only on q is computed once per measurement.
    """

    def __init__(self, robot: RobotModel, H_AD: np.ndarray, H_BCbar: np.ndarray, state, contact):
        self.robot = robot
        self.H_AD = np.asarray(H_AD, dtype=float)
        self.H_CbarB = np.linalg.inv(np.asarray(H_BCbar, dtype=float))
        self.state = state
        self.contact = contact
        self.n_queries = 0  # contact queries made, for throughput figures
        self._q_key: bytes | None = None
        self._H_CbarD: np.ndarray | None = None
        self._J_D: np.ndarray | None = None

    def _update(self, q: np.ndarray) -> None:
        key = np.asarray(q, dtype=float).tobytes()
        if key != self._q_key:
            self._q_key = key
            self._H_CbarD = self.H_CbarB @ self.robot.fk(q, self.H_AD)
            self._J_D = self.robot.body_jacobian(q, self.H_AD)  # (6, n), twist of D in D

    def H_CbarD(self, q: np.ndarray) -> np.ndarray:
        """The measured pose of D in the nominal frame Cbar (the same for every particle)."""
        self._update(q)
        return self._H_CbarD

    def H_CD(self, X: np.ndarray, q: np.ndarray) -> np.ndarray:
        self._update(q)
        return self.state.H_CCbar(X) @ self._H_CbarD

    def query(self, X: np.ndarray, q: np.ndarray):
        self.n_queries += len(X)
        return self.contact.query(self.H_CD(X, q))

    def states(self, X: np.ndarray, q: np.ndarray) -> np.ndarray:
        """Only the contact state (eq. 3.19): the early-exit query, what the samplers need."""
        self.n_queries += len(X)
        return self.contact.classify(self.H_CD(X, q))

    def body_jacobian(self, q: np.ndarray) -> np.ndarray:
        self._update(q)
        return self._J_D


def tangent_basis(u: np.ndarray) -> np.ndarray:
    """(N, 3, 2): two orthonormal vectors perpendicular to each unit vector u (N, 3)."""
    helper = np.where(np.abs(u[:, :1]) < 0.9, np.array([1.0, 0.0, 0.0]), np.array([0.0, 1.0, 0.0]))
    e1 = np.cross(u, helper)
    e1 /= np.linalg.norm(e1, axis=1, keepdims=True)
    return np.stack([e1, np.cross(u, e1)], axis=2)


def cone_fit(r: np.ndarray, A: np.ndarray, rho: np.ndarray, iterations: int = 12) -> np.ndarray:
    """min over t of |r - A t| subject to |t| <= rho, for a batch: the residual r - A t* (N, n).

    r (N, n), A (N, n, 2), rho (N,) >= 0. A 2-D trust-region problem: t(lam) = (A^T A + lam I)^-1 A^T r
    with lam = 0 when the free minimiser lies in the disc, else lam > 0 from Newton's iteration on
    1/rho - 1/|t(lam)| (More and Sorensen 1983), which converges monotonically from lam = 0.
    """
    out = np.array(r, dtype=float, copy=True)
    M = np.einsum("nia,nib->nab", A, A)
    e, V = np.linalg.eigh(M)
    act = np.flatnonzero((rho > 0) & (e[:, 1] > 0))  # no cone, or a force the joints cannot feel: t = 0
    if act.size == 0:
        return out
    r, A, rho, e, V = r[act], A[act], rho[act], e[act], V[act]
    b = np.einsum("nia,ni->na", A, r)
    e = np.maximum(e, 1e-9 * e[:, 1:])  # a direction J hardly sees: its friction costs (almost) nothing
    c = np.einsum("nab,na->nb", V, b)
    lam = np.zeros(len(r))
    for _ in range(iterations):
        p2 = np.sum(c**2 / (e + lam[:, None]) ** 2, axis=1)
        q2 = np.sum(c**2 / (e + lam[:, None]) ** 3, axis=1)
        p = np.sqrt(p2)
        outside = p > rho * (1.0 + 1e-9)
        if not outside.any():
            break
        lam = lam + np.where(outside, (p / rho - 1.0) * p2 / q2, 0.0)
    t = np.einsum("nab,nb->na", V, c / (e + lam[:, None]))
    t = t * np.minimum(1.0, rho / np.maximum(np.linalg.norm(t, axis=1), 1e-300))[:, None]  # exact on the disc
    out[act] = r - np.einsum("nia,na->ni", A, t)
    return out


@dataclass
class TactileLikelihood:
    """log s_d + log s_F: joint-torque residual (Gaussian, Sigma_tau) times the distance term.

    tau~ = J_D(q)^T w~_D: the virtual contact wrench on D mapped into joint space
    (eq. 3.52, linear-first wrenches so no interchange operator is needed).

    mu > 0 adds Coulomb friction, which the dissertation's model lacks: a force t tangential to the
    virtual contact force f, acting at the same point Q, with |t| <= mu |f|, chosen to explain the
    measured torques best (the friction force of a sticking or slowly sliding contact is unknown within
    its cone). Without it a hypothesis must explain a peg's friction against a face it slides over by a
    wall in front of the peg, and one that moves with the peg does so at every step, so the estimate of a
    moving hole runs away (docs/decisions.md, "Coulomb friction in the likelihood").
    """

    evaluator: ContactEvaluator
    sigma_tau: float = 5.0  # Nm, Publication 2 Sec. IV-C
    sigma_d: float = 0.1e-3  # m, Publication 2 Sec. IV-C
    mu: float = 0.0  # Coulomb coefficient of the pair; 0: the dissertation's frictionless model
    # N; None: the contact force is k_C d exactly (the dissertation). A number: the magnitude is fitted to
    # the torques with a Gaussian prior N(k_C d, sigma_f^2), so the hypotheses that explain the torques are
    # not confined to a shell sigma_tau / (lever k_C) ~ 0.03 mm thick around the contact surface.
    sigma_f: float | None = None

    def __post_init__(self):
        check_positive(self, "sigma_tau", quantity="torque", unit="Nm")
        check_positive(self, "sigma_d", quantity="length", unit="m")
        check_nonnegative(self, "mu")
        check_optional_positive(self, "sigma_f", quantity="force", unit="N")

    def residual(self, X: np.ndarray, measurement: Measurement):
        """(tau_ext - tau~ [- the best friction torques]) in Nm (N, n), and the contact result."""
        r, res, _ = self._fit(X, measurement)
        return r, res

    def _fit(self, X: np.ndarray, measurement: Measurement):
        """The torque residual, the contact result and the force-magnitude penalty ((f - k d) / sigma_f)^2."""
        ev = self.evaluator
        res = ev.query(X, measurement.q)
        J = ev.body_jacobian(measurement.q)
        tau = np.asarray(measurement.tau_ext, dtype=float)
        r = tau - res.wrench_D @ J  # (N, n)
        penalty = np.zeros(len(X))
        f = res.wrench_D[:, :3]
        fn = np.linalg.norm(f, axis=1)
        touching = np.flatnonzero(fn > 0)
        if touching.size == 0 or (self.mu == 0 and self.sigma_f is None):
            return r, res, penalty
        r = r.copy()
        mag = fn[touching]
        if self.sigma_f is not None:
            # The force magnitude free around k_C d: the MAP magnitude of a Gaussian prior N(k_C d, sigma_f^2)
            # under the Gaussian torque residual (closed form), at least 0.
            a = (res.wrench_D[touching] / fn[touching, None]) @ J  # joint torques per newton of contact force at Q
            wt, wf = 1.0 / self.sigma_tau**2, 1.0 / self.sigma_f**2
            mag = np.maximum((wt * np.einsum("ij,j->i", a, tau) + wf * fn[touching]) /
                             (wt * np.einsum("ij,ij->i", a, a) + wf), 0.0)
            penalty[touching] = ((mag - fn[touching]) / self.sigma_f) ** 2
            r[touching] = tau - mag[:, None] * a
        if self.mu > 0:
            P = tangent_basis(f[touching] / fn[touching, None])  # (K, 3, 2)
            G = np.concatenate([P, np.cross(res.deepest_point[touching][:, :, None], P, axis=1)], axis=1)
            friction = np.einsum("kn,Kkj->Knj", J, G)  # joint torques of a unit tangential force at Q
            r[touching] = cone_fit(r[touching], friction, self.mu * mag)  # |t| <= mu |f|
        return r, res, penalty

    def log_likelihood(self, X: np.ndarray, measurement: Measurement) -> np.ndarray:
        ev = self.evaluator
        r, res, penalty = self._fit(X, measurement)
        r = r / self.sigma_tau
        ll = -0.5 * (np.einsum("ij,ij->i", r, r) + penalty)
        d_t = ev.contact.d_t
        over = np.maximum(res.distance - d_t, 0.0)  # only invalid samples are punished (eq. 3.54)
        return ll - 0.5 * (over / self.sigma_d) ** 2


@dataclass
class BoxSupport:
    """The support of a uniform prior on a static state: log 1 inside the box, log 0 outside.

    For a constant parameter with a uniform initial density the posterior is zero
    outside the initial box; propagation moves would otherwise carry particles
    into other narrow passages of the geometry far from any plausible pose.
    """

    low: np.ndarray
    high: np.ndarray

    def log_likelihood(self, X: np.ndarray, measurement: Measurement) -> np.ndarray:
        inside = np.all((X >= self.low) & (X <= self.high), axis=1)
        return np.where(inside, 0.0, -np.inf)


@dataclass
class ExcludedRegions:
    """Negative information from failed attempts: hole positions the skill aimed at without the part going
    in. log 0 for a particle whose lateral position (x, y in Cbar, across the hole axis) lies within the
    region's radius of one of them, log 1 elsewhere; empty, it changes nothing.

    For a static part only: a moving part's earlier positions say nothing about where it is now.
    """

    state: object  # the state space, for `position(X)`
    centres: list = field(default_factory=list)  # (x, y) in m
    radii: list = field(default_factory=list)  # m

    def add(self, xy, radius: float) -> None:
        xy = np.asarray(xy, dtype=float)
        if xy.shape != (2,) or not np.all(np.isfinite(xy)):
            raise ConfigError("excluded region", xy, "needs a finite (x, y) position in m")
        if not (np.isfinite(radius) and radius > 0):
            raise ConfigError("excluded region radius", radius, "must be a finite length > 0 in m")
        self.centres.append(xy)
        self.radii.append(float(radius))

    def log_likelihood(self, X: np.ndarray, measurement: Measurement) -> np.ndarray:
        if not self.centres:
            return np.zeros(len(X))
        P = self.state.position(X)[:, :2]
        d = np.linalg.norm(P[:, None, :] - np.array(self.centres)[None], axis=2)  # (N, k)
        return np.where(np.any(d < np.array(self.radii)[None], axis=1), -np.inf, 0.0)


@dataclass
class ProductLikelihood:
    """Independent factors: the log-likelihoods add up (eq. 3.55 is one such product)."""

    factors: tuple

    def log_likelihood(self, X: np.ndarray, measurement: Measurement) -> np.ndarray:
        ll = np.zeros(len(X))
        for f in self.factors:
            ll = ll + f.log_likelihood(X, measurement)
        return ll


def project_out_of_contact(evaluator: ContactEvaluator, x: np.ndarray, measurement: Measurement,
                           iterations: int = 4, tol: float = 0.02e-3) -> np.ndarray:
    """The point estimate x moved, in position only, out of the penetration that explains the measured force.

    A hypothesis explains a measured contact force f by a penetration |f| / k_C (eq. 3.18): pressed with
    25 N at k_C = 25 kN/m the estimate sits 1 mm inside the real surface. Real parts do not
    interpenetrate, so the estimate is moved by the deepest penetration d along the model's force direction
    (D's way out of C), a few times for contacts on several faces, in all by at most |f_measured| / k_C: a
    penetration that a rotation error of the estimate causes is no bias of the force (docs/decisions.md,
    "Point estimate out of the penetration"). The particles are not changed: the likelihood needs them.
    """
    x = np.array(x, dtype=float)
    q = measurement.q
    idx = list(getattr(evaluator.state, "position_index", (0, 1, 2)))
    J = evaluator.body_jacobian(q)  # tau = J^T w
    w = np.linalg.lstsq(J.T, np.asarray(measurement.tau_ext, dtype=float), rcond=None)[0]
    budget = float(np.linalg.norm(w[:3])) / evaluator.contact.stiffness
    for _ in range(iterations):
        res = evaluator.query(x[None], q)
        d, f = float(res.distance[0]), res.wrench_D[0, :3]
        fn = float(np.linalg.norm(f))
        step = min(d, budget)
        if step <= tol or fn == 0.0:
            break
        budget -= step
        # D out by step along f (in D) = C by -step f/|f| relative to D; in Cbar: -R_CbarD step f/|f|
        x[idx] -= evaluator.H_CbarD(q)[:3, :3] @ (step * f / fn)
    return x
