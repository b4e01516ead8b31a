"""Where a tilted part first meets the entrance, and how far to start back so that it meets it inside.

Not in the papers. T-bar (Publication 4) tilts the part 10 deg and moves it from its first point down and
sideways to its second, so that the part's lowest point dips into the opening and slides on to the far
wall. Written for the +-5 mm left after vision, it lets the lowest point of Publication 5's round peg
meet the entrance 32.7 mm from the estimated axis, 7 mm inside the 40 mm rim: with the hole 10-20 mm
beyond the estimate in -x the point lands on the top face, T-bar's push slides it further out, and the
x = -20 mm column of Publication 5's round grid fails (docs/decisions.md, "Touchdown lead").
`touchdown_lead` moves the first point back along the first segment until the lowest point meets the
entrance plane inside the opening for every hole position of the prior's box (its worst corner), with a
margin for the arc of the tilted bottom that must clear the rim too.
"""

from __future__ import annotations

import numpy as np

from flexasm.contact.voxelmap import opening_radius  # noqa: F401  (re-exported: the lead's radius)
from flexasm.motion.path import ObjectCentricPath

# m: the lowest point must meet the entrance this far inside the rim. A round peg tilted 10 deg rests on
# the arc of its bottom within 2 mm of the lowest point, +-45 deg around it, so the arc, not the point,
# must clear the rim: with the point 2 mm inside, the arc catches the rim and stays on the top face.
TOUCHDOWN_MARGIN = 5e-3


def touchdown_lead(path: ObjectCentricPath, held_vertices: np.ndarray, radius: float, uncertainty_xy,
                   margin: float = TOUCHDOWN_MARGIN, max_lead: float = 0.06) -> float:
    """m by which to move the path's first point back along its first segment (0: as it is).

    held_vertices: the held part's mesh vertices in D; radius: the opening along the first segment's
    lateral direction (`opening_radius`); uncertainty_xy: the prior's half widths across the hole axis (m).
    The lowest point of the part, at the first point's orientation, meets the entrance plane (z = 0 in C)
    at the fraction s of the first segment; it must lie within radius - margin of every hole position of
    the box, the worst being the corner beyond it: (a + u_a)^2 + (|b| + u_b)^2 <= (radius - margin)^2, a
    along the segment, b across. Moving the first point back by L moves that point by (1 - s) L.
    """
    H0, H1 = path.H_CD[0], path.H_CD[1]
    d_xy = H1[:2, 3] - H0[:2, 3]
    if len(path) < 2 or np.linalg.norm(d_xy) < 1e-6 or radius <= margin:
        return 0.0
    e = d_xy / np.linalg.norm(d_xy)
    perp = np.array([-e[1], e[0]])
    P = np.asarray(held_vertices, dtype=float) @ H0[:3, :3].T  # vertices relative to D, in C's axes
    low = P[int(np.argmin(P[:, 2]))]
    z0, z1 = H0[2, 3] + low[2], H1[2, 3] + low[2]  # the lowest point's height at both ends
    if not (z0 > 0.0 >= z1):
        return 0.0  # the first segment does not carry the lowest point through the entrance plane
    s = z0 / (z0 - z1)
    t = H0[:2, 3] + s * d_xy + low[:2]
    a, b = float(t @ e), float(t @ perp)
    u_a, u_b = abs(float(np.asarray(uncertainty_xy) @ e)), abs(float(np.asarray(uncertainty_xy) @ perp))
    room = (radius - margin) ** 2 - (abs(b) + u_b) ** 2
    if room <= 0.0:
        return 0.0  # the lowest point (an edge's end) lies beyond the opening across the segment: no point probe
    a_max = np.sqrt(room) - u_a
    if a <= a_max:
        return 0.0
    return float(min((a - a_max) / (1.0 - s), max_lead))


def with_lead(path: ObjectCentricPath, lead: float) -> ObjectCentricPath:
    """The path with its first point moved `lead` back along the first segment's lateral direction."""
    if lead <= 0.0:
        return path
    H = path.H_CD.copy()
    d_xy = H[1, :2, 3] - H[0, :2, 3]
    H[0, :2, 3] -= lead * d_xy / np.linalg.norm(d_xy)
    return ObjectCentricPath(H)
