"""The arm in a MuJoCo model of the workcell as believed: collision checks, forward and inverse kinematics.

`ArmInScene` wraps a caller's `mujoco.MjModel` (the arm's joints under some prefix, static obstacle
geoms, a TCP site, maybe gripper fingers and free parts) for the transfer-motion checks of the skills'
simulate mode. It works on a private copy of the model and a private `MjData`: the caller's model is
never changed.

Frames (DESIGN.md): `W` the model's world, `B` the arm's base body (the parent of the first arm
joint's body, unless named), `T` the TCP site. `H_BT` is the TCP pose in `B`.

Collision (what counts): a contact from `mj_collision` that involves at least one geom of the *moving*
bodies (the subtree of the first arm joint's body: links, gripper, a part attached under the flange).
Contacts among static or free bodies do not depend on the arm's joints and are not counted. On the
private copy, every collidable moving geom (contype or conaffinity nonzero) collides with every
collidable geom, itself included, whatever the model's filter bits: for transfer safety an arm link
meets any obstacle and any non-adjacent link. Excluded: pairs of bodies in `ignore_pairs`, and pairs of
moving bodies at most `adjacent_joints` joints apart along the tree (neighbouring links overlap at
their joints by construction; the fingers of one gripper). Contacts closer than `margin` count as
collisions (the moving geoms' `margin` is raised to `margin` on the copy so MuJoCo reports them).

`solve_ik` uses mink (differential IK as a QP: a `FrameTask` on the TCP site, a `PostureTask` to the
seed for the redundancy, `ConfigurationLimit` for the joint limits, the non-arm dofs frozen).
"""

from __future__ import annotations

import copy
import enum
from collections.abc import Iterable, Sequence
from dataclasses import dataclass

import mujoco
import numpy as np

from flexasm.errors import ConfigError

__all__ = ["ArmInScene", "IkReason", "IkResult", "solve_ik"]

_ALL_BITS = np.int32(-1)  # every contype / conaffinity bit set (0xFFFFFFFF as int32)


def _pose(R: np.ndarray, p: np.ndarray) -> np.ndarray:
    H = np.eye(4)
    H[:3, :3] = R
    H[:3, 3] = p
    return H


def _inv(H: np.ndarray) -> np.ndarray:
    Hi = np.eye(4)
    Hi[:3, :3] = H[:3, :3].T
    Hi[:3, 3] = -H[:3, :3].T @ H[:3, 3]
    return Hi


def _rot_angle(R: np.ndarray) -> float:
    """Angle of the rotation R (rad), robust near 0 and pi."""
    c = np.clip((np.trace(R) - 1.0) / 2.0, -1.0, 1.0)
    s = np.linalg.norm([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]]) / 2.0
    return float(np.arctan2(s, c))


def pose_error(H_a: np.ndarray, H_b: np.ndarray) -> tuple[float, float]:
    """Position error (m) and rotation error (rad) between two poses in the same frame."""
    return float(np.linalg.norm(H_a[:3, 3] - H_b[:3, 3])), _rot_angle(H_a[:3, :3].T @ H_b[:3, :3])


class ArmInScene:
    """The arm's joints inside a workcell model: `collides(q)`, `contacts(q)`, `fk(q) -> H_BT`.

    Args:
        model: the workcell as believed (not modified; a private copy is used).
        joint_names: the arm's hinge/slide joints, base to flange, as named in `model` (with any prefix).
        tcp_site: the TCP site `T`.
        ignore_pairs: body-name pairs whose contacts never count (a grasped part and the fingers, a part
            and the fixture it sits in).
        margin: m; contacts closer than this count as collisions (5 mm: flexasm's transfer clearance).
        adjacent_joints: moving bodies at most this many joints apart never collide with each other
            (2: the iiwa's capsules of links i and i+2 overlap around link i+1's short housing).
        base_body: the frame `B`; default the parent of the first arm joint's body.
    """

    def __init__(self, model: mujoco.MjModel, joint_names: Sequence[str], tcp_site: str,
                 ignore_pairs: Iterable[tuple[str, str]] = (), *, margin: float = 0.005,
                 adjacent_joints: int = 2, base_body: str | None = None):
        if not (np.isfinite(margin) and margin >= 0):
            raise ConfigError("margin", margin, "must be a finite distance >= 0 in m")
        self._m = copy.deepcopy(model)
        m = self._m
        self.margin = float(margin)
        self.joint_names = tuple(joint_names)
        if not self.joint_names:
            raise ConfigError("joint_names", self.joint_names, "needs at least one joint")
        jids = []
        for name in self.joint_names:
            j = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, name)
            if j < 0:
                raise ConfigError("joint_names", name, "no such joint in the model")
            if int(m.jnt_type[j]) not in (int(mujoco.mjtJoint.mjJNT_HINGE), int(mujoco.mjtJoint.mjJNT_SLIDE)):
                raise ConfigError("joint_names", name, "must be a hinge or slide joint")
            jids.append(j)
        self._jids = np.array(jids)
        self.qpos_idx = m.jnt_qposadr[self._jids].copy()  # (n,) indices of the arm in qpos
        self.dof_idx = m.jnt_dofadr[self._jids].copy()  # (n,) indices of the arm in qvel
        limited = m.jnt_limited[self._jids].astype(bool)
        self.q_min = np.where(limited, m.jnt_range[self._jids, 0], -np.inf)
        self.q_max = np.where(limited, m.jnt_range[self._jids, 1], np.inf)
        self.site_id = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, tcp_site)
        if self.site_id < 0:
            raise ConfigError("tcp_site", tcp_site, "no such site in the model")
        self.tcp_site = tcp_site
        root = int(m.jnt_bodyid[self._jids[0]])
        if base_body is None:
            self.base_id = int(m.body_parentid[root])
        else:
            self.base_id = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, base_body)
            if self.base_id < 0:
                raise ConfigError("base_body", base_body, "no such body in the model")
        self._moving = self._subtree(root)  # (nbody,) bool
        self._pair_ok = self._allowed_pairs(ignore_pairs, adjacent_joints)
        moving_geoms = self._moving[m.geom_bodyid] & ((m.geom_contype != 0) | (m.geom_conaffinity != 0))
        m.geom_contype[moving_geoms] = _ALL_BITS
        m.geom_conaffinity[moving_geoms] = _ALL_BITS
        m.geom_margin[moving_geoms] = np.maximum(m.geom_margin[moving_geoms], self.margin)
        m.geom_gap[moving_geoms] = 0.0
        m.opt.disableflags &= ~int(mujoco.mjtDisableBit.mjDSBL_CONTACT)
        self._d = mujoco.MjData(m)
        self._rest = self._d.qpos.copy()
        self._d_ik = mujoco.MjData(m)

    # ----------------------------------------------------------------- construction helpers

    def _subtree(self, root: int) -> np.ndarray:
        m = self._m
        moving = np.zeros(m.nbody, dtype=bool)
        for b in range(m.nbody):
            a = b
            while a > 0 and a != root:
                a = int(m.body_parentid[a])
            moving[b] = a == root
        return moving

    def _joints_between(self, a: int, b: int) -> int:
        """Number of joints on the tree path between bodies a and b."""
        m = self._m

        def chain(x):
            out = [x]
            while x > 0:
                x = int(m.body_parentid[x])
                out.append(x)
            return out

        ca, cb = chain(a), chain(b)
        common = next(x for x in ca if x in set(cb))
        count = 0
        for c in (ca, cb):
            for x in c[:c.index(common)]:
                count += int(m.body_jntnum[x])
        return count

    def _allowed_pairs(self, ignore_pairs, adjacent_joints: int) -> np.ndarray:
        m = self._m
        ok = np.ones((m.nbody, m.nbody), dtype=bool)
        for pair in ignore_pairs:
            if len(pair) != 2:
                raise ConfigError("ignore_pairs", pair, "each entry is a pair of body names")
            ids = [mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, s) for s in pair]
            for s, i in zip(pair, ids):
                if i < 0:
                    raise ConfigError("ignore_pairs", s, "no such body in the model")
            ok[ids[0], ids[1]] = ok[ids[1], ids[0]] = False
        moving = np.flatnonzero(self._moving)
        for i in moving:
            for j in moving:
                if i < j and self._joints_between(i, j) <= adjacent_joints:
                    ok[i, j] = ok[j, i] = False
        return ok

    # ----------------------------------------------------------------- state

    @property
    def model(self) -> mujoco.MjModel:
        """The private copy (filter bits and margins as described in the module docstring)."""
        return self._m

    @property
    def n(self) -> int:
        return len(self.joint_names)

    def set_rest(self, qpos_full) -> None:
        """The full `qpos` (fingers, free parts) that stays fixed while the arm's joints are set."""
        qpos_full = np.asarray(qpos_full, dtype=float).reshape(-1)
        if qpos_full.shape != (self._m.nq,):
            raise ConfigError("qpos_full", qpos_full.shape, f"needs shape ({self._m.nq},)")
        self._rest = qpos_full.copy()

    def qpos_full(self, q) -> np.ndarray:
        """The rest qpos with the arm's joints set to q."""
        out = self._rest.copy()
        out[self.qpos_idx] = self._check_q(q)
        return out

    def _check_q(self, q) -> np.ndarray:
        q = np.asarray(q, dtype=float).reshape(-1)
        if q.shape != (self.n,):
            raise ConfigError("q", q.shape, f"needs shape ({self.n},)")
        return q

    def within_limits(self, q, tol: float = 1e-9) -> bool:
        q = self._check_q(q)
        return bool(np.all(q >= self.q_min - tol) and np.all(q <= self.q_max + tol))

    def _forward(self, q) -> None:
        d = self._d
        d.qpos[:] = self.qpos_full(q)
        mujoco.mj_kinematics(self._m, d)
        mujoco.mj_collision(self._m, d)

    # ----------------------------------------------------------------- queries

    def contacts(self, q, margin: float | None = None) -> list[tuple[str, str, float]]:
        """Counted contacts closer than `margin` (default self.margin): (geom1, geom2, dist m)."""
        margin = self.margin if margin is None else margin
        self._forward(q)
        m, d = self._m, self._d
        out = []
        for c in d.contact[:d.ncon]:
            if c.dist >= margin:
                continue
            b1, b2 = int(m.geom_bodyid[c.geom1]), int(m.geom_bodyid[c.geom2])
            if not (self._moving[b1] or self._moving[b2]) or not self._pair_ok[b1, b2]:
                continue
            name = lambda g: mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_GEOM, g) or f"geom{g}"
            out.append((name(c.geom1), name(c.geom2), float(c.dist)))
        return out

    def collides(self, q, margin: float | None = None) -> bool:
        """True when a counted contact is closer than `margin` (default self.margin, m)."""
        margin = self.margin if margin is None else margin
        self._forward(q)
        m, d = self._m, self._d
        if d.ncon == 0:
            return False
        con = d.contact[:d.ncon]
        close = con.dist < margin
        if not np.any(close):
            return False
        b1 = m.geom_bodyid[con.geom1[close]]
        b2 = m.geom_bodyid[con.geom2[close]]
        counted = (self._moving[b1] | self._moving[b2]) & self._pair_ok[b1, b2]
        return bool(np.any(counted))

    def H_WB(self) -> np.ndarray:
        """Pose of the base `B` in the world (depends only on the rest qpos above the arm)."""
        d = self._d_ik
        d.qpos[:] = self._rest
        mujoco.mj_kinematics(self._m, d)
        return _pose(d.xmat[self.base_id].reshape(3, 3), d.xpos[self.base_id])

    def fk(self, q) -> np.ndarray:
        """H_BT: the TCP site's pose in the base frame at the arm joints q."""
        d = self._d_ik
        d.qpos[:] = self.qpos_full(q)
        mujoco.mj_kinematics(self._m, d)
        H_WB = _pose(d.xmat[self.base_id].reshape(3, 3), d.xpos[self.base_id])
        H_WT = _pose(d.site_xmat[self.site_id].reshape(3, 3), d.site_xpos[self.site_id])
        return _inv(H_WB) @ H_WT

    def segment_free(self, q_a, q_b, resolution: float, margin: float | None = None) -> bool:
        """True when the straight joint segment q_a -> q_b is collision-free, checked every `resolution`
        (max-norm over the joints, rad or m), both ends included."""
        q_a, q_b = self._check_q(q_a), self._check_q(q_b)
        steps = max(1, int(np.ceil(np.max(np.abs(q_b - q_a)) / resolution)))
        for s in np.linspace(0.0, 1.0, steps + 1):
            if self.collides(q_a + s * (q_b - q_a), margin):
                return False
        return True


# --------------------------------------------------------------------------- inverse kinematics


class IkReason(enum.StrEnum):
    OK = "ok"
    NOT_CONVERGED = "not_converged"  # tolerance not reached in max_iters (unreachable, or a local minimum)
    COLLISION = "collision"  # within tolerance, but the solution collides (see `contacts`)


@dataclass(frozen=True)
class IkResult:
    q: np.ndarray  # (n,) arm joints, within limits
    success: bool
    pos_err: float  # m
    rot_err: float  # rad
    reason: IkReason
    iterations: int
    contacts: tuple[tuple[str, str, float], ...] = ()


def solve_ik(arm: ArmInScene, H_BT: np.ndarray, q_seed: np.ndarray, *, pos_tol: float = 1e-4,
             rot_tol: float = 1e-3, max_iters: int = 200, posture_weight: float = 1e-2,
             collision_margin: float | None = None, restarts: int = 0,
             rng: np.random.Generator | None = None) -> IkResult:
    """Joints q with fk(q) = H_BT within (pos_tol m, rot_tol rad), near q_seed, in limits, collision-free.

    Each iteration is one mink QP step (`dt` = 1 s, so a task gain of 1 is a full Gauss-Newton step). The
    posture task pulls towards q_seed (`posture_weight` per joint against cost 1 per m and rad of the
    frame task); once the pose error is within 100 x the tolerances, or stops falling by 1 % a step, the
    posture target follows the current q, so it only damps the step and leaves no bias in the converged pose.
    `collision_margin`: m, the final check's margin (default arm.margin).
    `restarts`: further tries from seeds drawn uniformly within the limits by `rng` when a try does not
    succeed (a local minimum at a joint limit, a colliding branch); the first success is returned, else
    the last try's result.
    """
    if restarts < 0 or (restarts > 0 and rng is None):
        raise ConfigError("restarts", restarts, "must be >= 0, and > 0 only with an rng")
    r = _solve_ik_once(arm, H_BT, q_seed, pos_tol, rot_tol, max_iters, posture_weight, collision_margin)
    lo = np.where(np.isfinite(arm.q_min), arm.q_min, -np.pi)
    hi = np.where(np.isfinite(arm.q_max), arm.q_max, np.pi)
    for _ in range(restarts):
        if r.success:
            break
        r = _solve_ik_once(arm, H_BT, rng.uniform(lo, hi), pos_tol, rot_tol, max_iters, posture_weight,
                           collision_margin)
    return r


def _solve_ik_once(arm: ArmInScene, H_BT, q_seed, pos_tol, rot_tol, max_iters, posture_weight,
                   collision_margin) -> IkResult:
    import mink

    H_BT = np.asarray(H_BT, dtype=float)
    if H_BT.shape != (4, 4):
        raise ConfigError("H_BT", H_BT.shape, "must be a 4x4 homogeneous transform")
    q_seed = np.clip(arm._check_q(q_seed), arm.q_min, arm.q_max)
    m = arm.model
    H_WT = arm.H_WB() @ H_BT
    config = mink.Configuration(m, arm.qpos_full(q_seed))
    frame = mink.FrameTask(arm.tcp_site, "site", position_cost=1.0, orientation_cost=1.0, gain=1.0,
                           lm_damping=1e-3)
    frame.set_target(mink.SE3.from_matrix(H_WT))
    cost = np.zeros(m.nv)
    cost[arm.dof_idx] = posture_weight
    posture = mink.PostureTask(m, cost=cost)
    posture.set_target(arm.qpos_full(q_seed))
    frozen = [i for i in range(m.nv) if i not in set(arm.dof_idx.tolist())]
    constraints = [mink.DofFreezingTask(m, dof_indices=frozen)] if frozen else []
    limits = [mink.ConfigurationLimit(m, gain=0.95)]
    near = False
    it = 0
    err_prev = np.inf
    for it in range(1, max_iters + 1):
        q = config.q[arm.qpos_idx]
        pos_err, rot_err = pose_error(arm.fk(q), H_BT)
        if pos_err <= pos_tol and rot_err <= rot_tol:
            break
        err = pos_err / pos_tol + rot_err / rot_tol
        if not near and ((pos_err <= 100 * pos_tol and rot_err <= 100 * rot_tol) or err > 0.99 * err_prev):
            near = True
        err_prev = err
        if near:
            posture.set_target(config.q)
        v = mink.solve_ik(config, [frame, posture], 1.0, "daqp", damping=1e-6, limits=limits,
                          constraints=constraints)
        config.integrate_inplace(v, 1.0)
    q = np.clip(config.q[arm.qpos_idx].copy(), arm.q_min, arm.q_max)
    pos_err, rot_err = pose_error(arm.fk(q), H_BT)
    if pos_err > pos_tol or rot_err > rot_tol:
        return IkResult(q, False, pos_err, rot_err, IkReason.NOT_CONVERGED, it)
    hits = arm.contacts(q, collision_margin)
    if hits:
        return IkResult(q, False, pos_err, rot_err, IkReason.COLLISION, it, tuple(hits))
    return IkResult(q, True, pos_err, rot_err, IkReason.OK, it)
