"""Propagation models for static setups (dissertation Alg. 2 and 3, Publication 2 Sec. III).

All are vectorised over particles: the search loops of the Gaussian sampler and
the bridge test run over the particles still unresolved, one batched contact
query per try.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from flexasm.errors import ConfigError, check_nonnegative
from flexasm.robot.interface import Measurement

FREE, CONTACT, INVALID = 0, 1, 2  # eq. 3.19, as returned by the contact model


def _sigma(value, dim: int, name: str) -> np.ndarray:
    s = np.broadcast_to(np.asarray(value, dtype=float), (dim,)).copy()
    if np.any(~np.isfinite(s)) or np.any(s < 0):
        raise ConfigError(name, value, "must be finite and >= 0")
    return s


def _search_sigma(sigma, diffusion, l_max: int, name: str) -> np.ndarray:
    """Checks shared by the search samplers: sigma of the diffusion's dimension, L_max >= 0."""
    if l_max < 0:
        raise ConfigError("l_max", l_max, "must be >= 0")
    return _sigma(sigma, len(diffusion.sigma), name)


@dataclass
class PureDiffusion:
    """x_k ~ N(x_{k-1}, Sigma_p): artificial noise against sample impoverishment (eq. 3.49)."""

    sigma: np.ndarray  # (d,) standard deviations; Pub. 2: 0.1 mm

    def __post_init__(self):
        self.sigma = _sigma(self.sigma, np.size(self.sigma), "sigma_p")

    def propagate(self, X: np.ndarray, measurement: Measurement | None, rng: np.random.Generator) -> np.ndarray:
        return X + rng.standard_normal(X.shape) * self.sigma


@dataclass
class GaussianSampler:
    """Keep particles in contact; move the others to a nearby contact hypothesis if one is found."""

    evaluator: object  # ContactEvaluator
    sigma: np.ndarray  # (d,) search distance Sigma_g; Pub. 2: 2 mm
    diffusion: PureDiffusion
    l_max: int = 5  # Pub. 2

    def __post_init__(self):
        self.sigma = _search_sigma(self.sigma, self.diffusion, self.l_max, "sigma_g")

    def propagate(self, X: np.ndarray, measurement: Measurement, rng: np.random.Generator) -> np.ndarray:
        q = measurement.q
        out = self.diffusion.propagate(X, measurement, rng)  # the fallback of every branch
        todo = np.flatnonzero(self.evaluator.states(X, q) != CONTACT)
        for _ in range(self.l_max):
            if todo.size == 0:
                break
            cand = X[todo] + rng.standard_normal((todo.size, X.shape[1])) * self.sigma
            hit = self.evaluator.states(cand, q) == CONTACT
            out[todo[hit]] = cand[hit]
            todo = todo[~hit]
        return out


@dataclass
class BridgeTest:
    """Pull particles into narrow passages: if a draw is invalid, try the midpoint (the bridge)."""

    evaluator: object  # ContactEvaluator
    sigma: np.ndarray  # (d,) Sigma_b; Pub. 2: 6 mm (>= 2 d_t)
    diffusion: PureDiffusion
    l_max: int = 5  # Pub. 2

    def __post_init__(self):
        self.sigma = _search_sigma(self.sigma, self.diffusion, self.l_max, "sigma_b")

    def propagate(self, X: np.ndarray, measurement: Measurement, rng: np.random.Generator) -> np.ndarray:
        q = measurement.q
        out = self.diffusion.propagate(X, measurement, rng)
        todo = np.arange(len(X))
        for _ in range(self.l_max):
            if todo.size == 0:
                break
            x_b = X[todo] + rng.standard_normal((todo.size, X.shape[1])) * self.sigma
            bad = self.evaluator.states(x_b, q) == INVALID
            idx = todo[bad]
            if idx.size:
                x_c = 0.5 * (X[idx] + x_b[bad])
                ok = self.evaluator.states(x_c, q) != INVALID
                out[idx[ok]] = x_c[ok]
                todo = np.setdiff1d(todo, idx[ok], assume_unique=True)
        return out


@dataclass
class ConstantVelocity:
    """x_k = (I_3 kron [[1, T], [0, 1]]) x_{k-1} + u_k on x = (x, xd, y, yd, z, zd) (eq. 3.50, Alg. 4).

    The noise is a random change of velocity applied at each step, whatever its length
    (Publication 4: Sigma_x = diag(0, 0.1 mm/s, 0, 0.1 mm/s, 0, 0)). T is the time
    since the previous measurement, taken from the measurements' time stamps.

    `stop_rate` (1/s, not in Publication 4): a moving part may stop. Each particle's velocity is set to zero
    with probability 1 - exp(-stop_rate T) per step, a jump process beside the random walk: a carried part
    that stops while the arm hides it from the camera leaves the constant-velocity prior running on at its
    last speed, so the estimate overshoots (docs/decisions.md, "Stops and starts of a moving part"), whereas
    with stops the cloud spreads between "still moving" and "stopped since" until touch or a detection
    tells them apart. 0: the paper's model.

    `start_rate` (1/s, not in Publication 4) with `max_speed` (m/s): the counterpart, a part may start
    moving or change its speed. Each particle's velocity on the axes that walk (those with a velocity sigma
    > 0) is drawn uniformly within +-max_speed with probability 1 - exp(-start_rate T) per step, in steps
    whose measurement brings a camera detection only: a start is a hypothesis that the same step's image
    weighs. Without an image nothing tells a started particle from the others, and starts would only blur
    the estimate of a hidden part. The random walk alone cannot follow a part that starts at 10 mm/s: from
    rest it reaches sqrt(steps) x sigma (docs/decisions.md, "Stops and starts of a moving part"). 0: no
    starts.
    """

    sigma: np.ndarray  # (6,) standard deviations in (x, xd, y, yd, z, zd)
    dt_default: float = 1.0 / 33.0  # s, used for the first step
    stop_rate: float = 0.0  # 1/s
    start_rate: float = 0.0  # 1/s
    max_speed: float = 0.0  # m/s, on each axis that walks

    def __post_init__(self):
        self.sigma = _sigma(self.sigma, 6, "sigma_x")
        check_nonnegative(self, "stop_rate", "start_rate", quantity="rate", unit="1/s")
        check_nonnegative(self, "max_speed", quantity="speed", unit="m/s")
        if self.start_rate > 0 and not (self.max_speed > 0 and np.any(self.sigma[1::2] > 0)):
            raise ConfigError("start_rate", self.start_rate, "needs max_speed > 0 and a velocity sigma > 0 on an "
                              "axis to start along")
        self._t_prev: float | None = None

    def propagate(self, X: np.ndarray, measurement: Measurement, rng: np.random.Generator) -> np.ndarray:
        t = measurement.t
        dt = self.dt_default if self._t_prev is None else t - self._t_prev
        if not dt >= 0:
            raise ConfigError("measurement.t", t, f"goes back in time (previous {self._t_prev})")
        self._t_prev = t
        out = X.copy()
        out[:, 0::2] += dt * X[:, 1::2]
        out += rng.standard_normal(X.shape) * self.sigma
        if self.stop_rate > 0:
            stopped = rng.random(len(X)) < -np.expm1(-self.stop_rate * dt)
            out[np.ix_(stopped, [1, 3, 5])] = 0.0
        if self.start_rate > 0 and measurement.detections:
            started = np.flatnonzero(rng.random(len(X)) < -np.expm1(-self.start_rate * dt))
            axes = [1 + 2 * k for k in range(3) if self.sigma[1 + 2 * k] > 0]
            out[np.ix_(started, axes)] = rng.uniform(-self.max_speed, self.max_speed, (len(started), len(axes)))
        return out


@dataclass
class Chain:
    """Propagation stages applied in turn (Publication 4 Alg. 1: constant velocity, then the bridge test)."""

    stages: tuple

    def propagate(self, X: np.ndarray, measurement: Measurement, rng: np.random.Generator) -> np.ndarray:
        for stage in self.stages:
            X = stage.propagate(X, measurement, rng)
        return X


@dataclass
class ForceProjection:
    """Move each particle in contact along its contact normal to the penetration that carries the measured force.

    Not in the dissertation. With a stiff virtual contact (k_C = 400 kN/m) the hypotheses that explain
    the measured torques lie in a shell ~0.03 mm thick around the contact surface (a torque error of
    sigma_tau at a 0.5 m lever is 10 N, 0.025 mm of penetration), thinner than the diffusion step
    (0.1 mm): most diffused particles fall off it and the cloud keeps one mode (docs/decisions.md, "Force
    projection"). The force on D is observable directly, `f = (J_D^T)^+ tau_ext`;
    a particle whose virtual contact pushes along the unit direction u (in D) at penetration d is moved
    by (d* - d) along u, seen in Cbar, with d* = max(0, u . f) / k_C: one Newton step onto the shell
    (exact for a flat face). Free particles and steps above `max_step` are left alone / clipped.
    Positions only; the state's position variables are `position_index` (rotations unchanged).
    """

    evaluator: object  # ContactEvaluator
    inner: object  # the propagation whose output is projected
    stiffness: float  # N/m, k_C of the contact model
    max_step: float = 0.5e-3  # m

    def propagate(self, X: np.ndarray, measurement: Measurement, rng: np.random.Generator) -> np.ndarray:
        out = self.inner.propagate(X, measurement, rng)
        ev, q = self.evaluator, measurement.q
        J = ev.body_jacobian(q)  # (6, n): twist of D in D
        f_meas = np.linalg.lstsq(J.T, np.asarray(measurement.tau_ext, dtype=float), rcond=None)[0][:3]
        res = ev.query(out, q)
        f = res.wrench_D[:, :3]
        fn = np.linalg.norm(f, axis=1)
        idx = np.flatnonzero(fn > 0)
        if idx.size == 0:
            return out
        u_D = f[idx] / fn[idx, None]
        d_star = np.maximum(u_D @ f_meas, 0.0) / self.stiffness
        step = np.clip(d_star - res.distance[idx], -self.max_step, self.max_step)
        u_Cbar = u_D @ ev.H_CbarD(q)[:3, :3].T  # moving C along +u presses it into D
        pos = list(getattr(ev.state, "position_index", (0, 1, 2)))
        out[np.ix_(idx, pos)] += step[:, None] * u_Cbar
        return out
