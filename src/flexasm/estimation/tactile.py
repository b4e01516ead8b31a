"""Closing the kinematic chain for every particle and asking the contact model (eq. 3.48),
and the intrinsic tactile likelihood (eq. 3.52-3.55).

Only the measurement (q, tau_ext), the robot's own kinematic model, the grasp
`H_AD`, the nominal pose `H_BCbar` and the contact model enter here.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from flexasm.errors import ConfigError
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


@dataclass
class TactileLikelihood:
    """log s_d + log s_F: joint-torque residual (Gaussian, Sigma_tau) times the distance term.

    tau~ = J_D(q)^T w~_D: the virtual contact wrench on D mapped into joint space
    (eq. 3.52, linear-first wrenches so no interchange operator is needed).
    """

    evaluator: ContactEvaluator
    sigma_tau: float = 5.0  # Nm, Publication 2 Sec. IV-C
    sigma_d: float = 0.1e-3  # m, Publication 2 Sec. IV-C

    def __post_init__(self):
        if not self.sigma_tau > 0:
            raise ConfigError("sigma_tau", self.sigma_tau, "must be > 0")
        if not self.sigma_d > 0:
            raise ConfigError("sigma_d", self.sigma_d, "must be > 0")

    def log_likelihood(self, X: np.ndarray, measurement: Measurement) -> np.ndarray:
        ev = self.evaluator
        res = ev.query(X, measurement.q)
        tau_virtual = res.wrench_D @ ev.body_jacobian(measurement.q)  # (N, n)
        r = (measurement.tau_ext - tau_virtual) / self.sigma_tau
        ll = -0.5 * np.einsum("ij,ij->i", r, r)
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
class ProductLikelihood:
    """Independent factors: the log-likelihoods add up (eq. 3.55 is one such product)."""

    factors: tuple

    def log_likelihood(self, X: np.ndarray, measurement: Measurement) -> np.ndarray:
        ll = np.zeros(len(X))
        for f in self.factors:
            ll = ll + f.log_likelihood(X, measurement)
        return ll
