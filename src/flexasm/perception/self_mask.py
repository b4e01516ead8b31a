"""Where the robot's own body lies in an image: its links and the held part, drawn through the calibrated camera.

What a real robot knows without looking: its description file (the links' visible shapes), its kinematic
model at the measured joint positions q, the grasp H_AD and the held part's mesh. The shapes are posed by
the product of exponentials of `RobotModel` (a link moves with the joints above it), projected through the
calibrated `PinholeCamera` and filled: a convex shape as the convex hull of its projected vertices, any
other mesh triangle by triangle, each pixel whose centre lies inside (the rule of a GPU's rasteriser). The
silhouette is drawn whole, whatever may stand in front of it, and widened by a margin for the calibration
error. The detector (`hole_detector`) takes no edge inside it for the rim of the hole.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import trimesh

from flexasm.errors import ConfigError, InputFileError
from flexasm.estimation.camera import PinholeCamera
from flexasm.geometry import se3
from flexasm.robot.kinematics import RobotModel

__all__ = ["RobotGeometry", "RobotSilhouette", "Shape", "fill_convex"]

_VISIBLE_GROUPS = (0, 1, 2)  # the geom groups MuJoCo shows by default: a description's visible shapes


@dataclass(frozen=True)
class Shape:
    """A rigid visible shape: its vertices (V, 3) where they lie in B at q = 0 (the held part's: in D), the
    number of chain joints that move it (`joints`, 0: fixed to the base) and its triangles (F, 3) where it is
    not convex (None: convex, drawn as the hull of its vertices)."""

    vertices: np.ndarray
    joints: int
    faces: np.ndarray | None = None


class RobotGeometry:
    """The visible shapes of a robot's description file (MJCF or URDF), ready to be posed by `RobotModel`.

    MuJoCo only parses and compiles the file here (as `RobotModel.from_file` does); shapes are the geoms of
    the base body and the bodies below it in MuJoCo's default visible groups, primitives tessellated finely
    (64 segments around), meshes as they are.
    """

    def __init__(self, shapes: list[Shape]):
        self.shapes = list(shapes)

    @classmethod
    def from_model(cls, robot: RobotModel, path=None, groups=_VISIBLE_GROUPS) -> RobotGeometry:
        """The shapes of the description `path` (default: the file `robot` was loaded from)."""
        import mujoco  # a parser here, not a simulator

        path = robot.source if path is None else path
        if path is None:
            raise ConfigError("robot.source", None, "the robot model names no description file to draw it from")
        path = Path(path)
        try:
            spec = mujoco.MjSpec.from_file(str(path))
            spec.compiler.fusestatic = False
            m = spec.compile()
        except Exception as e:  # MuJoCo raises ValueError with its parser's message
            problem = " ".join(str(e).split())
            raise InputFileError(path, f"MuJoCo could not load it with its shapes: {problem}") from None
        d = mujoco.MjData(m)
        d.qpos[:] = m.qpos0
        index = {name: i for i, name in enumerate(robot.joint_names)}
        chain = [m.joint(name).id for name in robot.joint_names]
        d.qpos[m.jnt_qposadr[chain]] = 0.0
        mujoco.mj_kinematics(m, d)
        b_id = m.body(robot.base_body).id
        H_BW = se3.inv(se3.make_pose(d.xmat[b_id].reshape(3, 3), d.xpos[b_id]))
        joints = _joints_above(m, b_id, index)
        shapes = []
        for g in range(m.ngeom):
            body = int(m.geom_bodyid[g])
            if body not in joints or int(m.geom_group[g]) not in groups or m.geom_rgba[g, 3] == 0:
                continue
            mesh = _geom_mesh(mujoco, m, g)
            if mesh is None:
                continue
            H_Bg = H_BW @ se3.make_pose(d.geom_xmat[g].reshape(3, 3), d.geom_xpos[g])
            v = mesh.vertices @ H_Bg[:3, :3].T + H_Bg[:3, 3]
            shapes.append(Shape(v, joints[body], None if mesh.is_convex else np.asarray(mesh.faces)))
        return cls(shapes)


def _joints_above(m, base: int, index: dict[str, int]) -> dict[int, int]:
    """{body: number of chain joints that move it} for the base body and every body below it."""
    out = {base: 0}
    for b in range(base + 1, m.nbody):  # parents come before children in MuJoCo's body order
        parent = int(m.body_parentid[b])
        if parent not in out:
            continue
        own = [index[m.joint(j).name] + 1 for j in range(m.body_jntadr[b], m.body_jntadr[b] + m.body_jntnum[b])
               if m.joint(j).name in index]
        out[b] = max([out[parent], *own])
    return out


def _geom_mesh(mujoco, m, g: int) -> trimesh.Trimesh | None:
    """The geom's surface in its own frame; None for unbounded types (plane, height field)."""
    t, size = int(m.geom_type[g]), m.geom_size[g]
    G = mujoco.mjtGeom
    if t == G.mjGEOM_SPHERE:
        return trimesh.creation.icosphere(subdivisions=3, radius=size[0])
    if t == G.mjGEOM_ELLIPSOID:
        s = trimesh.creation.icosphere(subdivisions=3)
        s.apply_scale(size[:3])
        return s
    if t == G.mjGEOM_CAPSULE:
        return trimesh.creation.capsule(height=2 * size[1], radius=size[0], count=[64, 32])
    if t == G.mjGEOM_CYLINDER:
        return trimesh.creation.cylinder(radius=size[0], height=2 * size[1], sections=64)
    if t == G.mjGEOM_BOX:
        return trimesh.creation.box(extents=2 * size[:3])
    if t == G.mjGEOM_MESH:
        k = int(m.geom_dataid[g])
        v = m.mesh_vert[m.mesh_vertadr[k]:m.mesh_vertadr[k] + m.mesh_vertnum[k]]
        f = m.mesh_face[m.mesh_faceadr[k]:m.mesh_faceadr[k] + m.mesh_facenum[k]]
        return trimesh.Trimesh(np.asarray(v, float), np.asarray(f, int), process=False)
    return None


class RobotSilhouette:
    """The robot's own body in the image of a camera: its links and the held part, at joint positions q.

    robot: the kinematic model; held_mesh: the held part's mesh in D, grasped at H_AD (None: nothing held);
    margin_px: how far the silhouette is widened (the calibration error's image, plus some); scale: it is
    drawn at 1/scale of the image's resolution and enlarged (the margin covers the coarser edge).
    """

    def __init__(self, robot: RobotModel, held_mesh: trimesh.Trimesh | None = None, H_AD: np.ndarray | None = None,
                 margin_px: int = 10, scale: int = 4, geometry: RobotGeometry | None = None):
        if margin_px < 0 or scale < 1:
            raise ConfigError("self_mask.margin_px", (margin_px, scale), "needs a margin >= 0 and a scale >= 1")
        self.robot = robot
        self.geometry = RobotGeometry.from_model(robot) if geometry is None else geometry
        self.margin_px, self.scale = int(margin_px), int(scale)
        self.H_AD = np.eye(4) if H_AD is None else np.asarray(H_AD, dtype=float)
        self.held: Shape | None = None
        if held_mesh is not None:
            faces = None if held_mesh.is_convex else np.asarray(held_mesh.faces)
            self.held = Shape(np.asarray(held_mesh.vertices, dtype=float), robot.n_joints, faces)

    def mask(self, camera: PinholeCamera, q) -> np.ndarray:
        """(height, width) bool: where the robot's body lies in the camera's image at joint positions q."""
        k = self.scale
        small = np.zeros((-(-camera.height // k), -(-camera.width // k)), np.uint8)
        for V_B, faces in self.posed(q):
            self._fill(small, camera.project(V_B) / k, faces)
        big = cv2.resize(small, (camera.width, camera.height), interpolation=cv2.INTER_NEAREST)
        if self.margin_px > 0:
            d = 2 * self.margin_px + 1
            big = cv2.dilate(big, np.ones((d, d), np.uint8))
        return big.astype(bool)

    def posed(self, q) -> list[tuple[np.ndarray, np.ndarray | None]]:
        """[(vertices (V, 3) in B at q, faces or None)] of every shape, the held part's last."""
        robot = self.robot
        n = robot.n_joints
        q = np.asarray(q, dtype=float)
        # G_k = exp([t_1] q_1) ... exp([t_k] q_k): the flange pose with the joints after k at zero, times H_BA0^-1.
        Q = np.tril(np.ones((n + 1, n)), -1) * q
        G = robot.fk_batch(Q) @ se3.inv(robot.H_BA0)
        out = [(s.vertices @ G[s.joints, :3, :3].T + G[s.joints, :3, 3], s.faces) for s in self.geometry.shapes]
        if self.held is not None:
            H_BD = robot.fk(q, self.H_AD)
            out.append((self.held.vertices @ H_BD[:3, :3].T + H_BD[:3, 3], self.held.faces))
        return out

    @staticmethod
    def _fill(img: np.ndarray, uv: np.ndarray, faces: np.ndarray | None) -> None:
        """Fill a shape's projected vertices uv (V, 2), in pixels of img, into img; vertices behind the camera
        (NaN) are left out."""
        ok = np.all(np.isfinite(uv), axis=1)
        if faces is None:
            if ok.sum() >= 3:
                fill_convex(img, cv2.convexHull(uv[ok].astype(np.float32))[None, :, 0, :].astype(float))
            return
        fill_convex(img, uv[faces[np.all(ok[faces], axis=1)]])


def fill_convex(img: np.ndarray, polygons: np.ndarray) -> None:
    """Set the pixels of img (H, W) whose centres lie inside any of the convex polygons (P, M, 2), given in the
    model's pixel coordinates (pixel (i, j) covers [i, i + 1) x [j, j + 1)): the sampling rule of a GPU
    rasteriser. Each polygon's rows are intersected with its edges at once."""
    if len(polygons) == 0:
        return
    h, w = img.shape
    P = polygons - 0.5  # pixel centres at integers
    y0 = max(int(np.ceil(P[..., 1].min())), 0)
    y1 = min(int(np.floor(P[..., 1].max())), h - 1)
    if y0 > y1:
        return
    y = np.arange(y0, y1 + 1, dtype=float)[None, :, None]  # (1, R, 1)
    a, b = P[:, None, :, :], np.roll(P, -1, axis=1)[:, None, :, :]  # (P, 1, M, 2)
    ay, by = a[..., 1], b[..., 1]
    crosses = (np.minimum(ay, by) <= y) & (y <= np.maximum(ay, by)) & (ay != by)  # (P, R, M)
    with np.errstate(divide="ignore", invalid="ignore"):
        x = a[..., 0] + (y - ay) * (b[..., 0] - a[..., 0]) / (by - ay)
    i0 = np.ceil(np.where(crosses, x, np.inf).min(axis=2))  # (P, R)
    i1 = np.floor(np.where(crosses, x, -np.inf).max(axis=2))
    i0, i1 = np.maximum(i0, 0), np.minimum(i1, w - 1)
    p, r = np.nonzero(i0 <= i1)
    if len(p) == 0:
        return
    rows = y0 + r
    edges = np.zeros((h, w + 1), np.int32)
    np.add.at(edges, (rows, i0[p, r].astype(int)), 1)
    np.add.at(edges, (rows, i1[p, r].astype(int) + 1), -1)
    img[np.cumsum(edges[:, :w], axis=1) > 0] = 1
