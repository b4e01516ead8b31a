"""Propagation for environment parts that the robot pushes (Publication 3 Sec. III, dissertation Alg. 5).

Both models move every sample by the robot's measured motion, expressed as a
twist of the held part D (in D's coordinates, from `J_D(q) dq`):

- `VelocityBased` (eq. 22): the sample is rigidly attached to the flange,
  `H_CD` stays constant.
- `ConstraintBased` (eq. 13-28): only when the measured twist would push into
  the sample's virtual contact (negative virtual power `t_D . w_D`), the sample
  moves by the part of the twist that violates the contact: the twist filter
  `I - T T#` removes the directions the contact leaves free (its twist space T,
  weighted with the environment part's mass matrix).

Sample poses live in the 6-D state (x, y, z, alpha, beta, gamma) of C in Cbar.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from flexasm.contact.twist_space import contact_spaces, contact_spaces_batch
from flexasm.errors import ConfigError
from flexasm.estimation.state_space import PoseState
from flexasm.geometry import se3
from flexasm.robot.interface import Measurement


def spatial_inertia(mass: float, com: np.ndarray, I_com: np.ndarray) -> np.ndarray:
    """6x6 inertia about the frame origin for linear-first twists: kinetic energy = t^T M t / 2."""
    c = se3.skew(np.asarray(com, dtype=float))
    M = np.zeros((6, 6))
    M[:3, :3] = mass * np.eye(3)
    M[:3, 3:] = -mass * c
    M[3:, :3] = mass * c
    M[3:, 3:] = np.asarray(I_com, dtype=float) - mass * c @ c
    return M


class _TwistPropagation:
    """Shared parts: the measured twist of D, the time step, moving a sample by a twist given in D."""

    def __init__(self, evaluator, sigma: np.ndarray):
        if len(sigma) != 6:
            raise ConfigError("sigma", sigma, "needs 6 values for the pose state (x, y, z, alpha, beta, gamma)")
        state = getattr(evaluator, "state", None)
        if not isinstance(state, PoseState):
            # A twist moves a pose: with a position-only (or velocity) state there is no orientation for the
            # contact's twist space to act on.
            raise ConfigError("propagation", f"{type(self).__name__} on {type(state).__name__}",
                              "needs the 6-D pose state (x, y, z, alpha, beta, gamma): the twist space of the "
                              "contact moves orientations too")
        self.evaluator = evaluator
        self.sigma = np.asarray(sigma, dtype=float)
        self._prev: Measurement | None = None

    def _twist_and_dt(self, m: Measurement) -> tuple[np.ndarray, float, Measurement | None]:
        t_D = self.evaluator.body_jacobian(m.q) @ m.dq  # (6,) twist of D in D
        prev, self._prev = self._prev, m
        dt = 0.0 if prev is None else m.t - prev.t
        return t_D, dt, prev

    def _move(self, X: np.ndarray, t_D: np.ndarray, dt: float, q: np.ndarray) -> np.ndarray:
        """H_CbarC <- H_CbarC exp([Ad(H_CD) t_D] dt) per sample (eq. 26-27); t_D (N, 6)."""
        H_CD = self.evaluator.H_CD(X, q)  # (N, 4, 4)
        t_C = np.einsum("nij,nj->ni", se3.adjoint(H_CD), t_D)
        H = self.evaluator.state.H_CbarC(X) @ se3.exp_twist(t_C * dt)
        return se3.state_from_pose(H)


class VelocityBased(_TwistPropagation):
    """Samples move rigidly with the held part (eq. 22), plus artificial noise."""

    def propagate(self, X: np.ndarray, measurement: Measurement, rng: np.random.Generator) -> np.ndarray:
        t_D, dt, _ = self._twist_and_dt(measurement)
        X = self._move(X, np.broadcast_to(t_D, (len(X), 6)), dt, measurement.q) if dt > 0 else X
        return X + rng.standard_normal(X.shape) * self.sigma


TWIST_LENGTH = 0.1  # m: the length that weighs an angular velocity against a linear one in `_capped`


def _capped(t_c: np.ndarray, t_D: np.ndarray) -> np.ndarray:
    """Compensation twists (n, 6) scaled down to no more than the held part's own twist t_D (norm with
    TWIST_LENGTH): a pushed part does not move faster than what pushes it. Eq. 25's factor
    (t.w) / (t^T C^T w) grows without bound as C t turns orthogonal to w; unbounded, it throws samples
    far from the hole (docs/decisions.md, "Fig. 10 lift and the capped compensation twist")."""
    def norm(t):
        return np.sqrt(np.sum(t[..., :3] ** 2, axis=-1) + TWIST_LENGTH**2 * np.sum(t[..., 3:] ** 2, axis=-1))

    n_c = norm(t_c)
    f = np.minimum(1.0, norm(t_D) / np.where(n_c > 0, n_c, 1.0))
    return t_c * f[:, None]


@dataclass
class ConstraintBased:
    """Compensation motion of eq. 25 for samples whose virtual contact the robot's motion violates."""

    evaluator: object  # ContactEvaluator with a PoseState
    sigma: np.ndarray  # (6,) artificial noise; Publication 3: 0.1 mm and 0.1 deg
    M_C: np.ndarray  # (6, 6) spatial inertia of the environment part about C (see `spatial_inertia`)
    band: float = 0.3e-3  # m, shell points this close to C form a sample's contact (for its twist space)
    tol: float = 0.1  # relative singular-value tolerance of the twist space (sampled normals)
    _base: _TwistPropagation = field(init=False, repr=False)

    def __post_init__(self):
        self._base = _TwistPropagation(self.evaluator, self.sigma)
        self.M_C = np.asarray(self.M_C, dtype=float)
        if self.M_C.shape != (6, 6):
            raise ConfigError("M_C", self.M_C.shape, "needs a 6x6 spatial inertia")
        self.n_compensated = 0  # samples moved in the last step, for diagnostics

    def propagate(self, X: np.ndarray, measurement: Measurement, rng: np.random.Generator) -> np.ndarray:
        return self._propagate(X, measurement, rng, self._compensations)

    def _propagate_reference(self, X: np.ndarray, measurement: Measurement, rng: np.random.Generator) -> np.ndarray:
        """`propagate` with one contact set and twist space per sample (`_compensation`), for the tests."""
        def per_sample(X_i, t_D, w_i, q):
            return np.array([self._compensation(x, t_D, w, q) for x, w in zip(X_i, w_i)])
        return self._propagate(X, measurement, rng, per_sample)

    def _propagate(self, X, measurement, rng, compensations) -> np.ndarray:
        base, ev = self._base, self.evaluator
        t_D, dt, prev = base._twist_and_dt(measurement)
        out = X.copy()
        self.n_compensated = 0
        if prev is not None and dt > 0:
            w = ev.query(X, prev.q).wrench_D  # virtual wrenches of the previous cycle, (N, 6) in D
            power = w @ t_D  # eq. 13
            idx = np.flatnonzero(power * dt < 0)  # eq. 14: negative virtual energy
            if idx.size:
                t_i = compensations(X[idx], t_D, w[idx], prev.q)  # (n, 6) in D
                out[idx] = base._move(X[idx], t_i, dt, measurement.q)
                self.n_compensated = int(idx.size)
        return out + rng.standard_normal(X.shape) * self.sigma

    def _compensations(self, X: np.ndarray, t_D: np.ndarray, w_D: np.ndarray, q: np.ndarray) -> np.ndarray:
        """Eq. 23-25 for samples X (n, 6) with wrenches w_D (n, 6): all contact sets, twist spaces and
        filters at once (`ContactModel.contact_sets`, `contact_spaces_batch`). -> (n, 6) twists in D."""
        ev = self.evaluator
        H_CD = ev.H_CD(X, q)  # (n, 4, 4)
        points, normals, _, offsets = ev.contact.contact_sets(H_CD, band=self.band)
        spaces = contact_spaces_batch(points, normals, offsets, tol=self.tol)  # twist spaces in D
        Ad = se3.adjoint(H_CD)  # (n, 6, 6)
        M_D = Ad.transpose(0, 2, 1) @ self.M_C @ Ad  # the environment part's inertia seen from D
        Ct = spaces.constraint_filter(M_D) @ t_D  # (n, 6)
        denom = np.einsum("ni,ni->n", Ct, w_D)
        ok = np.abs(denom) >= 1e-12
        scale = np.where(ok, (w_D @ t_D) / np.where(ok, denom, 1.0), 0.0)
        return _capped(scale[:, None] * Ct, t_D)

    def _compensation(self, x: np.ndarray, t_D: np.ndarray, w_D: np.ndarray, q: np.ndarray) -> np.ndarray:
        """One sample of `_compensations` (the per-sample reference).

        Eq. 23-25: t = (t.w / (t^T C^T w)) C t with C = I - T (T^T M T)^-1 T^T M, all in D.
        """
        ev = self.evaluator
        H_CD = ev.H_CD(x[None], q)[0]
        points, normals, _ = ev.contact.contact_set(H_CD, band=self.band)
        T = contact_spaces(points, normals, tol=self.tol).T  # (6, n) twist space in D
        Ad = se3.adjoint(H_CD)
        M_D = Ad.T @ self.M_C @ Ad  # the environment part's inertia seen from D
        C = np.eye(6)
        if T.shape[1]:
            C -= T @ np.linalg.solve(T.T @ M_D @ T, T.T @ M_D)
        Ct = C @ t_D
        denom = Ct @ w_D
        if abs(denom) < 1e-12:
            return np.zeros(6)
        return _capped(((t_D @ w_D) / denom * Ct)[None], t_D)[0]
