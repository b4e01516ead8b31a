"""The simulated arm of the build cell: a `RobotInterface` with a gripper, a tool changer and tool functions.

Per physics step (1 kHz): `mj_step1`, the controller's torques (Cartesian impedance of the task frame, the
TCP, for an `ImpedanceCommand`; joint impedance for a `JointCommand`) plus the compensation of the payload
set by `set_payload`, the gripper's finger drives, the limit checks, `mj_step2`, then the latches (a part
both fingers touch is latched to the gripper). At each measurement time (33 Hz default) it reports what a
real arm reports: q, dq and

    tau_ext = (J^T f over every contact and weld constraint row)[arm dofs] - J_load^T (m_load g)

that is, the arm joints' share of every external force on the arm, the gripper, the coupled tool and the
latched parts (contacts and the latch welds' constraint forces), less the gravity of the load data the
controller was given, plus the sensor's noise and bias (`SensorConfig`).

Abstractions (docs/decisions.md, "Build workcell abstractions"): a grasp is a weld of the part to the
gripper at the relative pose of the moment both fingers touch it (the friction grasp); a coupled tool is a
weld at its coupling; a tool in the rack is held by a weld at its rest pose; the magnetic tip is a weld;
screw tightening is a set of welds (`drive_screw`); a slot nut let go inside a slot is held where it is by
a weld to the profile (a spring-ball slot nut).
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass
from typing import TYPE_CHECKING

import mujoco
import numpy as np

from flexasm.errors import ConfigError
from flexasm.geometry import se3
from flexasm.robot.interface import ImpedanceCommand, JointCommand, Measurement, RobotStatus
from flexasm.robot.scene import ARM_PREFIX, NUT_BLADE_HALF, WSG_MAX_FORCE, WSG_MIN_FORCE, WSG_STROKE, quat
from flexasm.sim.controller import CartesianImpedanceController, ControllerConfig, JointImpedanceController
from flexasm.sim.robot import _CONTACT_TYPES, ForceWatch
from flexasm.sim.workcell import SensorConfig

if TYPE_CHECKING:
    from flexasm.sim.build_cell import BuildCell

GRAVITY = np.array([0.0, 0.0, -9.81])  # m/s^2, the model's option.gravity
_WELD_ROWS = np.array([int(mujoco.mjtConstraint.mjCNSTR_EQUALITY)])
FINGER_SPEED = 0.1  # m/s per finger, the WSG 50's grip speed as commanded here (data sheet: up to 0.42 m/s)
GRASP_TRAVEL = 1.0e-3  # m: stopped more than this before the commanded width is GRASPED
FINGER_REST_SPEED = 2.0e-3  # m/s: fingers slower than this have stopped
REST_WINDOW_S = 0.05  # s, the stop is judged on the opening's change over this window
LOCK_TOL_POS = 2.0e-3  # m, the changer's alignment range (its locking pins centre the plate), modelled
LOCK_TOL_ANGLE = np.deg2rad(2.0)  # rad, modelled
MAGNET_RANGE = 2.0e-3  # m, the magnetic tip latches a part this close
WELD_SOLREF = (0.002, 1.0)  # s, critical damping: as stiff as a contact at dt = 1 ms
WELD_SOLIMP = (0.99, 0.999, 0.001, 0.5, 2.0)


def pose_of(d: mujoco.MjData, body: int) -> np.ndarray:
    return se3.make_pose(d.xmat[body].reshape(3, 3), d.xpos[body])


def wake(m: mujoco.MjModel, d: mujoco.MjData, body: int) -> None:
    """Wake the body's tree where MuJoCo's sleeping has put it to rest (a tree asleep has zero velocity; a
    user's non-zero velocity wakes it, here 1e-12 m/s or rad/s on one dof), and restart an awake tree's
    count of still steps (`mjMINAWAKE`), so that a part let go at rest does not fall asleep in the air."""
    tree = int(m.body_treeid[body])
    if tree < 0 or m.tree_dofnum[tree] == 0:
        return
    if d.tree_asleep[tree] >= 0:
        d.qvel[m.tree_dofadr[tree]] += 1e-12
    else:
        d.tree_asleep[tree] = -(mujoco.mjMINAWAKE + 1)


class Welds:
    """The cell's weld equalities by name: `on(name)` welds body2 to body1 at their present relative pose (or
    at `H_12`, body2's pose in body1), `off(name)` releases it."""

    def __init__(self, m: mujoco.MjModel, d: mujoco.MjData):
        self.m, self.d = m, d
        self.ids = {m.equality(i).name: i for i in range(m.neq) if m.eq_type[i] == mujoco.mjtEq.mjEQ_WELD}

    def __contains__(self, name: str) -> bool:
        return name in self.ids

    def active(self, name: str) -> bool:
        return bool(self.d.eq_active[self.ids[name]])

    def bodies(self, name: str) -> tuple[int, int]:
        i = self.ids[name]
        return int(self.m.eq_obj1id[i]), int(self.m.eq_obj2id[i])

    def on(self, name: str, H_12: np.ndarray | None = None) -> None:
        i = self.ids[name]
        b1, b2 = self.bodies(name)
        wake(self.m, self.d, b1)
        wake(self.m, self.d, b2)
        if H_12 is None:
            H_12 = se3.inv(pose_of(self.d, b1)) @ pose_of(self.d, b2)
        data = self.m.eq_data[i]
        data[0:3] = 0.0  # anchor at body2's origin
        data[3:6] = H_12[:3, 3]
        data[6:10] = quat(H_12[:3, :3])
        data[10] = 1.0  # torque scale
        self.d.eq_active[i] = 1

    def off(self, name: str) -> None:
        for b in self.bodies(name):
            wake(self.m, self.d, b)
        self.d.eq_active[self.ids[name]] = 0


@dataclass(frozen=True)
class BuildGroundTruth:
    """What only the simulator knows at a measurement time: the noise-free tau_ext and the contact force the
    collision stop watches."""

    t: float
    tau_ext_true: np.ndarray
    contact_force: float


def _point_box_distance(p: np.ndarray, boxes: np.ndarray) -> float:
    """Distance of the point p (part frame) to the union of boxes (k, 2, 3) (0 inside)."""
    q = np.abs(p[None] - boxes[:, 0]) - boxes[:, 1]
    return float(np.min(np.linalg.norm(np.clip(q, 0.0, None), axis=1)))


class SimGripper:
    """The WSG 50 of the build cell (`flexasm.robot.interface.Gripper`)."""

    def __init__(self, robot: BuildRobot):
        self._r = robot
        m = robot.m
        self.joints = [m.joint(n).id for n in ("finger_right", "finger_left")]
        self.qpos_ids = np.array([m.jnt_qposadr[j] for j in self.joints])
        self.dof_ids = np.array([m.jnt_dofadr[j] for j in self.joints])
        self.actuators = np.array([m.actuator(n).id for n in ("finger_right", "finger_left")])
        self.geoms = np.array([m.geom(n).id for n in ("finger_right", "finger_left")])
        self.target = float(robot.d.qpos[self.qpos_ids].mean())  # per finger
        self.setpoint = self.target
        self.gripping = False
        self.latched: str | None = None  # the part welded to the gripper
        # the opening at each physics step of a grip over the last REST_WINDOW_S
        self._widths: deque = deque(maxlen=max(2, int(round(REST_WINDOW_S / robot.m.opt.timestep)) + 1))

    def grip(self, width: float, force: float) -> None:
        if not 0.0 <= width <= WSG_STROKE:
            raise ConfigError("gripper.width", width, f"must lie in [0, {WSG_STROKE}] m (WSG 50 stroke)")
        if not WSG_MIN_FORCE <= force <= WSG_MAX_FORCE:
            raise ConfigError("gripper.force", force, f"must lie in [{WSG_MIN_FORCE}, {WSG_MAX_FORCE}] N (WSG 50)")
        self._r.m.actuator_forcerange[self.actuators] = [-force, force]
        self.target, self.gripping = width / 2, True
        self._widths.clear()

    def release(self, width: float) -> None:
        if not 0.0 <= width <= WSG_STROKE:
            raise ConfigError("gripper.width", width, f"must lie in [0, {WSG_STROKE}] m (WSG 50 stroke)")
        if self.latched is not None:
            self._r.unlatch(f"grip/{self.latched}", self.latched)
            self.latched = None
        self._r.m.actuator_forcerange[self.actuators] = [-WSG_MAX_FORCE, WSG_MAX_FORCE]
        self.target, self.gripping = width / 2, False

    @property
    def width(self) -> float:
        return float(self._r.d.qpos[self.qpos_ids].sum())

    @property
    def grasped(self) -> bool:
        # stopped: the opening moved less than FINGER_REST_SPEED on average over the last REST_WINDOW_S (fingers
        # pressed on a part creep and jitter in MuJoCo's soft contact; an instant's velocity flickers around it)
        stopped = len(self._widths) == self._widths.maxlen and \
            abs(self._widths[-1] - self._widths[0]) < 2 * FINGER_REST_SPEED * REST_WINDOW_S
        return bool(self.gripping and self.setpoint == self.target and stopped
                    and self.width > 2 * self.target + GRASP_TRAVEL)

    # -- per physics step -----------------------------------------------------------------------------
    def step(self, dt: float) -> None:
        if self.gripping:
            self._widths.append(self.width)
        delta = self.target - self.setpoint
        step = FINGER_SPEED * dt
        self.setpoint = self.target if abs(delta) <= step else self.setpoint + np.sign(delta) * step
        self._r.d.ctrl[self.actuators] = self.setpoint

    def check_latch(self) -> None:
        """Weld the part both fingers touch to the gripper (the friction grasp)."""
        if not self.gripping or self.latched is not None:
            return
        r, d = self._r, self._r.d
        n = d.ncon
        if n == 0:
            return
        g = d.contact.geom[:n]  # (n, 2)
        bodies = r.m.geom_bodyid[g]
        touched = []
        for f in self.geoms:
            rows = np.any(g == f, axis=1)
            other = np.where(g[rows, 0] == f, bodies[rows, 1], bodies[rows, 0])
            touched.append(set(int(b) for b in other))
        common = touched[0] & touched[1]
        for b in common:
            name = r.m.body(b).name
            if f"grip/{name}" in r.welds:
                r.latch(f"grip/{name}", name)
                self.latched = name
                return


class SimToolChanger:
    """The pneumatic tool changer of the build cell (`flexasm.robot.interface.ToolChanger`)."""

    def __init__(self, robot: BuildRobot):
        self._r = robot
        self.site = robot.m.site("coupling").id
        self._tool: str | None = None

    @property
    def tool(self) -> str | None:
        return self._tool

    def _aligned(self, H_a: np.ndarray, H_b: np.ndarray) -> bool:
        E = se3.inv(H_a) @ H_b
        return bool(np.linalg.norm(E[:3, 3]) <= LOCK_TOL_POS and
                    np.linalg.norm(se3.log_so3(E[:3, :3])) <= LOCK_TOL_ANGLE)

    def lock(self) -> str | None:
        r = self._r
        if self._tool is not None:
            return self._tool
        d = r.d
        H_BK = se3.make_pose(d.site_xmat[self.site].reshape(3, 3), d.site_xpos[self.site])
        for name, body in r.cell.tool_bodies.items():
            if self._aligned(H_BK, pose_of(d, body)):
                r.welds.off(f"rack/{name}")
                r.latch(f"tool/{name}", name, H_12=r.H_gripper_K)  # the pins pull the plate into place
                self._tool = name
                return name
        return None

    def unlock(self) -> None:
        r = self._r
        name = self._tool
        if name is None:
            return
        if r.magnet_latched is not None:
            r.magnet(False)
        r.unlatch(f"tool/{name}", name)
        self._tool = None
        rest = r.cell.tool_rest[name]
        if self._aligned(rest, pose_of(r.d, r.cell.tool_bodies[name])):
            r.welds.on(f"rack/{name}", H_12=rest)  # the rack's fork takes it


class BuildRobot:
    """Implements `flexasm.robot.interface.RobotInterface` on a `BuildCell`; also `gripper`, `changer`,
    `magnet`, `drive_screw`, `set_tcp` and `set_payload`."""

    def __init__(self, cell: BuildCell, rng: np.random.Generator, q_start: np.ndarray,
                 sensor: SensorConfig = SensorConfig(), controller: ControllerConfig = ControllerConfig()):
        self.cell = cell
        self.m, self.d = cell.model, cell.data
        self.rng = rng
        self.sensor = sensor
        self.controller_config = controller
        m = self.m
        names = cell.joint_names
        self.joint_ids = np.array([m.joint(ARM_PREFIX + j).id for j in names])
        self.dof_ids = np.array([m.jnt_dofadr[j] for j in self.joint_ids])
        self.qpos_ids = np.array([m.jnt_qposadr[j] for j in self.joint_ids])
        self.actuator_ids = np.array([_actuator_of(m, j) for j in self.joint_ids])
        self.tau_max = np.abs(m.actuator_ctrlrange[self.actuator_ids]).min(axis=1)
        self.task_site = m.site("task").id
        self.flange_body = int(m.site_bodyid[self.task_site])
        self.gripper_body = m.body("gripper").id
        tcp = m.site("tcp").id
        self._H_A_gripper = se3.make_pose(_mat(m.body_quat[self.gripper_body]), m.body_pos[self.gripper_body])
        self.H_gripper_K = se3.make_pose(_mat(m.site_quat[self.site_id("coupling")]),
                                         m.site_pos[self.site_id("coupling")])
        self._H_AD = self._H_A_gripper @ se3.make_pose(_mat(m.site_quat[tcp]), m.site_pos[tcp])
        self._apply_tcp()
        self.welds = Welds(m, self.d)
        self.q_start = np.asarray(q_start, float)
        self.cart = CartesianImpedanceController(m, self.task_site, self.dof_ids, self.qpos_ids, self.q_start,
                                                 controller, tau_max=self.tau_max)
        self.joint = JointImpedanceController(m, self.dof_ids, self.qpos_ids)
        self.joint.set_command(JointCommand(q=self.q_start))
        self._mode = "joint"
        self.payload_mass, self.payload_com_A = 0.0, np.zeros(3)
        self._status = RobotStatus.OK
        self.status_reason = ""
        self._sample_period = 1.0 / sensor.rate_hz
        self._next_sample = float(self.d.time)
        self._force_watch = ForceWatch(controller.force_limit_hz, m.opt.timestep)
        self._qfrc = np.zeros(m.nv)
        self._jacp = np.zeros((3, m.nv))
        self._tau_lp: np.ndarray | None = None
        # bodies on the arm's side: the arm's tree (its links, gripper, fingers) and what is welded to it
        root = m.body_rootid[self.flange_body]
        self.robot_side = np.zeros(m.nbody, bool)
        self.robot_side[m.body_rootid == root] = True
        self.robot_side[0] = False
        self.gripper = SimGripper(self)
        self.changer = SimToolChanger(self)
        self.magnet_latched: str | None = None
        self.max_contact_force = 0.0
        self.latest_ground_truth: BuildGroundTruth | None = None
        if len(sensor.tau_bias) != len(self.dof_ids):
            raise ConfigError("sensor.tau_bias", sensor.tau_bias, f"needs {len(self.dof_ids)} values")

    def site_id(self, name: str) -> int:
        return self.m.site(name).id

    # -- RobotInterface -------------------------------------------------------------------------------
    @property
    def n_joints(self) -> int:
        return len(self.dof_ids)

    @property
    def H_AD(self) -> np.ndarray:
        """(4, 4) the task frame (the TCP) in the flange A."""
        return self._H_AD.copy()

    @property
    def status(self) -> RobotStatus:
        return self._status

    @property
    def t(self) -> float:
        return float(self.d.time)

    def command(self, cmd: ImpedanceCommand | JointCommand) -> None:
        """An `ImpedanceCommand` (task frame: the TCP, `H_AD`) or a `JointCommand`; returns at once."""
        if isinstance(cmd, JointCommand):
            if self._mode != "joint":
                self.joint.reset(self.d.qpos[self.qpos_ids])
                self._mode = "joint"
            self.joint.set_command(cmd)
        elif isinstance(cmd, ImpedanceCommand):
            if self._mode != "cartesian":
                self.cart._p_sp = None  # the set-point starts at the present pose
                self.cart.q_null = self.d.qpos[self.qpos_ids].copy()
                self._mode = "cartesian"
            self.cart.set_command(cmd)
        else:
            raise ConfigError("command", type(cmd).__name__, "must be an ImpedanceCommand or a JointCommand")

    def measure(self) -> Measurement:
        """Simulate up to the next sample time and return that sample."""
        while True:
            t, q, dq, tau_true, f = self._step()
            if t + 1e-9 >= self._next_sample:
                self._next_sample += self._sample_period
                return self._sample(t, q, dq, tau_true, f)

    def reset_status(self) -> None:
        """Acknowledge a stop (as on a real arm's pendant): the controllers take commands again."""
        self._status, self.status_reason = RobotStatus.OK, ""
        self.cart.frozen = self.joint.frozen = False
        self.cart._p_sp = None
        self.joint.reset(self.d.qpos[self.qpos_ids])

    def tcp_pose(self) -> np.ndarray:
        """H_BD of the task frame at the present joints (the arm's own forward kinematics, as a real
        controller reports its tool frame's pose)."""
        d = self.d
        return se3.make_pose(d.site_xmat[self.task_site].reshape(3, 3), d.site_xpos[self.task_site])

    # -- tool frame and load data ---------------------------------------------------------------------
    def set_tcp(self, H_AD: np.ndarray) -> None:
        """The task frame of Cartesian commands (flange to TCP, a real controller's tool frame). A Cartesian
        set-point and target in progress are carried over to the new frame (the flange's motion goes on)."""
        H = np.asarray(H_AD, float)
        ImpedanceCommand(H_BD=H)  # checks the pose
        change = se3.inv(self._H_AD) @ H
        self._H_AD = H.copy()
        self._apply_tcp()
        if self.cart.H_BD_setpoint is not None:
            sp = self.cart.H_BD_setpoint @ change
            self.cart._p_sp, self.cart._q_sp = sp[:3, 3].copy(), quat(sp[:3, :3])
        if self.cart.cmd is not None:
            c = self.cart.cmd
            self.cart.set_command(ImpedanceCommand(H_BD=c.H_BD @ change, stiffness=c.stiffness,
                                                   damping_ratio=c.damping_ratio, oscillation=c.oscillation,
                                                   max_linear_velocity=c.max_linear_velocity,
                                                   max_angular_velocity=c.max_angular_velocity))

    def _apply_tcp(self) -> None:
        self.m.site_sameframe[self.task_site] = 0  # MuJoCo's shortcut for a site at its body's frame: off
        self.m.site_pos[self.task_site] = self._H_AD[:3, 3]
        self.m.site_quat[self.task_site] = quat(self._H_AD[:3, :3])

    def set_payload(self, mass: float, com_A) -> None:
        """The load data the controller compensates: mass (kg) at `com_A` (3,) in the flange frame."""
        com = np.asarray(com_A, float)
        if not (np.isfinite(mass) and mass >= 0) or com.shape != (3,) or not np.all(np.isfinite(com)):
            raise ConfigError("payload", (mass, np.asarray(com_A).tolist()), "needs a mass >= 0 kg and a 3-vector")
        self.payload_mass, self.payload_com_A = float(mass), com

    def _payload_torque(self) -> np.ndarray:
        """J_load^T (m g): the joint torques the load's weight exerts (arm dofs)."""
        if self.payload_mass == 0.0:
            return np.zeros(self.n_joints)
        d = self.d
        R = d.xmat[self.flange_body].reshape(3, 3)
        point = d.xpos[self.flange_body] + R @ self.payload_com_A
        mujoco.mj_jac(self.m, d, self._jacp, None, point, self.flange_body)
        return self._jacp[:, self.dof_ids].T @ (self.payload_mass * GRAVITY)

    # -- latches --------------------------------------------------------------------------------------
    def latch(self, weld: str, body_name: str, H_12: np.ndarray | None = None) -> None:
        self.welds.on(weld, H_12)
        self.robot_side[self.m.body(body_name).id] = True

    def unlatch(self, weld: str, body_name: str) -> None:
        self.welds.off(weld)
        self.robot_side[self.m.body(body_name).id] = False

    def magnet(self, on: bool) -> None:
        """The coupled tool's magnetic tip: on latches the nut or screw lying within `MAGNET_RANGE` of the
        tip (the nut tool takes slot nuts, the screwdriver screws); off lets it go (a slot nut inside a
        profile's slot stays there, held by its spring ball)."""
        tool = self.changer.tool
        if not on:
            if self.magnet_latched is not None and tool is not None:
                name = self.magnet_latched
                self.unlatch(f"magnet/{tool}/{name}", name)
                self.magnet_latched = None
                if self.cell.part_type(name) == "slot_nut":
                    self.cell.hold_nut_if_in_slot(name)
            return
        if tool is None or self.magnet_latched is not None:
            return
        d = self.d
        tip = self.site_id(f"{tool}/tip")
        R_tip = d.site_xmat[tip].reshape(3, 3)
        # the tip's end face: along the blade (it spans a nut's hole), or the bit's centre
        along = np.linspace(-NUT_BLADE_HALF[0], NUT_BLADE_HALF[0], 5) if tool == "nut_tool" else np.zeros(1)
        points = d.site_xpos[tip] + along[:, None] * R_tip[:, 0]
        kind = "slot_nut" if tool == "nut_tool" else "screw"
        best, best_dist = None, MAGNET_RANGE
        for name in self.cell.parts_of_type(kind):
            H = se3.inv(self.cell.true_pose(name))
            dist = min(_point_box_distance(H[:3, :3] @ p + H[:3, 3], self.cell.boxes[name]) for p in points)
            if dist <= best_dist:
                best, best_dist = name, dist
        if best is not None and not self.cell.fastened(best):
            self.cell.release_nut_hold(best)
            self.latch(f"magnet/{tool}/{best}", best)
            self.magnet_latched = best

    def clamp(self, part: str, on: bool) -> None:
        """A fixture's clamp closes on (or opens from) the profile `part`, holding it where it lies: the nut
        fixture's, or the assembly fixture's on a profile placed on the assembly (Publication 1 Sec. 7.1: the
        fixture "prevents sliding of the parts during assembly operations"). Modelled: a weld to the world at
        its present pose."""
        name = f"clamp/{part}"
        if name not in self.welds:
            raise ConfigError("clamp", part, "is no profile a fixture can clamp in this cell")
        if on:
            self.welds.on(name)
        else:
            self.welds.off(name)

    def drive_screw(self) -> bool:
        """Tighten the screw on the screwdriver's bit: True when it sits in its slot nut's hole within the
        clearance and is seated (axial within `DRIVE_AXIAL_TOL` of its goal); then the joint is fastened
        (welds screw-bracket, nut-bracket, nut-profile, bracket-profile) and the bit lets the screw go.
        False otherwise, and nothing is fastened."""
        if self.changer.tool != "screwdriver" or self.magnet_latched is None:
            return False
        screw = self.magnet_latched
        if not self.cell.screw_in_place(screw):
            return False
        self.unlatch(f"magnet/screwdriver/{screw}", screw)
        self.magnet_latched = None
        self.cell.fasten(screw)
        return True

    # -- simulation -----------------------------------------------------------------------------------
    def _step(self):
        m, d = self.m, self.d
        mujoco.mj_step1(m, d)
        t = d.time
        q = d.qpos[self.qpos_ids].copy()
        dq = d.qvel[self.dof_ids].copy()
        tau = (self.joint.torque(d, t) if self._mode == "joint" else self.cart.torque(d, t)) - self._payload_torque()
        over = np.abs(tau) > self.tau_max
        if np.any(over) and self._status is RobotStatus.OK:
            j = int(np.argmax(np.abs(tau) / self.tau_max))
            self._stop(RobotStatus.TORQUE_LIMIT,
                       f"joint {j + 1} torque {tau[j]:.1f} Nm beyond {self.tau_max[j]:.0f} Nm")
        d.ctrl[self.actuator_ids] = np.clip(tau, -self.tau_max, self.tau_max)
        self.gripper.step(m.opt.timestep)
        mujoco.mj_step2(m, d)
        tau_true = self._external_torque(q)
        f = self._contact_force()
        self.max_contact_force = max(self.max_contact_force, f)
        f_watched = self._force_watch.update(f)
        limit = self.controller_config.force_limit
        if f_watched > limit and self._status is RobotStatus.OK:
            self._stop(RobotStatus.FORCE_LIMIT, f"contact force {f_watched:.0f} N beyond {limit:.0f} N")
        self.gripper.check_latch()
        if self.sensor.lowpass_hz is not None:
            a = 1.0 - np.exp(-2.0 * np.pi * self.sensor.lowpass_hz * m.opt.timestep)
            self._tau_lp = tau_true.copy() if self._tau_lp is None else self._tau_lp + a * (tau_true - self._tau_lp)
            tau_true = self._tau_lp
        return t, q, dq, tau_true, f

    def _stop(self, status: RobotStatus, reason: str) -> None:
        self._status, self.status_reason = status, reason
        if self._mode == "joint":
            self.joint.hold(self.d.qpos[self.qpos_ids])
        else:
            self.cart.hold(self.cart.current_H_BD(self.d))

    def _external_torque(self, q: np.ndarray) -> np.ndarray:
        """The arm dofs' share of the contact and weld constraint forces, less the load data's weight."""
        m, d = self.m, self.d
        if d.nefc:
            rows = np.isin(d.efc_type, _CONTACT_TYPES) | np.isin(d.efc_type, _WELD_ROWS)
            mujoco.mj_mulJacTVec(m, d, self._qfrc, np.where(rows, d.efc_force, 0.0))
        else:
            self._qfrc[:] = 0.0
        return self._qfrc[self.dof_ids] - self._payload_torque()

    def _contact_force(self) -> float:
        """N, |sum of the contact forces on the arm's side from everything else| (the collision stop's force)."""
        m, d = self.m, self.d
        n = d.ncon
        if n == 0:
            return 0.0
        side = self.robot_side[m.geom_bodyid[d.contact.geom[:n]]]  # (n, 2)
        rows = np.flatnonzero(side[:, 0] != side[:, 1])
        total = np.zeros(3)
        f6 = np.zeros(6)
        for i in rows:
            mujoco.mj_contactForce(m, d, int(i), f6)
            f_on_2 = d.contact.frame[i].reshape(3, 3).T @ f6[:3]
            total += f_on_2 if side[i, 1] else -f_on_2
        return float(np.linalg.norm(total))

    def _sample(self, t, q, dq, tau_true, f) -> Measurement:
        s = self.sensor
        n = self.n_joints
        noise = self.rng.normal(0.0, s.tau_sigma, n) if s.tau_sigma > 0 else 0.0
        dq_meas = dq + (self.rng.normal(0.0, s.dq_sigma, n) if s.dq_sigma > 0 else 0.0)
        self.latest_ground_truth = BuildGroundTruth(float(t), tau_true.copy(), f)
        return Measurement(t=float(t), q=q, dq=dq_meas, tau_ext=tau_true + np.asarray(s.tau_bias) + noise)


def _mat(q: np.ndarray) -> np.ndarray:
    R = np.zeros(9)
    mujoco.mju_quat2Mat(R, np.asarray(q, float))
    return R.reshape(3, 3)


def _actuator_of(m: mujoco.MjModel, joint_id: int) -> int:
    for a in range(m.nu):
        if m.actuator_trntype[a] == mujoco.mjtTrn.mjTRN_JOINT and m.actuator_trnid[a, 0] == joint_id:
            return a
    raise ConfigError("arm", m.joint(joint_id).name, "has no actuator")  # pragma: no cover
