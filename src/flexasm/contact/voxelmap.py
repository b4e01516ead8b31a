"""Voxel map: a signed-distance grid of the environment part C (positive inside the solid).

The distances are libigl's exact point-to-mesh distances at the grid points
(voxel corners), not a distance transform of a voxelised solid, so the
interpolated field is exact on planes and accurate to O(h^2 curvature) on
smooth curved walls; at C's sharp edges and corners trilinear interpolation
of the kinked distance errs by up to about a third of a voxel.

Sign: generalized winding number (libigl), robust to small defects. It is
costly (5-25 us a point), so it is evaluated only on the points within 0.75
voxel of the surface and at 16 points of each connected region of the
remaining points: two grid neighbours both farther than half a voxel from
the surface cannot have the surface between them, so such a region has one
sign. An open mesh (accepted only on request) gets the winding number at
every grid point: its inside may leak out through a hole.
"""

from __future__ import annotations

import functools
import logging
import math
import os
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import igl
import numpy as np
import trimesh

from flexasm.contact import kernels
from flexasm.errors import ConfigError, MeshError
from flexasm.geometry.mesh import check_mesh, mesh_hash

log = logging.getLogger(__name__)

FORMAT_VERSION = 1  # bump when the stored arrays change meaning
DEFAULT_RESOLUTION = 1.0e-3  # m, Publication 4 Table 1 (voxelmap resolution)
D_T_DEFAULT = 2.0e-3  # m, Publication 4 Table 1 (d_t); the band covers it
_CHUNK = 1_000_000  # grid points per libigl call (it returns (n, 3) closest points too)


def default_band(resolution: float) -> float:
    """Padding around the mesh's bounding box: max(5 mm, 3 voxels) + d_t (2 mm)."""
    return max(5.0e-3, 3.0 * resolution) + D_T_DEFAULT


def cache_root() -> Path:
    """$FLEXASM_CACHE/voxelmaps, else ~/.cache/flexasm/voxelmaps."""
    root = os.environ.get("FLEXASM_CACHE")
    return (Path(root) if root else Path.home() / ".cache" / "flexasm") / "voxelmaps"


@dataclass(frozen=True, eq=False)
class VoxelMap:
    """Signed distances of C on a regular grid: values[i, j, k] at origin + spacing * (i, j, k), frame C.

    values: (n0, n1, n2) float32, metres, positive inside the solid.
    lipschitz: a bound on |grad| of the trilinear interpolant of `values`
    (<= sqrt(3) for exact distance samples; used for culling).
    watertight: False for a map of an open mesh (allow_open): its winding-number
    sign may jump away from the surface.
    """

    values: np.ndarray  # (n0, n1, n2) float32
    origin: np.ndarray  # (3,) m, frame C
    spacing: float  # m
    lipschitz: float
    band: float  # m, padding around the mesh's bounding box
    mesh_hash: str = ""
    watertight: bool = True  # values are exact samples of a 1-Lipschitz distance (False: open mesh)
    build_seconds: float = 0.0

    def __post_init__(self):
        v = np.ascontiguousarray(self.values, dtype=np.float32)
        if v.ndim != 3 or min(v.shape) < 2:
            raise ConfigError("VoxelMap.values", v.shape, "expected a 3-D grid with at least 2 points per axis")
        if not (self.spacing > 0 and math.isfinite(self.spacing)):
            raise ConfigError("VoxelMap.spacing", self.spacing, "must be a positive length in metres")
        o = np.asarray(self.origin, dtype=np.float64).reshape(3)
        v.setflags(write=False)
        o.setflags(write=False)
        object.__setattr__(self, "values", v)
        object.__setattr__(self, "origin", o)

    # ------------------------------------------------------------ facts

    @property
    def shape(self) -> tuple[int, int, int]:
        return self.values.shape

    @functools.cached_property
    def kernel_grid(self) -> kernels.Grid:
        """The map as the kernels take it: values flattened (C order, a view), shape, origin, spacing."""
        n0, n1, n2 = (int(n) for n in self.values.shape)
        return kernels.Grid(self.values.reshape(-1), n0, n1, n2, self.origin, float(self.spacing))

    def __getstate__(self) -> dict:
        state = dict(self.__dict__)
        state.pop("kernel_grid", None)  # a view of values: pickled, it would be a second copy
        return state

    @property
    def n_voxels(self) -> int:
        """Grid points (voxel corners)."""
        return int(self.values.size)

    @property
    def nbytes(self) -> int:
        return int(self.values.nbytes)

    @property
    def bounds(self) -> np.ndarray:
        """(2, 3) lower and upper corner of the grid, frame C."""
        return np.stack([self.origin, self.origin + self.spacing * (np.array(self.shape) - 1)])

    def distance(self, points_C) -> np.ndarray:
        """Interpolated signed distance (M,) at points (M, 3) in C (positive inside; outside the grid a bound)."""
        p = np.ascontiguousarray(points_C, dtype=np.float64)
        if p.ndim != 2 or p.shape[1] != 3:
            raise ConfigError("points_C", p.shape, "expected shape (M, 3)")
        return kernels.sdf_at_points(self.kernel_grid, p)

    # ------------------------------------------------------------ building

    @classmethod
    def from_part(cls, part, resolution: float = DEFAULT_RESOLUTION, band: float | None = None,
                  cache: bool = True, cache_dir=None) -> "VoxelMap":
        """The voxel map of `part.mesh` in the part frame (C for a hole)."""
        return cls.from_mesh(part.mesh, resolution, band, cache=cache, cache_dir=cache_dir)

    @classmethod
    def from_mesh(cls, mesh: trimesh.Trimesh, resolution: float = DEFAULT_RESOLUTION, band: float | None = None,
                  cache: bool = True, cache_dir=None, allow_open: bool = False) -> "VoxelMap":
        """Build (or read from the disk cache) the voxel map of a mesh in its own frame.

        resolution: voxel edge (m). band: padding around the bounding box (m;
        default `default_band`). cache: read/write npz files keyed by mesh
        hash, resolution and band under `cache_dir` (default `cache_root()`).
        allow_open: accept a mesh that is not watertight even after repair
        (logged warning; the winding number decides inside at every point).
        Raises MeshError for a mesh that is open (unless allowed) and
        ConfigError for impossible parameters.
        """
        if not (resolution > 0 and math.isfinite(resolution)):
            raise ConfigError("VoxelMap.resolution", resolution, "must be a positive length in metres")
        band = default_band(resolution) if band is None else float(band)
        if not (band >= resolution and math.isfinite(band)):
            raise ConfigError("VoxelMap.band", band, f"must be at least one voxel ({resolution} m)")
        mesh, watertight = _checked(mesh, allow_open)
        key = mesh_hash(mesh)
        path = None
        if cache:
            name = f"voxelmap_{key[:20]}_h{resolution * 1e6:.6g}um_b{band * 1e6:.6g}um_v{FORMAT_VERSION}.npz"
            path = Path(cache_dir) / name if cache_dir is not None else cache_root() / name
            vm = _load(path, key)
            if vm is not None:
                return vm
        t0 = time.perf_counter()
        lo = mesh.bounds[0] - band
        hi = mesh.bounds[1] + band
        origin = np.floor(lo / resolution) * resolution  # aligned to multiples of h: planes x = k h fall on grid planes
        shape = tuple(int(n) for n in np.ceil((hi - origin) / resolution - 1e-9).astype(int) + 1)
        values = _signed_distances(mesh, origin, resolution, shape, watertight)
        vm = cls(values=values, origin=origin, spacing=float(resolution), lipschitz=lipschitz_bound(values, resolution),
                 band=band, mesh_hash=key, watertight=watertight, build_seconds=time.perf_counter() - t0)
        log.info("voxel map %s: %s grid points at %.3g mm, %.2f s", key[:12], shape, resolution * 1e3, vm.build_seconds)
        if path is not None:
            _save(vm, path)
        return vm


def _checked(mesh: trimesh.Trimesh, allow_open: bool) -> tuple[trimesh.Trimesh, bool]:
    try:
        return check_mesh(mesh), True
    except MeshError as exc:
        if not allow_open or "not watertight" not in str(exc):
            raise
        log.warning("%s; building the voxel map anyway (allow_open): the winding number decides inside", exc)
        return mesh, False


def _grid_points(origin, h, shape, flat_index) -> np.ndarray:
    i, j, k = np.unravel_index(flat_index, shape)
    return origin + h * np.column_stack([i, j, k]).astype(np.float64)  # (M, 3)


def _signed_distances(mesh, origin, h, shape, watertight: bool) -> np.ndarray:
    """(n0, n1, n2) float32 signed distances, positive inside (libigl's are negative inside: negated).

    Unsigned distances everywhere; the sign from the winding number: for a
    watertight mesh at 16 sample points of each connected region of points
    farther than 0.75 voxel from the surface (one would do; the region takes
    their sign if they agree) and at every other point (near the surface, or
    in a region whose samples disagree). An open mesh's inside can leak out
    through its holes into a region of both signs that samples may miss, so
    there every point gets its own winding number (slow: 5-25 us a point).
    """
    from scipy import ndimage

    V = np.ascontiguousarray(mesh.vertices, dtype=np.float64)
    F = np.ascontiguousarray(mesh.faces, dtype=np.int64)
    n = int(np.prod(shape))
    u = np.empty(n)
    for s in range(0, n, _CHUNK):
        idx = np.arange(s, min(n, s + _CHUNK))
        u[idx] = igl.signed_distance(_grid_points(origin, h, shape, idx), V, F,
                                     sign_type=igl.SIGNED_DISTANCE_TYPE_UNSIGNED)[0]
    far = u > 0.75 * h  # grid neighbours both > h/2 from the surface have no surface between them
    labels, n_regions = ndimage.label(far.reshape(shape))  # 6-connected
    labels = labels.ravel()
    sign = np.zeros(n)
    exact = ~far
    order = np.argsort(labels, kind="stable")
    bounds = np.searchsorted(labels[order], np.arange(n_regions + 2))
    for r in range(1, n_regions + 1):
        members = order[bounds[r]:bounds[r + 1]]
        samples = members[np.linspace(0, len(members) - 1, min(16, len(members))).astype(int)]
        inside = igl.winding_number(V, F, _grid_points(origin, h, shape, samples)) > 0.5
        if watertight and (inside.all() or not inside.any()):
            sign[members] = 1.0 if inside[0] else -1.0
        else:
            exact[members] = True
    near = np.flatnonzero(exact)
    for s in range(0, near.size, _CHUNK):
        idx = near[s:s + _CHUNK]
        sd = igl.signed_distance(_grid_points(origin, h, shape, idx), V, F,
                                 sign_type=igl.SIGNED_DISTANCE_TYPE_WINDING_NUMBER)[0]
        sign[idx] = -np.sign(sd)
        u[idx] = np.abs(sd)
    return (sign * u).reshape(shape).astype(np.float32)


def lipschitz_bound(values: np.ndarray, h: float) -> float:
    """Max over cells of sqrt(gx^2 + gy^2 + gz^2), g_a the largest |difference| / h on the cell's 4 edges along a.

    Each component of the trilinear interpolant's gradient is a convex
    combination of the 4 edge differences along that axis, so this bounds
    |grad phi| everywhere, and |phi(p) - phi(c)| <= L |p - c|.
    """
    v = np.asarray(values, dtype=np.float32)

    def edge_max(axis):
        g = np.abs(np.diff(v, axis=axis)) / np.float32(h)  # (edges)
        others = [a for a in range(3) if a != axis]
        for a in others:  # max over the 2 x 2 edges of a cell
            sl_lo = [slice(None)] * 3
            sl_hi = [slice(None)] * 3
            sl_lo[a] = slice(0, -1)
            sl_hi[a] = slice(1, None)
            g = np.maximum(g[tuple(sl_lo)], g[tuple(sl_hi)])
        return g  # (n0 - 1, n1 - 1, n2 - 1)

    gx, gy, gz = edge_max(0), edge_max(1), edge_max(2)
    return float(np.sqrt(np.max(gx * gx + gy * gy + gz * gz))) * (1 + 1e-6)  # margin for float32 rounding


def _save(vm: VoxelMap, path: Path) -> None:
    """Atomic write: a temp file in the same folder, then os.replace (readers never see half a file)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=path.stem, suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as f:
            np.savez(f, values=vm.values, origin=vm.origin, spacing=vm.spacing, lipschitz=vm.lipschitz, band=vm.band,
                     mesh_hash=vm.mesh_hash, version=FORMAT_VERSION, build_seconds=vm.build_seconds,
                     watertight=vm.watertight)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def _load(path: Path, key: str) -> VoxelMap | None:
    if not path.exists():
        return None
    try:
        with np.load(path) as z:
            if int(z["version"]) != FORMAT_VERSION or str(z["mesh_hash"]) != key:
                return None
            return VoxelMap(values=z["values"], origin=z["origin"], spacing=float(z["spacing"]),
                            lipschitz=float(z["lipschitz"]), band=float(z["band"]), mesh_hash=key,
                            watertight=bool(z["watertight"]), build_seconds=float(z["build_seconds"]))
    except Exception as exc:  # a damaged cache file is rebuilt, not fatal
        log.warning("voxel map cache %s unreadable (%s: %s); rebuilding", path, type(exc).__name__, exc)
        return None


def opening_radius(distance, direction_xy, depth: float = 2e-3, reach: float = 0.15, step: float = 0.5e-3) -> float:
    """m from C's axis along `direction_xy` to the first material, `depth` below the entrance.

    distance: the environment part's signed distance in C, positive inside (`VoxelMap.distance`). 0 when the
    axis itself is in the material (no opening), `reach` when nothing is met.
    """
    u = np.asarray(direction_xy, dtype=float)
    u = u / np.linalg.norm(u)
    r = np.arange(0.0, reach, step)
    pts = np.stack([r * u[0], r * u[1], np.full_like(r, -depth)], axis=1)
    inside = np.flatnonzero(np.asarray(distance(pts)) > 0.0)
    return float(r[inside[0]]) if inside.size else reach
