"""Closing the kinematic chain for every particle and asking the contact model (eq. 3.48),
and the intrinsic tactile likelihood (eq. 3.52-3.55).

Only the measurement (q, tau_ext), the robot's own kinematic model, the grasp
`H_AD`, the nominal pose `H_BCbar` and the contact model enter here.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numba import njit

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


def _valid_support_fit(k) -> bool:
    """None, "hull" or a finite number > 0 (`TactileLikelihood.support_fit`)."""
    if k is None or (isinstance(k, str) and k == "hull"):
        return True
    return isinstance(k, (int, float)) and not isinstance(k, bool) and bool(np.isfinite(k) and k > 0)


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


def polygon_fit(r: np.ndarray, A: np.ndarray, U: np.ndarray, h: np.ndarray) -> np.ndarray:
    """min over t of |r - A t| subject to U t <= h, for a batch: the residual r - A t* (N, n).

    r (N, n), A (N, n, 2), U (M, 2) unit directions spread around the circle, h (N, M): a bounded, non-empty
    convex polygon per row. The free minimiser if it lies in the polygon; else the minimum lies on the
    boundary (a convex function on a convex set), the best of the minimisers along the polygon's edges, each
    edge the part of its line t . u_m = h_m that the other constraints leave.
    """
    out = np.array(r, dtype=float, copy=True)
    Hm = np.einsum("nia,nib->nab", A, A)
    e, V = np.linalg.eigh(Hm)
    act = np.flatnonzero(e[:, 1] > 0)  # a force the joints cannot feel: nothing to fit
    if act.size == 0:
        return out
    r, A, h, e, V, Hm = r[act], A[act], h[act], e[act], V[act], Hm[act]
    b = np.einsum("nia,ni->na", A, r)
    e = np.maximum(e, 1e-9 * e[:, 1:])
    t = np.einsum("nab,nb->na", V, np.einsum("nab,na->nb", V, b) / e)  # the free minimiser
    tol = 1e-9 * np.maximum(np.max(np.abs(h), axis=1), 1e-12)
    outside = np.flatnonzero(np.any(t @ U.T > h + tol[:, None], axis=1))
    if outside.size:
        hh, bb, HH = h[outside], b[outside], Hm[outside]
        W = np.stack([-U[:, 1], U[:, 0]], axis=1)  # each edge's direction v_m
        c = W @ U.T  # c[m, j] = u_j . v_m: how the constraint j changes along the edge m
        g = hh[:, None, :] - hh[:, :, None] * (U @ U.T)[None]  # h_j - u_j . t0_m, t0_m = h_m u_m
        with np.errstate(divide="ignore", invalid="ignore"):
            lim = g / c[None]
        up, down = c > 1e-9, c < -1e-9
        s_hi = np.min(np.where(up[None], lim, np.inf), axis=2)
        s_lo = np.max(np.where(down[None], lim, -np.inf), axis=2)
        t0 = hh[:, :, None] * U[None]  # (K, M, 2)
        Hv = np.einsum("kab,mb->kma", HH, W)
        vHv = np.einsum("kma,ma->km", Hv, W)
        slope = np.einsum("ka,ma->km", bb, W) - np.einsum("kma,kma->km", Hv, t0)
        s_best = np.clip(slope / np.maximum(vHv, 1e-300), s_lo, s_hi)
        s_best = np.where(np.isfinite(s_best), s_best, 0.0)
        te = t0 + s_best[:, :, None] * W[None]
        cost = np.einsum("kma,kab,kmb->km", te, HH, te) - 2.0 * np.einsum("ka,kma->km", bb, te)
        cost = np.where(s_lo <= s_hi + tol[outside, None], cost, np.inf)  # an edge the others cut away
        t[outside] = te[np.arange(outside.size), np.argmin(cost, axis=1)]
    out[act] = r - np.einsum("nia,na->ni", A, t)
    return out


def magnitude_polygon_fit(tau, a, B, U, h, f0, wt: float, wf: float):
    """The force magnitude m (K,) and moment arm s = m delta (K, 2) that minimise
        wt |tau - m a - B s|^2 + wf (m - f0)^2   subject to   delta = s / m in the polygon U delta <= h, m >= 0:
    a contact force f0 +- 1/sqrt(wf) whose point of application may lie anywhere in a polygon.

    tau (n,), a (K, n) torques per newton at Q, B (K, n, 2) torques per newton-metre of moving it, U (M, 2) unit
    directions spread around the circle, h (K, M) >= 0 (the polygon holds delta = 0). In z = (m, s) the problem
    is a convex QP on the cone {U s <= m h}; its minimum is the free minimum, or the minimum on one face
    (u_j . s = m h_j), or on one of the cone's edges (s = m v, v a vertex of the polygon), or z = 0: each is
    solved in closed form and the best feasible one taken.
    """
    K = a.shape[0]
    m, s = np.empty(K), np.empty((K, 2))
    _magnitude_polygon_fit(np.ascontiguousarray(tau, dtype=float), np.ascontiguousarray(a, dtype=float),
                           np.ascontiguousarray(B, dtype=float), np.ascontiguousarray(U, dtype=float),
                           np.ascontiguousarray(h, dtype=float), np.ascontiguousarray(f0, dtype=float),
                           float(wt), float(wf), m, s)
    return m, s


@njit(cache=True)
def _cone_candidate(H, g, h, U, tol, z0, z1, z2, best) -> bool:
    """Keep z = (z0, z1, z2) in best (cost, z0, z1, z2) if it is feasible (C z <= tol, z0 >= -tol) and cheaper;
    whether it is feasible."""
    if z0 < -tol:
        return False
    for j in range(U.shape[0]):
        if -h[j] * z0 + U[j, 0] * z1 + U[j, 1] * z2 > tol:
            return False
    cost = (H[0, 0] * z0 * z0 + H[1, 1] * z1 * z1 + H[2, 2] * z2 * z2
            + 2.0 * (H[0, 1] * z0 * z1 + H[0, 2] * z0 * z2 + H[1, 2] * z1 * z2)
            - 2.0 * (g[0] * z0 + g[1] * z1 + g[2] * z2))
    if cost < best[0]:
        best[0], best[1], best[2], best[3] = cost, z0, z1, z2
    return True


@njit(cache=True)
def _magnitude_polygon_fit(tau, a, B, U, h, f0, wt, wf, m_out, s_out):
    """`magnitude_polygon_fit`, one row at a time: the cone's candidates (free, faces, edges, apex)."""
    K, n = a.shape
    M = U.shape[0]
    H = np.empty((3, 3))
    Hi = np.empty((3, 3))
    g = np.empty(3)
    C = np.empty(3)
    best = np.empty(4)
    for k in range(K):
        for i in range(3):
            gi = 0.0
            for r in range(n):
                gi += (a[k, r] if i == 0 else B[k, r, i - 1]) * tau[r]
            g[i] = wt * gi
            for j in range(3):
                hij = 0.0
                for r in range(n):
                    hij += (a[k, r] if i == 0 else B[k, r, i - 1]) * (a[k, r] if j == 0 else B[k, r, j - 1])
                H[i, j] = wt * hij
        H[0, 0] += wf
        g[0] += wf * f0[k]
        reg = 1e-12 * (H[0, 0] + H[1, 1] + H[2, 2])  # a direction the joints cannot feel
        for i in range(3):
            H[i, i] += reg
        # the inverse by cofactors (H is symmetric positive definite)
        c00 = H[1, 1] * H[2, 2] - H[1, 2] * H[2, 1]
        c01 = H[1, 2] * H[2, 0] - H[1, 0] * H[2, 2]
        c02 = H[1, 0] * H[2, 1] - H[1, 1] * H[2, 0]
        det = H[0, 0] * c00 + H[0, 1] * c01 + H[0, 2] * c02
        Hi[0, 0], Hi[1, 0], Hi[2, 0] = c00 / det, c01 / det, c02 / det
        Hi[0, 1] = (H[0, 2] * H[2, 1] - H[0, 1] * H[2, 2]) / det
        Hi[1, 1] = (H[0, 0] * H[2, 2] - H[0, 2] * H[2, 0]) / det
        Hi[2, 1] = (H[0, 1] * H[2, 0] - H[0, 0] * H[2, 1]) / det
        Hi[0, 2] = (H[0, 1] * H[1, 2] - H[0, 2] * H[1, 1]) / det
        Hi[1, 2] = (H[0, 2] * H[1, 0] - H[0, 0] * H[1, 2]) / det
        Hi[2, 2] = (H[0, 0] * H[1, 1] - H[0, 1] * H[1, 0]) / det
        hk = h[k]
        hmax = 0.0
        for j in range(M):
            hmax = max(hmax, hk[j])
        tol = 1e-9 * (1.0 + abs(f0[k])) * (1.0 + hmax)
        best[0], best[1], best[2], best[3] = 0.0, 0.0, 0.0, 0.0  # the apex z = 0 (no force), cost 0
        y0 = Hi[0, 0] * g[0] + Hi[0, 1] * g[1] + Hi[0, 2] * g[2]
        y1 = Hi[1, 0] * g[0] + Hi[1, 1] * g[1] + Hi[1, 2] * g[2]
        y2 = Hi[2, 0] * g[0] + Hi[2, 1] * g[1] + Hi[2, 2] * g[2]
        # A feasible candidate whose active constraints' multipliers are >= 0 satisfies KKT: the minimum.
        done = _cone_candidate(H, g, hk, U, tol, y0, y1, y2, best)  # free
        for j in range(M if not done else 0):  # faces: z = Hi (g - lam c), c = (-h_j, u_j)
            C[0], C[1], C[2] = -hk[j], U[j, 0], U[j, 1]
            hc0 = Hi[0, 0] * C[0] + Hi[0, 1] * C[1] + Hi[0, 2] * C[2]
            hc1 = Hi[1, 0] * C[0] + Hi[1, 1] * C[1] + Hi[1, 2] * C[2]
            hc2 = Hi[2, 0] * C[0] + Hi[2, 1] * C[1] + Hi[2, 2] * C[2]
            den = hc0 * C[0] + hc1 * C[1] + hc2 * C[2]
            if den > 0.0:
                lam = (hc0 * g[0] + hc1 * g[1] + hc2 * g[2]) / den
                ok = _cone_candidate(H, g, hk, U, tol, y0 - lam * hc0, y1 - lam * hc1, y2 - lam * hc2, best)
                done = done or (ok and lam >= 0.0)
        for i in range(M if not done else 0):  # edges: s = m v, v the vertex of the lines i and j
            for j in range(i + 1, M):
                d = U[i, 0] * U[j, 1] - U[i, 1] * U[j, 0]
                if abs(d) < 1e-9:
                    continue
                v1 = (hk[i] * U[j, 1] - hk[j] * U[i, 1]) / d
                v2 = (U[i, 0] * hk[j] - U[j, 0] * hk[i]) / d
                eHe = (H[0, 0] + H[1, 1] * v1 * v1 + H[2, 2] * v2 * v2
                       + 2.0 * (H[0, 1] * v1 + H[0, 2] * v2 + H[1, 2] * v1 * v2))
                mm = max((g[0] + g[1] * v1 + g[2] * v2) / max(eHe, 1e-300), 0.0)
                _cone_candidate(H, g, hk, U, tol, mm, mm * v1, mm * v2, best)
        m_out[k] = max(best[1], 0.0)
        s_out[k, 0] = best[2]
        s_out[k, 1] = best[3]


def _fit_terms(r: np.ndarray, fits: list, rounds: int = 4) -> np.ndarray:
    """min over t_j of |r - sum_j A_j t_j| with t_j in a convex set for each term j: block coordinate descent,
    one term at a time on what the others leave. A term is (A, rho), the disc |t| <= rho (`cone_fit`), or a
    function of the residual that returns its own fit's residual (`polygon_fit`). The problem is convex and
    the sets separate, so it converges to the joint minimum; every step only lowers the residual."""
    def solve(term, rest):
        return term(rest) if callable(term) else cone_fit(rest, *term)

    if len(fits) == 1:
        return solve(fits[0], r)
    parts = [np.zeros_like(r) for _ in fits]  # each term's share A_j t_j
    out = r
    for _ in range(rounds):
        for j, term in enumerate(fits):
            rest = out + parts[j]  # the residual without term j
            out = solve(term, rest)
            parts[j] = rest - out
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
    # s; None: every measurement independent (the papers). A number: the torque term of a measurement taken
    # dt after the previous one counts min(1, dt / correlation_s) times. The residual of a standing contact
    # is mostly model error (point shell, voxels, friction), the same from one 33 Hz sample to the next, so
    # counting every sample in full overstates what 33 samples a second tell; the distance term (the
    # configuration space, eq. 3.54) is geometry and counts in full.
    correlation_s: float | None = None
    # None: the force acts at the contact model's point Q (the dissertation). A number k: anywhere within k
    # standard deviations of the penetrating points' spread about Q (`ContactResult.support`), in the plane
    # across the force, placed to explain the torques best. A face resting on a face is statically
    # indeterminate: the impedance controller, not the geometry, decides where within the support the
    # pressure acts (a rigid peg held upright stands with its centre of pressure under D whenever that lies in
    # the support), so a fixed Q predicts a moment the contact does not have. k = 2 reaches the edge of a
    # uniformly pressed disc. "hull": anywhere within the hull of the penetrating points (the contact model's
    # `hull`, a polygon in the plane across the force), the statics of a rigid face held up by that region:
    # the ellipse of k sigma about the pressure centre misses the edge of a crescent and the point under D.
    support_fit: float | str | None = None
    _t_last: float | None = field(default=None, init=False, repr=False)

    def __post_init__(self):
        if not self.sigma_tau > 0:
            raise ConfigError("sigma_tau", self.sigma_tau, "must be > 0")
        if self.correlation_s is not None and not (np.isfinite(self.correlation_s) and self.correlation_s > 0):
            raise ConfigError("correlation_s", self.correlation_s, "must be None or a finite time > 0 in s")
        if not self.sigma_d > 0:
            raise ConfigError("sigma_d", self.sigma_d, "must be > 0")
        if not (np.isfinite(self.mu) and self.mu >= 0):
            raise ConfigError("mu", self.mu, "must be a finite number >= 0")
        if self.sigma_f is not None and not (np.isfinite(self.sigma_f) and self.sigma_f > 0):
            raise ConfigError("sigma_f", self.sigma_f, "must be None or a finite force > 0 in N")
        if not _valid_support_fit(self.support_fit):
            raise ConfigError("support_fit", self.support_fit,
                              "must be None, 'hull' or a finite number > 0 (standard deviations)")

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
        if touching.size == 0 or (self.mu == 0 and self.sigma_f is None and self.support_fit is None):
            return r, res, penalty
        r = r.copy()
        u = f[touching] / fn[touching, None]
        a = (res.wrench_D[touching] / fn[touching, None]) @ J  # joint torques per newton of contact force at Q
        mag = fn[touching]
        hull = None
        if self.support_fit == "hull":
            if res.hull is None:
                raise ConfigError("support_fit", "hull", "needs a contact model built with hull_directions > 0")
            # torques per metre the point of application moves along the kernel's basis, per newton of force
            hull = (self._across_torques(J, u, np.ones(touching.size), tangent_basis(u)), ev.contact.hull_dirs,
                    res.hull[touching])
        friction = None
        if self.mu > 0:
            P = tangent_basis(u)  # (K, 3, 2)
            G = np.concatenate([P, np.cross(res.deepest_point[touching][:, :, None], P, axis=1)], axis=1)
            friction = np.einsum("kn,Kkj->Knj", J, G)  # joint torques of a unit tangential force at Q
        if hull is not None and self.sigma_f is not None:
            r[touching], mag = self._fit_hull_and_magnitude(tau, a, hull, friction, fn[touching])
            penalty[touching] = ((mag - fn[touching]) / self.sigma_f) ** 2
            return r, res, penalty
        if self.sigma_f is not None:
            # The force magnitude free around k_C d: the MAP magnitude of a Gaussian prior N(k_C d, sigma_f^2)
            # under the Gaussian torque residual (closed form), at least 0.
            wt, wf = 1.0 / self.sigma_tau**2, 1.0 / self.sigma_f**2
            mag = np.maximum((wt * np.einsum("ij,j->i", a, tau) + wf * fn[touching]) /
                             (wt * np.einsum("ij,ij->i", a, a) + wf), 0.0)
            penalty[touching] = ((mag - fn[touching]) / self.sigma_f) ** 2
            r[touching] = tau - mag[:, None] * a
        fits = []  # (A, rho): the torques per unit of each fitted term and its disc, or a term's own fit
        if hull is not None:
            B, U, h = hull[0] * mag[:, None, None], hull[1], hull[2]
            fits.append(lambda rest: polygon_fit(rest, B, U, h))
        elif self.support_fit is not None and res.support is not None:
            fits.append((self._support_torques(J, u, mag, res.support[touching]), np.ones(touching.size)))
        if friction is not None:
            fits.append((friction, self.mu * mag))
        if fits:
            r[touching] = _fit_terms(r[touching], fits)
        return r, res, penalty

    def _fit_hull_and_magnitude(self, tau, a, hull, friction, f0, rounds: int = 3):
        """The residual (K, n) and magnitude (K,) of a contact force fitted in magnitude (sigma_f) and point of
        application (anywhere in the hull) together (`magnitude_polygon_fit`), and friction (|t| <= mu per
        newton, `cone_fit`) by turns with them: each turn lowers the cost."""
        B, U, h = hull
        wt, wf = 1.0 / self.sigma_tau**2, 1.0 / self.sigma_f**2
        per_newton = np.zeros_like(a)  # friction's torques per newton of force
        for _ in range(rounds if friction is not None else 1):
            mag, s = magnitude_polygon_fit(tau, a + per_newton, B, U, h, f0, wt, wf)
            rest = tau - mag[:, None] * a - np.einsum("kna,ka->kn", B, s)
            if friction is None:
                return rest, mag
            r = cone_fit(rest, friction, self.mu * mag)  # the tangential force t in N, |t| <= mu |f|
            per_newton = (rest - r) / np.maximum(mag, 1e-300)[:, None]
        return r, mag

    def _support_torques(self, J: np.ndarray, u: np.ndarray, mag: np.ndarray, support: np.ndarray) -> np.ndarray:
        """(K, n, 2): the joint torques of moving the force F = mag u (u (K, 3) unit, mag (K,) >= 0) across
        itself within its support ellipse, support_fit standard deviations of the covariance `support`
        (K, 3, 3) about Q, per unit of the ellipse's coordinates.

        Moving the point of application by delta adds the moment delta x F; delta = E v, |v| <= 1, with E the
        ellipse's half axes in the plane across F. A zero force (sigma_f's magnitude clipped at 0) moves nothing.
        """
        P = tangent_basis(u)  # (K, 3, 2)
        S = np.einsum("kai,kab,kbj->kij", P, support, P)  # (K, 2, 2) in the plane across F
        e, V = np.linalg.eigh(S)
        E = np.einsum("kai,kij,kj->kaj", P, V, self.support_fit * np.sqrt(np.maximum(e, 0.0)))  # (K, 3, 2)
        return self._across_torques(J, u, mag, E)

    @staticmethod
    def _across_torques(J: np.ndarray, u: np.ndarray, mag: np.ndarray, E: np.ndarray) -> np.ndarray:
        """(K, n, 2): the joint torques of moving the point of application of F = mag u by delta = E v, per
        unit of v (E (K, 3, 2)): the added moment delta x F."""
        F = mag[:, None] * u
        M = np.cross(E.transpose(0, 2, 1), F[:, None, :]).transpose(0, 2, 1)  # delta x F per column (K, 3, 2)
        return np.einsum("kaj,an->knj", M, J[3:])

    def _weight(self, t: float) -> float:
        """How many independent measurements this one counts as (`correlation_s`)."""
        if self.correlation_s is None:
            return 1.0
        w = 1.0 if self._t_last is None else float(np.clip((t - self._t_last) / self.correlation_s, 0.0, 1.0))
        self._t_last = t
        return w

    def log_likelihood(self, X: np.ndarray, measurement: Measurement) -> np.ndarray:
        ev = self.evaluator
        r, res, penalty = self._fit(X, measurement)
        r = r / self.sigma_tau
        ll = -0.5 * (np.einsum("ij,ij->i", r, r) + penalty) * self._weight(measurement.t)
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
