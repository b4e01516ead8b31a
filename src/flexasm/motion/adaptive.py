"""Adaptive motion generation from the estimate (dissertation Sec. 3.6).

`AdaptivePathExecutor` is Alg. 6 (Publication 4 Alg. 3): an object-centric path
is followed relative to the *current estimate* of the hole `H_BC-hat`; the next
path point is scheduled once the estimated relative pose `H_CD-hat` is within
`d_T,max` / `d_R,max` of the current one. `LocallyGuidedGenerator` is Alg. 7
(Publication 5 eq. 1-9): among the particles near the estimate, the hole
hypothesis `C*` that brings the goal closest to the peg gives the next peg pose.
With a generator, the executor calls it instead of COMPUTENEXTMOTION (the
combination of Sec. 3.6.2).

Everything here works on poses; the particles arrive as hole poses `H_BC^(i)`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from flexasm.errors import ConfigError
from flexasm.geometry import se3
from flexasm.motion.path import ObjectCentricPath


def distances(H_a: np.ndarray, H_b: np.ndarray) -> tuple[float, float]:
    """GETDISTANCES: Euclidean distance of the positions (m) and geodesic distance of the rotations (rad)."""
    return (float(np.linalg.norm(H_a[:3, 3] - H_b[:3, 3])),
            float(se3.rotation_distance(H_a[:3, :3], H_b[:3, :3])))


@dataclass
class LocallyGuidedGenerator:
    """COMPUTELOCALMOTION (Alg. 7).

    r_m: radius of the neighbourhood B_m around the estimated hole position (eq. 1; Publication 5
    uses the Euclidean distance of the positions only). f: weight of the rotation in the task-specific
    distance (eq. 3), m/rad. Publication 5 tuned both by hand and gives no values; ours are in
    `InsertConfig` with their reasons.
    """

    r_m: float = 5e-3
    f: float = 0.05
    # m, not in the papers: the set-point of the local step leads D this far further towards the estimated
    # target `H_BC-hat H_CT` (translation, at most the distance to it), so that a part held up by a contact
    # presses on it. Eq. 9 moves from the measured pose: once the cloud has settled, the best hypothesis is
    # within its spread of the estimate and the step shrinks to it; the impedance then holds the part where it
    # is with no force, and a free-space measurement favours the hypotheses that put it inside the hole.
    # 0: eq. 9 as printed.
    lead: float = 0.0
    # Not in the papers: the step starts from the measured position with the estimated target's orientation
    # (`H_BC-hat H_CT`), not the measured one. Eq. 9 from the measured pose never turns a part back: each set-
    # point keeps the tilt a contact gave it, and the next contact adds to it. Holding the orientation does
    # not insert more of the profile's locally guided grid, so it is off by default (docs/decisions.md,
    # "Orientation of the local step"). False: eq. 9 as printed.
    hold_orientation: bool = False

    def __post_init__(self):
        if not self.r_m > 0:
            raise ConfigError("r_m", self.r_m, "must be > 0 (m)")
        if not self.f >= 0:
            raise ConfigError("f", self.f, "must be >= 0 (m/rad)")
        if not (np.isfinite(self.lead) and self.lead >= 0):
            raise ConfigError("lead", self.lead, "must be a finite length >= 0 (m)")

    def weights(self, H_BC_i: np.ndarray, H_CT: np.ndarray, H_BD: np.ndarray) -> np.ndarray:
        """Task-specific weights L^(i) = d(H_BT^(i), H_BD) + f d_g(R_BT^(i), R_BD) (eq. 2-3)."""
        H_BT_i = H_BC_i @ H_CT
        d = np.linalg.norm(H_BT_i[:, :3, 3] - H_BD[:3, 3], axis=1)
        R_rel = np.einsum("nji,jk->nik", H_BT_i[:, :3, :3], H_BD[:3, :3])
        cos = np.clip(0.5 * (np.trace(R_rel, axis1=1, axis2=2) - 1.0), -1.0, 1.0)
        return d + self.f * np.arccos(cos)

    def best_hypothesis(self, H_BC_hat: np.ndarray, H_BC_i: np.ndarray, H_CT: np.ndarray,
                        H_BD: np.ndarray) -> np.ndarray | None:
        """H_BC* of eq. 5 among the particles of B_m (eq. 1); None if the neighbourhood is empty."""
        near = np.linalg.norm(H_BC_i[:, :3, 3] - H_BC_hat[:3, 3], axis=1) < self.r_m
        if not np.any(near):
            return None
        cand = H_BC_i[near]
        return cand[int(np.argmin(self.weights(cand, H_CT, H_BD)))]

    def approach(self, H_BC_hat: np.ndarray, H_CT: np.ndarray, H_BD: np.ndarray) -> np.ndarray:
        """At most r_m from the measured pose straight towards the estimate's own target `H_BC-hat H_CT`."""
        H_goal = H_BC_hat @ H_CT
        d = float(np.linalg.norm(H_goal[:3, 3] - H_BD[:3, 3]))
        return H_goal if d <= self.r_m else se3.interpolate_pose(H_BD, H_goal, self.r_m / d)

    def next_pose(self, H_BC_hat: np.ndarray, H_BC_i: np.ndarray, H_CT: np.ndarray, H_BD: np.ndarray) -> np.ndarray:
        """H_BD,k+1 = H_BD,k H_DD* with H_DD* = H_DC^ H_C*C^ H_C^D (eq. 8-9), plus `lead`; with
        `hold_orientation`, H_BD,k has the estimated target's orientation.

        Falls back to the estimate's own target `H_BC-hat H_CT` when no particle is near the estimate
        (a multi-modal cloud), which is COMPUTENEXTMOTION of Alg. 6, but at most r_m from the measured pose
        like the local step: the goal itself lies at the hole's bottom, and a set-point there presses the round
        peg onto the top face with 180 N (60 mm at 3000 N/m).
        """
        H_BCs = self.best_hypothesis(H_BC_hat, H_BC_i, H_CT, H_BD)
        if H_BCs is None:
            return self.approach(H_BC_hat, H_CT, H_BD)
        H_ref = H_BD.copy()
        if self.hold_orientation:
            H_ref[:3, :3] = (H_BC_hat @ H_CT)[:3, :3]
        H_ChD = se3.inv(H_BC_hat) @ H_ref
        H_DDs = se3.inv(H_ChD) @ se3.inv(H_BCs) @ H_BC_hat @ H_ChD
        H_next = H_ref @ H_DDs
        if self.lead > 0:
            v = (H_BC_hat @ H_CT)[:3, 3] - H_next[:3, 3]
            n = float(np.linalg.norm(v))
            if n > 0:
                H_next[:3, 3] += v * (min(self.lead, n) / n)
        return H_next


@dataclass
class AdaptivePathExecutor:
    """GENERATEMOTION (Alg. 6): follow `H_CT,l` relative to the current estimate of the hole.

    `path` holds the (interpolated) key poses of D relative to C; the last is the goal.
    d_T_max = 5 mm and d_R_max = 5 deg are Publication 4's Table 1.
    """

    path: ObjectCentricPath
    d_T_max: float = 5e-3
    d_R_max: float = np.deg2rad(5.0)
    local: LocallyGuidedGenerator | None = None
    # Path points may lie beyond a contact on purpose (Publication 4 Sec. 5.2: "offsets to support the
    # passive alignment", e.g. T-bar's push against the hole contour, 10 mm past the centre), so they
    # are never within d_T,max. Alg. 6 would wait there forever; we take a point as reached once the
    # measured peg pose has stalled (moved less than stall_m / stall_rad for stall_s): the impedance
    # controller has settled against the contact. The measured pose, not the estimated relative one:
    # along a direction the contact does not observe the estimate random-walks, the arm does not.
    # None: Alg. 6 as printed.
    stall_s: float | None = 1.0
    stall_m: float = 0.5e-3
    stall_rad: float = np.deg2rad(0.5)
    # True for a moving hole: the peg that follows a carried hole never stalls in the base frame (2 mm/s
    # is 2 mm per stall_s, so it stays at T-bar's push point), so the rule watches the progress relative to
    # the estimated hole instead: stalled when the distance to the point being approached (in tolerances, in
    # the estimate's frame) has not come below its best by stall_m for stall_s. Not the relative pose
    # itself: along what the contact leaves unobserved a moving part's estimate random-walks by more than
    # stall_m a second, so a jammed peg "moves" relative to it and never stalls (docs/decisions.md, "Stall rule
    # for a moving hole").
    stall_relative: bool = False
    # flexasm's additions, for time. take_reached: in free space, every point already within d_T,max /
    # d_R,max is taken in the same cycle (Alg. 6 takes one per cycle: 2 mm points at 5 Hz hold a free arm
    # to 10 mm/s; the set-point then leads the measured pose by up to d_T,max plus one point).
    # walk_blocked: after a stall, the following points that lie no farther from the measured pose (in
    # tolerances) than the one it stalled at are taken one per cycle while the part stays stuck (moves less
    # than stall_m a cycle). With the round peg at T-bar's push it spends 1 s on each 2 mm point back to the
    # axis, 8 s in all, the peg jammed at 10 deg the whole time, so it is off by default
    # (`InsertConfig.path.walk_blocked`).
    # False, False: Alg. 6 as printed.
    take_reached: bool = True
    walk_blocked: bool = False
    # take_reached on the path's last straight run (T-bar's push along the hole axis) in contact too: a part
    # that reaches those points slides along the walls, and pointing one 2 mm point ahead per cycle holds it
    # to 10 mm/s. A part that does not follow (on the top face beside the hole) reaches none of them, so
    # nothing changes there. Elsewhere in contact one point per cycle: points taken at once on the way across
    # the profile fixture's top face leave the profile beside the slot (docs/decisions.md, "Reached points taken
    # at once").
    take_reached_final: bool = True
    l: int = 0  # index of the path point being approached
    n_stalled: int = 0  # points taken as reached by the stall rule

    def __post_init__(self):
        if not (self.d_T_max > 0 and self.d_R_max > 0):
            raise ConfigError("d_T_max", (self.d_T_max, self.d_R_max), "both tolerances must be > 0")
        if self.stall_s is not None and not self.stall_s > 0:
            raise ConfigError("stall_s", self.stall_s, "must be > 0 or None")
        self._anchor: tuple[float, np.ndarray] | None = None  # (t, H_BD) when the last motion was seen
        self._best: tuple[float, float] | None = None  # stall_relative: (t, distance in tolerances) of the best
        self._blocked: float | None = None  # after a stall: how far (in tolerances) the point it stalled at was
        self._walk_from: np.ndarray | None = None  # ... and the pose it was at the last cycle
        # Path length (translation) from each point to the last, for `remaining`.
        seg = np.linalg.norm(np.diff(self.path.H_CD[:, :3, 3], axis=0), axis=1)
        self._to_end = np.concatenate([np.cumsum(seg[::-1])[::-1], [0.0]])
        self._final_run = self._last_straight_run()

    def _last_straight_run(self) -> int:
        """Index of the first point of the path's last straight run: its points follow each other by the same
        step (translation and rotation), as `ObjectCentricPath.interpolated` lays out one segment."""
        H = self.path.H_CD
        if len(H) < 2:
            return len(H)
        dt = np.diff(H[:, :3, 3], axis=0)  # in C
        dR = np.einsum("kji,kjl->kil", H[:-1, :3, :3], H[1:, :3, :3])  # R_k^T R_k+1
        k = len(H) - 2
        while k > 0 and np.allclose(dt[k - 1], dt[-1], atol=1e-9) and np.allclose(dR[k - 1], dR[-1], atol=1e-9):
            k -= 1
        return k

    def _still(self, t: float | None, H_BD: np.ndarray) -> bool:
        """Whether the part has not moved since the anchor; a motion (or no anchor) sets it here and now."""
        if self.stall_s is None or t is None:
            return False
        if self._anchor is not None:
            d_T, d_R = distances(H_BD, self._anchor[1])
            if d_T <= self.stall_m and d_R <= self.stall_rad:
                return True
        self._anchor = (t, H_BD)
        return False

    def _stalled(self, t: float | None, H_BD: np.ndarray) -> bool:
        return self._still(t, H_BD) and t - self._anchor[0] >= self.stall_s

    def _no_progress(self, t: float | None, d: float) -> bool:
        """stall_relative's rule: the distance d (in tolerances) to the point has not come below its best by
        stall_m for stall_s."""
        if self.stall_s is None or t is None:
            return False
        if self._best is None or d < self._best[1] - self.stall_m / self.d_T_max:
            self._best = (t, d)
            return False
        return t - self._best[0] >= self.stall_s

    def _walking(self, H_BD: np.ndarray) -> bool:
        """After a stall, whether the part is still stuck: it moved less than stall_m since the last cycle. A
        position, not the pose: a round peg jammed sideways still turns about its axis with T-bar's twist."""
        if not self.walk_blocked or self._blocked is None:
            return False
        moved = float(np.linalg.norm(H_BD[:3, 3] - self._walk_from[:3, 3]))
        self._walk_from = H_BD
        if moved > self.stall_m:
            self._blocked = None  # it moves: free again
        return self._blocked is not None

    def _in_tolerances(self, d_T: float, d_R: float) -> float:
        return max(d_T / self.d_T_max, d_R / self.d_R_max)

    def press(self) -> None:
        """Go to the last point at once (at the estimated goal: the points between it and the press below the
        bottom would each wait for the stall rule, 2-3 s on the round peg)."""
        self.l = len(self.path) - 1
        self._anchor, self._blocked, self._best = None, None, None

    def remaining(self, H_BC_hat: np.ndarray, H_BD: np.ndarray) -> float:
        """The estimated way still to go (m): from D to the point being approached, then along the path to its
        end (translations). The skill's measure of progress: a part that walks the path moves closer to the
        goal along it even where it does not approach the goal itself (the profile walking T-bar's 10 mm back
        across the fixture's entrance at 1 mm/s, 100 mm above the goal, changes its goal distance by 0.4 mm
        in 12 s). Taking a point never increases it (triangle inequality); with a one-point path it
        is the distance to the goal."""
        H_CD_hat = se3.inv(H_BC_hat) @ H_BD
        return float(np.linalg.norm(H_CD_hat[:3, 3] - self.path.H_CD[self.l][:3, 3]) + self._to_end[self.l])

    @property
    def H_CT_goal(self) -> np.ndarray:
        return self.path.H_CD[-1]

    @property
    def at_last_point(self) -> bool:
        return self.l == len(self.path) - 1

    def next_target(self, H_BC_hat: np.ndarray, H_BD: np.ndarray, H_BC_i: np.ndarray | None = None,
                    t: float | None = None, approach: bool = False, free: bool = True) -> np.ndarray:
        """One cycle of Alg. 6 after the estimation step: the commanded pose `H_BD,d`.

        H_BD: the measured pose of D (forward kinematics); H_BC_i: the particles as hole poses, needed
        only with a local generator; t: the measurement time, for the stall rule; approach: with a local
        generator, its step straight towards the estimated path point instead of Alg. 7's; free: no contact
        (take_reached applies only then).
        """
        H_CD_hat = se3.inv(H_BC_hat) @ H_BD
        H_moved = H_CD_hat if self.stall_relative else H_BD  # what the stall rule watches
        while not self.at_last_point:
            d_T, d_R = distances(H_CD_hat, self.path.H_CD[self.l])
            if d_T < self.d_T_max and d_R < self.d_R_max:  # reached: schedule the next point (line 13-14)
                self.l += 1
                self._anchor, self._blocked, self._best = None, None, None
                if self.take_reached and (free or (self.take_reached_final and self.l > self._final_run)):
                    continue
            elif self._walking(H_moved) and self._in_tolerances(d_T, d_R) <= self._blocked:
                self.l += 1  # no farther than the point it stalled at, and still stuck: blocked as well
                self.n_stalled += 1
                self._anchor, self._best = None, None
            elif (self._no_progress(t, self._in_tolerances(d_T, d_R)) if self.stall_relative
                  else self._stalled(t, H_moved)):
                self.n_stalled += 1
                self._blocked, self._walk_from = self._in_tolerances(d_T, d_R), H_moved
                self._anchor, self._best = None, None  # a farther point waits stall_s again
                self.l += 1
            break
        H_CT_l = self.path.H_CD[self.l]
        if self.local is None or H_BC_i is None:
            return H_BC_hat @ H_CT_l  # COMPUTENEXTMOTION: the path point placed at the estimate
        if approach:
            return self.local.approach(H_BC_hat, H_CT_l, H_BD)
        return self.local.next_pose(H_BC_hat, H_BC_i, H_CT_l, H_BD)
