"""SE(3) and SO(3) utilities on plain numpy arrays.

Every function takes a single object or a batch with any leading dimensions
(``(4, 4)`` or ``(N, 4, 4)`` or ``(N, M, 4, 4)``, ...) and returns the same
leading dimensions; the maths is vectorised, there are no loops over N.

Conventions (DESIGN.md):

- ``H_BC`` is the 4x4 pose of frame C in frame B, so ``H_BD = H_BC @ H_CD``.
- Spatial vectors are linear-first: twist ``t = (v, w)``, wrench ``(f, m)``.
  Power is ``t @ wrench``. The dissertation orders wrenches ``(M, F)`` and
  writes power as ``w^T Delta t`` with Lipkin's interchange operator Delta
  (eq. 3.8, 3.9); with linear-first wrenches Delta disappears.
- Euler angles are Z-Y-X (Craig), the state of eq. 3.47:
  ``x = (x, y, z, alpha, beta, gamma)``, ``R = Rz(alpha) @ Ry(beta) @ Rx(gamma)``.
- SI units: m and rad.

Wrong shapes raise ``ValueError`` naming the expected shape.
"""

from __future__ import annotations

import numpy as np

__all__ = [
    "adjoint",
    "average_rotations",
    "euler_zyx_to_matrix",
    "exp_so3",
    "exp_twist",
    "interpolate_pose",
    "inv",
    "is_rigid",
    "log_pose",
    "log_so3",
    "make_pose",
    "matrix_to_euler_zyx",
    "pose_from_state",
    "rotation_distance",
    "skew",
    "state_from_pose",
    "unskew",
    "weighted_mean_pose",
    "wrench_adjoint",
]

# Below this angle the closed-form coefficients are 0/0 in floating point, so
# their Taylor series are used; the series are exact to rounding here.
_SMALL_ANGLE = 1e-3


def _as(x, tail: tuple[int, ...], name: str, stack: bool = False) -> np.ndarray:
    """``x`` as a float array of shape ``(..., *tail)`` (``(N, *tail)``, N >= 1, if stack)."""
    a = np.asarray(x, dtype=float)
    k = len(tail)
    if stack:
        ok = a.ndim == k + 1 and a.shape[1:] == tail and a.shape[0] >= 1
    else:
        ok = a.ndim >= k and a.shape[a.ndim - k :] == tail
    if not ok:
        expected = "(" + ("N, " if stack else "..., ") + ", ".join(map(str, tail)) + ")"
        raise ValueError(f"{name} must have shape {expected}, got {a.shape}")
    return a


# ---------------------------------------------------------------- skew


def skew(w) -> np.ndarray:
    """Cross-product matrix: ``skew(w) @ u == cross(w, u)``. (..., 3) -> (..., 3, 3)."""
    w = _as(w, (3,), "w")
    x, y, z = w[..., 0], w[..., 1], w[..., 2]
    o = np.zeros_like(x)
    return np.stack([o, -z, y, z, o, -x, -y, x, o], axis=-1).reshape(w.shape[:-1] + (3, 3))


def unskew(S) -> np.ndarray:
    """Inverse of `skew`, from the antisymmetric part of S. (..., 3, 3) -> (..., 3)."""
    S = _as(S, (3, 3), "S")
    return 0.5 * np.stack(
        [S[..., 2, 1] - S[..., 1, 2], S[..., 0, 2] - S[..., 2, 0], S[..., 1, 0] - S[..., 0, 1]], axis=-1
    )


# ---------------------------------------------------------------- poses


def make_pose(R, p) -> np.ndarray:
    """Homogeneous pose from rotation (..., 3, 3) and position (..., 3) -> (..., 4, 4).

    Leading dimensions of R and p broadcast.
    """
    R = _as(R, (3, 3), "R")
    p = _as(p, (3,), "p")
    lead = np.broadcast_shapes(R.shape[:-2], p.shape[:-1])
    H = np.zeros(lead + (4, 4))
    H[..., :3, :3] = R
    H[..., :3, 3] = p
    H[..., 3, 3] = 1.0
    return H


def inv(H) -> np.ndarray:
    """Inverse of a rigid transform, ``H_CB = inv(H_BC)``, via R^T. (..., 4, 4) -> (..., 4, 4)."""
    H = _as(H, (4, 4), "H")
    Rt = np.swapaxes(H[..., :3, :3], -1, -2)
    return make_pose(Rt, -np.einsum("...ij,...j->...i", Rt, H[..., :3, 3]))


def is_rigid(H, atol: float = 1e-9):
    """Whether H is a proper rigid transform (R^T R = I, det R = +1, last row 0 0 0 1).

    (4, 4) -> bool; (..., 4, 4) -> (...) bool array.
    """
    H = _as(H, (4, 4), "H")
    R = H[..., :3, :3]
    ortho = np.all(np.abs(np.swapaxes(R, -1, -2) @ R - np.eye(3)) <= atol, axis=(-2, -1))
    with np.errstate(invalid="ignore"):  # NaN input is reported as False, not warned about
        proper = np.abs(np.linalg.det(R) - 1.0) <= atol
    bottom = np.all(np.abs(H[..., 3, :] - [0.0, 0.0, 0.0, 1.0]) <= atol, axis=-1)
    ok = ortho & proper & bottom & np.all(np.isfinite(H), axis=(-2, -1))
    return bool(ok) if ok.ndim == 0 else ok


# ---------------------------------------------------------------- exp / log


def _angle(R: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Rotation angle in [0, pi] with ``s = sin(theta) * axis`` and cos(theta).

    arctan2 keeps full precision at both ends, where arccos of the trace loses
    half the digits.
    """
    s = unskew(R)
    c = 0.5 * (np.trace(R, axis1=-2, axis2=-1) - 1.0)
    return np.arctan2(np.linalg.norm(s, axis=-1), c), s, c


def exp_so3(w) -> np.ndarray:
    """Rotation matrix of the rotation vector w (Rodrigues). (..., 3) -> (..., 3, 3)."""
    w = _as(w, (3,), "w")
    th = np.linalg.norm(w, axis=-1)
    small = th < _SMALL_ANGLE
    t = np.where(small, 1.0, th)
    t2 = th * th
    a = np.where(small, 1.0 - t2 / 6.0 + t2 * t2 / 120.0, np.sin(t) / t)
    # 1 - cos written as 2 sin^2(t/2) to avoid cancellation at small angles.
    b = np.where(small, 0.5 - t2 / 24.0 + t2 * t2 / 720.0, 2.0 * np.sin(0.5 * t) ** 2 / (t * t))
    K = skew(w)
    return np.eye(3) + a[..., None, None] * K + b[..., None, None] * (K @ K)


def log_so3(R) -> np.ndarray:
    """Rotation vector of R with norm in [0, pi]. (..., 3, 3) -> (..., 3).

    At exactly pi both signs of the axis are correct; the one returned is arbitrary.
    """
    R = _as(R, (3, 3), "R")
    th, s, c = _angle(R)
    small = th < _SMALL_ANGLE
    sin_t = np.where(small, 1.0, np.sin(th))
    k = np.where(small, 1.0 + th * th / 6.0 + 7.0 * th**4 / 360.0, th / sin_t)
    w = k[..., None] * s
    # Towards pi, s = sin(theta) axis shrinks to rounding noise. For obtuse
    # angles read the axis from the symmetric part, (R + R^T)/2 = c I + (1 - c) a a^T,
    # which stays well conditioned, and take only its sign from s.
    obtuse = c < 0.0
    if np.any(obtuse):
        sym = 0.5 * (R + np.swapaxes(R, -1, -2))
        aaT = (sym - c[..., None, None] * np.eye(3)) / (1.0 - np.minimum(c, 0.0))[..., None, None]
        i = np.argmax(np.diagonal(aaT, axis1=-2, axis2=-1), axis=-1)
        col = np.take_along_axis(aaT, i[..., None, None], axis=-1)[..., 0]
        # Obtuse rows have a column of norm >= 1/sqrt(3); the others are discarded.
        axis = col / np.where(obtuse, np.linalg.norm(col, axis=-1), 1.0)[..., None]
        sign = np.where(np.sum(axis * s, axis=-1) < 0.0, -1.0, 1.0)
        w = np.where(obtuse[..., None], (sign * th)[..., None] * axis, w)
    return w


def exp_twist(t) -> np.ndarray:
    """Pose after unit time along the linear-first twist ``t = (v, w)``. (..., 6) -> (..., 4, 4).

    Equals ``expm([[skew(w), v], [0, 0]])``; ``exp_twist(t * dT)`` is eq. 3.6.
    """
    t = _as(t, (6,), "t")
    v, w = t[..., :3], t[..., 3:]
    th = np.linalg.norm(w, axis=-1)
    small = th < _SMALL_ANGLE
    s = np.where(small, 1.0, th)
    t2 = th * th
    b = np.where(small, 0.5 - t2 / 24.0 + t2 * t2 / 720.0, 2.0 * np.sin(0.5 * s) ** 2 / (s * s))
    c = np.where(small, 1.0 / 6.0 - t2 / 120.0 + t2 * t2 / 5040.0, (s - np.sin(s)) / s**3)
    K = skew(w)
    K2 = K @ K
    V = np.eye(3) + b[..., None, None] * K + c[..., None, None] * K2
    return make_pose(exp_so3(w), np.einsum("...ij,...j->...i", V, v))


def log_pose(H) -> np.ndarray:
    """Linear-first twist ``(v, w)`` with ``exp_twist(log_pose(H)) == H``, ``|w| <= pi``.

    (..., 4, 4) -> (..., 6).
    """
    H = _as(H, (4, 4), "H")
    w = log_so3(H[..., :3, :3])
    th = np.linalg.norm(w, axis=-1)
    small = th < _SMALL_ANGLE
    h = np.where(small, 1.0, 0.5 * th)
    t2 = th * th
    # V^-1 = I - K/2 + d K^2 with d = (1 - (th/2) cot(th/2)) / th^2.
    d = np.where(
        small,
        1.0 / 12.0 + t2 / 720.0 + t2 * t2 / 30240.0,
        (1.0 - h * np.cos(h) / np.sin(h)) / np.where(small, 1.0, t2),
    )
    K = skew(w)
    Vinv = np.eye(3) - 0.5 * K + d[..., None, None] * (K @ K)
    v = np.einsum("...ij,...j->...i", Vinv, H[..., :3, 3])
    return np.concatenate([v, w], axis=-1)


# ---------------------------------------------------------------- adjoints


def adjoint(H_CD) -> np.ndarray:
    """Twist adjoint: ``t_C = adjoint(H_CD) @ t_D`` for linear-first twists. (..., 4, 4) -> (..., 6, 6).

    ``[[R, skew(p) @ R], [0, R]]``; it is the matrix of ``hat(t) -> H hat(t) H^-1``.
    """
    H_CD = _as(H_CD, (4, 4), "H_CD")
    R, p = H_CD[..., :3, :3], H_CD[..., :3, 3]
    A = np.zeros(R.shape[:-2] + (6, 6))
    A[..., :3, :3] = R
    A[..., 3:, 3:] = R
    A[..., :3, 3:] = skew(p) @ R
    return A


def wrench_adjoint(H_CD) -> np.ndarray:
    """Wrench transform: ``(f, m)`` in D (moment about D's origin) to C (about C's origin).

    ``[[R, 0], [skew(p) @ R, R]]`` = ``adjoint(H_CD)^-T``, so power
    ``t @ wrench`` is the same in both frames. The dissertation writes wrenches
    ``(M, F)`` and transforms them with the twist adjoint (Sec. 3.2.2); the
    reordering is exactly the interchange operator Delta. (..., 4, 4) -> (..., 6, 6).
    """
    H_CD = _as(H_CD, (4, 4), "H_CD")
    R, p = H_CD[..., :3, :3], H_CD[..., :3, 3]
    A = np.zeros(R.shape[:-2] + (6, 6))
    A[..., :3, :3] = R
    A[..., 3:, 3:] = R
    A[..., 3:, :3] = skew(p) @ R
    return A


# ---------------------------------------------------------------- Euler ZYX, state


def euler_zyx_to_matrix(angles) -> np.ndarray:
    """``Rz(alpha) @ Ry(beta) @ Rx(gamma)`` of ``(alpha, beta, gamma)``. (..., 3) -> (..., 3, 3)."""
    angles = _as(angles, (3,), "angles")
    ca, cb, cg = np.moveaxis(np.cos(angles), -1, 0)
    sa, sb, sg = np.moveaxis(np.sin(angles), -1, 0)
    R = np.stack(
        [
            ca * cb, ca * sb * sg - sa * cg, ca * sb * cg + sa * sg,
            sa * cb, sa * sb * sg + ca * cg, sa * sb * cg - ca * sg,
            -sb, cb * sg, cb * cg,
        ],
        axis=-1,
    )  # fmt: skip
    return R.reshape(angles.shape[:-1] + (3, 3))


def matrix_to_euler_zyx(R, gimbal_atol: float = 1e-12) -> np.ndarray:
    """ZYX angles ``(alpha, beta, gamma)``, beta in [-pi/2, pi/2]. (..., 3, 3) -> (..., 3).

    At gimbal lock (cos beta ~ 0) only alpha -+ gamma is defined; alpha = 0 is
    returned there, so ``euler_zyx_to_matrix`` still gives R back.
    """
    R = _as(R, (3, 3), "R")
    cb = np.hypot(R[..., 0, 0], R[..., 1, 0])
    beta = np.arctan2(-R[..., 2, 0], cb)
    lock = cb < gimbal_atol
    alpha = np.where(lock, 0.0, np.arctan2(R[..., 1, 0], R[..., 0, 0]))
    gamma = np.where(
        lock, np.arctan2(-R[..., 1, 2], R[..., 1, 1]), np.arctan2(R[..., 2, 1], R[..., 2, 2])
    )
    return np.stack([alpha, beta, gamma], axis=-1)


def pose_from_state(x) -> np.ndarray:
    """Pose of the eq. 3.47 state ``(x, y, z, alpha, beta, gamma)``. (..., 6) -> (..., 4, 4)."""
    x = _as(x, (6,), "x")
    return make_pose(euler_zyx_to_matrix(x[..., 3:]), x[..., :3])


def state_from_pose(H) -> np.ndarray:
    """Inverse of `pose_from_state` (beta in [-pi/2, pi/2]). (..., 4, 4) -> (..., 6)."""
    H = _as(H, (4, 4), "H")
    return np.concatenate([H[..., :3, 3], matrix_to_euler_zyx(H[..., :3, :3])], axis=-1)


# ---------------------------------------------------------------- distances, means, paths


def rotation_distance(R1, R2) -> np.ndarray:
    """Geodesic angle in [0, pi] between rotations. (..., 3, 3), (..., 3, 3) -> (...).

    Leading dimensions broadcast.
    """
    R1 = _as(R1, (3, 3), "R1")
    R2 = _as(R2, (3, 3), "R2")
    return _angle(np.swapaxes(R1, -1, -2) @ R2)[0]


def _quat_outer(R: np.ndarray) -> np.ndarray:
    """``q q^T`` of the unit quaternion (w, x, y, z) of R. (..., 3, 3) -> (..., 4, 4).

    Linear in R, so it needs no quaternion extraction and is blind to the sign of q.
    """
    r = [[R[..., i, j] for j in range(3)] for i in range(3)]
    tr = r[0][0] + r[1][1] + r[2][2]
    ww = 1.0 + tr
    xx = 1.0 + 2.0 * r[0][0] - tr
    yy = 1.0 + 2.0 * r[1][1] - tr
    zz = 1.0 + 2.0 * r[2][2] - tr
    wx, wy, wz = r[2][1] - r[1][2], r[0][2] - r[2][0], r[1][0] - r[0][1]
    xy, xz, yz = r[0][1] + r[1][0], r[0][2] + r[2][0], r[1][2] + r[2][1]
    Q = np.stack([ww, wx, wy, wz, wx, xx, xy, xz, wy, xy, yy, yz, wz, xz, yz, zz], axis=-1)
    return 0.25 * Q.reshape(R.shape[:-2] + (4, 4))


def _quat_to_matrix(q: np.ndarray) -> np.ndarray:
    w, x, y, z = q / np.linalg.norm(q)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


def _weights(weights, n: int) -> np.ndarray:
    if weights is None:
        return np.full(n, 1.0 / n)
    w = np.asarray(weights, dtype=float)
    if w.shape != (n,):
        raise ValueError(f"weights must have shape ({n},), got {w.shape}")
    if not np.all(np.isfinite(w)) or np.any(w < 0.0) or w.sum() <= 0.0:
        raise ValueError("weights must be finite, non-negative and not all zero")
    return w / w.sum()


def average_rotations(R, weights=None) -> np.ndarray:
    """Weighted mean rotation (Markley et al. 2007). (N, 3, 3), (N,) -> (3, 3).

    The quaternion that maximises ``sum w_i (q . q_i)^2``: the top eigenvector
    of ``sum w_i q_i q_i^T``. Weights need not be normalised.
    """
    R = _as(R, (3, 3), "R", stack=True)
    w = _weights(weights, R.shape[0])
    M = np.einsum("n,nij->ij", w, _quat_outer(R))
    return _quat_to_matrix(np.linalg.eigh(M)[1][:, -1])


def weighted_mean_pose(H, weights=None) -> np.ndarray:
    """Weighted mean position and `average_rotations` rotation. (N, 4, 4), (N,) -> (4, 4)."""
    H = _as(H, (4, 4), "H", stack=True)
    w = _weights(weights, H.shape[0])
    return make_pose(average_rotations(H[:, :3, :3], w), w @ H[:, :3, 3])


def interpolate_pose(H0, H1, s) -> np.ndarray:
    """Pose a fraction s of the way from H0 to H1: position linear, rotation geodesic.

    ``R(s) = R0 exp(s log(R0^T R1))``, constant angular speed (slerp). H0, H1
    (..., 4, 4) and s (...) broadcast, e.g. (4, 4), (4, 4), (M,) -> (M, 4, 4).
    """
    H0 = _as(H0, (4, 4), "H0")
    H1 = _as(H1, (4, 4), "H1")
    s = np.asarray(s, dtype=float)
    R0, R1 = H0[..., :3, :3], H1[..., :3, :3]
    w = log_so3(np.swapaxes(R0, -1, -2) @ R1)
    R = R0 @ exp_so3(s[..., None] * w)
    p = (1.0 - s[..., None]) * H0[..., :3, 3] + s[..., None] * H1[..., :3, 3]
    return make_pose(R, p)
