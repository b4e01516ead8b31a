"""A memory of past contacts for a static state: the propagation's moves are tested against it.

Not in the dissertation. Its filter (Alg. 1) moves every particle at every step, by the diffusion and
by the search samplers (the Gaussian sampler, the bridge test: jumps of up to half a 6 mm draw), and
only the current measurement judges where a particle lands. For a static hole that is forgetting: a
region that earlier contacts excluded is open again as soon as the peg has moved on and the current
contact says nothing about it. On Publication 5's round grid (T-bar, hole 20 mm off) the tilted
peg's lowest point lands on the top face, which excludes every hole position that would have put the
point over the opening; the path slides the point on, the bridge test refills the excluded region, the
estimate drifts 10 mm the wrong way and the path repeats the miss.

`ContactMemory` keeps a few keyframes, measurements at distinct poses of D or distinct contact forces,
and makes each move a Metropolis-Hastings step (resample-move, Gilks and Berzuini 2001) towards the
posterior they stand for: a particle moved from x to x' stays at x' with probability
min(1, exp(L(x') - L(x))), where L is the sum of the keyframes' log-likelihoods, each counted as often as
measurements fell near it, at most `repeat_cap` times (the residual of one standing contact is mostly model
error, the same in every sample). The sampler's proposals are treated as symmetric. Moves shorter than
`min_move` (the 0.1 mm diffusion) are not tested: their cost would be N x K contact queries per step.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from flexasm.errors import ConfigError, check_nonnegative, check_positive
from flexasm.geometry import se3
from flexasm.robot.interface import Measurement


@dataclass
class _Keyframe:
    measurement: Measurement
    H_CbarD: np.ndarray  # measured pose of D in Cbar
    force: np.ndarray  # (3,) N, measured contact force on D (least squares through J^T)
    repeat: float = 1.0  # measurements it stands for, <= repeat_cap


@dataclass
class ContactMemory:
    """Keyframes of past measurements and the per-particle log-likelihood of each (`LL`, (N, K)).

    likelihood: the per-measurement log-likelihood of the filter (without state of its own, e.g. no
    `correlation_s`); evaluator: the `ContactEvaluator`, for the measured pose and force.
    """

    likelihood: object
    evaluator: object
    capacity: int = 12  # keyframes
    pose_step: float = 2.0e-3  # m: a measurement this far from every keyframe's pose of D is a new keyframe
    rot_step: float = np.deg2rad(2.0)  # rad, the same for the orientation
    force_step: float = 5.0  # N: ... or with a contact force this different
    repeat_cap: float = 5.0
    min_move: float = 0.3e-3  # m in the position (and 0.3 deg in the rotation) of a particle
    keyframes: list[_Keyframe] = field(default_factory=list)
    LL: np.ndarray | None = None  # (N, K)
    n_tested: int = 0  # moves tested
    n_rejected: int = 0  # ... and rejected

    def __post_init__(self):
        if not (isinstance(self.capacity, int) and self.capacity >= 1):
            raise ConfigError("memory_keyframes", self.capacity, "must be an integer >= 1")
        check_positive(self, "pose_step", "rot_step", "force_step", "repeat_cap", prefix="memory.")
        check_nonnegative(self, "min_move", quantity="length", unit="m", prefix="memory.")

    # ------------------------------------------------------------------ the particles' memory likelihood
    def _ll(self, X: np.ndarray, kf: _Keyframe) -> np.ndarray:
        ll = self.likelihood.log_likelihood(X, kf.measurement)
        return np.where(np.isfinite(ll), ll, -1e9)  # log 0 stays comparable (a move out of it is always taken)

    def _repeats(self) -> np.ndarray:
        return np.array([k.repeat for k in self.keyframes])

    def log_likelihood(self, X: np.ndarray) -> np.ndarray:
        """L(x): the keyframes' log-likelihoods, each times its repeat count (0 without keyframes)."""
        if not self.keyframes:
            return np.zeros(len(X))
        return np.stack([self._ll(X, k) for k in self.keyframes], axis=1) @ self._repeats()

    def refresh(self, X: np.ndarray) -> np.ndarray:
        """Recompute `LL` for a new particle set (a re-spread cloud); returns L(X)."""
        if not self.keyframes:
            self.LL = np.zeros((len(X), 0))
            return np.zeros(len(X))
        self.LL = np.stack([self._ll(X, k) for k in self.keyframes], axis=1)
        return self.LL @ self._repeats()

    def reindex(self, idx: np.ndarray) -> None:
        """After resampling: the memory rows follow their particles."""
        if self.LL is not None:
            self.LL = self.LL[idx]

    # ------------------------------------------------------------------ the test of the moves
    def _moved(self, X_prev: np.ndarray, X_new: np.ndarray) -> np.ndarray:
        dX = np.abs(X_new - X_prev)
        pos = dX[:, :3] if X_new.shape[1] in (3, 6) else dX
        moved = np.linalg.norm(pos, axis=1) > self.min_move
        if X_new.shape[1] == 6:  # pose state: (x, y, z, alpha, beta, gamma)
            moved |= np.linalg.norm(dX[:, 3:], axis=1) > np.deg2rad(0.3)
        return np.flatnonzero(moved)

    def accept(self, X_prev: np.ndarray, X_new: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """X_new with every tested move that the memory rejects undone (the particle stays at X_prev)."""
        if not self.keyframes:
            return X_new
        if self.LL is None or len(self.LL) != len(X_prev):
            self.refresh(X_prev)
        idx = self._moved(X_prev, X_new)
        if idx.size == 0:
            return X_new
        rep = self._repeats()
        LL_new = np.stack([self._ll(X_new[idx], k) for k in self.keyframes], axis=1)
        log_a = LL_new @ rep - self.LL[idx] @ rep
        ok = np.log(rng.random(idx.size)) < log_a
        out = X_new.copy()
        out[idx[~ok]] = X_prev[idx[~ok]]
        self.LL = self.LL.copy()  # the filter keeps the old one for a step it rejects
        self.LL[idx[ok]] = LL_new[ok]
        self.n_tested += idx.size
        self.n_rejected += int(np.count_nonzero(~ok))
        return out

    # ------------------------------------------------------------------ keyframes
    def observe(self, measurement: Measurement, X: np.ndarray) -> bool:
        """Count the measurement towards the nearest keyframe, or make it a new one; True if new."""
        ev = self.evaluator
        q = measurement.q
        H = ev.H_CbarD(q).copy()
        J = ev.body_jacobian(q)
        f = np.linalg.lstsq(J.T, np.asarray(measurement.tau_ext, dtype=float), rcond=None)[0][:3]
        for k in self.keyframes:
            close = (np.linalg.norm(H[:3, 3] - k.H_CbarD[:3, 3]) < self.pose_step
                     and se3.rotation_distance(H[:3, :3], k.H_CbarD[:3, :3]) < self.rot_step
                     and np.linalg.norm(f - k.force) < self.force_step)
            if close:
                k.repeat = min(k.repeat + 1.0, self.repeat_cap)
                return False
        if self.LL is None or len(self.LL) != len(X):
            self.refresh(X)
        if len(self.keyframes) >= self.capacity:
            self._evict()
        kf = _Keyframe(measurement, H, f)
        self.keyframes.append(kf)
        self.LL = np.concatenate([self.LL, self._ll(X, kf)[:, None]], axis=1)
        return True

    def _evict(self) -> None:
        """Drop the older keyframe of the closest pair (poses in m, 0.1 m per rad; forces at force_step per
        pose_step): the memory keeps the most distinct contacts, not the latest."""
        K = len(self.keyframes)
        P = np.array([np.r_[k.H_CbarD[:3, 3], 0.1 * se3.log_so3(k.H_CbarD[:3, :3]),
                            k.force * (self.pose_step / self.force_step)] for k in self.keyframes])
        D = np.linalg.norm(P[:, None] - P[None], axis=2) + np.diag(np.full(K, np.inf))
        i, j = np.unravel_index(int(np.argmin(D)), D.shape)
        drop = min(i, j)
        del self.keyframes[drop]
        self.LL = np.delete(self.LL, drop, axis=1)
