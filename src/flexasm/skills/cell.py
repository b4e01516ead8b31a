"""The build cell as the skills know it: the product, its plan, the layout, the robot's kinematics and tools,
the initial world state, and the believed scene for the simulate mode's checks.

Frames: the workcell frame of the world state is the robot base `B`; the product frame `W` (the
specification's) lies at `H_BW` once the base part is in the fixture; a part's frame `P`. The robot's task
frame `T` is the gripper's TCP (`tcp`, between the pad centres, x the closing axis a, z the approach n of
`flexasm.planning.grasps`) or the mounted tool's magnetic tip (z along the screw axis from head to tip).

Nothing here reads the simulator: poses come from the layout (nominal) and the world state (believed).
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np

from flexasm.geometry.se3 import inv  # noqa: F401  (re-exported for the skills)
from flexasm.motion.ik import ArmInScene
from flexasm.planning.spec import Product
from flexasm.robot import scene as S
from flexasm.robot.kinematics import RobotModel
from flexasm.world.cell import (CellLayout, StoredPart, fixture_pose, nut_fixture_pose, storage_poses,
                                tool_rest_poses)
from flexasm.world.state import ObjectState, WorldState

TOOLS = ("nut_tool", "screwdriver")
# m, what a transfer keeps from everything: the joint impedance's tracking error at 1 rad/s reaches 9 mm at
# the TCP (median 3 mm) on the iiwa in the build cell (tests/test_build_cell.py)
TRANSFER_MARGIN = 0.010


def pose(R=None, p=None) -> np.ndarray:
    """A pose from an optional rotation and an optional translation (identity where left out)."""
    H = np.eye(4)
    if R is not None:
        H[:3, :3] = R
    if p is not None:
        H[:3, 3] = p
    return H


def stored_parts(product: Product, approaches: dict[str, np.ndarray]) -> list[StoredPart]:
    """The product's parts as the layout takes them (plain data): boxes (a mesh part: its bounding box),
    the planned grasp's approach n in the part frame, the centre of mass, the goal pose and a mesh's hull."""
    out = []
    for p in product.parts:
        if p.geom.boxes is not None:
            boxes = np.array([[b.c, b.h] for b in p.geom.boxes], float)
        else:
            lo, hi = p.geom.mesh.bounds
            boxes = np.array([[(lo + hi) / 2, (hi - lo) / 2]], float)
        n = approaches.get(p.name)
        hull = None if p.geom.boxes is not None else np.asarray(p.geom.mesh.convex_hull.vertices, float)
        out.append(StoredPart(p.name, p.type, boxes, None if n is None else np.asarray(n, float),
                              np.asarray(p.geom.centre_of_mass, float), p.H_WP, hull))
    return out


@dataclass(frozen=True)
class GripperGrasp:
    """A planned finger grasp in the part frame: pad centre c, closing axis a, approach n; opening w (m)."""

    c: np.ndarray
    a: np.ndarray
    n: np.ndarray
    width: float

    @property
    def H_PT(self) -> np.ndarray:
        """The TCP in the part frame at this grasp: x = a, z = n, y = z x x."""
        a, n = self.a / np.linalg.norm(self.a), self.n / np.linalg.norm(self.n)
        return pose(np.column_stack([a, np.cross(n, a), n]), self.c)


class CellModel:
    """What the skills plan with. `steps` are the planner's steps (`flexasm.planning.planner.Step`)."""

    def __init__(self, product: Product, steps, layout: CellLayout = CellLayout(), arm: str = "iiwa14",
                 fixture_yaw: float = 0.0):
        """fixture_yaw: rad, the product turned about the fixture's vertical axis (the simulate mode tries
        the turns that keep the base part along the fixture: 0 and pi)."""
        self.product, self.steps, self.layout, self.arm = product, list(steps), layout, arm
        self.fixture_yaw = float(fixture_yaw)
        self.robot_model = RobotModel.bundled(arm)
        self.joint_names = tuple(S.ARM_PREFIX + j for j in self.robot_model.joint_names)
        self.parts = {p.name: p for p in product.parts}
        # each gripper-held part's planned grasp, in its part frame
        self.grasps: dict[str, GripperGrasp] = {}
        for s in self.steps:
            g = s.grasp
            if "centre_m" in g:
                H_WP = self.parts[g["part"]].H_WP
                R, p = H_WP[:3, :3], H_WP[:3, 3]
                self.grasps[g["part"]] = GripperGrasp(R.T @ (np.array(g["centre_m"]) - p),
                                                      R.T @ np.array(g["closing_axis"]),
                                                      R.T @ np.array(g["approach"]), g["opening_mm"] * 1e-3)
        stored = stored_parts(product, {k: g.n for k, g in self.grasps.items()})
        self.stored = {sp.name: sp for sp in stored}
        base = product.parts[product.base].name
        c, sy = np.cos(fixture_yaw), np.sin(fixture_yaw)
        centre = np.array([*layout.fixture_centre_xy, 0.0])
        turn = pose(np.array([[c, -sy, 0.0], [sy, c, 0.0], [0.0, 0.0, 1.0]]), centre) @ pose(p=-centre)
        self.H_BW = turn @ fixture_pose(layout, stored[product.base])
        self.nominal = {k: v for k, v in storage_poses(layout, [s for s in stored if s.name != base]).items()}
        self.nominal[base] = self.H_BW @ self.parts[base].H_WP
        self.tool_rest = tool_rest_poses(layout)  # H_B_K of each tool in the rack
        # task frames in the flange A
        self.H_A_tcp = pose(p=(0.0, 0.0, S.TCP_Z))
        self.H_AK = pose(S.R_AK, S.COUPLING_POS)
        self._scenes: dict = {}

    def H_A_task(self, tool: str | None) -> np.ndarray:
        """The task frame T in A: the gripper's TCP, or the mounted tool's tip."""
        return self.H_A_tcp if tool is None else self.H_AK @ S.tool_tip_pose_K(tool)

    def payload(self, world: WorldState, tool: str | None, in_hand: dict[str, np.ndarray]) -> tuple[float, np.ndarray]:
        """(mass kg, centre of mass (3,) in A) of what the flange carries beyond the gripper: the coupled tool
        and the carried parts, as believed (the robot's load data)."""
        masses, coms = [], []
        if tool is not None:
            m, c_K = S.tool_inertial(tool)
            masses.append(m)
            coms.append(self.H_AK[:3, :3] @ c_K + self.H_AK[:3, 3])
        for oid, H_AP in in_hand.items():
            geom = self.parts[world.get(oid).part].geom
            masses.append(geom.mass)
            coms.append(H_AP[:3, :3] @ geom.centre_of_mass + H_AP[:3, 3])
        if not masses:
            return 0.0, np.zeros(3)
        m = float(sum(masses))
        return m, np.sum([mi * ci for mi, ci in zip(masses, coms)], axis=0) / m

    def goal_pose(self, part: str, world: WorldState, ref: str | None = None) -> np.ndarray:
        """H_BP of `part` at its goal, relative to the believed pose of the part `ref` (default the base part;
        a slot nut's goal lies in its profile, wherever that is)."""
        r = self.parts[ref] if ref is not None else self.product.parts[self.product.base]
        H_BW = world.by_part(r.name).H_WO @ inv(r.H_WP)
        return H_BW @ self.parts[part].H_WP

    def nut_fixture_pose(self, profile: str, nut: str, direction) -> np.ndarray:
        """H_BP of `profile` clamped in the nut fixture for `nut` (`flexasm.world.cell.nut_fixture_pose`): the
        nut's slot (outward normal: against the nut's z) and the end it enters by (it moves along
        `direction`, product frame) from the product's poses."""
        H_WP, H_WN = self.parts[profile].H_WP, self.parts[nut].H_WP
        R_PW = H_WP[:3, :3].T
        n = -(R_PW @ H_WN[:3, 2])
        d = R_PW @ np.asarray(direction, float)
        p_N = (inv(H_WP) @ H_WN)[:3, 3]
        c = self.stored[profile].corners()
        entry = p_N - d * float(p_N @ d - (c @ d).min())
        return nut_fixture_pose(self.layout, self.stored[profile], n, entry)

    # ------------------------------------------------------------------ the world state at the start
    def initial_world(self) -> WorldState:
        """Every part at its nominal place with the layout's offset uncertainty; the tools in the rack."""
        w = WorldState()
        s2 = (self.layout.offset_max ** 2) / 3.0  # m^2, variance of a uniform +-offset_max
        y2 = (self.layout.yaw_max ** 2) / 3.0
        cov = np.diag([s2, s2, 1e-8, 1e-6, 1e-6, y2])
        base = self.product.parts[self.product.base].name
        for name, part in self.parts.items():
            holder = "fixture" if name == base else "storage"
            state = ObjectState.IN_FIXTURE if name == base else ObjectState.IN_STORAGE
            w.add(name, part.type, self.nominal[name], state, cov, part=name, holder=holder)
        for tool, H in self.tool_rest.items():
            w.add(tool, "tool", H, ObjectState.IN_STORAGE, None, holder="rack")
            w.grippers[tool] = None
        return w

    # ------------------------------------------------------------------ the believed scene
    def arm_scene(self, world: WorldState, tool: str | None, in_hand: dict[str, np.ndarray],
                  finger_width: float | None = None) -> ArmInScene:
        """The arm in the cell as believed: parts at their world-state poses, the carried ones (`in_hand`:
        object id -> H_AP, its pose in the flange) on the gripper, the mounted tool on the coupling, the
        fingers at `finger_width` (m; None: fully open); the task site is the TCP or the tool's tip."""
        width = S.WSG_STROKE if finger_width is None else float(np.clip(finger_width, 0.0, S.WSG_STROKE))
        key = (tool, tuple(sorted(in_hand)), tuple((o.id, o.state.value, tuple(np.round(o.H_WO[:3, 3], 4)))
                                                   for o in world.objects.values() if o.type != "tool"))
        if key not in self._scenes:
            self._scenes = {key: self._compile_scene(world, tool, in_hand)}  # one at a time: the world changes
        arm = self._scenes[key]
        rest = arm.qpos_full(np.zeros(len(self.joint_names)))  # the fingers are joints: no new model for them
        for f in ("finger_left", "finger_right"):
            rest[arm.model.jnt_qposadr[arm.model.joint(f).id]] = width / 2
        arm.set_rest(rest)
        return arm

    def _compile_scene(self, world: WorldState, tool: str | None, in_hand: dict[str, np.ndarray]) -> ArmInScene:
        objects = []
        for o in world.objects.values():
            if o.type == "tool" or o.id in in_hand:
                continue
            objects.append(S.SceneObject(o.id, o.H_WO, max(self.parts[o.part].geom.mass, 1e-3),
                                         **self._shape(o.part)))
        spec = S.build_scene(self.layout, objects, free=False, arm=self.arm, coupled_tool=tool)
        gripper = spec.body("gripper")
        for oid, H_AP in in_hand.items():  # a carried part rides on the gripper body (frame A)
            shape = self._shape(world.get(oid).part)
            boxes = shape.get("boxes")
            if boxes is None:
                lo, hi = self.parts[world.get(oid).part].geom.mesh.bounds
                boxes = np.array([[(lo + hi) / 2, (hi - lo) / 2]])
            for i, (c, h) in enumerate(boxes):
                gripper.add_geom(name=f"{oid}/held{i}", type=mujoco.mjtGeom.mjGEOM_BOX,
                                 pos=H_AP[:3, :3] @ c + H_AP[:3, 3], quat=S.quat(H_AP[:3, :3]), size=h,
                                 contype=S.PART, conaffinity=S.ENV | S.PART, density=0.0)
        return ArmInScene(spec.compile(), self.joint_names, "tcp" if tool is None else f"{tool}/tip",
                          margin=TRANSFER_MARGIN)

    def _shape(self, part: str) -> dict:
        geom = self.parts[part].geom
        if geom.boxes is not None:
            return {"boxes": np.array([[b.c, b.h] for b in geom.boxes], float)}
        hull = geom.mesh.convex_hull
        return {"mesh": (np.asarray(hull.vertices), np.asarray(hull.faces))}
