"""Object-centric paths: sequences of poses `H_CD,l` of the held part relative to the hole.

A path is given relative to the environment part C, so the same skill works
wherever C is; it is refined by interpolation (Publication 4 Sec. 6.1: 0.5 points
per mm in translation and 1 point per degree in rotation).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from flexasm.errors import ConfigError
from flexasm.geometry import se3

# Publication 4, Table 1: the tilt-and-align path T-bar, (x, y, z) in mm and ZYX
# Euler (alpha, beta, gamma) in deg, of D relative to C (C at the hole entrance).
T_BAR_PUB4 = np.array([
    [-10.0, 0.0, 10.0, 0.0, 10.0, 0.0],
    [10.0, 0.0, -2.0, 0.0, 10.0, 0.0],
    [0.0, 0.0, -2.0, -3.0, 10.0, 0.0],
    [0.0, 0.0, -10.0, 3.0, 0.0, 0.0],
    [0.0, 0.0, -70.0, 0.0, 0.0, 0.0],
])
T_BAR_DEPTH_PUB4 = 60.0  # mm, hole depth the path was written for (last point 10 mm below the bottom)


def tilt_and_align_path(depth: float, overshoot: float = 0.010, twist: bool = True,
                        roll_deg: float = 0.0, push_depth: float = 0.002,
                        untwist: float | None = None) -> "ObjectCentricPath":
    """T-bar of Publication 4 for a hole of the given depth (m).

    The last point lies `overshoot` below the bottom, so the impedance controller
    presses the part onto it (Pub. 4: 10 mm below a 60 mm deep hole).
    `twist=False` drops the +-3 deg turns about the hole axis (for parts guided
    by ridges, where a turn would jam).
    `roll_deg` tilts the part about x (gamma) as well while it approaches and
    meets the entrance (the first three points); it is upright again from the
    fourth. flexasm's addition: T-bar tilts about y only, so a part that is
    mirror-symmetric in y (the profile, whose slot lips land on the fixture's
    ridges at +y or -y alike) gives contacts that cannot tell the two sides
    apart; a roll puts one side lower.
    `push_depth`: how far below the entrance D is commanded at the second point, the push against the far
    wall (Publication 4: 2 mm).
    `untwist` (m; None: T-bar as printed): a point this far below the fourth turns the part back to the hole's
    orientation about its axis, so the rest of the way down is commanded aligned. T-bar's fourth point holds
    the +3 deg of its twist 10 mm below the entrance and undoes it over the 60 mm to the last point, which a
    square peg with little clearance can only follow against the walls (flexasm's addition; see
    `scenarios.SCENARIOS["square-peg"]`).
    """
    if not np.isfinite(roll_deg) or abs(roll_deg) > 20.0:
        raise ConfigError("roll_deg", roll_deg, "must be a finite angle within +-20 deg")
    if not (np.isfinite(push_depth) and 0.0 <= push_depth < depth):
        raise ConfigError("push_depth", push_depth, f"must be a finite depth in [0, {depth}) m (the hole's depth)")
    pts = T_BAR_PUB4.copy()
    pts[1, 2] = -push_depth * 1e3
    pts[-1, 2] = -(depth + overshoot) * 1e3
    if not twist:
        pts[:, 3] = 0.0
    pts[:3, 5] = roll_deg
    if untwist is not None:
        if not (np.isfinite(untwist) and 0.0 < untwist < depth + overshoot + pts[3, 2] * 1e-3):
            raise ConfigError("untwist", untwist, "must be a finite length > 0 (m) that ends above the last point")
        aligned = np.array([0.0, 0.0, pts[3, 2] - untwist * 1e3, 0.0, 0.0, 0.0])
        pts = np.insert(pts, 4, aligned, axis=0)
    return ObjectCentricPath.from_mm_deg(pts)


@dataclass(frozen=True)
class ObjectCentricPath:
    """Key poses `H_CD` (K, 4, 4) of the held part D relative to C."""

    H_CD: np.ndarray

    def __post_init__(self):
        H = np.asarray(self.H_CD, dtype=float)
        if H.ndim != 3 or H.shape[1:] != (4, 4) or len(H) < 1:
            raise ConfigError("path", H.shape, "needs at least one 4x4 pose")
        object.__setattr__(self, "H_CD", H)

    @classmethod
    def from_mm_deg(cls, points) -> "ObjectCentricPath":
        """Points `(x, y, z, alpha, beta, gamma)` in mm and deg (ZYX Euler), as the papers list them."""
        p = np.asarray(points, dtype=float)
        if p.ndim != 2 or p.shape[1] != 6 or not np.all(np.isfinite(p)):
            raise ConfigError("path", p.shape, "needs rows of 6 finite numbers (x, y, z mm; alpha, beta, gamma deg)")
        state = np.concatenate([p[:, :3] * 1e-3, np.deg2rad(p[:, 3:])], axis=1)
        return cls(se3.pose_from_state(state))

    def __len__(self) -> int:
        return len(self.H_CD)

    def interpolated(self, points_per_mm: float = 0.5, points_per_deg: float = 1.0) -> "ObjectCentricPath":
        """Refine: each segment gets max(ceil(0.5/mm * length), ceil(1/deg * angle), 1) steps."""
        out = [self.H_CD[0]]
        for H0, H1 in zip(self.H_CD[:-1], self.H_CD[1:]):
            dist_mm = 1e3 * np.linalg.norm(H1[:3, 3] - H0[:3, 3])
            ang_deg = np.rad2deg(se3.rotation_distance(H0[:3, :3], H1[:3, :3]))
            k = max(int(np.ceil(points_per_mm * dist_mm - 1e-9)), int(np.ceil(points_per_deg * ang_deg - 1e-9)), 1)
            for s in np.arange(1, k + 1) / k:
                out.append(se3.interpolate_pose(H0, H1, s))
        return ObjectCentricPath(np.array(out))

    def in_base(self, H_BC: np.ndarray) -> np.ndarray:
        """The targets `H_BD = H_BC H_CD` (K, 4, 4) for a given (estimated or nominal) pose of C."""
        return H_BC @ self.H_CD
