"""One MuJoCo model of the build cell, for the simulator and for the skills' own checks.

`build_scene(layout, objects, free=...)` returns an `MjSpec` of the cell: the table, the assembly fixture,
the screw holder, the nut tray and the tool rack of a `CellLayout`; the arm (a bundled one, attached with the
prefix `arm/`); a WSG 50 gripper on the flange; the two tools in the rack; and the objects (parts). The
simulator builds it with the parts' true poses as free bodies (`free=True`), the skills' validation with
the believed poses as static bodies (`free=False`) for inverse kinematics and collision checks. Nothing here
reads simulator state.

Frames (DESIGN.md names): `A` the flange (z out of the flange); the gripper's `tcp` site lies between the
fingers' pad centres, z along the approach (from the palm towards the part) and x along the closing axis,
the convention of `flexasm.planning.grasps` (pad centre c, closing axis a, approach n); the coupling site
`coupling` (K) on the housing's +y face: z_K = y_A (out of the face), x_K = x_A. A tool's body frame is its
own coupling frame: coupled, it coincides with K. Its magnetic tip site `<tool>/tip` has z = z_A (the screw
axis from head to tip, the nut's z into the profile) and x = x_A.

Collision bits (contype / conaffinity): environment (table, fixture, holder, tray, rack) ENV / ARM |
GRIPPER | TOOL | PART | HULL_ON_ENV, arm links ARM / 0, gripper housing and fingers GRIPPER / 0, tools
TOOL / 0, parts PART / ARM | GRIPPER | TOOL | PART. So the fingers collide with parts, parts with each other
and with the table; the gripper, the tools and the arm never with each other.

Kit parts are unions of boxes: box geoms, exact primitives that keep the clearances. A mesh object becomes
one convex-hull mesh geom here (the simulator may replace it by its own mesh handling).
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np

from flexasm.errors import ConfigError
from flexasm.robot.kinematics import BUNDLED_ARMS, RobotModel, bundled_arm
from flexasm.world.cell import TOOL_NAMES, CellLayout, tool_rest_poses

ARM_PREFIX = "arm/"
ENV, ARM, GRIPPER, TOOL, PART = 1, 2, 4, 8, 16
# The simulator's mesh parts: a convex hull that meets only the environment (exact on a flat table) and the
# mesh's own collision geometry for everything else (flexasm.sim.build_cell).
HULL_ON_ENV, MESH_PART = 32, 64

# Schunk / Weiss Robotics WSG 50 data sheet: stroke 110 mm (55 mm per finger), grip force 5-80 N, finger
# speed up to 420 mm/s, weight 1.2 kg; housing outline about 146 x 51 x 72.5 mm (modelled as one box).
WSG_STROKE = 0.110  # m, both fingers
WSG_MAX_FORCE = 80.0  # N
WSG_MIN_FORCE = 5.0  # N
WSG_MAX_SPEED = 0.42  # m/s
WSG_MASS = 1.2  # kg
WSG_HOUSING_HALF = (0.073, 0.0255, 0.03625)  # m
# Fingers: 10 mm (along the closing axis) x 20 mm x 40 mm boxes, as GripperSettings (planning) models them.
FINGER_DEPTH, FINGER_WIDTH, FINGER_LENGTH = 0.010, 0.020, 0.040  # m
FINGER_MASS = 0.05  # kg, modelled
FINGER_KP = 1.0e5  # N/m, the finger drive's position gain: 80 N within 0.8 mm (modelled, a stiff drive)
FINGER_KV = 300.0  # Ns/m, about critical for the finger's mass and armature
FINGER_ARMATURE = 0.2  # kg, reflected drive inertia on each slide, modelled
FINGER_FRICTION = 1.0  # pads on parts, modelled
TCP_Z = 2 * WSG_HOUSING_HALF[2] + FINGER_LENGTH - FINGER_WIDTH / 2  # m: the pad centre (grasps.py's fingers)
COUPLING_POS = (0.0, WSG_HOUSING_HALF[1], WSG_HOUSING_HALF[2])  # m in A: the housing's +y face centre
R_AK = np.column_stack([(1.0, 0.0, 0.0), (0.0, 0.0, -1.0), (0.0, 1.0, 0.0)])  # coupling axes in A

# Tools (modelled): a coupling plate, a shaft down along z_A beside the fingers, a bit or a blade at its end.
TOOL_PLATE_HALF = (0.03, 0.03, 0.004)  # m, in K
TOOL_SHAFT_Z = 0.018  # m, shaft axis at this z_K (beyond the plate)
TOOL_SHAFT_HALF = 0.010  # m, half-thickness of the square shaft
TOOL_TIP_Z_A = 0.150  # m, the tip's depth below the flange (37.5 mm beyond the fingertips)
TOOL_MASS = {"nut_tool": 0.4, "screwdriver": 0.8}  # kg, modelled
NUT_BLADE_HALF = (0.008, 0.003, 0.010)  # m, in the tip frame: 6 mm across the slot (its opening 8.2 mm)
BIT_HALF = (0.0025, 0.0025, 0.010)  # m, a 5 mm hex bit (ISO 7380 M8: hexagon socket s = 5 mm) as a square

# Contact settings of the parts (as flexasm.sim.part_geoms.CONTACT: 2 ms time constant at dt = 1 ms,
# impedance 0.95 -> 0.99 over 0.5 mm, sliding friction 0.3 of anodised aluminium).
FRICTION = (0.3, 0.005, 0.0001)
SOLREF = (0.002, 1.0)
SOLIMP = (0.95, 0.99, 0.0005, 0.5, 2.0)


@dataclass(frozen=True, eq=False)
class SceneObject:
    """A part in the scene: name, pose `H_B` (4, 4), mass (kg) and its shape, boxes `(k, 2, 3)` (centre,
    half-size, in its frame) or a mesh `(vertices (V, 3), faces (F, 3))`; `com` (3,) in its frame (None: the
    boxes' mass centre, or the mesh's)."""

    name: str
    H_B: np.ndarray
    mass: float
    boxes: np.ndarray | None = None
    mesh: tuple[np.ndarray, np.ndarray] | None = None
    com: np.ndarray | None = None

    def __post_init__(self):
        if (self.boxes is None) == (self.mesh is None):
            raise ConfigError(f"object {self.name}", None, "needs boxes or a mesh (one of them)")
        if not self.mass > 0:
            raise ConfigError(f"object {self.name}.mass", self.mass, "must be > 0 kg")


def se3_pose(R: np.ndarray, p) -> np.ndarray:
    H = np.eye(4)
    H[:3, :3], H[:3, 3] = R, p
    return H


def quat(R: np.ndarray) -> np.ndarray:
    q = np.zeros(4)
    mujoco.mju_mat2Quat(q, np.ascontiguousarray(R, dtype=float).ravel())
    return q


def _box_inertial(boxes: np.ndarray, mass: float, com: np.ndarray | None):
    """(com (3,), inertia (3, 3) about it) of boxes of uniform density summing to `mass` (overlaps counted
    twice: a few percent for the bracket's corner)."""
    b = np.asarray(boxes, float).reshape(-1, 2, 3)
    vol = 8.0 * np.prod(b[:, 1], axis=1)
    m = mass * vol / vol.sum()
    c = (m[:, None] * b[:, 0]).sum(axis=0) / mass if com is None else np.asarray(com, float)
    inertia = np.zeros((3, 3))
    for mk, (ck, hk) in zip(m, b):
        s = (2 * hk) ** 2
        inertia += np.diag(mk / 12.0 * np.array([s[1] + s[2], s[0] + s[2], s[0] + s[1]]))
        r = ck - c
        inertia += mk * ((r @ r) * np.eye(3) - np.outer(r, r))
    return c, inertia


def _set_inertial(body, com, inertia, mass) -> None:
    body.explicitinertial = True
    body.mass = float(mass)
    body.ipos = np.asarray(com, float)
    body.iquat = [1.0, 0.0, 0.0, 0.0]
    body.fullinertia = [inertia[0, 0], inertia[1, 1], inertia[2, 2], inertia[0, 1], inertia[0, 2], inertia[1, 2]]


def _env_box(parent, name, centre, half, rgba=(0.6, 0.6, 0.62, 1.0)):
    return parent.add_geom(name=name, type=mujoco.mjtGeom.mjGEOM_BOX, pos=list(centre), size=list(half),
                           contype=ENV, conaffinity=ARM | GRIPPER | TOOL | PART | HULL_ON_ENV,
                           friction=list(FRICTION),
                           solref=list(SOLREF), solimp=list(SOLIMP), rgba=list(rgba))


def _arm_spec(arm_name: str) -> tuple[mujoco.MjSpec, RobotModel]:
    """The bundled arm's spec with a torque motor on every chain joint and the arm's collision bits."""
    arm = bundled_arm(arm_name)
    robot = RobotModel.from_file(arm.path, arm.base_body, arm.flange_body)
    spec = mujoco.MjSpec.from_file(str(arm.path))
    spec.compiler.fusestatic = False
    for geom in spec.geoms:
        if geom.contype or geom.conaffinity:
            geom.contype, geom.conaffinity = ARM, 0
    driven = {a.target for a in spec.actuators if a.trntype == mujoco.mjtTrn.mjTRN_JOINT}
    for name, tau in zip(robot.joint_names, robot.tau_max):
        joint = spec.joint(name)
        if joint.armature == 0.0:
            joint.armature = 0.05  # kg m^2, as flexasm.sim's ArmConfig.default_armature
        if name not in driven:
            spec.add_actuator(name=f"{name}_motor", target=name, trntype=mujoco.mjtTrn.mjTRN_JOINT,
                              ctrllimited=True, ctrlrange=[-float(tau), float(tau)])
    return spec, robot


def _add_gripper(spec: mujoco.MjSpec, flange) -> None:
    """The WSG 50 on the flange: housing, two box fingers on slides along x_A, a position drive each."""
    hx, hy, hz = WSG_HOUSING_HALF
    g = flange.add_body(name="gripper")
    _set_inertial(g, (0.0, 0.0, hz), np.diag([WSG_MASS / 12 * ((2 * hy) ** 2 + (2 * hz) ** 2),
                                               WSG_MASS / 12 * ((2 * hx) ** 2 + (2 * hz) ** 2),
                                               WSG_MASS / 12 * ((2 * hx) ** 2 + (2 * hy) ** 2)]), WSG_MASS)
    g.add_geom(name="gripper/housing", type=mujoco.mjtGeom.mjGEOM_BOX, pos=[0, 0, hz], size=[hx, hy, hz],
               contype=GRIPPER, conaffinity=0, rgba=[0.3, 0.3, 0.35, 1], density=0.0)
    g.add_site(name="tcp", pos=[0, 0, TCP_Z], size=[0.004] * 3, rgba=[1, 0, 1, 1])
    g.add_site(name="coupling", pos=list(COUPLING_POS), quat=quat(R_AK), size=[0.004] * 3, rgba=[0, 1, 1, 1])
    for side, sign in (("right", 1.0), ("left", -1.0)):
        f = g.add_body(name=f"finger_{side}", pos=[0, 0, 2 * hz])
        half = np.array([FINGER_DEPTH, FINGER_WIDTH, FINGER_LENGTH]) / 2
        I_f = FINGER_MASS / 12 * np.diag([(2 * half[1]) ** 2 + (2 * half[2]) ** 2,
                                          (2 * half[0]) ** 2 + (2 * half[2]) ** 2,
                                          (2 * half[0]) ** 2 + (2 * half[1]) ** 2])
        _set_inertial(f, (sign * half[0], 0.0, half[2]), I_f, FINGER_MASS)
        f.add_joint(name=f"finger_{side}", type=mujoco.mjtJoint.mjJNT_SLIDE, axis=[sign, 0, 0],
                    range=[0.0, WSG_STROKE / 2], armature=FINGER_ARMATURE, damping=5.0)
        f.add_geom(name=f"finger_{side}", type=mujoco.mjtGeom.mjGEOM_BOX, pos=[sign * half[0], 0, half[2]],
                   size=list(half), contype=GRIPPER, conaffinity=0, friction=[FINGER_FRICTION, 0.005, 0.0001],
                   solref=list(SOLREF), solimp=list(SOLIMP), rgba=[0.7, 0.7, 0.75, 1], density=0.0)
        a = spec.add_actuator(name=f"finger_{side}", target=f"finger_{side}", trntype=mujoco.mjtTrn.mjTRN_JOINT)
        a.gaintype = mujoco.mjtGain.mjGAIN_FIXED
        a.gainprm[0] = FINGER_KP
        a.biastype = mujoco.mjtBias.mjBIAS_AFFINE
        a.biasprm[0:3] = [0.0, -FINGER_KP, -FINGER_KV]
        a.ctrllimited, a.ctrlrange = True, [0.0, WSG_STROKE / 2]
        a.forcelimited, a.forcerange = True, [-WSG_MAX_FORCE, WSG_MAX_FORCE]


# The tip frame's turn about z_A: the nut tool's blade (x_tip along the slot) lies along y_A, so that the housing's
# short side (51 mm) faces along the slot and, with the tool beside the housing, the housing stays 18 mm behind
# the blade: the nut slides up to a profile standing across its slot's end (a bracket's corner, 20 mm away).
TIP_TURN = {"nut_tool": np.pi / 2, "screwdriver": 0.0}  # rad


def tool_tip_pose_K(tool: str) -> np.ndarray:
    """H_K_tip: the tool's magnetic tip in its coupling frame (z_tip = z_A; x_tip = x_A turned by TIP_TURN)."""
    c, s = np.cos(TIP_TURN[tool]), np.sin(TIP_TURN[tool])
    H = np.eye(4)
    H[:3, :3] = R_AK.T @ np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])  # the tip axes in K
    H[:3, 3] = (0.0, -(TOOL_TIP_Z_A - COUPLING_POS[2]), TOOL_SHAFT_Z)
    return H


def tool_boxes(name: str) -> np.ndarray:
    """(k, 2, 3) the tool's boxes (centre, half-size) in its coupling frame K: plate, shaft, blade or bit."""
    ph = TOOL_PLATE_HALF
    tip = tool_tip_pose_K(name)
    shaft_top, shaft_bottom = ph[1], tip[1, 3] + NUT_BLADE_HALF[2] * 2
    geoms = [((0.0, 0.0, ph[2]), ph),
             ((0.0, 0.5 * (shaft_top + shaft_bottom), TOOL_SHAFT_Z),
              (TOOL_SHAFT_HALF, 0.5 * (shaft_top - shaft_bottom), TOOL_SHAFT_HALF))]
    end = NUT_BLADE_HALF if name == "nut_tool" else BIT_HALF
    # the end piece's half-sizes, given in the tip frame, in K (the tip's axes are K's up to quarter turns)
    half_K = np.round(np.abs(tip[:3, :3]) @ np.asarray(end), 9)
    geoms.append(((0.0, tip[1, 3] + end[2], TOOL_SHAFT_Z), tuple(half_K)))
    return np.array([[c, h] for c, h in geoms], float)


def tool_inertial(name: str) -> tuple[float, np.ndarray]:
    """(mass kg, centre of mass (3,) in K) of a tool: the load data of a coupled tool."""
    c, _ = _box_inertial(tool_boxes(name), TOOL_MASS[name], None)
    return TOOL_MASS[name], np.asarray(c, float)


def _add_tool(parent, name: str, H: np.ndarray | None, free: bool) -> None:
    """A tool body (frame = its coupling frame K) at pose H in its parent."""
    kw = {} if H is None else dict(pos=H[:3, 3], quat=quat(H[:3, :3]))
    b = parent.add_body(name=name, **kw)
    if free:
        b.add_freejoint(name=f"{name}/free")
    boxes = tool_boxes(name)
    geoms = [(c, h) for c, h in boxes]
    tip = tool_tip_pose_K(name)
    c, inertia = _box_inertial(boxes, TOOL_MASS[name], None)
    _set_inertial(b, c, inertia, TOOL_MASS[name])
    for i, (centre, half) in enumerate(geoms):
        b.add_geom(name=f"{name}/g{i}", type=mujoco.mjtGeom.mjGEOM_BOX, pos=list(centre), size=list(half),
                   contype=TOOL, conaffinity=0, friction=list(FRICTION), solref=list(SOLREF), solimp=list(SOLIMP),
                   rgba=[0.2, 0.4, 0.8, 1] if name == "nut_tool" else [0.8, 0.3, 0.2, 1], density=0.0)
    b.add_site(name=f"{name}/tip", pos=tip[:3, 3], quat=quat(tip[:3, :3]), size=[0.002] * 3, rgba=[1, 1, 0, 1])


def _add_environment(spec: mujoco.MjSpec, layout: CellLayout) -> None:
    wb = spec.worldbody
    z = layout.table_top_z
    wb.add_light(pos=[0.5, 0, 2.0], dir=[0, 0, -1], diffuse=[0.8, 0.8, 0.8])
    (tx, ty), (hx, hy), ht = layout.table_centre_xy, layout.table_half_xy, layout.table_half_thickness
    _env_box(wb, "table", (tx, ty, z - ht), (hx, hy, ht), rgba=(0.75, 0.7, 0.6, 1))
    (fx, fy), (fhx, fhy) = layout.fixture_centre_xy, layout.fixture_half_xy
    _env_box(wb, "fixture", (fx, fy, z + layout.fixture_height / 2), (fhx, fhy, layout.fixture_height / 2),
             rgba=(0.35, 0.35, 0.4, 1))
    (nx, ny), (nhx, nhy) = layout.nut_fixture_centre_xy, layout.nut_fixture_half_xy
    _env_box(wb, "nut_fixture", (nx, ny, z + layout.nut_fixture_height / 2), (nhx, nhy, layout.nut_fixture_height / 2),
             rgba=(0.35, 0.35, 0.4, 1))
    # nut tray: a plate under the grid of slots
    (cols, rows), pitch = layout.nut_tray_grid, layout.nut_tray_pitch
    _env_box(wb, "nut_tray", (*layout.nut_tray_centre_xy, z + layout.nut_tray_height / 2),
             (0.5 * (cols - 1) * pitch + 0.015, 0.5 * (rows - 1) * pitch + 0.015, layout.nut_tray_height / 2),
             rgba=(0.3, 0.5, 0.3, 1))
    # screw holder: bars along x between and beside the rows of square holes, spacers between the holes
    (cols, rows), pitch = layout.screw_holder_grid, layout.screw_holder_pitch
    s, hh = layout.screw_hole_side / 2, layout.screw_holder_height / 2
    cx, cy = layout.screw_holder_centre_xy
    xs = [cx + (i - 0.5 * (cols - 1)) * pitch for i in range(cols)]
    ys = [cy + (j - 0.5 * (rows - 1)) * pitch for j in range(rows)]
    x_lo, x_hi = xs[0] - pitch / 2, xs[-1] + pitch / 2
    y_edges = [ys[0] - pitch / 2] + [y for yj in ys for y in (yj - s, yj + s)] + [ys[-1] + pitch / 2]
    for j in range(0, len(y_edges), 2):
        a, b = y_edges[j], y_edges[j + 1]
        _env_box(wb, f"screw_holder/bar{j // 2}", (0.5 * (x_lo + x_hi), 0.5 * (a + b), z + hh),
                 (0.5 * (x_hi - x_lo), 0.5 * (b - a), hh), rgba=(0.5, 0.4, 0.3, 1))
    x_edges = [x_lo] + [x for xi in xs for x in (xi - s, xi + s)] + [x_hi]
    for r, yr in enumerate(ys):
        for j in range(0, len(x_edges), 2):
            a, b = x_edges[j], x_edges[j + 1]
            _env_box(wb, f"screw_holder/spacer{r}_{j // 2}", (0.5 * (a + b), yr, z + hh), (0.5 * (b - a), s, hh),
                     rgba=(0.5, 0.4, 0.3, 1))
    # tool rack: a post behind each tool (beyond its far side along z_K), up to the coupling height
    for name, H in tool_rest_poses(layout).items():
        p = H[:3, :3] @ np.array([0.0, 0.0, TOOL_SHAFT_Z + TOOL_SHAFT_HALF + 0.008]) + H[:3, 3]
        height = H[2, 3] - z
        half = np.abs(H[:3, :3]) @ np.array([0.03, 0.0, 0.005])  # wide along x_K, thin along z_K
        _env_box(wb, f"rack/{name}", (p[0], p[1], z + height / 2), (half[0], half[1], height / 2),
                 rgba=(0.4, 0.4, 0.45, 1))


def _add_object(spec: mujoco.MjSpec, obj: SceneObject, free: bool) -> None:
    b = spec.worldbody.add_body(name=obj.name, pos=obj.H_B[:3, 3], quat=quat(obj.H_B[:3, :3]))
    if free:
        b.add_freejoint(name=f"{obj.name}/free")
    kw = dict(contype=PART, conaffinity=ARM | GRIPPER | TOOL | PART, friction=list(FRICTION), solref=list(SOLREF),
              solimp=list(SOLIMP), density=0.0, rgba=[0.75, 0.77, 0.8, 1])
    if obj.boxes is not None:
        boxes = np.asarray(obj.boxes, float).reshape(-1, 2, 3)
        c, inertia = _box_inertial(boxes, obj.mass, obj.com)
        for i, (ck, hk) in enumerate(boxes):
            b.add_geom(name=f"{obj.name}/box{i}", type=mujoco.mjtGeom.mjGEOM_BOX, pos=ck, size=hk, **kw)
    else:
        v, f = (np.asarray(a) for a in obj.mesh)
        mesh = spec.add_mesh(name=f"{obj.name}/hull", uservert=v.astype(float).ravel())
        mesh.inertia = mujoco.mjtMeshInertia.mjMESH_INERTIA_SHELL
        b.add_geom(name=f"{obj.name}/hull", type=mujoco.mjtGeom.mjGEOM_MESH, meshname=f"{obj.name}/hull", **kw)
        lo, hi = v.min(axis=0), v.max(axis=0)
        c = 0.5 * (lo + hi) if obj.com is None else np.asarray(obj.com, float)
        e = hi - lo
        inertia = obj.mass / 12 * np.diag([e[1] ** 2 + e[2] ** 2, e[0] ** 2 + e[2] ** 2, e[0] ** 2 + e[1] ** 2])
    _set_inertial(b, c, inertia, obj.mass)
    b.add_site(name=f"{obj.name}/origin", size=[0.002] * 3, rgba=[0, 0, 1, 1])


def build_scene(layout: CellLayout, objects, *, free: bool, arm: str = "iiwa14",
                coupled_tool: str | None = None) -> mujoco.MjSpec:
    """The cell's MjSpec: environment, arm with gripper (`tcp`, `coupling` sites; `arm/` joints), the two
    tools (bodies `nut_tool`, `screwdriver` at their rack poses, tip sites `<tool>/tip`) and `objects`
    (SceneObject, one body each, named after it). free: objects and tools on free joints (the simulator);
    otherwise static bodies (validation). coupled_tool: that tool on the gripper at its coupling instead of
    in the rack (validation of a step with a tool; the simulator couples by a weld). The arm's joints are at
    zero (`qpos0`); the caller sets them."""
    if arm not in BUNDLED_ARMS:
        raise ConfigError("arm", arm, f"build_scene takes a bundled arm ({', '.join(BUNDLED_ARMS)})")
    spec = mujoco.MjSpec()
    spec.modelname = "flexasm_build_cell"
    spec.option.timestep = 1e-3  # s, 1 kHz physics and control (DESIGN.md)
    spec.option.integrator = mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    spec.option.cone = mujoco.mjtCone.mjCONE_ELLIPTIC
    spec.visual.global_.offwidth, spec.visual.global_.offheight = 1280, 960
    _add_environment(spec, layout)
    arm_spec, robot = _arm_spec(arm)
    spec.attach(arm_spec, prefix=ARM_PREFIX, frame=spec.worldbody.add_frame(pos=[0, 0, layout.table_top_z]))
    flange = spec.body(ARM_PREFIX + robot.flange_body)
    # the controller's task frame (the simulator moves it: set_tcp); it starts at the gripper's tcp
    flange.add_site(name="task", pos=[0, 0, TCP_Z], size=[0.003] * 3, rgba=[0, 1, 0, 1])
    _add_gripper(spec, flange)
    if coupled_tool is not None and coupled_tool not in TOOL_NAMES:
        raise ConfigError("coupled_tool", coupled_tool, f"must be one of {', '.join(TOOL_NAMES)} or None")
    for name, H in tool_rest_poses(layout).items():
        if name == coupled_tool:
            _add_tool(spec.body("gripper"), name, se3_pose(R_AK, COUPLING_POS), free=False)
        else:
            _add_tool(spec.worldbody, name, H, free)
    names = set()
    for obj in objects:
        if obj.name in names or obj.name in ("nut_tool", "screwdriver", "gripper", "table", "fixture", "nut_fixture"):
            raise ConfigError("object", obj.name, "duplicate or reserved name")
        names.add(obj.name)
        _add_object(spec, obj, free)
    return spec
