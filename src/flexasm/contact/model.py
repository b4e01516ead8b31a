"""The virtual contact model of the dissertation, Sec. 3.3.3 (voxelmap-pointshell, eq. 3.18 and 3.19).

`ContactModel(voxelmap_C, pointshell_D).query(H_CD)` answers, for each pose
of D in C:

- distance d: the deepest penetration of any shell point of D into C
  (positive), or minus the clearance when free. Exact (up to the
  discretisation: voxel interpolation, point spacing) whenever d >=
  -cull_margin; below that a bound: a value in [d_true, -cull_margin).
- wrench_D (f, m), linear-first, in D, eq. 3.18: direction of
  F_P = sum_i d_i (-n_i) over the penetrating points (d_i > 0, n_i D's
  outward normals), magnitude k_C d, acting at the deepest point Q:
  m = r_DQ x f. Zero when d <= 0.
- state: FREE (d < 0), CONTACT (0 <= d <= d_t), INVALID (d > d_t), eq. 3.19.
- deepest_point Q in D: the centroid of the shell points within
  `deepest_tol` of the deepest one (flat contacts have many equally deep
  points; one of them at random would give an arbitrary moment). When free,
  the closest point(s) (approximate, a cluster centre, when d < -cull_margin).
  With `application="pressure"` (not the dissertation's), in contact Q is
  instead the pressure centre sum_i d_i p_i / sum_i d_i of the penetrating
  points: a flat face resting on a face of C is held up wherever the two
  overlap, and the deepest point (one edge of that region, as the measured
  pose tilts the face by a fraction of a degree) puts the moment on the
  wrong side of it.

`classify(H_CD)` gives the state alone, the same as `query(H_CD).state`,
with early exit: the Gaussian sampler and the bridge test need only the
state of many candidates, and most bridge candidates penetrate deeply; one
shell point deeper than d_t decides INVALID (`kernels._classify_one`).
On the bridge-test poses of the profile in its fixture (6 mm noise, 91 %
INVALID) it answers ~8-12x as many poses per second as `query`, on their
midpoints (68 % INVALID, 30 % CONTACT) ~3x: proving CONTACT still means
looking at every point near the walls (`flexasm bench contact`).

Why -n_D and not the distance gradient of C: the dissertation (and VPS,
McNeely et al. 1999; Sagardia 2019) average the point shell's normals
weighted by depth. That direction is exact for a face of D pressed into C,
and for a flat face of C it is the buoyancy direction (the normal of C's
face) by the divergence theorem; the gradient of a sampled distance field
is unreliable at C's edges and on its medial axis, where it flips.
"""

from __future__ import annotations

import contextlib
import enum
import logging
import math
import numbers
from dataclasses import dataclass

import numba
import numpy as np

from flexasm.contact import kernels
from flexasm.contact.pointshell import PointShell
from flexasm.contact.voxelmap import VoxelMap
from flexasm.errors import ConfigError

log = logging.getLogger(__name__)

STIFFNESS_DEFAULT = 25000.0  # N/m, Publication 4 Table 1
D_T_DEFAULT = 2.0e-3  # m, Publication 4 Table 1
CULL_MARGIN_DEFAULT = 1.0e-3  # m; distances are exact from -1 mm up (the likelihoods need the sign and d > d_t)
DEEPEST_TOL_DEFAULT = 1.0e-5  # m; points within 0.01 mm of the deepest share Q (ties of flat contacts)
APPLICATIONS = ("deepest", "pressure")  # where the contact force acts (module doc)
_SERIAL_BELOW = 16  # poses; fewer run on the calling thread (a parallel launch costs more)
_RIGID_TOL = 1e-6  # max |R^T R - I| and |last row - (0 0 0 1)| accepted


class ContactState(enum.IntEnum):
    """Eq. 3.19."""

    FREE = 0
    CONTACT = 1
    INVALID = 2


@dataclass(frozen=True)
class ContactResult:
    """Per pose: distance (N,) m, wrench_D (N, 6) (f N, m Nm) in D, state (N,) int8, deepest_point (N, 3) m in D.

    evaluated (N,): shell points whose distance was looked up (the rest were culled).
    A single (4, 4) query gives the same fields without the leading N.
    """

    distance: np.ndarray
    wrench_D: np.ndarray
    state: np.ndarray
    deepest_point: np.ndarray
    evaluated: np.ndarray
    # (N, 3, 3) m^2 in D: penetration-weighted covariance of the penetrating points about their pressure centre,
    # the extent of the region that holds D up (zero when free).
    support: np.ndarray | None = None


@contextlib.contextmanager
def threads(n: int | None):
    """Run the numba kernels inside the block on n threads (None: leave as is). Restores the count after."""
    if n is None:
        yield
        return
    n = int(n)
    if not 1 <= n <= numba.config.NUMBA_NUM_THREADS:
        raise ConfigError("threads", n, f"must be in 1..{numba.config.NUMBA_NUM_THREADS}")
    old = numba.get_num_threads()
    numba.set_num_threads(n)
    try:
        yield
    finally:
        numba.set_num_threads(old)


class ContactModel:
    """Voxelmap (of C) - pointshell (of D) contact model; see the module doc."""

    def __init__(self, voxelmap_C: VoxelMap, pointshell_D: PointShell, stiffness: float = STIFFNESS_DEFAULT,
                 d_t: float = D_T_DEFAULT, cull_margin: float = CULL_MARGIN_DEFAULT,
                 deepest_tol: float = DEEPEST_TOL_DEFAULT, expected_clearance: float | None = None,
                 num_threads: int | None = None, application: str = "deepest"):
        if not isinstance(voxelmap_C, VoxelMap):
            raise ConfigError("voxelmap_C", type(voxelmap_C).__name__, "expected a VoxelMap")
        if not isinstance(pointshell_D, PointShell):
            raise ConfigError("pointshell_D", type(pointshell_D).__name__, "expected a PointShell")
        for name, v in (("stiffness", stiffness), ("d_t", d_t)):
            if not (isinstance(v, numbers.Real) and math.isfinite(v) and v > 0):
                raise ConfigError(f"ContactModel.{name}", v, "must be a positive finite number")
        for name, v in (("cull_margin", cull_margin), ("deepest_tol", deepest_tol)):
            if not (isinstance(v, numbers.Real) and math.isfinite(v) and v >= 0):
                raise ConfigError(f"ContactModel.{name}", v, "must be a non-negative finite length in metres")
        if application not in APPLICATIONS:
            raise ConfigError("ContactModel.application", application, f"must be one of {', '.join(APPLICATIONS)}")
        self.voxelmap = voxelmap_C
        self.pointshell = pointshell_D
        self.num_threads = num_threads
        ps = pointshell_D
        rep, rep_radii = cluster_representatives(ps)  # for `classify`
        # the kernels' arguments, built once (the settings below read from them)
        self._params = kernels.QueryParams(float(stiffness), float(cull_margin), float(deepest_tol),
                                           application == "pressure", float(d_t))
        self._shell = kernels.Shell(ps.points, ps.normals, ps.leaf_start, ps.leaf_centres, ps.leaf_radii,
                                    cluster_slack(voxelmap_C, ps.leaf_radii))
        self._clusters = kernels.Clusters(ps.cluster_leaves, ps.cluster_centres, ps.cluster_radii,
                                          cluster_slack(voxelmap_C, ps.cluster_radii),
                                          np.ascontiguousarray(ps.points[rep]), rep_radii,
                                          cluster_slack(voxelmap_C, rep_radii))
        if expected_clearance is not None:
            check_resolution(voxelmap_C.spacing, expected_clearance)

    # ------------------------------------------------------------ settings (read-only: the kernels hold them)

    @property
    def stiffness(self) -> float:
        """N/m, k_C of eq. 3.18."""
        return self._params.stiffness

    @property
    def d_t(self) -> float:
        """m, the invalid depth of eq. 3.19."""
        return self._params.d_t

    @property
    def cull_margin(self) -> float:
        """m; distances are exact from -cull_margin up."""
        return self._params.cull_margin

    @property
    def deepest_tol(self) -> float:
        """m; points within this of the deepest share Q."""
        return self._params.deepest_tol

    @property
    def application(self) -> str:
        """Where the contact force acts: "deepest" or "pressure" (module doc)."""
        return "pressure" if self._params.pressure else "deepest"

    # ------------------------------------------------------------ queries

    def query(self, H_CD) -> ContactResult:
        """Distance, wrench (eq. 3.18), state (eq. 3.19) and deepest point for poses H_CD (N, 4, 4) or (4, 4)."""
        H, single = _poses(H_CD)
        args = (H, self.voxelmap.kernel_grid, self._shell, self._clusters, self._params)
        if len(H) < _SERIAL_BELOW:
            dist, wrench, deepest, state, evaluated, s6 = kernels.query_serial(*args)
        else:
            with threads(self.num_threads):
                dist, wrench, deepest, state, evaluated, s6 = kernels.query(*args, 8 * numba.get_num_threads())
        support = s6[:, [0, 1, 2, 1, 3, 4, 2, 4, 5]].reshape(-1, 3, 3)
        if single:
            return ContactResult(dist[0], wrench[0], state[0], deepest[0], evaluated[0], support[0])
        return ContactResult(dist, wrench, state, deepest, evaluated, support)

    def classify(self, H_CD) -> np.ndarray:
        """The state (eq. 3.19) of poses H_CD (N, 4, 4) or (4, 4): `query(H_CD).state`, decided with early exit.

        For callers that need only the state (the Gaussian sampler, the bridge
        test): a pose is INVALID as soon as one shell point is found deeper
        than d_t, and the search looks where deep points are likely first
        (see `kernels._classify_one`). Returns (N,) int8 (a 0-d array for a
        single pose).
        """
        state, _ = self._classify(H_CD)
        return state

    def _classify(self, H_CD) -> tuple[np.ndarray, np.ndarray]:
        """(state, evaluated): `classify` and the number of points it looked up per pose (tests, benchmarks)."""
        H, single = _poses(H_CD)
        args = (H, self.voxelmap.kernel_grid, self._shell, self._clusters, self.d_t)
        if len(H) < _SERIAL_BELOW:
            state, evaluated = kernels.classify_serial(*args)
        else:
            with threads(self.num_threads):
                state, evaluated = kernels.classify(*args, 8 * numba.get_num_threads())
        if single:
            return state[0], evaluated[0]
        return state, evaluated

    def contact_set(self, H_CD, band: float | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Shell points of D within `band` of C's surface or inside it, at one pose H_CD (4, 4).

        Returns points_D (M, 3), normals_D (M, 3) (D's outward normals) and
        depth (M,) (positive: penetration; negative: clearance > -band).
        band: default d_t.
        """
        band = self.d_t if band is None else float(band)
        if not (math.isfinite(band) and band >= 0):
            raise ConfigError("contact_set.band", band, "must be a non-negative length in metres")
        H, single = _poses(H_CD)
        if not single:
            raise ConfigError("H_CD", H.shape, "contact_set takes one pose (4, 4)")
        phi = kernels.shell_depths(H[0], self.voxelmap.kernel_grid, self._shell, -band)
        sel = phi > -band
        ps = self.pointshell
        return ps.points[sel], ps.normals[sel], phi[sel]

    def contact_sets(self, H_CD, band: float | None = None
                     ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """`contact_set` for many poses H_CD (N, 4, 4) at once, flat with per-pose offsets.

        Returns points_D (M, 3), normals_D (M, 3), depth (M,) and offsets (N + 1,) int64: pose i's set is
        rows offsets[i]:offsets[i + 1], the same points in the same (shell) order as `contact_set(H_CD[i])`
        (compiled, culled by clusters and leaves: `kernels.contact_sets`). band: default d_t.
        """
        band = self.d_t if band is None else float(band)
        if not (math.isfinite(band) and band >= 0):
            raise ConfigError("contact_sets.band", band, "must be a non-negative length in metres")
        H, _ = _poses(H_CD)
        args = (H, self.voxelmap.kernel_grid, self._shell, self._clusters, band)
        if len(H) < _SERIAL_BELOW:
            index, depth, offsets = kernels.contact_sets_serial(*args)
        else:
            with threads(self.num_threads):
                index, depth, offsets = kernels.contact_sets(*args, 8 * numba.get_num_threads())
        ps = self.pointshell
        return ps.points[index], ps.normals[index], depth, offsets


def cluster_slack(voxelmap: VoxelMap, radii: np.ndarray) -> np.ndarray:
    """Per leaf or cluster (radii): how far above phi(centre) the interpolated distance of its points can reach.

    Two bounds, the smaller is used:
    - L r, L = `voxelmap.lipschitz` (the interpolant's gradient bound; about
      sqrt(3) near C's edges, where three axis differences are 1 at once);
    - r + sqrt(3) h + 2 eps: the grid holds exact samples (eps: float32
      rounding) of a 1-Lipschitz distance, and a trilinear interpolant is
      within sqrt(3)/2 h (the weighted distance to its cell's corners) of
      those samples' 1-Lipschitz bound, once at the point and once at the
      centre.
    """
    r = np.asarray(radii, dtype=np.float64)
    if not voxelmap.watertight:  # the samples need not be 1-Lipschitz: only the measured bound holds
        return np.ascontiguousarray(voxelmap.lipschitz * r)
    h = voxelmap.spacing
    eps = 1e-9 + 1e-7 * float(np.max(np.abs(voxelmap.values)))
    return np.ascontiguousarray(np.minimum(voxelmap.lipschitz * r, r + math.sqrt(3.0) * h + 2 * eps))


def cluster_representatives(pointshell: PointShell) -> tuple[np.ndarray, np.ndarray]:
    """Per cluster: the index of its shell point with the smallest largest distance to the cluster's other
    points (K,) int64, and that distance (K,) m: a real point that is nearly as central as the centroid."""
    ps = pointshell
    rep = np.empty(ps.n_clusters, np.int64)
    radius = np.empty(ps.n_clusters)
    for k in range(ps.n_clusters):
        lo, hi = ps.leaf_start[ps.cluster_leaves[k]], ps.leaf_start[ps.cluster_leaves[k + 1]]
        p = ps.points[lo:hi]
        far = np.sqrt(((p[:, None, :] - p[None, :, :]) ** 2).sum(axis=-1)).max(axis=1)  # (n,) a few hundred at most
        i = int(np.argmin(far))
        rep[k] = lo + i
        radius[k] = far[i]
    return rep, radius


def check_resolution(resolution: float, expected_clearance: float) -> None:
    """Log a warning when voxels are too coarse for a clearance.

    Trilinear interpolation of the distance errs by up to about a third of a
    voxel at C's sharp edges, so a clearance below half a voxel can read as
    contact there.
    """
    if not (math.isfinite(expected_clearance) and expected_clearance > 0):
        raise ConfigError("expected_clearance", expected_clearance, "must be a positive length in metres")
    if resolution > 2.0 * expected_clearance:
        log.warning("voxel resolution %.3g mm is too coarse for the expected clearance %.3g mm "
                    "(interpolation errs by up to ~%.3g mm at sharp edges; use <= %.3g mm voxels)",
                    resolution * 1e3, expected_clearance * 1e3, resolution * 1e3 / 3, 2 * expected_clearance * 1e3)


def _poses(H_CD) -> tuple[np.ndarray, bool]:
    """(N, 4, 4) contiguous float64 and whether a single (4, 4) came in; ConfigError naming the first bad pose."""
    H = np.asarray(H_CD, dtype=np.float64)
    single = H.shape == (4, 4)
    if single:
        H = H[None]
    if H.ndim != 3 or H.shape[1:] != (4, 4) or H.shape[0] == 0:
        raise ConfigError("H_CD", H.shape, "expected shape (4, 4) or (N, 4, 4) with N >= 1")
    H = np.ascontiguousarray(H)
    i, why = kernels.first_bad_pose(H, _RIGID_TOL)  # compiled: numpy's checks cost ~5 % of a query
    if i >= 0:
        problem = ("pose has NaN or infinite entries" if why == 1 else
                   "not a rigid transform (rotation must be orthonormal with det +1, last row 0 0 0 1)")
        raise ConfigError(f"H_CD[{i}]", H[i].tolist(), problem)
    return H, single
