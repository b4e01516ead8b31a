"""Compiled kernels of the contact model (numba). Arrays in, arrays out.

The arrays travel in named tuples (`typing.NamedTuple`: numba takes them as
arguments, and caches the kernels compiled for them), built once with the
objects they describe: `Grid` (the voxel map, `VoxelMap.kernel_grid`),
`Shell` (the point shell and its leaves) and `Clusters` (the clusters of
leaves and their representatives) of a `ContactModel`, and `QueryParams`
(its contact law and tolerances).

Precision: the voxel grid is float32 (4 bytes a grid point; the distances it
holds are accurate to ~1e-8 m, far below a voxel); everything else is float64
(points, poses, interpolation weights, sums): scalar float64 costs the same as
float32 here, and the float32 interpolation is only 5 % faster. With
`fastmath` the kernels reorder sums; they agree with the plain-numpy
reference (`reference.py`) to ~1e-11 m, and the tests allow 1e-9 m.

Grid: `Grid.values` is the voxel map's values flattened (C order, shape n0 x
n1 x n2), spacing h, `origin` its first point; a pose maps D's points straight
to grid coordinates (voxels), g = (R p + t - origin) / h.

Culling, two levels: the shell points are stored leaf by leaf (a few points
each) and the leaves cluster by cluster. Each leaf and cluster has a centre c,
a radius r (every point within r of c) and a slack such that no point of it
can have an interpolated distance above `phi(c) + slack + min(out(c), r)`
(see `model.cluster_slack`; out(c) is c's distance outside the grid). A query
looks at a cluster's leaves only if the cluster's bound can still matter, and
at a leaf's points only if the leaf's bound can. Culled points are proven not
to change distance, wrench or deepest point (see `_query_one`).

`classify` answers the state alone (eq. 3.19) with the same lookups and
bounds, in another order and with early exit (see `_classify_one`).

Signed distances are positive INSIDE the environment solid (penetration
positive), the dissertation's convention.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
from numba import njit, prange

FREE = 0  # the states of eq. 3.19, as `model.ContactState`
CONTACT = 1
INVALID = 2
N_HINTS = 8  # points `classify` tries first: those that decided the last poses it found INVALID late


class Grid(NamedTuple):
    """The voxel map of C: values[(i * n1 + j) * n2 + k] is the signed distance at origin + spacing * (i, j, k)."""

    values: np.ndarray  # (n0 n1 n2,) float32 m, positive inside C
    n0: int  # grid points per axis (three scalars: numba cannot pass a tuple inside a named tuple to a prange body)
    n1: int
    n2: int
    origin: np.ndarray  # (3,) m, frame C
    spacing: float  # m


class Shell(NamedTuple):
    """The point shell of D, sorted by leaf: leaf l holds points[leaf_start[l]:leaf_start[l + 1]], all within
    leaf_radii[l] of leaf_centres[l]; leaf_slack[l] bounds how far above phi(centre) their values reach."""

    points: np.ndarray  # (P, 3) m, frame D
    normals: np.ndarray  # (P, 3) unit, outward
    leaf_start: np.ndarray  # (L + 1,) int64
    leaf_centres: np.ndarray  # (L, 3) m
    leaf_radii: np.ndarray  # (L,) m
    leaf_slack: np.ndarray  # (L,) m


class Clusters(NamedTuple):
    """The clusters of the shell's leaves: cluster k holds the leaves leaves[k]:leaves[k + 1], all its points
    within radii[k] of centres[k] (bound slack[k]) and within rep_radii[k] of the shell point rep_points[k]
    (bound rep_slack[k]; `classify`'s representatives)."""

    leaves: np.ndarray  # (K + 1,) int64
    centres: np.ndarray  # (K, 3) m
    radii: np.ndarray  # (K,) m
    slack: np.ndarray  # (K,) m
    rep_points: np.ndarray  # (K, 3) m
    rep_radii: np.ndarray  # (K,) m
    rep_slack: np.ndarray  # (K,) m


class QueryParams(NamedTuple):
    """The contact law and tolerances of `query` (see `_query_one`)."""

    stiffness: float  # N/m, k_C of eq. 3.18
    cull_margin: float  # m
    deepest_tol: float  # m
    pressure: bool  # the force acts at the pressure centre instead of the deepest point
    d_t: float  # m, the invalid depth of eq. 3.19


class QueryOut(NamedTuple):
    """`query`'s results for N poses (see `query`)."""

    distance: np.ndarray  # (N,) m
    wrench: np.ndarray  # (N, 6) (f, m) in D
    deepest: np.ndarray  # (N, 3) m in D
    state: np.ndarray  # (N,) int8
    evaluated: np.ndarray  # (N,) int32
    support: np.ndarray  # (N, 6) m^2


class _QueryScratch(NamedTuple):
    cl_bound: np.ndarray  # (K,) the clusters' bounds
    visited: np.ndarray  # (K,) int64, the clusters looked into
    leaf_max: np.ndarray  # (L,) the largest value of each leaf looked into
    phi: np.ndarray  # (P,) the values of the points looked up


class _ClassifyScratch(NamedTuple):
    order: np.ndarray  # (K,) int64, phase-1 order of the clusters
    hint: np.ndarray  # (N_HINTS,) int64, phase-0 points (-1: none)
    cl_bound: np.ndarray  # (K,) the clusters' bounds
    todo: np.ndarray  # (K,) int64, phase-2 clusters


# ---------------------------------------------------------------- grid lookup


@njit(inline="always", fastmath=True, cache=True)
def _lerp(values, s0, s1, g0, g1, g2):
    """Trilinear interpolation of `Grid.values` (strides s0, s1) at grid coordinates g known to lie in
    [0, n - 1) on every axis."""
    i0 = int(g0)
    i1 = int(g1)
    i2 = int(g2)
    f0 = g0 - i0
    f1 = g1 - i1
    f2 = g2 - i2
    k = i0 * s0 + i1 * s1 + i2
    a = values[k] + f2 * (values[k + 1] - values[k])
    b = values[k + s1] + f2 * (values[k + s1 + 1] - values[k + s1])
    c = values[k + s0] + f2 * (values[k + s0 + 1] - values[k + s0])
    d = values[k + s0 + s1] + f2 * (values[k + s0 + s1 + 1] - values[k + s0 + s1])
    ab = a + f1 * (b - a)
    cd = c + f1 * (d - c)
    return ab + f0 * (cd - ab)


@njit(inline="always", fastmath=True, cache=True)
def _phi(grid, g0, g1, g2):
    """(phi, out) at grid coordinates g anywhere; out = distance (m) of the point outside the grid box.

    Outside the grid: the value at the nearest point of the grid box minus
    the distance to it. The field stays continuous, and below -pad (the
    boundary values) everywhere outside, a bound on the true distance.
    """
    values, n0, n1, n2, h = grid.values, grid.n0, grid.n1, grid.n2, grid.spacing
    c0 = min(max(g0, 0.0), n0 - 1.0)
    c1 = min(max(g1, 0.0), n1 - 1.0)
    c2 = min(max(g2, 0.0), n2 - 1.0)
    i0 = min(int(c0), n0 - 2)
    i1 = min(int(c1), n1 - 2)
    i2 = min(int(c2), n2 - 2)
    s1 = n2
    s0 = n1 * n2
    k = i0 * s0 + i1 * s1 + i2
    f0 = c0 - i0
    f1 = c1 - i1
    f2 = c2 - i2
    a = values[k] + f2 * (values[k + 1] - values[k])
    b = values[k + s1] + f2 * (values[k + s1 + 1] - values[k + s1])
    c = values[k + s0] + f2 * (values[k + s0 + 1] - values[k + s0])
    d = values[k + s0 + s1] + f2 * (values[k + s0 + s1 + 1] - values[k + s0 + s1])
    ab = a + f1 * (b - a)
    cd = c + f1 * (d - c)
    e0 = g0 - c0
    e1 = g1 - c1
    e2 = g2 - c2
    out = h * math.sqrt(e0 * e0 + e1 * e1 + e2 * e2)
    return ab + f0 * (cd - ab) - out, out


@njit(inline="always", fastmath=True, cache=True)
def _grid_map(H, grid):
    """The affine map of a pose H_CD from D's coordinates to C's grid coordinates (in voxels), row by row."""
    origin = grid.origin
    ih = 1.0 / grid.spacing
    return (H[0, 0] * ih, H[0, 1] * ih, H[0, 2] * ih, (H[0, 3] - origin[0]) * ih,
            H[1, 0] * ih, H[1, 1] * ih, H[1, 2] * ih, (H[1, 3] - origin[1]) * ih,
            H[2, 0] * ih, H[2, 1] * ih, H[2, 2] * ih, (H[2, 3] - origin[2]) * ih)


@njit(inline="always", cache=True)
def _grid_limits(grid):
    """Strides (s0, s1) of the flattened grid and the last cell index per axis, less a rounding margin."""
    n0, n1, n2 = grid.n0, grid.n1, grid.n2
    return n1 * n2, n2, n0 - 1.0 - 1e-6, n1 - 1.0 - 1e-6, n2 - 1.0 - 1e-6


@njit(parallel=True, fastmath=True, cache=True)
def sdf_at_points(grid, points):
    """Interpolated signed distance (M,) of a `Grid` at points (M, 3) given in the grid's frame."""
    # the fields enter the prange body, not the tuple: a tuple there changes the loop's compiled arithmetic
    # (rounding, ~1e-18 m)
    values, n0, n1, n2, origin, spacing = grid
    ih = 1.0 / spacing
    out = np.empty(points.shape[0])
    for j in prange(points.shape[0]):
        out[j] = _phi(Grid(values, n0, n1, n2, origin, spacing), (points[j, 0] - origin[0]) * ih,
                      (points[j, 1] - origin[1]) * ih, (points[j, 2] - origin[2]) * ih)[0]
    return out


# ---------------------------------------------------------------- input checks


@njit(fastmath=False, cache=True)
def first_bad_pose(H, tol):
    """Index of the first pose in H (N, 4, 4) that is not rigid, and why (1: NaN/inf, 2: not rigid); (-1, 0) if none.

    Rigid: |R^T R - I| <= tol entrywise, det R > 0, last row (0 0 0 1) within tol.
    """
    for i in range(H.shape[0]):
        for a in range(4):
            for b in range(4):
                if not math.isfinite(H[i, a, b]):
                    return i, 1
        for a in range(3):
            for b in range(3):
                dot = H[i, 0, a] * H[i, 0, b] + H[i, 1, a] * H[i, 1, b] + H[i, 2, a] * H[i, 2, b]
                if abs(dot - (1.0 if a == b else 0.0)) > tol:
                    return i, 2
        det = (H[i, 0, 0] * (H[i, 1, 1] * H[i, 2, 2] - H[i, 1, 2] * H[i, 2, 1])
               - H[i, 0, 1] * (H[i, 1, 0] * H[i, 2, 2] - H[i, 1, 2] * H[i, 2, 0])
               + H[i, 0, 2] * (H[i, 1, 0] * H[i, 2, 1] - H[i, 1, 1] * H[i, 2, 0]))
        if det <= 0.0 or abs(H[i, 3, 0]) > tol or abs(H[i, 3, 1]) > tol or abs(H[i, 3, 2]) > tol \
                or abs(H[i, 3, 3] - 1.0) > tol:
            return i, 2
    return -1, 0


# ---------------------------------------------------------------- one pose


@njit(fastmath=True, cache=True)
def _query_one(H, grid, shell, clusters, params, scratch, support):
    """(d, fx, fy, fz, qx, qy, qz, n_evaluated) for one pose H_CD (4, 4) (`Grid`, `Shell`, `Clusters`,
    `QueryParams`; scratch a `_QueryScratch`). support (6,): written with the penetration-weighted covariance
    (xx, xy, xz, yy, yz, zz, m^2 in D) of the penetrating points about their pressure centre, the spread of the
    region that holds D up (zero when free).

    Q is the deepest point, or with `pressure` (in contact) the penetration-weighted centroid of the
    penetrating points: every point with phi >= 0 is looked up either way (see below), so both are exact.

    Which leaves and clusters may be skipped: with dmax the deepest value
    found so far, one whose bound is below
        thr = max(-cull_margin, min(0, dmax - deepest_tol))
    has only points with phi < 0 (no share in the force sum) and phi < dmax -
    deepest_tol (no share in the maximum nor in the deepest point). So the
    result is exact whenever the true maximum is >= -cull_margin. Otherwise
    the reported distance is the larger of the best value looked up and the
    best skipped bound: an upper bound on the true one, below -cull_margin.
    """
    values = grid.values
    points, normals, leaf_start, leaf_c, leaf_r, leaf_s = shell
    cl_leaf, cl_c, cl_r, cl_s = clusters.leaves, clusters.centres, clusters.radii, clusters.slack
    stiffness, pressure = params.stiffness, params.pressure
    cull_margin, deepest_tol = params.cull_margin, params.deepest_tol
    cl_bound, visited, leaf_max, phi = scratch
    ih = 1.0 / grid.spacing  # radii in voxels below
    for c in range(6):
        support[c] = 0.0
    a00, a01, a02, b0, a10, a11, a12, b1, a20, a21, a22, b2 = _grid_map(H, grid)
    s0, s1, lim0, lim1, lim2 = _grid_limits(grid)
    n_cl = cl_c.shape[0]
    best = -np.inf
    k_best = 0
    for k in range(n_cl):
        x, y, z = cl_c[k, 0], cl_c[k, 1], cl_c[k, 2]
        v, out = _phi(grid, a00 * x + a01 * y + a02 * z + b0, a10 * x + a11 * y + a12 * z + b1,
                      a20 * x + a21 * y + a22 * z + b2)
        bnd = v + cl_s[k] + min(out, cl_r[k])
        cl_bound[k] = bnd
        if bnd > best:
            best = bnd
            k_best = k
    if best < -cull_margin:  # nothing near: every point is farther than the margin
        return best, 0.0, 0.0, 0.0, cl_c[k_best, 0], cl_c[k_best, 1], cl_c[k_best, 2], 0

    dmax = -np.inf
    fx = 0.0
    fy = 0.0
    fz = 0.0
    cx = 0.0  # penetration-weighted sums of the points, for the pressure centre
    cy = 0.0
    cz = 0.0
    sw = 0.0
    sxx = 0.0  # ... and of their products, for the support's covariance
    sxy = 0.0
    sxz = 0.0
    syy = 0.0
    syz = 0.0
    szz = 0.0
    skipped = -np.inf
    n_eval = 0
    n_vis = 0
    for kk in range(-1, n_cl):  # the most promising cluster first, so that dmax (and thr) rise early
        k = k_best if kk < 0 else kk
        if kk >= 0 and k == k_best:
            continue
        thr = max(-cull_margin, min(0.0, dmax - deepest_tol))
        if cl_bound[k] < thr:
            skipped = max(skipped, cl_bound[k])
            continue
        visited[n_vis] = k
        n_vis += 1
        x, y, z = cl_c[k, 0], cl_c[k, 1], cl_c[k, 2]
        rv = cl_r[k] * ih
        g0 = a00 * x + a01 * y + a02 * z + b0
        g1 = a10 * x + a11 * y + a12 * z + b1
        g2 = a20 * x + a21 * y + a22 * z + b2
        cl_inside = (g0 - rv > 0.0 and g1 - rv > 0.0 and g2 - rv > 0.0
                     and g0 + rv < lim0 and g1 + rv < lim1 and g2 + rv < lim2)
        for leaf in range(cl_leaf[k], cl_leaf[k + 1]):
            x, y, z = leaf_c[leaf, 0], leaf_c[leaf, 1], leaf_c[leaf, 2]
            g0 = a00 * x + a01 * y + a02 * z + b0
            g1 = a10 * x + a11 * y + a12 * z + b1
            g2 = a20 * x + a21 * y + a22 * z + b2
            if cl_inside:  # the whole cluster lies in the grid: no clamping (the common case, ~25 % faster)
                bnd = _lerp(values, s0, s1, g0, g1, g2) + leaf_s[leaf]
                inside = True
            else:
                v, out = _phi(grid, g0, g1, g2)
                bnd = v + leaf_s[leaf] + min(out, leaf_r[leaf])
                rv = leaf_r[leaf] * ih
                inside = (g0 - rv > 0.0 and g1 - rv > 0.0 and g2 - rv > 0.0
                          and g0 + rv < lim0 and g1 + rv < lim1 and g2 + rv < lim2)
            thr = max(-cull_margin, min(0.0, dmax - deepest_tol))
            if bnd < thr:
                leaf_max[leaf] = -np.inf
                skipped = max(skipped, bnd)
                continue
            m = -np.inf
            for j in range(leaf_start[leaf], leaf_start[leaf + 1]):
                x, y, z = points[j, 0], points[j, 1], points[j, 2]
                p0 = a00 * x + a01 * y + a02 * z + b0
                p1 = a10 * x + a11 * y + a12 * z + b1
                p2 = a20 * x + a21 * y + a22 * z + b2
                if inside:
                    v = _lerp(values, s0, s1, p0, p1, p2)
                else:
                    v = _phi(grid, p0, p1, p2)[0]
                phi[j] = v
                m = max(m, v)
                w = max(v, 0.0)  # eq. 3.18's F_P: penetration-weighted sum of minus D's outward normals
                fx -= w * normals[j, 0]
                fy -= w * normals[j, 1]
                fz -= w * normals[j, 2]
                cx += w * x
                cy += w * y
                cz += w * z
                sw += w
                sxx += w * x * x
                sxy += w * x * y
                sxz += w * x * z
                syy += w * y * y
                syz += w * y * z
                szz += w * z * z
            leaf_max[leaf] = m
            dmax = max(dmax, m)
            n_eval += leaf_start[leaf + 1] - leaf_start[leaf]

    if n_eval == 0:  # every leaf culled: all points farther than the margin
        return skipped, 0.0, 0.0, 0.0, cl_c[k_best, 0], cl_c[k_best, 1], cl_c[k_best, 2], 0
    if dmax > 0.0 and sw > 0.0:
        mx, my, mz = cx / sw, cy / sw, cz / sw
        support[0] = max(sxx / sw - mx * mx, 0.0)
        support[1] = sxy / sw - mx * my
        support[2] = sxz / sw - mx * mz
        support[3] = max(syy / sw - my * my, 0.0)
        support[4] = syz / sw - my * mz
        support[5] = max(szz / sw - mz * mz, 0.0)
    if pressure and dmax > 0.0 and sw > 0.0:
        qx = cx / sw
        qy = cy / sw
        qz = cz / sw
        norm = math.sqrt(fx * fx + fy * fy + fz * fz)
        if norm == 0.0:
            return dmax, 0.0, 0.0, 0.0, qx, qy, qz, n_eval
        s = stiffness * dmax / norm
        return dmax, s * fx, s * fy, s * fz, qx, qy, qz, n_eval

    # deepest point Q: centroid of the points within deepest_tol of the deepest (ties of flat contacts)
    qx = 0.0
    qy = 0.0
    qz = 0.0
    nq = 0
    lim = dmax - deepest_tol
    for v_i in range(n_vis):
        k = visited[v_i]
        for leaf in range(cl_leaf[k], cl_leaf[k + 1]):
            if leaf_max[leaf] >= lim:
                for j in range(leaf_start[leaf], leaf_start[leaf + 1]):
                    if phi[j] >= lim:
                        qx += points[j, 0]
                        qy += points[j, 1]
                        qz += points[j, 2]
                        nq += 1
    qx /= nq
    qy /= nq
    qz /= nq
    if dmax <= 0.0:
        return max(dmax, skipped), 0.0, 0.0, 0.0, qx, qy, qz, n_eval
    norm = math.sqrt(fx * fx + fy * fy + fz * fz)
    if norm == 0.0:  # the normals cancel exactly (a part squeezed symmetrically): no net direction
        return dmax, 0.0, 0.0, 0.0, qx, qy, qz, n_eval
    s = stiffness * dmax / norm  # |f| = k_C * d (eq. 3.18)
    return dmax, s * fx, s * fy, s * fz, qx, qy, qz, n_eval


@njit(cache=True)
def _query_out(n):
    return QueryOut(np.empty(n), np.empty((n, 6)), np.empty((n, 3)), np.empty(n, np.int8), np.empty(n, np.int32),
                    np.empty((n, 6)))


@njit(fastmath=True, cache=True)
def _query_range(lo, hi, H, grid, shell, clusters, params, out):
    """Poses lo:hi of `query`, written to out (a `QueryOut`)."""
    n_cl = clusters.centres.shape[0]
    scratch = _QueryScratch(np.empty(n_cl), np.empty(n_cl, np.int64), np.empty(shell.leaf_centres.shape[0]),
                            np.empty(shell.points.shape[0]))
    dist, wrench, deepest, state, evaluated, support = out
    d_t = params.d_t
    for i in range(lo, hi):
        d, fx, fy, fz, qx, qy, qz, ne = _query_one(H[i], grid, shell, clusters, params, scratch, support[i])
        dist[i] = d
        state[i] = FREE if d < 0.0 else (CONTACT if d <= d_t else INVALID)  # eq. 3.19
        wrench[i, 0] = fx
        wrench[i, 1] = fy
        wrench[i, 2] = fz
        wrench[i, 3] = qy * fz - qz * fy  # m = r_DQ x f
        wrench[i, 4] = qz * fx - qx * fz
        wrench[i, 5] = qx * fy - qy * fx
        deepest[i, 0] = qx
        deepest[i, 1] = qy
        deepest[i, 2] = qz
        evaluated[i] = ne


@njit(fastmath=True, cache=True)
def query_serial(H, grid, shell, clusters, params):
    """`query` on the calling thread (no thread-pool start: for a handful of poses)."""
    out = _query_out(H.shape[0])
    _query_range(0, H.shape[0], H, grid, shell, clusters, params, out)
    return out


@njit(parallel=True, fastmath=True, cache=True)
def query(H, grid, shell, clusters, params, n_chunks):
    """Contact queries for poses H_CD (N, 4, 4), in parallel over poses.

    grid: the voxel map of C (`Grid`). shell: the point shell of D and its
    leaves (`Shell`), clusters: their clusters (`Clusters`). params: the
    contact law (`QueryParams`; pressure: the force acts at the pressure
    centre instead of the deepest point, see `_query_one`; d_t: the invalid
    depth of eq. 3.19). n_chunks: the poses go in this many chunks (a few
    per thread, as query costs vary), each with its own scratch arrays.
    Returns a `QueryOut`: distance (N,), wrench (N, 6) linear-first (f, m)
    in D, deepest (N, 3) in D, state (N,) int8 (eq. 3.19, from the distance;
    here rather than in numpy, where two `where` passes cost more than the
    rest of the wrapper), evaluated (N,) int32 (points looked up), support
    (N, 6) the covariance of the penetrating points about their pressure
    centre (see `_query_one`).
    """
    n = H.shape[0]
    out = _query_out(n)
    dist, wrench, deepest, state, evaluated, support = out  # a named tuple made here cannot enter the prange body
    n_chunks = max(1, min(n, n_chunks))
    for c in prange(n_chunks):
        _query_range(c * n // n_chunks, (c + 1) * n // n_chunks, H, grid, shell, clusters, params,
                     QueryOut(dist, wrench, deepest, state, evaluated, support))
    return out


# ---------------------------------------------------------------- state only (eq. 3.19), with early exit


@njit(inline="always", cache=True)
def _to_front(order, i):
    """Move order[i] to order[0], shifting order[:i] back by one."""
    k = order[i]
    for a in range(i, 0, -1):
        order[a] = order[a - 1]
    order[0] = k


@njit(inline="always", fastmath=True, cache=True)
def _point_phi(grid, limits, g0, g1, g2):
    """A shell point's value at grid coordinates g, bit for bit as `_query_one` computes it (limits: `_grid_limits`).

    `_query_one` picks `_lerp` or `_phi` per leaf; for a point inside the grid
    both do the same arithmetic (the clamps are no-ops, out = 0), so the
    choice per point gives the same value.
    """
    s0, s1, lim0, lim1, lim2 = limits
    if 0.0 < g0 < lim0 and 0.0 < g1 < lim1 and 0.0 < g2 < lim2:
        return _lerp(grid.values, s0, s1, g0, g1, g2), 0.0
    return _phi(grid, g0, g1, g2)


@njit(inline="always", cache=True)
def _matters(bound, contact, d_t):
    """Whether a group with this upper bound can still change the state: hold a point >= 0 (none found yet)
    or > d_t."""
    return bound > d_t or (not contact and bound >= 0.0)


@njit(inline="always", fastmath=True, cache=True)  # a call per pose, passing the tuples' arrays, costs ~1 % here
def _classify_one(H, grid, shell, clusters, d_t, scratch):
    """(state, n_evaluated) of one pose H_CD (4, 4): the state of `_query_one`'s distance, decided early.
    (`Grid`, `Shell`, `Clusters`; scratch a `_ClassifyScratch`.)

    The state depends only on the largest shell-point value M, and only on
    M < 0, 0 <= M <= d_t or M > d_t: INVALID as soon as one point is deeper
    than d_t; CONTACT once one point is >= 0 and no unvisited leaf's bound
    exceeds d_t; FREE once no unvisited leaf's bound reaches 0. (`_query_one`
    reports M exactly whenever M >= -cull_margin, and something below
    -cull_margin < 0 otherwise, so its state is the state of M.) Points are
    looked up with `_query_one`'s arithmetic (`_point_phi`), and the bounds
    are the same kind of bounds, so the two agree on every pose (a tie at
    exactly 0 or d_t could only split them if the compiler rounded one
    lookup differently in the two kernels).

    The search goes where deep points are likely first, because the
    candidates of one batch scatter about one pose and tend to penetrate
    with the same faces; scratch kept across the poses of a chunk carries
    what worked (it changes the work, never the state):

    - phase 0: `hint`, the (up to N_HINTS) points that decided the last
      poses INVALID in phase 2, most recent first;
    - phase 1: one real shell point per cluster, its representative rep_p
      (the point with the smallest largest distance rep_r to the cluster's
      points), in `order`, where the cluster whose representative decided
      the last INVALID moves to the front. One lookup both tests a point
      (deep poses penetrate with whole faces, so some representative is
      usually > d_t) and bounds the cluster: value + rep_s + min(out,
      rep_r), `_query_one`'s bound about another centre;
    - phase 2: the clusters whose bound still matters, largest bound first
      (deepest points first), leaf by leaf, point by point, until the state
      is decided.
    """
    points, leaf_start, leaf_c, leaf_r, leaf_s = (shell.points, shell.leaf_start, shell.leaf_centres,
                                                  shell.leaf_radii, shell.leaf_slack)
    cl_leaf, rep_p, rep_r, rep_s = clusters.leaves, clusters.rep_points, clusters.rep_radii, clusters.rep_slack
    order, hint, cl_bound, todo = scratch
    a00, a01, a02, b0, a10, a11, a12, b1, a20, a21, a22, b2 = _grid_map(H, grid)
    limits = _grid_limits(grid)
    n_cl = rep_r.shape[0]

    contact = False  # a point >= 0 was found
    n_eval = 0
    for i in range(hint.shape[0]):  # phase 0: the points that decided recent poses in phase 2
        j = hint[i]
        if j < 0:
            break
        x, y, z = points[j, 0], points[j, 1], points[j, 2]
        v = _point_phi(grid, limits, a00 * x + a01 * y + a02 * z + b0,
                       a10 * x + a11 * y + a12 * z + b1, a20 * x + a21 * y + a22 * z + b2)[0]
        n_eval += 1
        if v > d_t:
            _to_front(hint, i)
            return INVALID, n_eval
        contact = contact or v >= 0.0

    best = -np.inf
    for kk in range(n_cl):  # phase 1: the representatives
        k = order[kk]
        x, y, z = rep_p[k, 0], rep_p[k, 1], rep_p[k, 2]
        v, out = _point_phi(grid, limits, a00 * x + a01 * y + a02 * z + b0,
                            a10 * x + a11 * y + a12 * z + b1, a20 * x + a21 * y + a22 * z + b2)
        if v > d_t:
            _to_front(order, kk)
            return INVALID, n_eval + kk + 1
        contact = contact or v >= 0.0
        bnd = v + rep_s[k] + min(out, rep_r[k])
        cl_bound[k] = bnd
        best = max(best, bnd)
    n_eval += n_cl
    if best < 0.0:  # every point is below 0
        return FREE, n_eval
    if contact and best <= d_t:  # a point >= 0, none can be > d_t
        return CONTACT, n_eval

    # phase 2: the clusters that matter, largest bound first
    m = 0
    for k in range(n_cl):
        if _matters(cl_bound[k], contact, d_t):
            todo[m] = k
            m += 1
    for a in range(1, m):  # insertion sort, descending (m is small next to the cost of visiting the clusters)
        k = todo[a]
        b = a
        while b > 0 and cl_bound[todo[b - 1]] < cl_bound[k]:
            todo[b] = todo[b - 1]
            b -= 1
        todo[b] = k
    for a in range(m):
        k = todo[a]
        if not _matters(cl_bound[k], contact, d_t):  # a contact found since has raised the bar
            continue
        for leaf in range(cl_leaf[k], cl_leaf[k + 1]):
            x, y, z = leaf_c[leaf, 0], leaf_c[leaf, 1], leaf_c[leaf, 2]
            v, out = _phi(grid, a00 * x + a01 * y + a02 * z + b0, a10 * x + a11 * y + a12 * z + b1,
                          a20 * x + a21 * y + a22 * z + b2)
            if not _matters(v + leaf_s[leaf] + min(out, leaf_r[leaf]), contact, d_t):
                continue
            for j in range(leaf_start[leaf], leaf_start[leaf + 1]):
                x, y, z = points[j, 0], points[j, 1], points[j, 2]
                v = _point_phi(grid, limits, a00 * x + a01 * y + a02 * z + b0,
                               a10 * x + a11 * y + a12 * z + b1, a20 * x + a21 * y + a22 * z + b2)[0]
                if v > d_t:  # j goes first in phase 0 next time (it was not there: it is > d_t only now)
                    for i in range(hint.shape[0] - 1, 0, -1):
                        hint[i] = hint[i - 1]
                    hint[0] = j
                    return INVALID, n_eval + j - leaf_start[leaf] + 1
                contact = contact or v >= 0.0
            n_eval += leaf_start[leaf + 1] - leaf_start[leaf]
    return (CONTACT if contact else FREE), n_eval


@njit(fastmath=True, cache=True)
def _classify_range(lo, hi, H, grid, shell, clusters, d_t, state, evaluated):
    """Poses lo:hi of `classify`, written to state and evaluated."""
    n_cl = clusters.rep_radii.shape[0]
    scratch = _ClassifyScratch(np.arange(n_cl),  # phase-1 order, adapted over the chunk's poses
                               np.full(N_HINTS, -1, np.int64),  # phase-0 points, adapted over the chunk's poses
                               np.empty(n_cl), np.empty(n_cl, np.int64))
    for i in range(lo, hi):
        st, ne = _classify_one(H[i], grid, shell, clusters, d_t, scratch)
        state[i] = st
        evaluated[i] = ne


@njit(fastmath=True, cache=True)
def classify_serial(H, grid, shell, clusters, d_t):
    """`classify` on the calling thread (for a handful of poses)."""
    n = H.shape[0]
    state = np.empty(n, np.int8)
    evaluated = np.empty(n, np.int32)
    _classify_range(0, n, H, grid, shell, clusters, d_t, state, evaluated)
    return state, evaluated


@njit(parallel=True, fastmath=True, cache=True)
def classify(H, grid, shell, clusters, d_t, n_chunks):
    """Contact state (N,) int8 (FREE, CONTACT, INVALID; eq. 3.19) of poses H_CD (N, 4, 4), in parallel.

    Arguments as in `query` (d_t: the invalid depth); of the clusters it
    reads the leaves and the representatives (`Clusters.rep_points`, each
    cluster's representative point, with its radius, the largest distance to
    the cluster's points, and slack). Returns state and evaluated (N,) int32
    (points looked up). The state does not depend on n_chunks (nor on the
    order of the poses): only the search order adapts.
    """
    n = H.shape[0]
    state = np.empty(n, np.int8)
    evaluated = np.empty(n, np.int32)
    n_chunks = max(1, min(n, n_chunks))
    for c in prange(n_chunks):
        _classify_range(c * n // n_chunks, (c + 1) * n // n_chunks, H, grid, shell, clusters, d_t, state, evaluated)
    return state, evaluated


@njit(fastmath=True, cache=True)
def shell_depths(H, grid, shell, threshold):
    """phi (P,) of every shell point at one pose H_CD (4, 4); -inf in leaves whose bound is below threshold."""
    points, leaf_start, leaf_c, leaf_r, leaf_s = (shell.points, shell.leaf_start, shell.leaf_centres,
                                                  shell.leaf_radii, shell.leaf_slack)
    ih = 1.0 / grid.spacing
    phi = np.full(points.shape[0], -np.inf)
    A = H[:3, :3] * ih
    b = (H[:3, 3] - grid.origin) * ih
    for leaf in range(leaf_c.shape[0]):
        g = A @ leaf_c[leaf] + b
        v, out = _phi(grid, g[0], g[1], g[2])
        if v + leaf_s[leaf] + min(out, leaf_r[leaf]) < threshold:
            continue
        for j in range(leaf_start[leaf], leaf_start[leaf + 1]):
            g = A @ points[j] + b
            phi[j] = _phi(grid, g[0], g[1], g[2])[0]
    return phi


# ---------------------------------------------------------------- building the point shell


@njit(cache=True)
def poisson_thin(candidates, radius, lo):
    """Greedy Poisson-disk thinning: keep candidates (in the given order) at least `radius` from all kept ones.

    candidates (M, 3) in random order; lo (3,) their lower bounds. A hash grid
    of cells of side radius / sqrt(3) holds at most one kept point a cell, so a
    candidate is checked against the 5 x 5 x 5 cells around it. Returns the
    indices of the kept candidates.
    """
    cell = 0.999 * radius / math.sqrt(3.0)  # diagonal < radius: two kept points never share a cell
    m = candidates.shape[0]
    hi = np.zeros(3, np.int64)
    for j in range(m):
        for a in range(3):
            hi[a] = max(hi[a], int((candidates[j, a] - lo[a]) / cell))
    grid = np.full((hi[0] + 5, hi[1] + 5, hi[2] + 5), -1, np.int64)
    keep = np.empty(m, np.int64)
    n = 0
    r2 = radius * radius
    for j in range(m):
        c0 = int((candidates[j, 0] - lo[0]) / cell) + 2
        c1 = int((candidates[j, 1] - lo[1]) / cell) + 2
        c2 = int((candidates[j, 2] - lo[2]) / cell) + 2
        ok = True
        for a in range(c0 - 2, c0 + 3):
            for b in range(c1 - 2, c1 + 3):
                for c in range(c2 - 2, c2 + 3):
                    q = grid[a, b, c]
                    if q >= 0:
                        d0 = candidates[q, 0] - candidates[j, 0]
                        d1 = candidates[q, 1] - candidates[j, 1]
                        d2 = candidates[q, 2] - candidates[j, 2]
                        if d0 * d0 + d1 * d1 + d2 * d2 < r2:
                            ok = False
                            break
                if not ok:
                    break
            if not ok:
                break
        if ok:
            grid[c0, c1, c2] = j
            keep[n] = j
            n += 1
    return keep[:n]


# ---------------------------------------------------------------- contact sets of many poses


@njit(fastmath=True, cache=True)
def _contact_set_pose(H, grid, shell, clusters, band, fill, index, depth, start):
    """One pose H_CD (4, 4) of `contact_sets`: shell points with phi > -band, in shell order.

    fill False: only the number of points in the leaves whose bound reaches -band (an upper bound on the
    set's size; no point is looked up). fill True: look the points of those leaves up and write the selected
    ones' indices and phi to index, depth from `start` on; returns their number. A cluster or leaf whose
    bound (phi at its centre + slack + min(out, radius), as in `_query_one`) is below -band holds no point of
    the set, so skipping it changes nothing (`shell_depths` skips the same leaves).
    """
    points, leaf_start, leaf_c, leaf_r, leaf_s = (shell.points, shell.leaf_start, shell.leaf_centres,
                                                  shell.leaf_radii, shell.leaf_slack)
    cl_leaf, cl_c, cl_r, cl_s = clusters.leaves, clusters.centres, clusters.radii, clusters.slack
    a00, a01, a02, b0, a10, a11, a12, b1, a20, a21, a22, b2 = _grid_map(H, grid)
    thr = -band
    m = 0
    for k in range(cl_c.shape[0]):
        x, y, z = cl_c[k, 0], cl_c[k, 1], cl_c[k, 2]
        v, out = _phi(grid, a00 * x + a01 * y + a02 * z + b0, a10 * x + a11 * y + a12 * z + b1,
                      a20 * x + a21 * y + a22 * z + b2)
        if v + cl_s[k] + min(out, cl_r[k]) < thr:
            continue
        for leaf in range(cl_leaf[k], cl_leaf[k + 1]):
            x, y, z = leaf_c[leaf, 0], leaf_c[leaf, 1], leaf_c[leaf, 2]
            v, out = _phi(grid, a00 * x + a01 * y + a02 * z + b0, a10 * x + a11 * y + a12 * z + b1,
                          a20 * x + a21 * y + a22 * z + b2)
            if v + leaf_s[leaf] + min(out, leaf_r[leaf]) < thr:
                continue
            if not fill:
                m += leaf_start[leaf + 1] - leaf_start[leaf]
                continue
            for j in range(leaf_start[leaf], leaf_start[leaf + 1]):
                x, y, z = points[j, 0], points[j, 1], points[j, 2]
                v = _phi(grid, a00 * x + a01 * y + a02 * z + b0, a10 * x + a11 * y + a12 * z + b1,
                         a20 * x + a21 * y + a22 * z + b2)[0]
                if v > thr:
                    index[start + m] = j
                    depth[start + m] = v
                    m += 1
    return m


@njit(fastmath=True, cache=True)
def _contact_set_range(lo, hi, H, grid, shell, clusters, band, fill, slot, index, depth, count):
    """Poses lo:hi of one pass of `contact_sets`: count[i] from `_contact_set_pose` with start slot[i]."""
    for i in range(lo, hi):
        count[i] = _contact_set_pose(H[i], grid, shell, clusters, band, fill, index, depth, slot[i])


@njit(cache=True)
def _slots(count):
    """Exclusive prefix sum (N + 1,) of count (N,)."""
    slot = np.zeros(count.shape[0] + 1, np.int64)
    for i in range(count.shape[0]):
        slot[i + 1] = slot[i] + count[i]
    return slot


@njit(cache=True)
def _compact(slot, count, index, depth):
    """Close the gaps between the poses' slots: (index, depth, offsets (N + 1,))."""
    offsets = _slots(count)
    out_i = np.empty(offsets[-1], np.int64)
    out_d = np.empty(offsets[-1])
    for i in range(count.shape[0]):
        for a in range(count[i]):
            out_i[offsets[i] + a] = index[slot[i] + a]
            out_d[offsets[i] + a] = depth[slot[i] + a]
    return out_i, out_d, offsets


@njit(fastmath=True, cache=True)
def contact_sets_serial(H, grid, shell, clusters, band):
    """`contact_sets` on the calling thread (for a handful of poses)."""
    n = H.shape[0]
    count = np.empty(n, np.int64)
    scratch_i = np.empty(0, np.int64)
    scratch_d = np.empty(0)
    zero = np.zeros(n, np.int64)
    _contact_set_range(0, n, H, grid, shell, clusters, band, False, zero, scratch_i, scratch_d, count)
    slot = _slots(count)
    index = np.empty(slot[n], np.int64)
    depth = np.empty(slot[n])
    _contact_set_range(0, n, H, grid, shell, clusters, band, True, slot, index, depth, count)
    return _compact(slot, count, index, depth)


@njit(parallel=True, fastmath=True, cache=True)
def contact_sets(H, grid, shell, clusters, band, n_chunks):
    """Contact sets of poses H_CD (N, 4, 4): the shell points with phi > -band, in parallel over poses.

    Arguments as in `query` (band >= 0, a length). Two passes: the first counts the points of the leaves
    whose bound reaches -band (no point lookups), the second looks those points up into per-pose slots of
    that size; the slots are then closed up. Returns index (M,) int64 (shell point indices, in shell order
    within a pose), depth (M,) (phi of those points: positive penetration, negative clearance > -band) and
    offsets (N + 1,) int64: pose i owns index[offsets[i]:offsets[i + 1]]. The same points and values as
    `shell_depths` per pose, `phi > -band` (its lookups are the same arithmetic up to rounding: it
    transforms points with a matrix product).
    """
    n = H.shape[0]
    count = np.empty(n, np.int64)
    scratch_i = np.empty(0, np.int64)
    scratch_d = np.empty(0)
    zero = np.zeros(n, np.int64)
    n_chunks = max(1, min(n, n_chunks))
    for c in prange(n_chunks):
        _contact_set_range(c * n // n_chunks, (c + 1) * n // n_chunks, H, grid, shell, clusters, band, False, zero,
                           scratch_i, scratch_d, count)
    slot = _slots(count)
    index = np.empty(slot[n], np.int64)
    depth = np.empty(slot[n])
    for c in prange(n_chunks):
        _contact_set_range(c * n // n_chunks, (c + 1) * n // n_chunks, H, grid, shell, clusters, band, True, slot,
                           index, depth, count)
    return _compact(slot, count, index, depth)


# ---------------------------------------------------------------- twist spaces of many contact sets


@njit(cache=True)
def wrench_grams(points, normals, offsets, tol, noise_margin):
    """Normalised wrench Gram matrices of S contact sets (`twist_space.contact_spaces_batch`).

    points, normals (K, 3) (unit normals), set i = rows offsets[i]:offsets[i + 1]. Per set: centroid c,
    RMS spread L of the points about c, max |p| (over coordinates), the coincident-point floor
    noise_margin * eps * max|p| / tol (L <= floor or L = 0: coincident points, moments zero) and
    G = sum_j w_j w_j^T with w_j = (n_j, (p_j - c) x n_j / L), the 6 x 6 W_n W_n^T of `twist_space`'s
    module doc. Returns c (S, 3), L (S,) (the spread, also where coincident), maxabs (S,), floor (S,),
    G (S, 6, 6); zeros for empty sets.
    No fastmath: the sums go in order, as the plain-numpy reference (tests) computes them up to rounding.
    """
    S = offsets.shape[0] - 1
    eps = np.finfo(np.float64).eps
    c = np.zeros((S, 3))
    L = np.zeros(S)
    maxabs = np.zeros(S)
    floor = np.zeros(S)
    G = np.zeros((S, 6, 6))
    w = np.empty(6)
    for i in range(S):
        lo, hi = offsets[i], offsets[i + 1]
        k = hi - lo
        if k == 0:
            continue
        s0 = 0.0
        s1 = 0.0
        s2 = 0.0
        mx = 0.0
        for j in range(lo, hi):
            s0 += points[j, 0]
            s1 += points[j, 1]
            s2 += points[j, 2]
            mx = max(mx, abs(points[j, 0]), abs(points[j, 1]), abs(points[j, 2]))
        c0, c1, c2 = s0 / k, s1 / k, s2 / k
        ssq = 0.0
        for j in range(lo, hi):
            d0, d1, d2 = points[j, 0] - c0, points[j, 1] - c1, points[j, 2] - c2
            ssq += d0 * d0 + d1 * d1 + d2 * d2
        Li = math.sqrt(ssq / k)
        fl = noise_margin * eps * mx / tol
        inv = 0.0 if (Li <= fl or Li == 0.0) else 1.0 / Li
        for j in range(lo, hi):
            d0, d1, d2 = points[j, 0] - c0, points[j, 1] - c1, points[j, 2] - c2
            n0, n1, n2 = normals[j, 0], normals[j, 1], normals[j, 2]
            w[0] = n0
            w[1] = n1
            w[2] = n2
            w[3] = (d1 * n2 - d2 * n1) * inv
            w[4] = (d2 * n0 - d0 * n2) * inv
            w[5] = (d0 * n1 - d1 * n0) * inv
            for a in range(6):
                for b in range(a, 6):
                    G[i, a, b] += w[a] * w[b]
        for a in range(6):
            for b in range(a + 1, 6):
                G[i, b, a] = G[i, a, b]
        c[i, 0] = c0
        c[i, 1] = c1
        c[i, 2] = c2
        L[i] = Li
        maxabs[i] = mx
        floor[i] = fl
    return c, L, maxabs, floor, G
