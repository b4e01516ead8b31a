"""Rotational symmetry of a part about an axis, found from its mesh.

A held part that is invariant under any rotation about its frame's z axis (a
round peg) is in the same place however it is turned about that axis: its
angle about the axis is no part of an assembly error (Publication 5 Sec. V:
"the rotation around the z-axis is unobservable"). Judged from the geometry,
so a user's mesh gets the same treatment as ours.
"""

from __future__ import annotations

import igl
import numpy as np
import trimesh

from flexasm.errors import ConfigError

SYMMETRY_TOL = 1e-4  # m: a 128-gon of 79 mm deviates 0.01 mm from its circle; a 0.1 mm flat is not round
_ANGLES = np.deg2rad([7.0, 37.0, 91.0, 143.0, 211.0])  # no divisor of a polygon's step we use


def is_axisymmetric(mesh: trimesh.Trimesh, H_PF: np.ndarray | None = None, tol: float = SYMMETRY_TOL,
                    n: int = 2000, seed: int = 0) -> bool:
    """Whether `mesh` (in its part frame P) maps onto itself, within `tol`, when turned about the z axis of
    frame F (`H_PF`, identity: P's own z axis) by any angle: surface samples turned by a few unrelated
    angles all lie within `tol` of the surface."""
    if not (np.isfinite(tol) and tol > 0):
        raise ConfigError("symmetry tol", tol, "must be a finite length > 0 in m")
    H = np.eye(4) if H_PF is None else np.asarray(H_PF, dtype=float)
    V = np.ascontiguousarray(mesh.vertices, dtype=np.float64)
    F = np.ascontiguousarray(mesh.faces, dtype=np.int64)
    p, _ = trimesh.sample.sample_surface(mesh, n, seed=seed)
    p_F = (np.asarray(p) - H[:3, 3]) @ H[:3, :3]  # in F
    for a in _ANGLES:
        c, s = np.cos(a), np.sin(a)
        R = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
        q = (p_F @ R.T) @ H[:3, :3].T + H[:3, 3]  # turned about F's z, back in P
        d2 = igl.point_mesh_squared_distance(np.ascontiguousarray(q), V, F)[0]
        if float(np.sqrt(np.max(d2))) > tol:
            return False
    return True


def tilt_and_turn(R_TD: np.ndarray) -> tuple[float, float]:
    """(tilt, turn) in rad of a relative rotation: the angle between the z axes, and the rest, a turn about z
    (R_TD = R_tilt R_z(turn), R_tilt the shortest rotation taking z onto R_TD's z)."""
    z = R_TD[:, 2]
    tilt = float(np.arccos(np.clip(z[2], -1.0, 1.0)))
    axis = np.cross([0.0, 0.0, 1.0], z)
    s = np.linalg.norm(axis)
    if s < 1e-12:
        R_tilt = np.eye(3) if z[2] > 0 else np.diag([1.0, -1.0, -1.0])
    else:
        k = axis / s
        K = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
        R_tilt = np.eye(3) + np.sin(tilt) * K + (1 - np.cos(tilt)) * K @ K
    R_z = R_tilt.T @ R_TD
    return tilt, float(abs(np.arctan2(R_z[1, 0], R_z[0, 0])))
