"""Grasps under constraints (Publication 1 Sec. 4) for a two-finger parallel gripper.

A grasp holds one part: the pads' centre `c` (product frame), the closing axis `a` (the fingers
move along +-a), the approach `n` (from the palm towards the part) and the opening `w` (the part's
width along a). Each finger is a box of the gripper's finger size, `depth` along a, `width` along
n x a, reaching from the pad centre `length - width / 2` back towards the palm and `width / 2`
beyond it (the tip); behind the fingers the palm, the housing (`palm_*`), a box as wide as the gripper.

The grasp database of a part (`part_grasps`, in the part frame, cached per geometry):

- profiles: samples every `profile_grasp_step_mm` along the main axis, closing across each pair
  of faces, approaching from both remaining faces (4 grasps per sample);
- angle brackets (predefined): across the bracket's width on each foot, approaching along the
  foot from its free end and from outside the foot;
- mesh parts: samples along the longest axis of the oriented bounding box, closing across the
  other two axes where the part fits the stroke;
- screws and slot nuts are not held by the gripper: the screwdriver and the nut tool take them
  along the screw axis (`TOOLS`), so they need no finger check.

For a joining operation (`GraspTable.feasible`) the union of the moving side's part grasps is kept
where the fingers, swept along the disassembly direction (the space the joining motion needs:
restriction area b of the paper), stay clear of every part but the one held, and where the opening
fits the stroke; the rest is sorted by distance from the moving side's centre of mass.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np

from flexasm.planning.config import GripperSettings
from flexasm.planning.kit import BRACKET_LEG, BRACKET_WIDTH, PROFILE_SIZE, SCREW_HEAD_HEIGHT, PartGeometry
from flexasm.planning.spec import PlacedPart

TOOLS = {"screw": "screwdriver", "slot_nut": "nut_tool"}  # the rest: "gripper"
BRACKET_TILTS_DEG = (30.0, 45.0)  # deg, leant grasps of a bracket's foot (after the upright ones)
SWEEP = 1.0  # m, how far a joining motion is followed for the fingers (past it the parts are apart)

# The space a tool takes beside the part it carries, as boxes (lo, hi) in the part frame (flexasm.robot.scene
# builds the tools to these sizes): the nut tool's blade stands on the slot nut's top face (z = 0) and leaves
# the profile through the slot opening (8.2 mm), so it is 6 mm wide; the screwdriver's bit and shaft stand on
# the screw head's top, 12 mm across (a magnetic bit holder). Along a joining motion these must clear the
# fixed side, as the fingers do; 60 mm of each is checked here, the rest of the tool and the arm by the
# validation in simulate mode (flexasm.skills).
TOOL_SWEEP_MARGIN = 0.01  # m, the tool is followed this far past the point where its part is free
TOOL_BOXES = {
    "slot_nut": (((-5.0e-3, -3.0e-3, -0.06), (5.0e-3, 3.0e-3, 0.0)),),
    "screw": (((-6.0e-3, -6.0e-3, -0.06), (6.0e-3, 6.0e-3, -SCREW_HEAD_HEIGHT - 1.0e-3)),),
}


@dataclass(frozen=True)
class Grasp:
    part: int  # index of the held part
    c: np.ndarray  # (3,) pad centre, product frame
    a: np.ndarray  # (3,) closing axis
    n: np.ndarray  # (3,) approach
    width: float  # m, opening at the part

    def to_json(self, names) -> dict:
        return {"part": names[self.part], "centre_m": np.round(self.c, 5).tolist(),
                "closing_axis": np.round(self.a, 4).tolist(), "approach": np.round(self.n, 4).tolist(),
                "opening_mm": round(self.width * 1e3, 2)}


def tool(part_type: str) -> str:
    return TOOLS.get(part_type, "gripper")


@functools.lru_cache(maxsize=256)
def _database(geom: PartGeometry, step: float, finger_width: float,
              clearance: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(c (G, 3), a (G, 3), n (G, 3), width (G,)) in the part frame."""
    C, A, N, W = [], [], [], []
    ex, ey, ez = np.eye(3)
    if geom.type == "profile":
        length = float(geom.mesh.bounds[1, 2] - geom.mesh.bounds[0, 2])
        zs = np.arange(step, length - step / 2, step) if length > 2 * step else [length / 2]
        for z in zs:
            for a, n in ((ex, ey), (ex, -ey), (ey, ex), (ey, -ex)):
                C.append((0.0, 0.0, z)), A.append(a), N.append(n), W.append(PROFILE_SIZE)
    elif geom.type == "angle_bracket":
        L = BRACKET_LEG
        # foot on z = 0 along +x, from its free end (n = -x) and from outside (n = -z), the fingers'
        # edge (or tips) `clearance` above the profile face the foot lies on; the other foot mirrored
        h = finger_width / 2 + clearance
        for c, n in (((0.75 * L, 0.0, h), -ex), ((0.75 * L, 0.0, h), -ez),
                     ((h, 0.0, 0.75 * L), -ez), ((h, 0.0, 0.75 * L), -ex)):
            C.append(c), A.append(ey), N.append(n), W.append(BRACKET_WIDTH)
        # from outside a foot with the palm leant away from the other foot (and the profile it stands on):
        # the arm's wrist keeps clear of that profile
        # (the pads' lower tip corner, finger_width / 2 along n and across it from the pad centre, stays
        # `clearance` above that face)
        for t in np.radians(BRACKET_TILTS_DEG):
            ht = finger_width / 2 * (np.cos(t) + np.sin(t)) + clearance
            for c, n in (((0.75 * L, 0.0, ht), -(np.cos(t) * ez + np.sin(t) * ex)),
                         ((ht, 0.0, 0.75 * L), -(np.cos(t) * ex + np.sin(t) * ez))):
                C.append(c), A.append(ey), N.append(n), W.append(BRACKET_WIDTH)
    elif geom.type == "mesh":
        to_obb = geom.mesh.bounding_box_oriented
        H, ext = np.asarray(to_obb.primitive.transform), np.asarray(to_obb.primitive.extents)
        order = np.argsort(-ext)
        long_ax = order[0]
        L = ext[long_ax]
        for s in np.linspace(-0.3, 0.3, 5) * L:
            for close in order[1:]:
                other = [k for k in order[1:] if k != close][0]
                for sign in (1.0, -1.0):
                    C.append(H[:3, 3] + s * H[:3, long_ax]), A.append(H[:3, close])
                    N.append(sign * H[:3, other]), W.append(ext[close])
    if not C:
        return (np.zeros((0, 3)),) * 3 + (np.zeros(0),)
    return tuple(np.array(v, float) for v in (C, A, N, W))


MESH_PITCH = 4e-3  # m, voxels standing for a mesh part in the finger tests (modelled)


@functools.lru_cache(maxsize=64)
def _mesh_voxels(geom: PartGeometry, pitch: float) -> np.ndarray:
    """(V, 3) part-frame centres of the filled voxels covering the mesh (trimesh's voxelisation)."""
    return np.asarray(geom.mesh.voxelized(pitch).fill().points, float)


def part_boxes(part: PlacedPart) -> tuple[np.ndarray, np.ndarray]:
    """(lo (Q, 3), hi (Q, 3)) product-frame boxes covering a mesh part: its voxels' bounds."""
    c = _mesh_voxels(part.geom, MESH_PITCH)
    R, p = part.H_WP[:3, :3], part.H_WP[:3, 3]
    half = 0.5 * MESH_PITCH * np.abs(R).sum(axis=1)  # the rotated voxel's bounds
    w = c @ R.T + p
    return w - half, w + half


def part_grasps(index: int, part: PlacedPart, g: GripperSettings) -> list[Grasp]:
    """The part's grasp database in the product frame."""
    if part.type in TOOLS:
        return []
    c, a, n, w = _database(part.geom, g.profile_grasp_step_mm * 1e-3, g.finger_width_mm * 1e-3, g.clearance_mm * 1e-3)
    R, p = part.H_WP[:3, :3], part.H_WP[:3, 3]
    return [Grasp(index, R @ c[k] + p, R @ a[k], R @ n[k], float(w[k])) for k in range(len(w))]


def tool_boxes(part: PlacedPart) -> tuple[np.ndarray, np.ndarray]:
    """(lo (k, 3), hi (k, 3)) product-frame bounds of the tool that carries `part` (TOOL_BOXES)."""
    R, p = part.H_WP[:3, :3], part.H_WP[:3, 3]
    lo, hi = [], []
    for b_lo, b_hi in TOOL_BOXES[part.type]:
        c, h = (np.add(b_lo, b_hi) / 2), (np.subtract(b_hi, b_lo) / 2)
        c_w, h_w = R @ c + p, np.abs(R) @ h
        lo.append(c_w - h_w)
        hi.append(c_w + h_w)
    return np.array(lo), np.array(hi)


BOXES_PER_GRASP = 3  # two fingers and the palm


def finger_boxes(gr: Grasp, g: GripperSettings) -> np.ndarray:
    """(3, 8, 3) corners of the two finger boxes and of the palm (the housing the fingers stand on)."""
    depth, width, length = g.finger_depth_mm * 1e-3, g.finger_width_mm * 1e-3, g.finger_length_mm * 1e-3
    b = np.cross(gr.n, gr.a)
    s = np.array(np.meshgrid([-1, 1], [-1, 1], [-1, 1], indexing="ij")).reshape(3, 8).T
    half = np.array([depth / 2, width / 2, length / 2])
    axes = np.column_stack([gr.a, b, gr.n])
    out = []
    for side in (1.0, -1.0):
        centre = gr.c + side * gr.a * (gr.width / 2 + g.clearance_mm * 1e-3 + depth / 2) \
            - gr.n * (length / 2 - width / 2)
        out.append(centre + (s * half) @ axes.T)
    palm = np.array([g.palm_width_mm, g.palm_thickness_mm, g.palm_depth_mm]) * 1e-3 / 2
    centre = gr.c - gr.n * (length - width / 2 + palm[2])
    out.append(centre + (s * palm) @ axes.T)
    return np.array(out)


def _sweep_intervals(u: np.ndarray, flo, fhi, blo, bhi) -> tuple[np.ndarray, np.ndarray]:
    """(t_near, t_far) (F, Q): box f moved by t u overlaps box q for t in (t_near, t_far)."""
    lo = blo[None] - fhi[:, None]  # (F, Q, 3): the offsets at which the boxes overlap
    hi = bhi[None] - flo[:, None]
    with np.errstate(divide="ignore", invalid="ignore"):
        t1, t2 = lo / u, hi / u
        zero = u == 0
        inside = (lo < 0) & (hi > 0)
        t_near = np.where(zero, np.where(inside, -np.inf, np.inf), np.minimum(t1, t2)).max(axis=2)
        t_far = np.where(zero, np.where(inside, np.inf, -np.inf), np.maximum(t1, t2)).min(axis=2)
    return t_near, t_far


def _sweep_hits(u: np.ndarray | None, flo, fhi, blo, bhi, sweep: float = SWEEP) -> np.ndarray:
    """(F, Q) True where box f (flo, fhi (F, 3)), moved by t u for t in [0, sweep] (u None: not
    moved), overlaps box q (blo, bhi (Q, 3)) with positive volume: a ray test on their Minkowski
    difference, exact for axis-aligned boxes."""
    if u is None:
        return np.all((blo[None] - fhi[:, None] < 0) & (bhi[None] - flo[:, None] > 0), axis=2)
    t_near, t_far = _sweep_intervals(u, flo, fhi, blo, bhi)
    return np.minimum(t_far, sweep) - np.maximum(t_near, 0.0) > 1e-9


class GraspTable:
    """Every part's grasps with their finger boxes (axis-aligned bounds), and which parts they hit
    where the part sits (`static`) and along a joining motion (`swept`), cached per part and
    direction; `feasible` combines them for a cut."""

    def __init__(self, parts, piece_boxes, g: GripperSettings):
        self.g, self.n = g, len(parts)
        stroke, narrow = g.stroke_mm * 1e-3, g.min_grip_mm * 1e-3
        self.grasps = [[gr for gr in part_grasps(i, p, g) if narrow <= gr.width <= stroke]
                       for i, p in enumerate(parts)]
        self.centres = [np.array([gr.c for gr in gs]).reshape(-1, 3) for gs in self.grasps]
        self.flo, self.fhi = [], []
        for gs in self.grasps:
            f = np.array([finger_boxes(gr, g) for gr in gs]).reshape(-1, 8, 3) if gs else np.zeros((0, 8, 3))
            self.flo.append(f.min(axis=1))  # (3 G, 3), the fingers and palm of grasp k at rows 3k .. 3k + 2
            self.fhi.append(f.max(axis=1))
        self.blo = np.concatenate([b[0] for b in piece_boxes])
        self.bhi = np.concatenate([b[1] for b in piece_boxes])
        counts = [len(b[0]) for b in piece_boxes]
        self.counts = np.array(counts, dtype=int)
        self.starts = np.concatenate([[0], np.cumsum(counts)[:-1]]).astype(int)
        self._static: dict = {}
        self._swept: dict = {}

    def _per_part(self, hits: np.ndarray, i: int) -> np.ndarray:
        """(3 G, Q) box hits -> (G, n) part hits, the held part i excluded."""
        per = np.logical_or.reduceat(hits, self.starts, axis=1) if hits.shape[0] else np.zeros((0, self.n), bool)
        per = per.reshape(-1, BOXES_PER_GRASP, self.n).any(axis=1)
        per[:, i] = False
        return per

    def static(self, i: int) -> np.ndarray:
        if i not in self._static:
            self._static[i] = self._per_part(_sweep_hits(None, self.flo[i], self.fhi[i], self.blo, self.bhi), i)
        return self._static[i]

    def swept(self, i: int, k: int, u: np.ndarray) -> np.ndarray:
        if (i, k) not in self._swept:
            self._swept[i, k] = self._per_part(_sweep_hits(u, self.flo[i], self.fhi[i], self.blo, self.bhi), i)
        return self._swept[i, k]

    def tool_clear(self, i: int, part: PlacedPart, fixed, u: np.ndarray) -> bool:
        """The tool carrying part i (a screw or slot nut) clears the fixed side along the joining motion
        (disassembly direction u), the part it goes into included: the blade passes the slot opening."""
        fixed_rows = np.concatenate([np.arange(self.starts[j], self.starts[j] + self.counts[j]) for j in fixed])
        plo, phi = self.blo[self.starts[i]:self.starts[i] + self.counts[i]], \
            self.bhi[self.starts[i]:self.starts[i] + self.counts[i]]
        # the tool follows the part until the part has left the fixed side it sits in (then the transfer
        # takes over): the end of the overlaps that hold at the start
        t_near, t_far = _sweep_intervals(u, plo, phi, self.blo[fixed_rows], self.bhi[fixed_rows])
        overlap = (t_near <= 1e-9) & (t_far > 1e-9)
        leave = float(np.minimum(t_far[overlap], SWEEP).max()) if overlap.any() else 0.0
        lo, hi = tool_boxes(part)
        hits = _sweep_hits(u, lo, hi, self.blo, self.bhi, sweep=leave + TOOL_SWEEP_MARGIN)  # (k, Q)
        per = np.logical_or.reduceat(hits, self.starts, axis=1).any(axis=0)  # (n,)
        return not per[list(fixed)].any()

    def feasible(self, moving, fixed, k: int, u: np.ndarray, centre_of_mass: np.ndarray) -> list[Grasp]:
        """Grasps of the moving side for a joining along -u (u = D[k], the disassembly direction),
        clear of the moving side's other parts and, along the motion, of the fixed side; nearest
        the moving side's centre of mass first."""
        mv, fx = np.zeros(self.n, bool), np.zeros(self.n, bool)
        mv[list(moving)], fx[list(fixed)] = True, True
        found, dist = [], []
        for i in moving:
            if not self.grasps[i]:
                continue
            ok = np.flatnonzero(~self.static(i)[:, mv].any(axis=1) & ~self.swept(i, k, u)[:, fx].any(axis=1))
            found += [self.grasps[i][j] for j in ok]
            dist.append(np.linalg.norm(self.centres[i][ok] - centre_of_mass, axis=1))
        if not found:
            return []
        return [found[j] for j in np.argsort(np.concatenate(dist), kind="stable")]
