"""The build workcell's layout: where the table, the fixture, the storage, the tools, the screws and the nuts are.

All poses in metres in the robot base frame `B` (z up); the table top lies at `table_top_z`. These are the
*nominal* places, what the system is told; the simulator adds the unknown offsets (`offset_max`, uniform in
x and y on the table plane, and a yaw of up to `yaw_max`) to the parts in storage and to the base part in the
fixture.

Storage rule (`storage_poses`): a part rests on the table with its planned grasp's approach `n` pointing
straight down (-z of B), so that every pick is top-down; a part without a grasp lies on the largest face of
its bounding box. Slot nuts lie on the nut tray with their top face (the face under the slot's lips, z = 0 of
the nut frame, the face the nut tool's blade touches) up; screws stand head up in the screw holder's holes.
Parts keep `2 offset_max + finger_clearance` apart, so that the fingers reach between neighbours whatever the
offsets.

The part data here is plain (`StoredPart`): `flexasm.world` knows nothing of the planner.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from flexasm.errors import ConfigError

# Frames of the two tools in the rack: the tool frame is its coupling frame K (see flexasm.robot.scene).
TOOL_NAMES = ("nut_tool", "screwdriver")


@dataclass(frozen=True)
class StoredPart:
    """A part as the layout sees it: name, type, its boxes `(k, 2, 3)` (centre, half-size, part frame), the
    planned grasp's approach `n` (3,) in the part frame or None, its centre of mass (part frame; None: the
    boxes' centre), for the base part its goal pose `H_WP` (4, 4) in the product frame, and for a mesh part
    the vertices of its convex hull `hull` (V, 3) (its boxes then only bound it)."""

    name: str
    type: str
    boxes: np.ndarray  # (k, 2, 3): centre, half-size
    n: np.ndarray | None = None
    com: np.ndarray | None = None
    H_WP: np.ndarray | None = None
    hull: np.ndarray | None = None

    def corners(self) -> np.ndarray:
        """(8 k, 3) corners of the boxes in the part frame, or the hull's vertices (V, 3) of a mesh part."""
        if self.hull is not None:
            return np.asarray(self.hull, float).reshape(-1, 3)
        b = np.asarray(self.boxes, float).reshape(-1, 2, 3)
        s = np.array(np.meshgrid([-1, 1], [-1, 1], [-1, 1], indexing="ij")).reshape(3, 8).T
        return (b[:, None, 0, :] + s[None] * b[:, None, 1, :]).reshape(-1, 3)


@dataclass(frozen=True)
class CellLayout:
    """The build cell in B (metres; modelled after the cell of Publication 1 Sec. 7.1, arranged for the iiwa's
    reach). Regions are (x, y) centres and half-sizes on the table plane."""

    table_top_z: float = 0.0  # m, the arm stands on a pedestal flush with the table top
    table_centre_xy: tuple[float, float] = (0.5, 0.0)
    table_half_xy: tuple[float, float] = (0.45, 0.75)
    table_half_thickness: float = 0.02
    # assembly fixture: a plate on the table; the base part lies on it, clamped
    # 0.7 m out: a tool held horizontally into an upright profile's slot keeps the iiwa's elbow (joint 4,
    # +-120 deg) within its range; nearer the base the wrist folds past it
    fixture_centre_xy: tuple[float, float] = (0.7, 0.0)
    fixture_half_xy: tuple[float, float] = (0.16, 0.07)
    fixture_height: float = 0.01  # m, plate thickness
    # nut fixture (Publication 1 Sec. 7.1: "one fixture in which a single profile can be inserted for the
    # slot nut assembly"): a pedestal with a clamp; a profile lies on it along y of B, its ends free, so that a
    # slot nut slides in at an end and along the slot; narrower than a profile (40 mm), so that the fingers
    # touch the profile's sides and the nut tool reaches a side slot; tall enough that the gripper, around a
    # nut tool held level into a side slot, clears the table
    nut_fixture_centre_xy: tuple[float, float] = (0.66, -0.27)
    nut_fixture_half_xy: tuple[float, float] = (0.015, 0.03)
    nut_fixture_height: float = 0.08  # m
    # storage area (a region of the table, on the arm's left)
    storage_lo_xy: tuple[float, float] = (0.27, 0.22)
    storage_hi_xy: tuple[float, float] = (0.70, 0.62)
    # tool rack: the coupling frames K of the tools at rest, (x, y, z); each tool hangs in front of a post
    # beyond it (+x), its coupling face towards the arm (-x), its shaft down
    nut_tool_rest_xyz: tuple[float, float, float] = (0.50, -0.45, 0.20)
    screwdriver_rest_xyz: tuple[float, float, float] = (0.50, -0.58, 0.20)
    # screw holder: a block with a grid of square holes (columns along x, rows along y); screws stand head up
    screw_holder_centre_xy: tuple[float, float] = (0.45, -0.345)
    screw_holder_height: float = 0.025  # m, deeper than the 16 mm shank
    screw_holder_grid: tuple[int, int] = (8, 2)  # columns, rows: the 16 screws of frame-3d
    screw_holder_pitch: float = 0.03  # m, hole to hole (14 mm heads)
    screw_hole_side: float = 9.0e-3  # m, square hole for the 7.8 mm shank, modelled
    # nut tray: a plate; nuts lie on a grid, top face up
    nut_tray_centre_xy: tuple[float, float] = (0.45, -0.245)
    nut_tray_height: float = 0.01  # m
    nut_tray_grid: tuple[int, int] = (8, 2)  # columns, rows
    nut_tray_pitch: float = 0.03  # m, slot to slot (16 x 15 mm nuts, 14 mm between them)
    nut_pocket_clearance: float = 0.5e-3  # m, a nut lies in a pocket 1 mm longer and wider than itself, modelled
    # m, a bracket lies in a nest of the storage tray 1 mm longer and wider than itself, modelled like the nut
    # tray's pockets: a finger grasp centres a part across the fingers only, and a bracket's grasp along its
    # foot takes it wherever it lies there (profiles, held across their length, lie free within offset_max)
    bracket_nest_clearance: float = 0.5e-3
    # offsets of the parts in storage and of the base part in the fixture (simulation only): issue 37 goals
    offset_max: float = 5e-3  # m, uniform in x and y
    yaw_max: float = float(np.deg2rad(1.0))  # rad, uniform about z
    # gap kept between stored parts beyond 2 offset_max: a 10 mm finger (GripperSettings) and 10 mm of
    # opening margin beyond the part on each side, modelled
    finger_clearance: float = 0.03  # m
    reach_min: float = 0.35  # m, from the base axis: the iiwa's comfortable reach (flexasm's choice)
    reach_max: float = 0.8  # m

    def __post_init__(self):
        if not (self.offset_max >= 0 and self.yaw_max >= 0):
            raise ConfigError("layout.offset_max", self.offset_max, "must be >= 0")
        for name in ("nut_pocket_clearance", "bracket_nest_clearance"):
            if not getattr(self, name) >= 0:
                raise ConfigError(f"layout.{name}", getattr(self, name), "must be >= 0 m")
        lo, hi = np.asarray(self.storage_lo_xy), np.asarray(self.storage_hi_xy)
        if np.any(hi <= lo):
            raise ConfigError("layout.storage", (self.storage_lo_xy, self.storage_hi_xy), "hi must exceed lo")

    @property
    def gap(self) -> float:
        """m, the clearance between neighbouring parts in storage."""
        return 2.0 * self.offset_max + self.finger_clearance

    @property
    def fixture_top_z(self) -> float:
        return self.table_top_z + self.fixture_height

    @property
    def nut_fixture_top_z(self) -> float:
        return self.table_top_z + self.nut_fixture_height


def _rot_z(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _pose(R: np.ndarray, p) -> np.ndarray:
    H = np.eye(4)
    H[:3, :3], H[:3, 3] = R, p
    return H


FLIP_X = np.diag([1.0, -1.0, -1.0])  # a half turn about x: the part's +z points down


def _down_rotation(n: np.ndarray) -> np.ndarray:
    """A rotation R_BP with R n = -z (the approach straight down)."""
    n = np.asarray(n, float) / np.linalg.norm(n)
    target = np.array([0.0, 0.0, -1.0])
    v = np.cross(n, target)
    c = float(n @ target)
    if np.linalg.norm(v) < 1e-9:
        return np.eye(3) if c > 0 else FLIP_X
    K = np.array([[0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0]])
    R = np.eye(3) + K + K @ K / (1.0 + c)
    return np.round(R, 12)


SMALL_PART = 0.1  # m: a part whose footprint is shorter than this stands across the storage rows


def _flat_rotation(part: StoredPart) -> np.ndarray:
    """The storage rotation of a part: approach down (or its largest bounding-box face down), its longest
    horizontal extent along x of B (along the storage rows), or along y for a small part (across them)."""
    c = part.corners()
    if part.n is not None:  # the face normal nearest the approach down (a leant approach: its nearest face)
        axes = np.vstack([np.eye(3), -np.eye(3)])
        R = _down_rotation(axes[int(np.argmax(axes @ np.asarray(part.n, float)))])
    else:
        ext = c.max(axis=0) - c.min(axis=0)
        R = _down_rotation(np.eye(3)[int(np.argmin(ext))])
    w = c @ R.T
    ext = w.max(axis=0) - w.min(axis=0)
    long = max(ext[0], ext[1]) > SMALL_PART
    if (ext[1] > ext[0] + 1e-9) == long:  # long parts along the rows, small ones across them
        R = _rot_z(np.pi / 2) @ R
    return np.round(R, 12)


SUPPORT_BAND = 0.1e-3  # m: points this close to a part's lowest carry it
STABLE_MARGIN = 1.0e-3  # m: the centre of mass this far inside the support polygon (flexasm's choice)


def _check_stable(part: StoredPart, R: np.ndarray) -> None:
    """The centre of mass at least STABLE_MARGIN inside the support polygon: the convex hull, on the table
    plane, of the points of the part within SUPPORT_BAND of its lowest (box corners, or a mesh part's hull
    vertices). ConfigError otherwise."""
    b = np.asarray(part.boxes, float).reshape(-1, 2, 3)
    com = b[:, 0].mean(axis=0) if part.com is None else np.asarray(part.com, float)
    if part.hull is None:  # the bottom faces of the boxes that touch the table
        s = np.array(np.meshgrid([-1, 1], [-1, 1], [-1, 1], indexing="ij")).reshape(3, 8).T
        corners = (b[:, None, 0, :] + s[None] * b[:, None, 1, :]) @ R.T  # (k, 8, 3)
        touching = corners[..., 2].min(axis=1) < corners[..., 2].min() + 0.5e-3
        pts = corners[touching].reshape(-1, 3)
    else:
        pts = part.corners() @ R.T
    foot = pts[pts[:, 2] < pts[:, 2].min() + SUPPORT_BAND, :2]
    g = (R @ com)[:2]
    if not _inside_hull(g, foot, STABLE_MARGIN):
        raise ConfigError(f"storage {part.name}", np.round(part.n, 3) if part.n is not None else None,
                          "with its approach down the part would not rest stably (centre of mass outside its "
                          "support on the table)")


def _cross2(a: np.ndarray, b: np.ndarray):
    """z of the cross product of 2-vectors (..., 2)."""
    return a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]


def _inside_hull(g: np.ndarray, pts: np.ndarray, margin: float) -> bool:
    """Whether the point g (2,) lies at least `margin` inside the convex hull of pts (m, 2) (monotone
    chain; degenerate hulls: never)."""
    P = np.unique(np.round(pts, 12), axis=0)
    if len(P) < 3:
        return False
    P = P[np.lexsort((P[:, 1], P[:, 0]))]

    def half(points):
        out: list[np.ndarray] = []
        for q in points:
            while len(out) >= 2 and _cross2(out[-1] - out[-2], q - out[-2]) <= 0:
                out.pop()
            out.append(q)
        return out

    lower, upper = half(P), half(P[::-1])
    hull = np.array(lower[:-1] + upper[:-1])
    if len(hull) < 3:
        return False
    edges = np.roll(hull, -1, axis=0) - hull
    inward = _cross2(edges, g - hull) / np.linalg.norm(edges, axis=1)  # distances to the edges, inside > 0
    return bool(np.all(inward >= margin))


def _rest_on(R: np.ndarray, part: StoredPart, xy, z_surface: float) -> np.ndarray:
    """Pose R at which the part's footprint centre lies at `xy` and its lowest point on `z_surface`."""
    w = part.corners() @ R.T
    lo, hi = w.min(axis=0), w.max(axis=0)
    centre = 0.5 * (lo + hi)
    return _pose(R, [xy[0] - centre[0], xy[1] - centre[1], z_surface - lo[2]])


def _grid_xy(centre, grid, pitch, i: int) -> np.ndarray:
    cols, rows = grid
    col, row = i % cols, i // cols
    return np.array([centre[0] + (col - 0.5 * (cols - 1)) * pitch, centre[1] + (row - 0.5 * (rows - 1)) * pitch])


def nut_slot_xy(layout: CellLayout, i: int) -> np.ndarray:
    """(x, y) of the nut tray's slot i (row by row)."""
    return _grid_xy(layout.nut_tray_centre_xy, layout.nut_tray_grid, layout.nut_tray_pitch, i)


def screw_hole_xy(layout: CellLayout, i: int) -> np.ndarray:
    """(x, y) of the screw holder's hole i (row by row)."""
    return _grid_xy(layout.screw_holder_centre_xy, layout.screw_holder_grid, layout.screw_holder_pitch, i)


def storage_poses(layout: CellLayout, parts) -> dict[str, np.ndarray]:
    """Nominal storage poses `H_B_part` of `parts` (StoredPart), by the module's storage rule.

    Raises ConfigError where the storage area, the nut tray or the screw holder is too small, where a part
    would not rest stably or would lie outside the arm's comfortable reach.
    """
    out: dict[str, np.ndarray] = {}
    nuts = [p for p in parts if p.type == "slot_nut"]
    screws = [p for p in parts if p.type == "screw"]
    rest = [p for p in parts if p.type not in ("slot_nut", "screw")]
    if len(nuts) > int(np.prod(layout.nut_tray_grid)):
        raise ConfigError("layout.nut_tray_grid", layout.nut_tray_grid, f"{len(nuts)} slot nuts to store")
    if len(screws) > int(np.prod(layout.screw_holder_grid)):
        raise ConfigError("layout.screw_holder_grid", layout.screw_holder_grid, f"{len(screws)} screws to store")
    tray_top = layout.table_top_z + layout.nut_tray_height
    for i, p in enumerate(nuts):  # top face (nut z = 0) up: the nut's +z points down
        out[p.name] = _rest_on(FLIP_X, p, nut_slot_xy(layout, i), tray_top)
    holder_top = layout.table_top_z + layout.screw_holder_height
    for i, p in enumerate(screws):  # head up: the screw's +z (head to tip) points down; bearing face on the top
        xy = screw_hole_xy(layout, i)
        out[p.name] = _pose(FLIP_X, [xy[0], xy[1], holder_top])
    # the rest: shelf packing in rows along x, longest first
    lo, hi = np.asarray(layout.storage_lo_xy, float), np.asarray(layout.storage_hi_xy, float)
    g = layout.gap
    placed = []
    for p in rest:
        R = _flat_rotation(p)
        _check_stable(p, R)
        w = p.corners() @ R.T
        placed.append((p, R, w.max(axis=0)[:2] - w.min(axis=0)[:2]))
    placed.sort(key=lambda t: -t[2][0])
    rows: list[list[float]] = []  # shelves: [y0, depth, x cursor], first fit, longest parts first
    for p, R, (ex, ey) in placed:
        row = None
        for k, (y0, depth, x) in enumerate(rows):
            last = k == len(rows) - 1
            within = np.hypot(x + ex / 2, y0 + ey / 2) <= layout.reach_max
            if within and x + ex <= hi[0] + 1e-9 and (ey <= depth + 1e-9 or (last and y0 + ey <= hi[1] + 1e-9)):
                row = rows[k]
                break
        if row is None:
            y0 = lo[1] if not rows else rows[-1][0] + rows[-1][1] + g
            if lo[0] + ex > hi[0] + 1e-9 or y0 + ey > hi[1] + 1e-9:
                raise ConfigError("layout.storage", (layout.storage_lo_xy, layout.storage_hi_xy),
                                  f"too small for {p.name} ({ex * 1e3:.0f} x {ey * 1e3:.0f} mm) with the other "
                                  "parts")
            row = [y0, 0.0, lo[0]]
            rows.append(row)
        centre = np.array([row[2] + ex / 2, row[0] + ey / 2])
        out[p.name] = _rest_on(R, p, centre, layout.table_top_z)
        row[2] += ex + g
        row[1] = max(row[1], ey)
    for name, H in out.items():
        r = float(np.hypot(*H[:2, 3]))
        if not layout.reach_min - 1e-9 <= r <= layout.reach_max + 1e-9:
            raise ConfigError(f"storage {name}", round(r, 3), f"lies outside the arm's reach "
                              f"[{layout.reach_min}, {layout.reach_max}] m from its base axis")
    return out


def fixture_pose(layout: CellLayout, base_part: StoredPart) -> np.ndarray:
    """H_B_product: the product frame's pose with the base part lying on the fixture plate (its lowest point
    on the plate, its bounding box centred on the fixture in x and y), product z = world z, the base part's
    longest horizontal extent along x of B."""
    if base_part.H_WP is None:
        raise ConfigError(f"base part {base_part.name}", None, "needs its goal pose H_WP in the product frame")
    H_WP = np.asarray(base_part.H_WP, float)
    w = base_part.corners() @ H_WP[:3, :3].T + H_WP[:3, 3]
    ext = w.max(axis=0) - w.min(axis=0)
    R = _rot_z(np.pi / 2) if ext[1] > ext[0] + 1e-9 else np.eye(3)
    R = np.round(R, 12)
    wb = w @ R.T
    lo, hi = wb.min(axis=0), wb.max(axis=0)
    fx, fy = layout.fixture_centre_xy
    if np.any((hi - lo)[:2] > 2 * np.asarray(layout.fixture_half_xy) + 0.2):
        raise ConfigError(f"base part {base_part.name}", np.round((hi - lo) * 1e3, 1),
                          "is too large for the fixture (mm)")
    p = np.array([fx - 0.5 * (lo[0] + hi[0]), fy - 0.5 * (lo[1] + hi[1]), layout.fixture_top_z - lo[2]])
    return _pose(R, p)


def nut_fixture_pose(layout: CellLayout, part: StoredPart, n_slot: np.ndarray, entry: np.ndarray) -> np.ndarray:
    """H_B_part of a profile clamped in the nut fixture: its planned grasp's approach down (as in storage, so
    that the same grasp takes it out), its length along y of B over the pedestal, its lowest point on the
    pedestal's top. Of the two such turns, the one whose slot (outward normal `n_slot`, part frame) faces up or
    the arm's base, the nut's entry end (`entry`, part frame) nearer the base axis on a tie. ConfigError where
    the slot would face the pedestal in both."""
    R0 = _flat_rotation(part)
    best, score = None, -np.inf
    for a in (np.pi / 2, -np.pi / 2, 0.0, np.pi):
        R = np.round(_rot_z(a) @ R0, 12)
        w = part.corners() @ R.T
        ext = w.max(axis=0) - w.min(axis=0)
        if ext[1] + 1e-9 < ext[0]:
            continue  # across the pedestal
        n = R @ np.asarray(n_slot, float)
        if n[2] < -0.5:
            continue  # the slot faces down, onto the pedestal
        H = _rest_on(R, part, layout.nut_fixture_centre_xy, layout.nut_fixture_top_z)
        e = H[:3, :3] @ np.asarray(entry, float) + H[:3, 3]
        toward_base = -float(n[:2] @ H[:2, 3]) / max(float(np.hypot(H[0, 3], H[1, 3])), 1e-9)
        s = max(n[2], toward_base) - 1e-3 * float(np.hypot(e[0], e[1]))
        if s > score:
            best, score = H, s
    if best is None:
        raise ConfigError(f"nut fixture {part.name}", np.round(n_slot, 3), "the slot would face the pedestal "
                          "with the planned grasp's approach down")
    return best


def tool_rest_poses(layout: CellLayout) -> dict[str, np.ndarray]:
    """H_B_K of each tool's coupling frame at rest in the rack: the frame the gripper's coupling has with the
    flange pointing down and the flange x along B's y (`flexasm.robot.scene`: z_K = y_A, x_K = x_A), a quarter
    turn about the flange axis from the arm's home posture."""
    # z_A = -z_B, x_A = y_B -> y_A = x_B; K: x = x_A = y_B, z = y_A = x_B, y = z x x = z_B
    R = np.column_stack([(0.0, 1.0, 0.0), (0.0, 0.0, 1.0), (1.0, 0.0, 0.0)])
    return {"nut_tool": _pose(R, layout.nut_tool_rest_xyz), "screwdriver": _pose(R, layout.screwdriver_rest_xyz)}


def apply_offset(H_B: np.ndarray, dx: float, dy: float, yaw: float) -> np.ndarray:
    """The pose moved by (dx, dy) on the table plane and turned by `yaw` about the vertical through its own
    origin."""
    H = np.array(H_B, float)
    H[:3, :3] = _rot_z(yaw) @ H[:3, :3]
    H[:2, 3] += (dx, dy)
    return H
