"""The simulated build workcell: a product's parts in storage, its base part clamped in the fixture, the arm.

`BuildCell(product, layout, rng)` builds the physical world with `flexasm.robot.scene.build_scene(free=True)`:
every part at its nominal storage pose (`flexasm.world.cell.storage_poses`, the storage rule there) plus an
unknown offset (uniform in x and y within +-offset_max, yaw within +-yaw_max; a screw in its holder within
its hole's clearance), the base part at its nominal fixture pose plus an offset, clamped (welded to the
world). `.nominal_poses()` is what the system is told; `.true_pose()` and `.goal_errors()` are ground
truth, for evaluation only. The arm is `.robot` (`BuildRobot`).

A part's storage pose needs its planned grasp's approach; without `approaches` the cell asks the planner
(the approach of each part's grasp in the planned sequence).
"""

from __future__ import annotations

import mujoco
import numpy as np

from flexasm.errors import ConfigError
from flexasm.geometry import se3
from flexasm.planning import kit
from flexasm.planning.spec import Product
from flexasm.robot.kinematics import BUNDLED_ARMS
from flexasm.geometry.parts import CollisionSettings, Part, collision_geoms
from flexasm.robot.scene import ARM, GRIPPER, HULL_ON_ENV, MESH_PART, PART, TOOL, SceneObject, build_scene
from flexasm.sim.build_robot import WELD_SOLIMP, WELD_SOLREF, BuildRobot, Welds, pose_of, wake
from flexasm.skills.cell import stored_parts
from flexasm.sim.controller import ControllerConfig
from flexasm.sim.part_geoms import SDF_INITPOINTS, add_part_geoms, contact_for
from flexasm.sim.workcell import SensorConfig
from flexasm.world.cell import (TOOL_NAMES, CellLayout, StoredPart, apply_offset, fixture_pose, storage_poses,
                                tool_rest_poses)

START_WIDTH = 0.08  # m, the gripper's opening at the start
# A screw is driven when it sits in its nut's hole within the clearance (8.4 mm hole, 7.8 mm shank) and is
# seated: axial within 1 mm of its goal, its axis within 2 deg of the nut's.
# m: the hole's play a side, and the depth MuJoCo's soft contact lets a shank pressed against the hole's wall
# sink into it (a shank down in the hole, 0.1 mm from its seat, read 0.30x mm)
DRIVE_LATERAL_TOL = (kit.NUT_HOLE - kit.SCREW_SHANK_SIDE) / 2 + 0.05e-3
DRIVE_AXIAL_TOL = 1.0e-3  # m
DRIVE_ANGLE_TOL = np.deg2rad(2.0)  # rad
# A slot nut is inside a slot when its top face lies between the profile's core and the lips' underside
# (the face 20 mm from the axis, lips 4.5 mm), within the 8.2 mm opening across, its z into the profile.
SLOT_DEPTH_RANGE = (10.0e-3, kit.PROFILE_SIZE / 2 - kit.SLOT_LIP_DEPTH + 0.5e-3)  # m from the profile axis
SLOT_ACROSS = 4.1e-3  # m, half the slot opening


def planned_approaches(product: Product) -> dict[str, np.ndarray]:
    """name -> approach n (3,) in the part frame of each part the planned sequence takes with the gripper."""
    from flexasm.planning.planner import plan

    result = plan(product, rng=np.random.default_rng(0))
    out = {}
    for step in result.steps:
        g = step.grasp
        if step.tool == "gripper" and "approach" in g:
            part = product.parts[product.index(g["part"])]
            out[g["part"]] = part.H_WP[:3, :3].T @ np.asarray(g["approach"], float)
    return out


def _mesh_collision(spec: mujoco.MjSpec, placed, settings: CollisionSettings) -> None:
    """A mesh part's collision geometry: against the arm, the gripper, the tools and the other parts
    flexasm.sim's geometry of its mesh (`collision_geoms`: the hull where the mesh is convex, MuJoCo's
    signed distance field otherwise); against the table and the fixtures the scene's convex hull, exact on
    a flat face (a signed distance field on a box finds few contacts and rocks)."""
    hull = spec.geom(f"{placed.name}/hull")
    hull.contype, hull.conaffinity = HULL_ON_ENV, 0
    geoms, note = collision_geoms(placed.geom.mesh, settings)
    part = Part(placed.name, "peg", placed.geom.mesh, {}, geoms, note, density=placed.geom.density)
    c = contact_for(part)
    add_part_geoms(spec, spec.body(placed.name), part, prefix="", contype=MESH_PART,
                   conaffinity=ARM | GRIPPER | TOOL | PART | MESH_PART,
                   friction=c.friction, solref=c.solref, solimp=c.solimp, condim=c.condim, margin=c.margin,
                   massive=False, sdf_as_mesh=False)


class BuildCell:
    """The physical build cell of one product (see the module doc)."""

    def __init__(self, product: Product, layout: CellLayout, rng: np.random.Generator,
                 offset_max: float | None = None, *, approaches: dict[str, np.ndarray] | None = None,
                 sensor: SensorConfig = SensorConfig(), controller: ControllerConfig = ControllerConfig(),
                 sleep: bool = True, mesh_collision: CollisionSettings = CollisionSettings(),
                 nominal: dict[str, np.ndarray] | None = None, H_B_product: np.ndarray | None = None):
        """nominal, H_B_product: where the parts nominally lie and the product frame in the fixture, as the
        skills' cell model has them (`flexasm.skills.cell.CellModel`: the validated plan's grasps and fixture
        turn); by default from the layout's rules for the planner's first sequence."""
        self.product, self.layout = product, layout
        offset = layout.offset_max if offset_max is None else float(offset_max)
        if not offset >= 0:
            raise ConfigError("offset_max", offset, "must be >= 0 m")
        self.offset_max = offset
        approaches = planned_approaches(product) if approaches is None else approaches
        parts = stored_parts(product, approaches)
        self.base = product.parts[product.base].name
        by_name = {p.name: p for p in parts}
        if nominal is None:
            self._nominal = storage_poses(layout, [p for p in parts if p.name != self.base])
            self.H_B_product = fixture_pose(layout, by_name[self.base])
            self._nominal[self.base] = self.H_B_product @ product.parts[product.base].H_WP
        else:
            self._nominal = {k: np.asarray(v, float) for k, v in nominal.items() if k in by_name}
            self.H_B_product = np.asarray(H_B_product, float)
        self.tool_rest = tool_rest_poses(layout)
        true = {}
        for p in parts:
            H = self._nominal[p.name]
            if p.type == "screw":  # in the holder's hole: within its clearance
                r = min(offset, (layout.screw_hole_side - kit.SCREW_SHANK_SIDE) / 2)
            elif p.type == "slot_nut":  # in the tray's pocket: within its clearance
                r = min(offset, layout.nut_pocket_clearance)
            elif p.type == "angle_bracket":  # in its nest: within its clearance
                r = min(offset, layout.bracket_nest_clearance)
            else:
                r = offset
            dx, dy = rng.uniform(-r, r, 2)
            yaw = rng.uniform(-layout.yaw_max, layout.yaw_max) if offset > 0 else 0.0
            true[p.name] = apply_offset(H, dx, dy, yaw)
        self.boxes = {p.name: p.boxes.reshape(-1, 2, 3) for p in parts}
        self._types = {p.name: p.type for p in parts}
        objects = []
        for p, placed in zip(parts, product.parts):
            mesh = None
            if placed.geom.boxes is None:
                mesh = (np.asarray(placed.geom.mesh.vertices), np.asarray(placed.geom.mesh.faces))
            objects.append(SceneObject(p.name, true[p.name], placed.geom.mass,
                                       boxes=None if mesh is not None else p.boxes, mesh=mesh, com=p.com))
        spec = build_scene(layout, objects, free=True)
        for placed in product.parts:  # mesh parts: the simulator's collision geometry of the mesh
            if placed.geom.boxes is None:
                _mesh_collision(spec, placed, mesh_collision)
        spec.option.sdf_initpoints = SDF_INITPOINTS
        if sleep:  # MuJoCo's sleeping islands: parts at rest in storage cost nothing until touched
            spec.option.enableflags |= mujoco.mjtEnableBit.mjENBL_SLEEP
        self._add_welds(spec, parts)
        self.model = spec.compile()
        self.data = mujoco.MjData(self.model)
        m, d = self.model, self.data
        self.part_bodies = {p.name: m.body(p.name).id for p in parts}
        self.tool_bodies = {t: m.body(t).id for t in TOOL_NAMES}
        arm = BUNDLED_ARMS["iiwa14"]
        from flexasm.robot.kinematics import RobotModel

        self.joint_names = RobotModel.from_file(arm.path, arm.base_body, arm.flange_body).joint_names
        q_start = np.asarray(arm.q_home, float)
        for name, q in zip(self.joint_names, q_start):
            d.qpos[m.jnt_qposadr[m.joint("arm/" + name).id]] = q
        for f in ("finger_right", "finger_left"):
            d.qpos[m.jnt_qposadr[m.joint(f).id]] = START_WIDTH / 2
        mujoco.mj_forward(m, d)
        self.welds = Welds(m, d)
        for t in TOOL_NAMES:
            self.welds.on(f"rack/{t}", H_12=self.tool_rest[t])
        self.welds.on(f"fixture/{self.base}")
        self._fastened: set[int] = set()  # indices of driven connections
        self.robot = BuildRobot(self, rng, q_start, sensor=sensor, controller=controller)
        mujoco.mj_forward(m, d)

    def _add_welds(self, spec: mujoco.MjSpec, parts: list[StoredPart]) -> None:
        def weld(name, b1, b2):
            spec.add_equality(name=name, type=mujoco.mjtEq.mjEQ_WELD, objtype=mujoco.mjtObj.mjOBJ_BODY,
                              name1=b1, name2=b2, active=False, solref=list(WELD_SOLREF), solimp=list(WELD_SOLIMP))

        profiles = [p.name for p in parts if p.type == "profile"]
        for p in parts:
            weld(f"grip/{p.name}", "gripper", p.name)
            if p.type == "slot_nut":
                weld(f"magnet/nut_tool/{p.name}", "nut_tool", p.name)
                for pr in profiles:
                    weld(f"nut/{p.name}/{pr}", pr, p.name)
            if p.type == "screw":
                weld(f"magnet/screwdriver/{p.name}", "screwdriver", p.name)
        for t in TOOL_NAMES:
            weld(f"tool/{t}", "gripper", t)
            weld(f"rack/{t}", "world", t)
        weld(f"fixture/{self.base}", "world", self.base)
        for pr in profiles:  # a fixture's clamp (the nut fixture's, or the assembly fixture's on a placed profile)
            if pr != self.base:
                weld(f"clamp/{pr}", "world", pr)
        for c in self.product.connections:
            weld(f"fasten/{c.screw}/{c.bracket}", c.bracket, c.screw)
            weld(f"fasten/{c.nut}/{c.bracket}", c.bracket, c.nut)
            weld(f"fasten/{c.bracket}/{c.profile}", c.profile, c.bracket)

    # -- what the system is told ----------------------------------------------------------------------
    def nominal_poses(self) -> dict[str, np.ndarray]:
        """name -> nominal H_B of every part (storage, or the fixture for the base part) and of each tool's
        coupling frame in the rack."""
        out = {k: v.copy() for k, v in self._nominal.items()}
        out.update({k: v.copy() for k, v in self.tool_rest.items()})
        return out

    # -- ground truth (evaluation only) ---------------------------------------------------------------
    def true_pose(self, name: str) -> np.ndarray:
        """H_B of the part or tool `name` in the simulation."""
        body = self.part_bodies.get(name, self.tool_bodies.get(name))
        if body is None:
            raise ConfigError("part", name, f"not in the cell ({', '.join(self.part_bodies)})")
        return pose_of(self.data, body)

    def goal_errors(self) -> dict[str, tuple[float, float]]:
        """name -> (dp m, dangle rad): each part's pose relative to the base part's true pose, against the
        product's goal (the base part itself is left out)."""
        parts = {p.name: p for p in self.product.parts}
        base = parts[self.base]
        H_B_base = self.true_pose(self.base)
        out = {}
        for name, p in parts.items():
            if name == self.base:
                continue
            goal = se3.inv(base.H_WP) @ p.H_WP
            actual = se3.inv(H_B_base) @ self.true_pose(name)
            E = se3.inv(goal) @ actual
            out[name] = (float(np.linalg.norm(actual[:3, 3] - goal[:3, 3])),
                         float(np.linalg.norm(se3.log_so3(E[:3, :3]))))
        return out

    def wake(self, name: str) -> None:
        """Wake the part or tool `name` where MuJoCo's sleeping has put it to rest (after moving it by hand:
        ground truth, tests only)."""
        wake(self.model, self.data, self.part_bodies.get(name, self.tool_bodies.get(name)))

    def fastened(self, name: str) -> bool:
        """True when a driven screw joins `name` (its screw, nut, bracket or profile)."""
        cs = self.product.connections
        return any(name in (cs[i].screw, cs[i].nut, cs[i].bracket, cs[i].profile) for i in self._fastened)

    # -- the cell's physics helpers (BuildRobot calls them) -------------------------------------------
    def part_type(self, name: str) -> str:
        return self._types[name]

    def parts_of_type(self, kind: str) -> list[str]:
        return [n for n, t in self._types.items() if t == kind]

    def _slot_of(self, nut: str) -> str | None:
        """The profile whose slot holds the nut (by the SLOT_* ranges), or None."""
        H_nut = self.true_pose(nut)
        for pr in self.parts_of_type("profile"):
            H = se3.inv(self.true_pose(pr)) @ H_nut
            p, z_nut = H[:3, 3], H[:3, 2]
            length = float(self.boxes[pr][:, 0, 2].max() + self.boxes[pr][:, 1, 2].max())
            if not 0.0 <= p[2] <= length:
                continue
            for k in (0, 1):
                for sign in (1.0, -1.0):
                    depth, across = sign * p[k], p[1 - k]
                    if (SLOT_DEPTH_RANGE[0] <= depth <= SLOT_DEPTH_RANGE[1] and abs(across) <= SLOT_ACROSS
                            and sign * z_nut[k] < -0.9):
                        return pr
        return None

    def hold_nut_if_in_slot(self, nut: str) -> None:
        """A slot nut let go inside a slot stays where it is (its spring ball): weld it to the profile."""
        pr = self._slot_of(nut)
        if pr is not None:
            self.welds.on(f"nut/{nut}/{pr}")

    def release_nut_hold(self, nut: str) -> None:
        for pr in self.parts_of_type("profile"):
            name = f"nut/{nut}/{pr}"
            if name in self.welds:
                self.welds.off(name)

    def _connection(self, screw: str) -> int:
        for i, c in enumerate(self.product.connections):
            if c.screw == screw:
                return i
        raise ConfigError("screw", screw, "has no connection in the product")

    def screw_in_place(self, screw: str) -> bool:
        """The screw sits in its nut's hole within the clearance, its axis along the nut's, axial within
        DRIVE_AXIAL_TOL of its goal, and the nut lies in its profile's slot."""
        c = self.product.connections[self._connection(screw)]
        parts = {p.name: p for p in self.product.parts}
        goal = se3.inv(parts[c.nut].H_WP) @ parts[c.screw].H_WP
        actual = se3.inv(self.true_pose(c.nut)) @ self.true_pose(c.screw)
        lateral = float(np.max(np.abs(actual[:2, 3] - goal[:2, 3])))  # the square hole's play, per side
        axial = abs(float(actual[2, 3] - goal[2, 3]))
        angle = float(np.arccos(np.clip(actual[:3, 2] @ goal[:3, 2], -1.0, 1.0)))
        return (lateral <= DRIVE_LATERAL_TOL and axial <= DRIVE_AXIAL_TOL and angle <= DRIVE_ANGLE_TOL
                and self._slot_of(c.nut) == c.profile)

    def fasten(self, screw: str) -> None:
        """Weld the joint of `screw`: screw-bracket, nut-bracket, nut-profile, bracket-profile."""
        i = self._connection(screw)
        c = self.product.connections[i]
        self.release_nut_hold(c.nut)
        for name in (f"fasten/{c.screw}/{c.bracket}", f"fasten/{c.nut}/{c.bracket}", f"nut/{c.nut}/{c.profile}",
                     f"fasten/{c.bracket}/{c.profile}"):
            self.welds.on(name)
        self._fastened.add(i)
