"""Plain-numpy reference of the contact kernels, without culling. Used only by the tests.

Written from the definitions (module doc of `model`), not from the kernels:
every shell point is looked up at every pose.
"""

from __future__ import annotations

import numpy as np


def sdf(values, origin, spacing, points_C) -> np.ndarray:
    """Trilinear signed distance (...,) at points (..., 3); outside the grid: value at the nearest grid point
    of the box minus the distance to it."""
    values = np.asarray(values, dtype=np.float64)
    shape = np.array(values.shape)
    g = (np.asarray(points_C, dtype=np.float64) - origin) / spacing
    c = np.clip(g, 0.0, shape - 1.0)
    i = np.minimum(np.floor(c).astype(np.int64), shape - 2)
    f = c - i
    out = np.zeros(g.shape[:-1])
    for corner in np.ndindex(2, 2, 2):
        w = np.prod(np.where(np.array(corner) == 1, f, 1.0 - f), axis=-1)
        out += w * values[i[..., 0] + corner[0], i[..., 1] + corner[1], i[..., 2] + corner[2]]
    return out - spacing * np.linalg.norm(g - c, axis=-1)


def query(H_CD, values, origin, spacing, points, normals, stiffness, deepest_tol, application="deepest"):
    """(distance (N,), wrench (N, 6), Q (N, 3)) for poses (N, 4, 4), all points looked up; Q the deepest point,
    or with application "pressure" in contact the penetration-weighted centroid of the penetrating points."""
    H = np.asarray(H_CD, dtype=np.float64)
    points_C = np.einsum("nij,pj->npi", H[:, :3, :3], points) + H[:, None, :3, 3]  # (N, P, 3)
    phi = sdf(values, origin, spacing, points_C)  # (N, P)
    d = phi.max(axis=1)
    near = phi >= d[:, None] - deepest_tol
    Q = (near[:, :, None] * points[None]).sum(axis=1) / near.sum(axis=1)[:, None]
    w = np.clip(phi, 0.0, None)
    if application == "pressure":
        sw = w.sum(axis=1)
        centre = (w[:, :, None] * points[None]).sum(axis=1) / np.where(sw > 0, sw, 1.0)[:, None]
        Q = np.where(((d > 0) & (sw > 0))[:, None], centre, Q)
    F_P = -(w[:, :, None] * normals[None]).sum(axis=1)  # (N, 3)
    norm = np.linalg.norm(F_P, axis=1)
    ok = (d > 0) & (norm > 0)
    f = np.where(ok[:, None], stiffness * d[:, None] * F_P / np.where(ok, norm, 1.0)[:, None], 0.0)
    return d, np.concatenate([f, np.cross(Q, f)], axis=1), Q


def contact_set(H_CD, values, origin, spacing, points, normals, band):
    """(points_D, normals_D, depth) of the shell points with depth > -band at one pose (4, 4)."""
    H = np.asarray(H_CD, dtype=np.float64)
    phi = sdf(values, origin, spacing, points @ H[:3, :3].T + H[:3, 3])
    sel = phi > -band
    return points[sel], normals[sel], phi[sel]


def first_bad_pose(H, tol):
    """(index, why) of the first non-rigid pose (why 1: NaN/inf, 2: not rigid), (-1, 0) if none."""
    H = np.asarray(H, dtype=np.float64)
    with np.errstate(invalid="ignore"):
        R = H[:, :3, :3]
        nonfinite = ~np.isfinite(H).all(axis=(1, 2))
        ortho = np.abs(np.swapaxes(R, 1, 2) @ R - np.eye(3)).max(axis=(1, 2)) <= tol
        bottom = np.abs(H[:, 3] - [0.0, 0.0, 0.0, 1.0]).max(axis=1) <= tol
        bad = nonfinite | ~(ortho & bottom & (np.linalg.det(np.nan_to_num(R)) > 0))
    if not bad.any():
        return -1, 0
    i = int(np.argmax(bad))
    return i, 1 if nonfinite[i] else 2


def poisson_thin(candidates, radius):
    """Indices of the candidates kept by greedy thinning in order (each >= radius from all kept before it)."""
    from scipy.spatial import cKDTree

    c = np.asarray(candidates, dtype=np.float64)
    neighbours = cKDTree(c).query_ball_point(c, radius * (1 - 1e-12))
    kept = np.zeros(len(c), dtype=bool)
    for j in range(len(c)):
        if not any(kept[q] for q in neighbours[j] if q != j):
            kept[j] = True
    return np.flatnonzero(kept)


def classify(H_CD, values, origin, spacing, points, d_t):
    """State (N,) of eq. 3.19 (0 FREE: d < 0, 1 CONTACT: 0 <= d <= d_t, 2 INVALID: d > d_t) from every point's
    distance, d the largest; poses in chunks (the (N, P, 3) points of all poses at once would not fit)."""
    H = np.asarray(H_CD, dtype=np.float64)
    d = np.empty(len(H))
    for i in range(0, len(H), 64):
        Hc = H[i:i + 64]
        points_C = np.einsum("nij,pj->npi", Hc[:, :3, :3], points) + Hc[:, None, :3, 3]
        d[i:i + 64] = sdf(values, origin, spacing, points_C).max(axis=1)
    return np.where(d < 0, 0, np.where(d <= d_t, 1, 2)).astype(np.int8)
