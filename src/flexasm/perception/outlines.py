"""Outlines of a part's cross-section: the openings a camera sees in its top face, and the part's outer edge.

Plain geometry on the part's mesh in its own frame C (z up, the entrance plane at z = 0): the detector
(`hole_detector`) fits these outlines to the rim it sees; nothing here knows a camera or an image.
"""

from __future__ import annotations

from typing import Literal

import cv2
import numpy as np
import trimesh

__all__ = ["hole_openings", "outline_samples", "section_loops"]


def section_loops(mesh: trimesh.Trimesh, z: float) -> list[np.ndarray]:
    """Closed loops (each (n, 2)) of the mesh's cross-section with the plane at height z."""
    segs = trimesh.intersections.mesh_plane(mesh, plane_normal=[0, 0, 1], plane_origin=[0, 0, z])[:, :, :2]

    def key(p):  # segment ends meet at identical points; rounding makes them hashable
        return (round(float(p[0]), 7), round(float(p[1]), 7))

    at: dict[tuple, list[int]] = {}
    for i, (a, b) in enumerate(segs):
        at.setdefault(key(a), []).append(i)
        at.setdefault(key(b), []).append(i)
    unused, loops = set(range(len(segs))), []
    while unused:
        i = unused.pop()
        loop, cur = [segs[i][0]], key(segs[i][1])
        while True:
            nxt = [j for j in at[cur] if j in unused]
            if not nxt:
                break
            unused.discard(nxt[0])
            a, b = segs[nxt[0]]
            p = b if key(a) == cur else a
            loop.append(a if key(a) == cur else b)
            cur = key(p)
        loops.append(np.array(loop))
    return loops


def hole_openings(mesh: trimesh.Trimesh, z: float) -> list[np.ndarray]:
    """Outlines (n, 2) of the openings of a part's cross-section at height z: loops inside another loop."""
    loops = section_loops(mesh, z)
    return [loop for i, loop in enumerate(loops) if _inside_another(loops, i)]


def _inside_another(loops: list[np.ndarray], i: int) -> bool:
    """Whether loop i lies inside another of the loops (tested at a point of the loop itself: its centroid
    may lie inside an inner loop, the outline of a block around its hole)."""
    c = tuple(float(v) for v in loops[i][0])
    return any(cv2.pointPolygonTest(other.astype(np.float32), c, False) > 0 for j, other in enumerate(loops) if j != i)


def outline_samples(mesh: trimesh.Trimesh, z: float, spacing: float = 0.5e-3,
                    which: Literal["opening", "outer"] = "opening") -> tuple[np.ndarray, np.ndarray]:
    """Points (M, 3) every `spacing` along an outline of the cross-section at height z, in C, and their unit
    normals (M, 3) pointing into the material (the top face): `opening`, the opening around C's axis (normals
    away from it); `outer`, the part's outer outline, the largest loop (normals inwards). Empty if there is
    no such loop (no opening; an outer outline that is the opening's own, a part that is only a ring)."""
    if which == "outer":
        loops = section_loops(mesh, z)
        outer = [lp for i, lp in enumerate(loops) if not _inside_another(loops, i)]
        if not outer or len(outer) == len(loops):  # no opening: its outline is all the detector would see
            return np.zeros((0, 3)), np.zeros((0, 3))
        pts, nrm = _sampled(max(outer, key=lambda lp: abs(_signed_area(lp))), z, spacing)
        return pts, -nrm
    loops = hole_openings(mesh, z)
    around = [lp for lp in loops if cv2.pointPolygonTest(lp.astype(np.float32), (0.0, 0.0), False) > 0]
    if not (around or loops):
        return np.zeros((0, 3)), np.zeros((0, 3))
    return _sampled(max(around or loops, key=lambda lp: abs(_signed_area(lp))), z, spacing)


def _sampled(loop: np.ndarray, z: float, spacing: float) -> tuple[np.ndarray, np.ndarray]:
    """Points (M, 3) every `spacing` along a closed loop (n, 2) at height z and their outward unit normals."""
    closed = np.vstack([loop, loop[:1]])
    seg = np.diff(closed, axis=0)
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(seg, axis=1))])
    m = int(np.clip(np.ceil(s[-1] / spacing), 32, 400))
    at = np.linspace(0.0, s[-1], m, endpoint=False)
    k = np.clip(np.searchsorted(s, at, side="right") - 1, 0, len(seg) - 1)
    pts = closed[k] + ((at - s[k]) / np.maximum(s[k + 1] - s[k], 1e-12))[:, None] * seg[k]
    tan = seg[k] / np.linalg.norm(seg[k], axis=1, keepdims=True)
    out = np.column_stack([tan[:, 1], -tan[:, 0]]) * np.sign(_signed_area(loop))  # right of a CCW loop: outward
    zeros = np.zeros((m, 1))
    return np.hstack([pts, zeros + z]), np.hstack([out, zeros])


def _signed_area(loop: np.ndarray) -> float:
    x, y = loop[:, 0], loop[:, 1]
    return 0.5 * float(np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y))
