"""Twist and wrench spaces of a set of frictionless point contacts.

Dissertation Sec. 3.3.2 and Publication 3 (eqs. 13-28); the SVD construction is
that of Meeussen et al. 2007 [Mee+07, p. 225].

A frictionless point contact at ``p`` with unit normal ``n`` (both in one frame,
e.g. the held part's frame D) can only transmit a force along its normal, the
unit wrench ``w = (n, p x n)`` (linear-first: force, then moment about the
frame's origin). The *wrench space* is the span of these wrenches; the *twist
space* is its reciprocal complement, the twists ``t = (v, w)`` with
``t @ w_i = 0`` for every contact (Ball's reciprocity, eq. 3.8), i.e. the
instantaneous motions that keep every contact point sliding on its tangent
plane, ``n_i . (v + w x p_i) = 0``. If the wrench space has rank ``r``, the
twist space has dimension ``n = 6 - r`` (principle of duality, Lipkin and Duffy).

Both are linear spaces: a contact is modelled as bilateral, as in [Mee+07] and
in the constraint-based propagation of Publication 3, so the sign of a normal
does not matter and separating motions are not part of the twist space.

Conventions (DESIGN.md): twists ``(v, w)`` and wrenches ``(f, m)`` are both
linear-first, so power is ``twist @ wrench`` without the interchange operator
Delta that the dissertation's ``(M, F)`` wrench order needs (eq. 3.9).
Publication 3 writes the filter in frame D and maps the result with
``Ad(H_CD)`` (eq. 26); :func:`flexasm.geometry.se3.adjoint` is that map here,
and wrenches go with :func:`flexasm.geometry.se3.wrench_adjoint`.

Rank decision, independent of the unit of length
-------------------------------------------------
The moments ``p x n`` carry a length, the forces do not, so the singular values
of the raw ``(6, K)`` wrench matrix change with the unit (m vs mm) and with the
frame's origin: in mm, a relative threshold would see every moment as large
and every force as noise. The rank is therefore decided on a normalised wrench
matrix: moments are taken about the centroid ``c`` of the contact points and
divided by the characteristic length ``L = sqrt(mean |p_i - c|^2)`` (RMS
distance of the points from their centroid),

    w_i' = (n_i, (p_i - c) x n_i / L) = N @ w_i,   N = [[I, 0], [-[c]x / L, I / L]].

``N`` is invertible, so it changes no span, only the conditioning. Under a rigid
motion of the whole set ``w_i' -> diag(R, R) w_i'`` (orthogonal) and under a
change of unit ``p -> s p`` the normalised wrenches do not change at all, so the
singular values, hence the rank, are invariant to both (up to rounding). A
singular value ``s_j`` counts if ``s_j > tol * s_max``. Points that coincide
are treated as one point (their moments about the centroid are set to zero):
that is when their spread ``L`` is so small that the rounding noise of the
normalised moments, about ``eps * max|p_i| / L``, would come within a factor 64
of ``tol`` (for ``tol = 1e-6``: ``L < 1.4e-8 max|p_i|``, some 10 nm for points a
metre from the origin). A single contact is such a set.

The bases are then mapped back to the caller's coordinates and orthonormalised
there (Euclidean metric of the given coordinates): the wrench basis is an
orthonormal basis of ``span{w_i}``, the twist basis one of its reciprocal
complement (``N^T`` maps normalised twists back, since power is preserved:
``t' @ w' = t @ w`` for ``t' = N^-T t``).

Choosing ``tol``: the default ``1e-6`` suits analytic contact sets. For
contacts sampled from meshes (pointshell normals, quantised surfaces), small
normal errors make a nearly singular set look full-rank; pass a tolerance
matched to the normals' angular error (about that error in radians, e.g.
``1e-2``), and inspect :attr:`ContactSpaces.singular_values` to choose.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from flexasm.contact import kernels

__all__ = [
    "ContactSpaces",
    "ContactSpacesBatch",
    "DEFAULT_TOL",
    "constraint_filter",
    "constraint_filter_batch",
    "contact_spaces",
    "contact_spaces_batch",
    "contact_wrenches",
    "twist_filter",
    "twist_space",
    "wrench_space",
]

DEFAULT_TOL = 1e-6  # relative to the largest normalised singular value (see module doc)

# A normal shorter than this has no direction; normals are dimensionless.
_MIN_NORMAL_NORM = 1e-12
# Rounding noise in the normalised moments is about eps * max|p_i| / L; points
# whose spread L would make that noise reach ``tol / _NOISE_MARGIN`` are one point.
_NOISE_MARGIN = 64.0


@dataclass(frozen=True)
class ContactSpaces:
    """Twist and wrench spaces of one contact set (all in the frame of the input points).

    Attributes:
        W: ``(6, r)`` orthonormal basis of the wrench space (linear-first wrenches).
        T: ``(6, n)`` orthonormal basis of the twist space, ``n = 6 - r``
            (linear-first twists); ``T.T @ W == 0``.
        rank: ``r``, the number of independent contact wrenches (constraints).
        singular_values: ``(min(6, K),)`` singular values of the normalised
            wrench matrix, descending, the ones the rank was decided on.
        length_scale: ``L``, RMS distance of the points from their centroid, in
            the input's unit of length (``0.0`` for coincident points or no points).
        centroid: ``(3,)`` centroid of the points (zeros for no points).
    """

    W: np.ndarray  # (6, r)
    T: np.ndarray  # (6, n)
    rank: int
    singular_values: np.ndarray  # (min(6, K),)
    length_scale: float
    centroid: np.ndarray  # (3,)

    @property
    def dim(self) -> int:
        """Dimension of the twist space (number of free motion directions), ``6 - rank``."""
        return 6 - self.rank


# ---------------------------------------------------------------- validation


def _points_normals(points, normals) -> tuple[np.ndarray, np.ndarray]:
    """``points (K, 3)`` and unit ``normals (K, 3)`` as float arrays; raises ``ValueError``."""
    P = np.asarray(points, dtype=float)
    N = np.asarray(normals, dtype=float)
    if P.ndim == 1 and P.size == 0:  # [] -> no contacts
        P = P.reshape(0, 3)
    if N.ndim == 1 and N.size == 0:
        N = N.reshape(0, 3)
    if P.ndim != 2 or P.shape[1] != 3:
        raise ValueError(f"points must have shape (K, 3), got {P.shape}")
    if N.ndim != 2 or N.shape[1] != 3:
        raise ValueError(f"normals must have shape (K, 3), got {N.shape}")
    if P.shape[0] != N.shape[0]:
        raise ValueError(f"points {P.shape} and normals {N.shape} must have the same number of rows K")
    if not np.all(np.isfinite(P)):
        raise ValueError("points must be finite")
    if not np.all(np.isfinite(N)):
        raise ValueError("normals must be finite")
    norms = np.linalg.norm(N, axis=1)
    bad = np.flatnonzero(norms < _MIN_NORMAL_NORM)
    if bad.size:
        raise ValueError(f"normals must be non-zero; zero normal at contact index {int(bad[0])}")
    return P, N / norms[:, None]


def _check_tol(tol: float) -> float:
    tol = float(tol)
    if not (np.isfinite(tol) and 0.0 < tol < 1.0):
        raise ValueError(f"tol must be a relative tolerance in (0, 1), got {tol!r}")
    return tol


def _normaliser(P: np.ndarray, tol: float) -> tuple[np.ndarray, float, np.ndarray]:
    """Centroid ``c``, length scale ``L`` and the wrench map ``N (6, 6)`` of the module doc."""
    c = P.mean(axis=0)
    d = P - c
    L = float(np.sqrt(np.mean(np.sum(d * d, axis=1))))
    noise_floor = _NOISE_MARGIN * np.finfo(float).eps * float(np.max(np.abs(P))) / tol
    if L <= noise_floor or L == 0.0:
        L = 0.0  # coincident points: moments about c are zero
    Nw = np.eye(6)
    s = 1.0 / L if L > 0.0 else 1.0
    Nw[3:, :3] = -s * _skew(c)
    Nw[3:, 3:] = s * np.eye(3)
    return c, L, Nw


def _skew(a: np.ndarray) -> np.ndarray:
    return np.array([[0.0, -a[2], a[1]], [a[2], 0.0, -a[0]], [-a[1], a[0], 0.0]])


def _orthonormal(B: np.ndarray) -> np.ndarray:
    """Orthonormal basis ``(6, k)`` of the column span of the full-column-rank ``B (6, k)``."""
    if B.shape[1] == 0:
        return np.zeros((6, 0))
    Q, _ = np.linalg.qr(B)
    return Q


# ---------------------------------------------------------------- public API


def contact_wrenches(points, normals) -> np.ndarray:
    """Unit wrenches ``w_i = (n_i, p_i x n_i)`` of frictionless point contacts. -> ``(6, K)``.

    Args:
        points: ``(K, 3)`` contact points, in any frame (e.g. D).
        normals: ``(K, 3)`` contact normals in the same frame; normalised here
            (zero or non-finite normals raise ``ValueError``). Their sign is free.

    Returns:
        ``W (6, K)``, column ``i`` the linear-first wrench (force, moment about
        the frame origin) of a unit force along ``n_i`` through ``p_i``.
    """
    P, N = _points_normals(points, normals)
    return np.concatenate([N, np.cross(P, N)], axis=1).T  # (6, K)


def contact_spaces(points, normals, tol: float = DEFAULT_TOL) -> ContactSpaces:
    """Wrench space, twist space and rank of a set of frictionless point contacts.

    SVD of the normalised wrench matrix (moments about the points' centroid,
    divided by their RMS spread; module doc), rank ``r = #{s_j > tol * s_max}``.
    No contacts (``K = 0``): ``r = 0`` and the twist space is all of R^6.

    Args:
        points: ``(K, 3)`` contact points (K may be 0).
        normals: ``(K, 3)`` contact normals (normalised here).
        tol: relative tolerance on the singular values, in (0, 1).

    Returns:
        A :class:`ContactSpaces` with ``W (6, r)``, ``T (6, 6 - r)``, both
        orthonormal in the input's coordinates, and ``T.T @ W = 0``.
    """
    tol = _check_tol(tol)
    P, N = _points_normals(points, normals)
    K = P.shape[0]
    if K == 0:
        return ContactSpaces(
            W=np.zeros((6, 0)),
            T=np.eye(6),
            rank=0,
            singular_values=np.zeros(0),
            length_scale=0.0,
            centroid=np.zeros(3),
        )
    c, L, Nw = _normaliser(P, tol)
    if L > 0.0:
        W_n = np.concatenate([N, np.cross(P - c, N) / L], axis=1).T  # (6, K) = Nw @ contact_wrenches(P, N)
    else:
        W_n = np.concatenate([N, np.zeros_like(N)], axis=1).T
    U, s, _ = np.linalg.svd(W_n, full_matrices=True)  # U (6, 6), s (min(6, K),)
    r = int(np.count_nonzero(s > tol * s[0]))
    # Wrench space: span{w_i} = Nw^-1 span(U[:, :r]); twist space: Nw^T U[:, r:]
    # (reciprocal to it, since t @ w = (Nw^-T t) @ (Nw w)).
    W_basis = _orthonormal(np.linalg.solve(Nw, U[:, :r]))
    T_basis = _orthonormal(Nw.T @ U[:, r:])
    return ContactSpaces(
        W=W_basis, T=T_basis, rank=r, singular_values=s, length_scale=L, centroid=c
    )


def wrench_space(points, normals, tol: float = DEFAULT_TOL) -> np.ndarray:
    """Orthonormal basis ``(6, r)`` of the span of the contact wrenches (see :func:`contact_spaces`)."""
    return contact_spaces(points, normals, tol).W


def twist_space(points, normals, tol: float = DEFAULT_TOL) -> np.ndarray:
    """Orthonormal basis ``(6, n)`` of the twists reciprocal to every contact wrench.

    ``n = 6 - rank = T.shape[1]`` is the number of free directions; use
    :func:`contact_spaces` for the rank, the singular values and both bases at once.
    """
    return contact_spaces(points, normals, tol).T


def _check_T(T) -> np.ndarray:
    T = np.asarray(T, dtype=float)
    if T.ndim != 2 or T.shape[0] != 6 or T.shape[1] > 6:
        raise ValueError(f"T must have shape (6, n) with n <= 6, got {T.shape}")
    if not np.all(np.isfinite(T)):
        raise ValueError("T must be finite")
    return T


def _check_M(M) -> np.ndarray:
    M = np.asarray(M, dtype=float)
    if M.shape != (6, 6):
        raise ValueError(f"M must have shape (6, 6), got {M.shape}")
    if not np.all(np.isfinite(M)):
        raise ValueError("M must be finite")
    scale = float(np.max(np.abs(M)))
    if scale == 0.0 or not np.allclose(M, M.T, rtol=0.0, atol=1e-10 * scale):
        raise ValueError("M must be a symmetric positive-definite (6, 6) matrix (it is not symmetric)")
    try:
        np.linalg.cholesky(0.5 * (M + M.T))
    except np.linalg.LinAlgError:
        raise ValueError(
            "M must be a symmetric positive-definite (6, 6) matrix (it is not positive definite)") from None
    return 0.5 * (M + M.T)


def twist_filter(T, M=None) -> np.ndarray:
    """Projector ``P = T T^#`` onto the twist space ``span(T)``. -> ``(6, 6)``.

    - ``M is None``: the orthogonal projector ``T T^+`` (Moore-Penrose inverse;
      ``T`` need not have full column rank). It depends on the unit of length
      and on the frame's origin, because the Euclidean metric on (v, w) mixes
      m/s with rad/s.
    - ``M`` given: the M-weighted projector ``T (T^T M T)^-1 T^T M``, with
      ``T^# = (T^T M T)^-1 T^T M`` the weighted generalised inverse of
      Publication 3, eq. 24 (dissertation footnote 58; Doty, Melchiorri and
      Bonivento 1993 [DMB93], eqs. 38 and 83, the *kinetic energy metric*).
      ``M`` is the 6x6 symmetric positive-definite mass matrix of the
      environment part, expressed in the same frame as ``T`` (D in Publication
      3) and for linear-first twists, so that its kinetic energy is
      ``0.5 * t @ M @ t``. ``P t`` is then the twist in ``span(T)`` nearest to
      ``t`` in kinetic energy, and the remainder ``(I - P) t`` is
      M-orthogonal to the twist space: ``((I - P) t)^T M (P t') = 0``. This
      projector is frame- and unit-covariant: with ``t_C = Ad t_D`` and
      ``M_C = Ad^-T M_D Ad^-1`` it becomes ``Ad P Ad^-1``. ``T`` must have full
      column rank (e.g. from :func:`twist_space`).

    The constraint-based propagation uses the complement, the paper's twist
    filter ``C = I - T T^#`` (eq. 23), which keeps only the part of the robot's
    twist that violates the contacts; see :func:`constraint_filter`.

    Args:
        T: ``(6, n)`` basis of the twist space (``n = 0``: ``P = 0``).
        M: optional ``(6, 6)`` symmetric positive-definite weighting matrix.
    """
    T = _check_T(T)
    n = T.shape[1]
    if M is not None:
        M = _check_M(M)
    if n == 0:
        return np.zeros((6, 6))
    if M is None:
        return T @ np.linalg.pinv(T)
    G = T.T @ M @ T  # (n, n), SPD iff T has full column rank
    try:
        Lc = np.linalg.cholesky(G)
    except np.linalg.LinAlgError:
        raise ValueError("T must have full column rank for the M-weighted twist filter") from None
    if np.min(np.abs(np.diag(Lc))) ** 2 <= 1e-14 * np.max(np.abs(np.diag(Lc))) ** 2:
        raise ValueError("T must have full column rank for the M-weighted twist filter")
    T_pinv = np.linalg.solve(G, T.T @ M)  # (n, 6) = T^#
    return T @ T_pinv


def constraint_filter(T, M=None) -> np.ndarray:
    """Publication 3's twist filter ``C = I - T T^#`` (eq. 23). -> ``(6, 6)``.

    Applied to the robot's twist in D it keeps only the motion that violates the
    contacts, which eq. 25 scales into the compensation motion of a particle.
    ``T^#`` as in :func:`twist_filter` (with ``M``: eq. 24, kinetic-energy metric).
    """
    return np.eye(6) - twist_filter(T, M)


# ---------------------------------------------------------------- many contact sets at once


@dataclass(frozen=True)
class ContactSpacesBatch:
    """Twist and wrench spaces of ``S`` contact sets (see :func:`contact_spaces_batch`).

    Attributes:
        basis: ``(S, 6, 6)`` orthonormal; for set ``i`` its first ``dim[i]``
            columns span the twist space and the remaining ``rank[i]`` the
            wrench space (the two are Euclidean-orthogonal complements, by
            reciprocity).
        rank: ``(S,)`` int, as :attr:`ContactSpaces.rank`.
        singular_values: ``(S, 6)`` descending, as
            :attr:`ContactSpaces.singular_values` padded with zeros where a set
            has fewer than 6 contacts.
        length_scale: ``(S,)``, centroid: ``(S, 3)``, as in :class:`ContactSpaces`.
    """

    basis: np.ndarray  # (S, 6, 6)
    rank: np.ndarray  # (S,)
    singular_values: np.ndarray  # (S, 6)
    length_scale: np.ndarray  # (S,)
    centroid: np.ndarray  # (S, 3)

    @property
    def dim(self) -> np.ndarray:
        """``(S,)`` dimensions of the twist spaces, ``6 - rank``."""
        return 6 - self.rank

    def T(self, i: int) -> np.ndarray:
        """``(6, dim[i])`` orthonormal twist-space basis of set ``i``."""
        return self.basis[i, :, : 6 - int(self.rank[i])]

    def W(self, i: int) -> np.ndarray:
        """``(6, rank[i])`` orthonormal wrench-space basis of set ``i``."""
        return self.basis[i, :, 6 - int(self.rank[i]) :]

    def constraint_filter(self, M=None) -> np.ndarray:
        """``(S, 6, 6)`` twist filters ``C = I - T T^#`` (eq. 23); see :func:`constraint_filter_batch`."""
        return constraint_filter_batch(self.basis, self.dim, M)


def _check_offsets(offsets, K: int) -> np.ndarray:
    off = np.asarray(offsets)
    if off.ndim != 1 or off.size < 1 or not np.issubdtype(off.dtype, np.integer):
        raise ValueError(f"offsets must be a 1-D integer array (S + 1,), got {off.dtype} {off.shape}")
    off = off.astype(np.int64)
    if off[0] != 0 or off[-1] != K or np.any(np.diff(off) < 0):
        raise ValueError(f"offsets must rise from 0 to the number of contacts {K}, got {off[0]}..{off[-1]}")
    return off


def contact_spaces_batch(points, normals, offsets, tol: float = DEFAULT_TOL) -> ContactSpacesBatch:
    """:func:`contact_spaces` of ``S`` contact sets at once, without a Python loop over the sets.

    Set ``i`` is ``points[offsets[i]:offsets[i + 1]]`` with its normals (it
    may be empty). Same normalisation (centroid, RMS length scale, coincident
    points) and the same rank rule ``s_j > tol * s_max`` as
    :func:`contact_spaces`, but the singular values and left singular vectors
    of the normalised ``(6, K_i)`` wrench matrix ``W_n`` come from the
    eigen-decomposition of the ``6 x 6`` matrix ``W_n W_n^T`` (eigenvalues
    ``s^2``), batched with ``np.linalg.eigh``; the twist basis is
    ``Nw^T U[:, r:]`` orthonormalised, as there (one batched QR of
    ``Nw^T U`` also gives the wrench basis, its orthogonal complement).

    Squaring halves the digits of the small singular values, so a set whose
    decision could go the other way by rounding (an ``s_j^2`` within the
    rounding bound of ``(tol s_max)^2``, or a length scale within 1e-9 of the
    coincident-point floor) is decided by :func:`contact_spaces` itself: the
    ranks are those of :func:`contact_spaces`, set by set, and the spaces the
    same up to rounding. With ``tol`` well above 1e-7 such sets are rare.

    Args:
        points: ``(K, 3)`` all sets' contact points, set after set.
        normals: ``(K, 3)`` their normals (normalised here).
        offsets: ``(S + 1,)`` integers from 0 to K, non-decreasing.
        tol: relative tolerance on the singular values, in (0, 1).
    """
    tol = _check_tol(tol)
    P, N = _points_normals(points, normals)
    N_in = np.asarray(normals, dtype=float).reshape(N.shape)  # as given, for contact_spaces (below)
    K = P.shape[0]
    off = _check_offsets(offsets, K)
    counts = np.diff(off)  # (S,)
    nonempty = counts > 0
    c, L, maxabs, floor, G = kernels.wrench_grams(P, N, off, tol, _NOISE_MARGIN)  # W_n W_n^T per set, (S, 6, 6)
    coincident = (L <= floor) | (L == 0.0)  # as the kernel decided
    borderline = nonempty & (np.abs(L - floor) <= 1e-9 * floor)
    L = np.where(coincident, 0.0, L)
    inv_L = np.where(coincident, 0.0, 1.0 / np.where(coincident, 1.0, L))
    lam, V = np.linalg.eigh(G)  # ascending (S, 6), (S, 6, 6)
    lam = lam[:, ::-1].copy()  # descending, as the singular values
    lam[np.arange(6)[None, :] >= counts[:, None]] = 0.0  # a set of K_i < 6 contacts has K_i singular values
    lam = np.maximum(lam, 0.0)
    s = np.sqrt(lam)
    s_max = s[:, 0]
    thr = tol * s_max
    rank = np.count_nonzero(s > thr[:, None], axis=1)
    # Which decisions rounding could flip: the SVD's and the moments' rounding (centroid, cross products)
    # bound |s_j - s_j_true| by ds; forming and decomposing G bound |lam_j - s_j_true^2| by dl.
    eps = np.finfo(float).eps
    ds = 16.0 * eps * (s_max + np.sqrt(counts) * (1.0 + maxabs * inv_L))
    dl = 2.0 * thr * ds + ds * ds + 64.0 * (counts + 6) * eps * lam[:, 0]
    near = np.abs(lam - (thr * thr)[:, None]) <= dl[:, None]
    near[np.arange(6)[None, :] >= counts[:, None]] = False
    redo = np.flatnonzero(nonempty & (borderline | near.any(axis=1)))
    # Twist space Nw^T U[:, r:] first, then the rest, orthonormalised column after column.
    U = V  # columns ascending in s: the twist-space directions U[:, r:] of contact_spaces first
    sN = np.where(coincident, 1.0, inv_L)[:, None, None]  # the 1 / L of Nw (1 for coincident points)
    B = U.copy()  # Nw^T U, Nw^T (u, u') = (u + c x u' / L, u' / L)
    B[:, :3, :] += sN * np.cross(c[:, None, :], U[:, 3:, :].transpose(0, 2, 1)).transpose(0, 2, 1)
    B[:, 3:, :] *= sN
    Q, _ = np.linalg.qr(B)  # (S, 6, 6)
    Q[~nonempty] = np.eye(6)
    rank[~nonempty] = 0
    s[~nonempty] = 0.0
    for i in redo:  # decided exactly as contact_spaces decides
        sp = contact_spaces(P[off[i]:off[i + 1]], N_in[off[i]:off[i + 1]], tol)
        Q[i] = np.concatenate([sp.T, sp.W], axis=1)
        rank[i] = sp.rank
        s[i] = 0.0
        s[i, : sp.singular_values.size] = sp.singular_values
        L[i] = sp.length_scale
        c[i] = sp.centroid
    return ContactSpacesBatch(basis=Q, rank=rank, singular_values=s, length_scale=L, centroid=c)


def constraint_filter_batch(basis, dim, M=None) -> np.ndarray:
    """Twist filters ``C = I - T (T^T M T)^-1 T^T M`` (eq. 23-24) of many twist spaces. -> ``(S, 6, 6)``.

    Args:
        basis: ``(S, 6, 6)`` whose first ``dim[i]`` columns are an orthonormal
            basis of twist space ``i`` (e.g. :attr:`ContactSpacesBatch.basis`).
        dim: ``(S,)`` dimensions of the twist spaces (0..6).
        M: ``(6, 6)`` or ``(S, 6, 6)`` symmetric positive-definite weights
            (as in :func:`twist_filter`); None: the Euclidean ``I``.
    """
    Q = np.asarray(basis, dtype=float)
    if Q.ndim != 3 or Q.shape[1:] != (6, 6):
        raise ValueError(f"basis must have shape (S, 6, 6), got {Q.shape}")
    S = Q.shape[0]
    dim = np.asarray(dim)
    if dim.shape != (S,) or np.any(dim < 0) or np.any(dim > 6):
        raise ValueError(f"dim must have shape ({S},) with values in 0..6")
    M = np.eye(6) if M is None else np.asarray(M, dtype=float)
    if M.shape not in ((6, 6), (S, 6, 6)) or not np.all(np.isfinite(M)):
        raise ValueError(f"M must be a finite (6, 6) or ({S}, 6, 6) matrix, got {M.shape}")
    keep = np.arange(6)[None, :] < dim[:, None]  # (S, 6) the twist-space columns
    T = Q * keep[:, None, :]  # (S, 6, 6), other columns zero
    TtM = T.transpose(0, 2, 1) @ M  # (S, 6, 6), rows of the other columns zero
    G = TtM @ T + np.eye(6) * (~keep)[:, None, :]  # T^T M T, identity on the other columns
    return np.eye(6) - T @ np.linalg.solve(G, TtM)
