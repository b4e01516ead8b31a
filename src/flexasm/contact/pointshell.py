"""Point shell: surface points of the held part D with outward unit normals, grouped in clusters.

Sampling: `spacing` s means about one point per s^2 of surface (as a grid of
pitch s would give, the reading of Publication 4's "pointshell resolution
3 mm"). Points are a Poisson-disk subset of dense area-weighted random
samples (fixed seed): no two closer than a radius r ~ 0.8 s, with r
calibrated so that the count is area / s^2 within 2 %. Normals are the face
normals of the faces the points lie on.

Culling structure, two levels: leaves = k-means of the point positions
(seeded), halved until none has more than `leaf_size` points; clusters =
k-means of the leaf centres, about `cluster_size` points each. Leaves and
clusters keep their centroid and radius (largest centre-point distance).
The points are stored leaf by leaf, the leaves cluster by cluster.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass

import numpy as np
import trimesh

from flexasm.contact import kernels
from flexasm.errors import ConfigError, MeshError
from flexasm.geometry.mesh import check_mesh, mesh_hash

log = logging.getLogger(__name__)

DEFAULT_SPACING = 3.0e-3  # m, Publication 4 Table 1 (pointshell resolution)
DEFAULT_LEAF_SIZE = 8  # points a leaf (culling unit)
DEFAULT_CLUSTER_SIZE = 64  # points a cluster of leaves (about)
_CANDIDATES_PER_POINT = 12  # dense samples per kept point before thinning


@dataclass(frozen=True, eq=False)
class PointShell:
    """Points (P, 3) and outward unit normals (P, 3) in D, stored leaf by leaf, leaves cluster by cluster.

    Leaf l holds points[leaf_start[l]:leaf_start[l + 1]], all within
    leaf_radii[l] of leaf_centres[l]; cluster k holds the leaves
    cluster_leaves[k]:cluster_leaves[k + 1], all its points within
    cluster_radii[k] of cluster_centres[k].
    """

    points: np.ndarray  # (P, 3) m, frame D
    normals: np.ndarray  # (P, 3) unit, outward
    leaf_start: np.ndarray  # (L + 1,) int64
    leaf_centres: np.ndarray  # (L, 3) m
    leaf_radii: np.ndarray  # (L,) m
    cluster_leaves: np.ndarray  # (K + 1,) int64
    cluster_centres: np.ndarray  # (K, 3) m
    cluster_radii: np.ndarray  # (K,) m
    spacing: float  # m
    mesh_hash: str = ""

    def __post_init__(self):
        for name in ("points", "normals", "leaf_centres", "cluster_centres"):
            a = np.ascontiguousarray(getattr(self, name), dtype=np.float64)
            if a.ndim != 2 or a.shape[1] != 3:
                raise ConfigError(f"PointShell.{name}", a.shape, "expected shape (n, 3)")
            a.setflags(write=False)
            object.__setattr__(self, name, a)
        if len(self.points) == 0 or self.normals.shape != self.points.shape:
            raise ConfigError("PointShell.normals", self.normals.shape, f"must match points {self.points.shape}")
        for name, n_items, n_total in (("leaf", len(self.leaf_centres), len(self.points)),
                                       ("cluster", len(self.cluster_centres), len(self.leaf_centres))):
            offsets = "leaf_start" if name == "leaf" else "cluster_leaves"
            o = np.ascontiguousarray(getattr(self, offsets), dtype=np.int64)
            r = np.ascontiguousarray(getattr(self, f"{name}_radii"), dtype=np.float64)
            if (o.ndim != 1 or len(o) != n_items + 1 or o[0] != 0 or o[-1] != n_total or np.any(np.diff(o) <= 0)
                    or r.shape != (n_items,)):
                raise ConfigError(f"PointShell.{offsets}", o.shape, f"inconsistent {name} offsets, centres and radii")
            o.setflags(write=False)
            r.setflags(write=False)
            object.__setattr__(self, offsets, o)
            object.__setattr__(self, f"{name}_radii", r)

    def __len__(self) -> int:
        return len(self.points)

    @property
    def n_leaves(self) -> int:
        return len(self.leaf_centres)

    @property
    def n_clusters(self) -> int:
        return len(self.cluster_centres)

    @classmethod
    def from_part(cls, part, spacing: float = DEFAULT_SPACING, leaf_size: int = DEFAULT_LEAF_SIZE,
                  cluster_size: int = DEFAULT_CLUSTER_SIZE, seed: int = 0) -> "PointShell":
        """The point shell of `part.mesh` in the part frame (D for a peg)."""
        return cls.from_mesh(part.mesh, spacing, leaf_size, cluster_size, seed)

    @classmethod
    def from_mesh(cls, mesh: trimesh.Trimesh, spacing: float = DEFAULT_SPACING, leaf_size: int = DEFAULT_LEAF_SIZE,
                  cluster_size: int = DEFAULT_CLUSTER_SIZE, seed: int = 0, allow_open: bool = False) -> "PointShell":
        """Sample a mesh's surface (see the module doc). allow_open: accept a mesh not watertight after repair
        (logged warning; its face normals are used as they are)."""
        if not (spacing > 0 and math.isfinite(spacing)):
            raise ConfigError("PointShell.spacing", spacing, "must be a positive length in metres")
        for name, v in (("leaf_size", leaf_size), ("cluster_size", cluster_size)):
            if not (int(v) == v and v >= 1):
                raise ConfigError(f"PointShell.{name}", v, "must be a positive integer")
        if cluster_size < leaf_size:
            raise ConfigError("PointShell.cluster_size", cluster_size, f"must be at least leaf_size ({leaf_size})")
        try:
            mesh = check_mesh(mesh)
        except MeshError as exc:
            if not allow_open or "not watertight" not in str(exc):
                raise
            log.warning("%s; sampling the point shell anyway (allow_open)", exc)
        rng = np.random.default_rng(seed)
        points, normals = _sample(mesh, spacing, rng)
        leaves = _kmeans_groups(points, int(leaf_size), rng)  # lists of point indices
        leaf_centres = np.array([points[g].mean(axis=0) for g in leaves])
        groups = _kmeans_groups(leaf_centres, max(1, int(cluster_size) // int(leaf_size)), rng, split=False)
        order, leaf_start, cluster_leaves, lc, lr, cc, cr = [], [0], [0], [], [], [], []
        for g in groups:
            cluster_points = np.concatenate([leaves[i] for i in g])
            c = points[cluster_points].mean(axis=0)
            cc.append(c)
            cr.append(np.linalg.norm(points[cluster_points] - c, axis=1).max())
            for i in g:
                p = points[leaves[i]]
                lc.append(p.mean(axis=0))
                lr.append(np.linalg.norm(p - lc[-1], axis=1).max())
                order.append(leaves[i])
                leaf_start.append(leaf_start[-1] + len(leaves[i]))
            cluster_leaves.append(cluster_leaves[-1] + len(g))
        order = np.concatenate(order)
        return cls(points=points[order], normals=normals[order], leaf_start=np.array(leaf_start),
                   leaf_centres=np.array(lc), leaf_radii=np.array(lr), cluster_leaves=np.array(cluster_leaves),
                   cluster_centres=np.array(cc), cluster_radii=np.array(cr), spacing=float(spacing),
                   mesh_hash=mesh_hash(mesh))


def _sample(mesh: trimesh.Trimesh, spacing: float, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    area = float(mesh.area)
    target = max(1, int(round(area / spacing**2)))
    n_cand = max(64, _CANDIDATES_PER_POINT * target)
    cand, face = trimesh.sample.sample_surface(mesh, n_cand, seed=rng.integers(2**31))
    cand = np.asarray(cand, dtype=np.float64)
    lo = cand.min(axis=0)
    radius = 0.8 * spacing  # random sequential packing leaves ~0.6-0.7 points per r^2; calibrated below
    for _ in range(6):
        keep = kernels.poisson_thin(cand, radius, lo)
        ratio = len(keep) / target
        if abs(ratio - 1.0) <= 0.02:
            break
        radius *= math.sqrt(ratio)  # count ~ 1 / r^2
    normals = np.asarray(mesh.face_normals, dtype=np.float64)[face[keep]]
    return cand[keep], normals


def _kmeans_groups(x: np.ndarray, size: int, rng: np.random.Generator, split: bool = True) -> list[np.ndarray]:
    """Index groups of the rows of x: k-means with k = ceil(n / size); with split, any group larger than
    `size` is halved (2-means) until none is. Empty groups dropped; ordered by their first index."""
    from scipy.cluster.vq import kmeans2

    n = len(x)
    k = max(1, int(math.ceil(n / size)))
    init = "++" if k <= 200 else "points"  # k-means++ seeding costs O(n k^2): seconds for 700 leaves
    labels = kmeans2(x, k, minit=init, seed=rng, iter=20)[1] if k > 1 else np.zeros(n, dtype=int)
    todo = [np.flatnonzero(labels == i) for i in range(k)]
    out = []
    while todo:
        g = todo.pop()
        if len(g) == 0:
            continue
        if not split or len(g) <= size:
            out.append(g)
            continue
        sub = kmeans2(x[g], 2, minit="++", seed=rng, iter=20)[1]
        if sub.min() == sub.max():  # coincident points: split by index
            sub = np.arange(len(g)) % 2
        todo += [g[sub == 0], g[sub == 1]]
    out.sort(key=lambda g: g[0])
    return out
