"""The bootstrap particle filter (dissertation Alg. 1), with log-weights.

The stepper knows only two protocols, named after the maths (as in
`nchopin/particles`): a propagation model `propagate(X, measurement, rng) -> X`
and a likelihood `log_likelihood(X, measurement) -> (N,)`.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from flexasm.errors import ConfigError
from flexasm.robot.interface import Measurement


class Propagation(Protocol):
    def propagate(self, X: np.ndarray, measurement: Measurement, rng: np.random.Generator) -> np.ndarray: ...


class Likelihood(Protocol):
    def log_likelihood(self, X: np.ndarray, measurement: Measurement) -> np.ndarray: ...


def systematic_resample(log_w: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Indices of the resampled particles: one uniform offset, N evenly spaced pointers (Hol et al. 2006)."""
    n = len(log_w)
    w = np.exp(log_w - log_w.max())
    c = np.cumsum(w)
    c /= c[-1]
    u = (rng.random() + np.arange(n)) / n
    return np.minimum(np.searchsorted(c, u, side="right"), n - 1)


def ess_of(log_w: np.ndarray) -> float:
    """Effective sample size 1 / sum w^2 of (unnormalised) log-weights; 0 when every weight is zero."""
    m = np.max(log_w)
    if not np.isfinite(m):
        return 0.0
    w = np.exp(log_w - m)
    return float(np.sum(w) ** 2 / np.sum(w * w))


def tempering_exponent(log_w: np.ndarray, ll: np.ndarray, floor: float, iterations: int = 30) -> float:
    """The largest beta in (0, 1] whose update log_w + beta ll keeps an ESS of at least `floor` times the ESS
    that the hard constraints alone leave (the particles whose ll is -inf stay excluded whatever beta is).

    Bisection: the ESS falls monotonically with beta for the log-likelihoods met here (not for every set of
    weights, so the result is the bracket's lower end, which satisfies the floor).
    """
    hard = np.where(np.isfinite(ll), 0.0, -np.inf)
    soft = np.where(np.isfinite(ll), ll, 0.0)
    target = floor * ess_of(log_w + hard)
    if ess_of(log_w + hard + soft) >= target:
        return 1.0
    lo, hi = 0.0, 1.0
    for _ in range(iterations):
        mid = 0.5 * (lo + hi)
        if ess_of(log_w + hard + mid * soft) >= target:
            lo = mid
        else:
            hi = mid
    return max(lo, 1e-6)


def normalise(log_w: np.ndarray) -> np.ndarray:
    """Log-weights that sum (in linear space) to one; -inf everywhere is an error."""
    m = np.max(log_w)
    if not np.isfinite(m):
        raise FloatingPointError("all particle weights are zero or NaN")
    return log_w - (m + np.log(np.sum(np.exp(log_w - m))))


@dataclass(frozen=True)
class StepDiagnostics:
    t: float
    ess: float  # effective sample size before resampling, 1 / sum w^2
    spread: np.ndarray  # (d,) weighted standard deviation per state variable
    max_log_likelihood: float
    resampled: bool
    tempering: float = 1.0  # the exponent the likelihood was raised to (`ParticleFilter.ess_floor`)


@dataclass
class ParticleFilter:
    """Particles `X (N, d)` with log-weights; `step(measurement)` is one cycle of Alg. 1."""

    X: np.ndarray
    propagation: Propagation
    likelihood: Likelihood
    rng: np.random.Generator
    ess_threshold: float = 1.0  # resample when ESS < threshold * N; 1.0: every step (the dissertation's choice)
    # Adaptive tempering (not in the dissertation): an update that would leave an ESS below ess_floor * N
    # uses the likelihood raised to the largest power beta < 1 that keeps it there. The likelihood counts the
    # measurements of one standing contact, 33 a second, as independent and the contact model as exact, so a
    # single step can be sharper than N particles can represent: it leaves the few particles in a thin shell
    # of the right penetration and loses the cloud's spread across the face, which the touch does not observe
    # (docs/decisions.md, "Adaptive tempering"). None: the dissertation's update.
    ess_floor: float | None = None
    log_w: np.ndarray = field(default=None)
    n_skipped: int = 0  # measurements skipped because they were not finite
    n_collapsed: int = 0  # updates rejected because no particle could explain the measurement
    history: list[StepDiagnostics] = field(default_factory=list)

    def __post_init__(self):
        self.X = np.array(self.X, dtype=float)
        if self.X.ndim != 2 or len(self.X) < 1:
            raise ConfigError("particles", self.X.shape, "need an (N, d) array with N >= 1")
        if not 0.0 <= self.ess_threshold <= 1.0:
            raise ConfigError("ess_threshold", self.ess_threshold, "must lie in [0, 1]")
        if self.ess_floor is not None and not 0.0 < self.ess_floor < 1.0:
            raise ConfigError("ess_floor", self.ess_floor, "must be null or lie in (0, 1)")
        if self.log_w is None:
            self.log_w = np.full(len(self.X), -np.log(len(self.X)))

    @property
    def n(self) -> int:
        return len(self.X)

    @property
    def weights(self) -> np.ndarray:
        return np.exp(self.log_w)

    def step(self, measurement: Measurement) -> StepDiagnostics | None:
        """Propagate, weight, normalise, resample. A non-finite measurement is skipped and counted."""
        if not measurement.is_finite():
            self.n_skipped += 1
            return None
        X_prev = self.X
        self.X = self.propagation.propagate(self.X, measurement, self.rng)
        ll = self.likelihood.log_likelihood(self.X, measurement)
        ll = np.where(np.isnan(ll), -np.inf, ll)
        if not np.any(np.isfinite(self.log_w + ll)):
            # No particle explains the measurement (e.g. all moved outside the prior's support): keep the
            # previous set rather than dividing by zero; counted, so a collapsing filter is visible.
            self.X = X_prev
            self.n_collapsed += 1
            return None
        max_ll = float(np.max(ll))
        beta = 1.0 if self.ess_floor is None else tempering_exponent(self.log_w, ll, self.ess_floor)
        if beta < 1.0:
            ll = np.where(np.isfinite(ll), beta * ll, -np.inf)
        self.log_w = normalise(self.log_w + ll)
        w = np.exp(self.log_w)
        ess = 1.0 / np.sum(w * w)
        mean = w @ self.X
        spread = np.sqrt(np.maximum(w @ (self.X - mean) ** 2, 0.0))
        resample = ess < self.ess_threshold * self.n or self.ess_threshold >= 1.0
        if resample:
            idx = systematic_resample(self.log_w, self.rng)
            self.X = self.X[idx]
            self.log_w = np.full(self.n, -np.log(self.n))
        d = StepDiagnostics(measurement.t, float(ess), spread, max_ll, resample, beta)
        self.history.append(d)
        return d

    def mean(self) -> np.ndarray:
        """Weighted mean of the state (Euclidean; use the state space's `mean` for rotations)."""
        return self.weights @ self.X
