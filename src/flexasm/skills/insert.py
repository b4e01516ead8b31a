"""InsertPart: insert the held part into the environment part, steered by the tactile estimate.

The skill runs the particle filter online on the robot's measurements (q, tau_ext)
and commands Cartesian impedance set-points from the estimate:

- `tilt-and-align`: the adaptive path executor (Alg. 6) along Publication 4's T-bar;
- `locally-guided`: Alg. 7 alone, towards the goal frame T (Publication 5);
- `combined`: Alg. 6 along T-bar, each step computed by Alg. 7 (dissertation Sec. 3.6.2).

It sees only `RobotInterface`, its own robot model, the two parts and the nominal
pose with its uncertainty; it never reads the simulator.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field, replace
from typing import Callable, Literal

import numpy as np

from flexasm.errors import ConfigError
from flexasm.estimation.offline import Estimator, EstimatorConfig, build_contact_model
from flexasm.geometry import se3
from flexasm.geometry.parts import Part
from flexasm.geometry.symmetry import is_axisymmetric, tilt_and_turn
from flexasm.motion.adaptive import AdaptivePathExecutor, LocallyGuidedGenerator
from flexasm.motion.path import ObjectCentricPath, tilt_and_align_path
from flexasm.robot.interface import ImpedanceCommand, Measurement, Oscillation, RobotInterface, RobotStatus
from flexasm.robot.kinematics import RobotModel
from flexasm.skills.base import Skill, SkillMode, SkillOutcome, SkillResult, TimingMode

Strategy = Literal["tilt-and-align", "locally-guided", "combined"]
STRATEGIES: tuple[str, ...] = ("tilt-and-align", "locally-guided", "combined")


@dataclass(frozen=True)
class Uncertainty:
    """What the program knows about the hole: the nominal pose is off by an unknown x (eq. 3.47).

    kind: "uniform" (box of half widths) or "gaussian" (standard deviations); position in m,
    rotation (alpha, beta, gamma ZYX) in rad; `offset` shifts the distribution's centre.
    A rotation of zero keeps the estimator's state to the position (3-D).
    """

    kind: Literal["uniform", "gaussian"] = "uniform"
    position: tuple[float, float, float] = (10e-3, 10e-3, 5e-3)
    rotation: tuple[float, float, float] = (0.0, 0.0, 0.0)
    offset: tuple[float, ...] = (0.0, 0.0, 0.0)

    def __post_init__(self):
        if self.kind not in ("uniform", "gaussian"):
            raise ConfigError("uncertainty.kind", self.kind, "must be 'uniform' or 'gaussian'")
        for name in ("position", "rotation"):
            v = np.asarray(getattr(self, name), dtype=float)
            if v.shape != (3,) or not np.all(np.isfinite(v)) or np.any(v < 0):
                raise ConfigError(f"uncertainty.{name}", getattr(self, name), "needs 3 finite values >= 0")
        if len(self.offset) not in (3, 6) or not np.all(np.isfinite(self.offset)):
            raise ConfigError("uncertainty.offset", self.offset, "needs 3 or 6 finite values")

    @property
    def has_rotation(self) -> bool:
        return bool(np.any(np.asarray(self.rotation) > 0))

    def estimator_config(self, base: EstimatorConfig) -> EstimatorConfig:
        off = np.zeros(6)
        off[: len(self.offset)] = self.offset
        if base.state == "constant-velocity":  # (x, xd, y, yd, z, zd), starting at rest
            p = self.position
            return replace(base, init=self.kind, init_offset=(off[0], 0.0, off[1], 0.0, off[2], 0.0),
                           init_half_width=(p[0], 0.0, p[1], 0.0, p[2], 0.0))
        if self.has_rotation:
            # The filter's diffusion needs a non-zero spread in every variable it carries.
            return replace(base, state="pose", init=self.kind, init_offset=tuple(off),
                           init_half_width=tuple(self.position) + tuple(self.rotation))
        return replace(base, state="position", init=self.kind, init_offset=tuple(off[:3]),
                       init_half_width=tuple(self.position))


# Publication 5: N = 320 samples, the bridge test, the rest as Publication 2; and Coulomb friction in
# the likelihood with the parts' coefficient (0.3, aluminium on aluminium), which the papers lack: it
# halves the torque residual at the true pose of the profile in its fixture (median 5.9 -> 2.8 Nm) and
# cuts it from 6.5 to 0.6 Nm for a peg dragged over a face (tests/test_contact_force.py). And adaptive
# tempering with an ESS floor of 0.3 N (`ParticleFilter.ess_floor`, not in the papers): profile grid 15/20
# and 16/20 against 62.5 % (75/120) without; moving hole --quick 3/9 against 2/9. And the force projection
# (`propagation.ForceProjection`, not in the papers): the 0.1 mm diffusion moves most particles off the
# ~0.03 mm shell that explains a stiff contact, the update then falls to the tempering floor at every step
# and the resampling drifts away the spread along what the contact does not inform; measured (session 7,
# realtime): round peg grid 9/25 against 5/25 and 4/25, profile locally guided 18/20 against 16/20,
# tilt-and-align 19/20 against 15-17/20, the demo's case 9/10 against 10/10, moving hole --quick 4/9
# against 2/9 (with Publication 4's estimator, `experiments.insertion_campaign.PUB4_ESTIMATOR`).
PUB5_ESTIMATOR = EstimatorConfig(policy="bridge", n=320, mu=0.3, ess_floor=0.3, force_projection=True)


@dataclass(frozen=True)
class InsertConfig:
    strategy: Strategy = "tilt-and-align"
    estimator: EstimatorConfig = PUB5_ESTIMATOR
    command_rate_hz: float = 5.0  # Publications 4 and 5
    # Filter steps per second; None: one per measurement (33 Hz here). Publication 3 filters every 0.15 s.
    filter_rate_hz: float | None = None
    stiffness: tuple[float, ...] = (5000.0, 5000.0, 3000.0, 300.0, 300.0, 50.0)  # Pub. 4 Table 1
    oscillation: Oscillation = field(default_factory=Oscillation)  # Pub. 4 Table 1 (Pub. 5: round peg)
    # m/s: the controller moves the set-point towards each command at no more than this (Pub. 4 Table 1
    # "cartesian velocity 20 mm/s"; Publication 5 gives none).
    max_linear_velocity: float = 0.02
    d_T_max: float = 5e-3  # m, Pub. 4 Table 1
    d_R_max: float = np.deg2rad(5.0)  # rad, Pub. 4 Table 1
    # Alg. 7: Publication 5 tuned r_m and f by hand and gives no values. r_m bounds the step of one
    # command (5 mm at 5 Hz is 25 mm/s, about the arm's 20 mm/s); f = 0.05 m/rad weighs 1 deg like 0.9 mm.
    r_m: float = 5e-3
    f: float = 0.05
    # Locally guided: until the measured contact force (least squares through J^T from tau_ext) first
    # exceeds approach_force in an attempt, the peg moves straight towards the estimated goal, at most r_m
    # per command (Publication 5: "the peg moves down ... before contacting"). Before any contact the
    # particles differ in nothing the contacts told, and Alg. 7's best of the ~10 particles within r_m of the
    # estimate (320 in 40 x 40 x 10 mm) is a random sideways step: traced with the hole exactly below the
    # start, the peg wandered 35 mm sideways onto the top face before it first touched. None: Alg. 7 from
    # the start. 12 N: above the sensor noise; the force fitted to the simulated joint noise alone (0.5 Nm)
    # has a median of 2.4 N and exceeded sessions 1-14's 5 N in 6 % of the samples (measured, free arm, 32
    # samples, max 5.7 N), so the approach ended by noise within a second, in the air (traced: the peg then
    # hovered 30 s over the face before it first touched). The approach's r_m lead gives 15 N on a face.
    approach_force: float | None = 12.0  # N
    # N, locally guided only: the local step's set-point leads the part towards the estimated goal by this
    # force over the smallest translational stiffness (`LocallyGuidedGenerator.lead`), so that a part on a
    # face presses on it. Traced (session 15, realtime, round peg (10, 0) mm): without it the peg touched the
    # top face, then hovered on it with no contact force (the step shrank to the settled cloud's spread), and
    # the estimate moved to "inside the hole, 4.3 mm deep", which a free arm explains; 3 retries, no progress;
    # with it, success after one retry. Round grid (realtime, with approach_force 12 N): 14/25 (58.8 s) against
    # 8/25 (65.1 s, session 14, 5 N and no lead). 0: eq. 9 as printed.
    guide_force: float = 10.0
    # N: below this measured contact force the arm is in free space, and the path executor takes every point
    # it has reached at once (`AdaptivePathExecutor.take_reached`); in contact one point per command, as in
    # Alg. 6 (measured, lockstep, the profile from (1.5, -1) mm: taken in contact too, it ended 3.4 mm beside
    # the slot, 20 s stuck). None: one point per command everywhere.
    free_force: float | None = 5.0
    # After a stall, walk the following points that are no farther one per command while the part stays
    # stuck (`AdaptivePathExecutor.walk_blocked`). Measured (session 11, realtime, tilt-and-align): the round
    # grid +-20 mm 25/25 and 24/25 in 32.5 and 25.0 s with it (a jammed peg at T-bar's push spent 8 s on the
    # way back to the axis without); the profile 17/20 twice with it, 19/20 without (43.5 s): the profile's
    # slow way back is where it slides onto the slot. Off by default; the round grid turns it on.
    walk_blocked: bool = False
    # On the path's last straight run (the push along the hole axis) reached points are taken at once in
    # contact too (`AdaptivePathExecutor.take_reached_final`). False: one point per command there in contact.
    take_reached_final: bool = True
    # m: the path's first point is moved back along its first segment until the held part's lowest point
    # meets the entrance this far inside the opening for every hole position of the prior (`motion.touchdown`,
    # not in the papers: T-bar was written for the +-5 mm left after vision). Parts whose lowest edge spans
    # the opening (square peg, profile) keep the path. Measured (session 10, realtime, round grid +-20 mm,
    # tilt-and-align): 20/25 against 13/25 (session 9) and 16/25 (mode estimate); the x = -20 mm column 3/5
    # against 1/5. None: the path as given.
    touchdown_margin: float | None = 5e-3
    goal_tolerance: float = 1.0e-3  # m, estimated distance of D to the estimated goal that ends the skill
    # ... and the estimated rotation error, and the estimate's largest position spread (1 sigma): without
    # these a confident-looking mean of a spread-out cloud ended runs 8 mm off (measured, Pub. 5 profile grid).
    goal_rotation_tolerance: float = np.deg2rad(1.0)  # rad
    goal_max_spread: float = 1.0e-3  # m
    no_progress_s: float = 20.0  # s without the estimated way to go shrinking by progress_m
    progress_m: float = 1.0e-3
    # The way to go that progress shrinks: "path", D's estimated distance to the path point it approaches plus
    # the path's length from there (`AdaptivePathExecutor.remaining`); "goal", D's estimated distance to the
    # goal (sessions 1-13). They differ where the path runs across the goal's direction: the profile walking
    # T-bar's 10 mm back over the fixture at ~1 mm/s, 100 mm above the goal, made no goal progress in 12 s and
    # was lifted to retry (measured twice, realtime, +16 s each). A one-point path (locally guided): the same.
    progress: str = "path"
    collapse_steps: int = 10  # consecutive updates no particle could explain
    # With a camera (not in the papers): an estimator collapse sends the part back to where the camera sees
    # the hole (lifted `retreat` up and to the start's height, then to the start pose at the nominal hole,
    # `start_offset`) and starts over
    # from the ray of the next detection, at most camera_recoveries times; 0: a collapse ends the run. Not
    # a retry: the collapsed cloud says nothing about where the hole is, and the part is not in it (measured,
    # Publication 4's moving hole: every collapse with the arm chasing a cloud 113-165 mm off the hole, which
    # the arm hid from the camera).
    camera_recoveries: int = 0
    # Recovery (not in the papers): a stall is evidence against the estimate. After retry_after_s without
    # progress the hole positions within retry_exclusion (across the hole axis) of the estimate the part
    # failed at are excluded for good (`ExcludedRegions`; a static part only), the part is lifted `retreat`
    # along the estimated hole axis (with a camera: back to the start pose, out of the camera's line of
    # sight) for at least retreat_s, the particles are spread again (a share retry_keep kept, the rest from
    # the prior; with a camera: on the ray of its next detection) and the path starts over; at most
    # `retries` times, then no_progress_s decides. 0 retries: the papers' skill.
    retries: int = 3
    retry_after_s: float = 12.0
    retry_exclusion: float = 1.0e-3  # m, about twice the clearances of the parts here (0.5 mm)
    retreat: float = 15e-3  # m
    retreat_s: float = 2.0
    retry_keep: float = 0.25
    # Before it reports success the skill checks, by feel, that the part is in the hole: at the measured
    # depth the set-point is moved verify_lateral along C's +x, -x, +y, -y axes, then back, then pressed
    # again, verify_s each; a part in a hole moves within its clearance, one that rests beside it follows
    # (measured: on the table, a cloud that had run away 110-170 mm, the peg "at the goal depth"). Both
    # relative to the estimated hole, which a carried hole moves (measured in the base frame, two real
    # successes at 2 mm/s failed the check). A range of motion along x or y of verify_lateral or more
    # (beside a hole: up to twice that) fails the check, which counts as a stall (retry); pushes both ways
    # because a one-way push from one side of the clearance to the other is the whole clearance (measured:
    # 0.93 mm in the profile fixture, a real success failed a 1 mm one-way bound). None: no check (papers).
    verify_lateral: float | None = 2e-3  # m
    verify_s: float = 0.5
    # ... and that it is at the bottom: the last press holds the measured orientation and lateral position
    # (no side load, no tilting moment), `overshoot` below it; a part that sinks more than verify_sink was
    # not at the bottom (measured: the profile, locally guided, hung 5.6 mm above the fixture's floor, where
    # the estimate put the floor: the walls' friction while it slid in, which the frictionless contact model
    # can only explain by a floor, had dragged the estimate up, and the locally guided step aims at the
    # estimated goal itself, so nothing pressed deeper). Nor may it end the press tilted by
    # goal_rotation_tolerance or more (wedged, `_LateralCheck.tilt_limit`). Then the particles are spread
    # again and it goes on.
    verify_sink: float = 1.0e-3  # m
    # A stall at the last path point (retry_after_s without progress) within this estimated distance of the
    # goal is checked by feel too, before it counts as a failure.
    stall_check_within: float = 5e-3  # m
    timeout_s: float = 120.0
    overshoot: float = 10e-3  # m, T-bar's last point below the bottom (Pub. 4), so the arm presses
    # Where the arm starts, relative to the first path point, in C (m). A camera needs the peg away from
    # the hole at the start (Pub. 4: the peg starts moving at step 25 and only then occludes the hole).
    start_offset: tuple[float, float, float] = (0.0, 0.0, 0.0)
    wait_steps: int = 0  # filter steps before the first command (Pub. 4: the peg starts moving at step 25)
    init_from_camera: bool = True  # with a camera: particles along the ray of the first detection (Pub. 4 Sec. 6.2)
    hist_range: float = 25e-3  # m, +- range of the sample-evolution histograms
    hist_bins: int = 100

    def __post_init__(self):
        if isinstance(self.oscillation, dict):  # a scenario file's skill section
            known = {"amplitude", "frequency"}
            for k in self.oscillation:
                if k not in known:
                    raise ConfigError(f"oscillation.{k}", self.oscillation[k], "unknown (known: amplitude, frequency)")
            object.__setattr__(self, "oscillation", Oscillation(**self.oscillation))
        if not isinstance(self.oscillation, Oscillation):
            raise ConfigError("oscillation", self.oscillation, "must be {amplitude: [6 x N, Nm], frequency: [6 x Hz]}")
        if self.progress not in ("path", "goal"):
            raise ConfigError("progress", self.progress, "must be 'path' or 'goal'")
        if self.strategy not in STRATEGIES:
            raise ConfigError("strategy", self.strategy, f"must be one of {', '.join(STRATEGIES)}")
        for name in ("command_rate_hz", "max_linear_velocity", "goal_tolerance", "no_progress_s", "timeout_s",
                     "progress_m", "goal_rotation_tolerance", "goal_max_spread"):
            v = getattr(self, name)
            if not (np.isfinite(v) and v > 0):
                raise ConfigError(name, v, "must be a finite number > 0")
        if not (np.isfinite(self.guide_force) and self.guide_force >= 0):
            raise ConfigError("guide_force", self.guide_force, "must be a finite force >= 0 in N")
        for name in ("approach_force", "free_force"):
            v = getattr(self, name)
            if v is not None and not (np.isfinite(v) and v > 0):
                raise ConfigError(name, v, "must be null or a finite force > 0 in N")
        if self.touchdown_margin is not None and not (np.isfinite(self.touchdown_margin) and self.touchdown_margin >= 0):
            raise ConfigError("touchdown_margin", self.touchdown_margin, "must be null or a finite length >= 0 in m")
        if self.filter_rate_hz is not None and not (np.isfinite(self.filter_rate_hz) and self.filter_rate_hz > 0):
            raise ConfigError("filter_rate_hz", self.filter_rate_hz, "must be null or a finite rate > 0 in Hz")
        for name in ("retry_after_s", "retreat", "retreat_s", "retry_exclusion"):
            v = getattr(self, name)
            if not (np.isfinite(v) and v > 0):
                raise ConfigError(name, v, "must be a finite number > 0")
        if self.verify_lateral is not None and not (np.isfinite(self.verify_lateral) and self.verify_lateral > 0):
            raise ConfigError("verify_lateral", self.verify_lateral, "must be null or a finite length > 0 in m")
        for name in ("verify_s", "verify_sink", "stall_check_within"):
            v = getattr(self, name)
            if not (np.isfinite(v) and v > 0):
                raise ConfigError(name, v, "must be a finite number > 0")
        if not (isinstance(self.retries, int) and self.retries >= 0):
            raise ConfigError("retries", self.retries, "must be an integer >= 0")
        if not (isinstance(self.camera_recoveries, int) and self.camera_recoveries >= 0):
            raise ConfigError("camera_recoveries", self.camera_recoveries, "must be an integer >= 0")
        if not 0.0 <= self.retry_keep <= 1.0:
            raise ConfigError("retry_keep", self.retry_keep, "must be in [0, 1]")
        if self.collapse_steps < 1:
            raise ConfigError("collapse_steps", self.collapse_steps, "must be >= 1")


@dataclass
class InsertTrace:
    """What the skill saw and did, per filter step (for reports; no ground truth)."""

    t: list[float] = field(default_factory=list)
    x_hat: list[np.ndarray] = field(default_factory=list)  # estimated offset state
    spread: list[np.ndarray] = field(default_factory=list)
    ess: list[float] = field(default_factory=list)
    goal_distance: list[float] = field(default_factory=list)  # m, estimated |D - T-hat|
    compute_s: list[float] = field(default_factory=list)
    path_index: list[int] = field(default_factory=list)
    H_BD: list[np.ndarray] = field(default_factory=list)  # measured (forward kinematics)
    H_BT_hat: list[np.ndarray] = field(default_factory=list)
    cmd_t: list[float] = field(default_factory=list)
    cmd_H_BD: list[np.ndarray] = field(default_factory=list)
    histograms: list[np.ndarray] = field(default_factory=list)  # (d, bins) per step
    hist_edges: np.ndarray | None = None


@dataclass
class _LateralCheck:
    """The check before success (`InsertConfig.verify_lateral`): set-points and the measured sideways motion,
    both relative to the estimated hole C (a carried hole moves the part in it along)."""

    t0: float
    H_CD0: np.ndarray  # measured pose of D relative to the estimated C at the start
    H_Cpress: np.ndarray  # the set-point that pressed the part to the goal, relative to the estimated C
    step: float
    dwell_s: float
    H_BC0: np.ndarray  # the estimated hole at the start
    sink: float = np.inf  # m, the depth the last press may add: more and the part was not at the bottom
    press: float = 0.0  # m, the last press's set-point at least this far below the measured depth
    lo: np.ndarray = field(default_factory=lambda: np.zeros(2))  # m, measured x, y range, relative to H_CD0
    hi: np.ndarray = field(default_factory=lambda: np.zeros(2))
    deepest: float = 0.0  # m, how far below H_CD0 the last press took the part
    # rad: a part that ends the last press tilted this much from the goal's orientation is wedged, not at the
    # goal (the skill's own goal_rotation_tolerance); measured (session 23, round peg, 20 N guide force): a
    # peg wedged 2 mm above the floor at 1.02 deg, the clearance over the depth, passed the sink rule (0.63 mm
    # deeper when pressed) and the skill reported a success. inf: not checked.
    tilt_limit: float = np.inf
    H_CT: np.ndarray | None = None  # the goal pose of D in C, for the tilt
    axisymmetric: bool = False  # a round held part: its turn about the axis is no error
    tilt: float = 0.0  # rad, the rotation error of the last pressed pose observed

    # Phase k < 4 pushes along PUSHES[k] (C's +x, -x, +y, -y) at the measured depth; 4: back; 5: pressed again,
    # at the measured pose (orientation, x, y) so that neither a side load nor a moment holds a jammed part.
    PUSHES = np.array([[1.0, 0.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, -1.0, 0.0]])

    def _phase(self, t: float) -> int:
        return int((t - self.t0) // self.dwell_s)

    def target(self, t: float, H_BC_hat: np.ndarray) -> np.ndarray:
        k = self._phase(t)
        if k >= 5:
            H = self.H_CD0.copy()
            H[2, 3] = min(self.H_Cpress[2, 3], self.H_CD0[2, 3] - self.press)
            return H_BC_hat @ H
        H = self.H_Cpress.copy()
        H[2, 3] = self.H_CD0[2, 3]  # no press: friction would hold the part where a push left it
        if k < 4:
            H[:3, 3] += self.step * self.PUSHES[k]
        return H_BC_hat @ H

    def observe(self, t: float, H_CD: np.ndarray) -> None:
        k = self._phase(t)
        if k < 4:
            d = H_CD[:2, 3] - self.H_CD0[:2, 3]
            self.lo, self.hi = np.minimum(self.lo, d), np.maximum(self.hi, d)
        elif k >= 5:
            self.deepest = max(self.deepest, float(self.H_CD0[2, 3] - H_CD[2, 3]))
            if self.H_CT is not None:
                R_TD = self.H_CT[:3, :3].T @ H_CD[:3, :3]
                self.tilt = float(tilt_and_turn(R_TD)[0] if self.axisymmetric
                                  else se3.rotation_distance(R_TD, np.eye(3)))

    @property
    def moved(self) -> float:
        """m, the larger of the x and y ranges the part moved through: at most the clearance in a hole."""
        return float(np.max(self.hi - self.lo))

    def done(self, t: float) -> bool:
        return self._phase(t) >= 6

    @property
    def sank(self) -> bool:
        """The last press took the part deeper than `sink`: it was jammed above the bottom."""
        return self.deepest > self.sink

    @property
    def tilted(self) -> bool:
        """The part ended the last press tilted beyond `tilt_limit`: wedged in the hole."""
        return bool(self.tilt >= self.tilt_limit)

    @property
    def passed(self) -> bool:
        return self.moved < self.step and not self.sank and not self.tilted


class InsertPart(Skill):
    name = "insert_part"

    def __init__(self, held: Part, env: Part, robot_model: RobotModel, H_BCbar: np.ndarray,
                 uncertainty: Uncertainty = Uncertainty(), H_CT: np.ndarray | None = None,
                 config: InsertConfig = InsertConfig(), path: ObjectCentricPath | None = None,
                 contact=None, seed: int = 0, camera=None):
        self.held, self.env = held, env
        self.camera = camera  # PinholeCamera of the fixed camera whose detections ride on the measurements
        self.robot_model = robot_model
        self.H_BCbar = np.asarray(H_BCbar, dtype=float)
        if self.H_BCbar.shape != (4, 4) or not se3.is_rigid(self.H_BCbar, atol=1e-6):
            raise ConfigError("H_BCbar", self.H_BCbar.shape, "must be a rigid 4x4 pose")
        self.uncertainty = uncertainty
        self.H_CT = np.asarray(env.frames["T"] if H_CT is None else H_CT, dtype=float)
        self.config = config
        self.estimator_config = uncertainty.estimator_config(config.estimator)
        depth = -float(self.H_CT[2, 3])
        if path is None and config.strategy != "locally-guided":
            path = tilt_and_align_path(depth, overshoot=config.overshoot, twist=False)
        if config.strategy == "locally-guided":
            path = ObjectCentricPath(self.H_CT[None])
        self.contact = contact if contact is not None else build_contact_model(held, env, self.estimator_config)
        self.touchdown_lead = 0.0
        # Also with a camera (Publication 4): measured (session 10, moving hole, round pairs, 3 runs per pair
        # and speed) 4/12 with the lead against 1/12 without (round peg at 2 mm/s: 3/3 against 1/3).
        if config.touchdown_margin is not None and len(path) > 1:
            path = self._led(path, config.touchdown_margin)
        self.path = path.interpolated() if len(path) > 1 else path
        self.seed = seed
        self.trace = InsertTrace()
        # A held part that is the same however it is turned about D's z axis (a round peg): its turn about the
        # axis is no error, so the goal's rotation tolerance applies to its tilt alone (`geometry.symmetry`).
        self.axisymmetric = is_axisymmetric(held.mesh)

    def _led(self, path: ObjectCentricPath, margin: float) -> ObjectCentricPath:
        """The path with its first point moved back so that the part meets the entrance inside the opening
        wherever the prior puts the hole (`motion.touchdown`)."""
        from flexasm.motion.touchdown import opening_radius, touchdown_lead, with_lead

        d_xy = path.H_CD[1, :2, 3] - path.H_CD[0, :2, 3]
        if np.linalg.norm(d_xy) < 1e-6:
            return path
        u = self.uncertainty
        u_xy = np.asarray(u.position[:2], dtype=float) * (3.0 if u.kind == "gaussian" else 1.0)
        radius = opening_radius(self.contact.voxelmap.distance, d_xy)
        self.touchdown_lead = touchdown_lead(path, self.held.mesh.vertices, radius, u_xy, margin)
        return with_lead(path, self.touchdown_lead)

    # Lateral uncertainty each strategy is built for: T-bar sweeps 10 mm to each side of the estimate
    # (Publication 4, after vision), and with retries it finds the round peg's hole from +-20 mm (session 8:
    # 17/25 at a 6.67 Hz filter rate); the locally guided search was shown from +-20 mm (Publication 5).
    MAX_LATERAL = {"tilt-and-align": 20e-3, "combined": 25e-3, "locally-guided": 25e-3}

    def check(self) -> None:
        """Refuse, before the run, what cannot work: parts that do not fit, an uncertainty too large."""
        up = se3.make_pose(np.eye(3), np.array([0.0, 0.0, 1e-3]))
        d = float(self.contact.query((up @ self.H_CT)[None]).distance[0])
        if d > 0.2e-3:
            raise ConfigError("goal_H_CT", np.round(1e3 * self.H_CT[:3, 3], 2).tolist(),
                              f"the held part cannot reach the goal: 1 mm above it, it still penetrates the "
                              f"environment part by {1e3 * d:.2f} mm (do the meshes fit each other?)")
        u = self.uncertainty
        lateral = max(u.position[:2]) * (3.0 if u.kind == "gaussian" else 1.0)
        limit = self.MAX_LATERAL[self.config.strategy]
        if lateral > limit:
            raise ConfigError("uncertainty.position", [round(1e3 * p, 2) for p in u.position],
                              f"{1e3 * lateral:.1f} mm sideways is more than strategy {self.config.strategy!r} "
                              f"handles ({1e3 * limit:.0f} mm)")

    def _init_from_camera(self, robot, est, m: Measurement, rng, max_wait_s: float = 2.0) -> Measurement:
        """Publication 4 Sec. 6.2: samples along the camera ray of the first detection, z uniform over the
        nominal height +- the uncertainty along z (10 mm in the paper)."""
        from flexasm.estimation.camera import init_along_ray

        t_end = m.t + max_wait_s
        while not m.detections and m.t < t_end and robot.status is RobotStatus.OK:
            m = robot.measure()
        if not m.detections:
            return m  # no detection: keep the configured prior
        det = m.detections[-1]
        z0, hz = float(self.H_BCbar[2, 3]), float(self.uncertainty.position[2])
        X = init_along_ray(self.camera, det.u, det.v, (z0 - hz, z0 + hz), est.filter.n, rng,
                           np.linalg.inv(self.H_BCbar), self.estimator_config.sigma_px)
        if est.evaluator.state.dim == 3:
            X = X[:, 0::2]
        elif not hasattr(est.evaluator.state, "position_index"):
            X = np.column_stack([X[:, 0::2], np.zeros((len(X), 3))])
        est.filter.X = X
        est.filter.log_w = np.full(len(X), -np.log(len(X)))
        return m

    def _warm_up(self, H_AD, m: Measurement) -> None:
        """The estimator's kernels, ready before the skill's clock starts (in realtime mode their first call
        would pass on the robot's clock: measured on a clean clone, 9.3 s for the first step)."""
        Estimator.warm_up(self.robot_model, H_AD, self.H_BCbar, self.contact, self.estimator_config, m, self.camera)

    @staticmethod
    def _contact_force(est, m) -> float:
        """|f| of the external wrench on D that explains tau_ext (least squares through J^T), N."""
        J = est.evaluator.body_jacobian(m.q)
        return float(np.linalg.norm(np.linalg.lstsq(J.T, np.asarray(m.tau_ext, dtype=float), rcond=None)[0][:3]))

    def start_pose(self) -> np.ndarray:
        """Where the arm should be before the skill starts: the first path point at the nominal pose."""
        if self.config.strategy == "locally-guided":
            # Publication 5 starts above the assumed hole; above the uncertainty along its axis.
            return self.H_BCbar @ se3.make_pose(np.eye(3), np.array([0.0, 0.0, 2 * self.uncertainty.position[2] + 5e-3])) @ \
                se3.make_pose(self.H_CT[:3, :3], np.zeros(3))
        return self.H_BCbar @ se3.make_pose(np.eye(3), np.asarray(self.config.start_offset)) @ self.path.H_CD[0]

    def run(self, robot: RobotInterface, mode: SkillMode = SkillMode.EXECUTE,
            timing: TimingMode | None = TimingMode.REALTIME,
            progress: Callable[[dict], None] | None = None) -> SkillResult:
        cfg = self.config
        rng = np.random.default_rng(self.seed)
        H_AD = robot.H_AD
        est = Estimator.create(self.robot_model, H_AD, self.H_BCbar, self.contact, self.estimator_config, rng,
                               camera=self.camera)
        lead = cfg.guide_force / min(cfg.stiffness[:3]) if cfg.strategy == "locally-guided" else 0.0
        local = LocallyGuidedGenerator(cfg.r_m, cfg.f, lead) if cfg.strategy != "tilt-and-align" else None
        exe = AdaptivePathExecutor(self.path, cfg.d_T_max, cfg.d_R_max, local,
                                   stall_relative=self.estimator_config.state == "constant-velocity",
                                   walk_blocked=cfg.walk_blocked, take_reached_final=cfg.take_reached_final)
        tr = self.trace = InsertTrace()
        d = est.evaluator.state.dim
        tr.hist_edges = np.stack([np.linspace(-cfg.hist_range, cfg.hist_range, cfg.hist_bins + 1) for _ in range(d)])
        period = 1.0 / cfg.command_rate_hz
        m = robot.measure()
        self._warm_up(H_AD, m)
        t0 = m.t
        if self.camera is not None and cfg.init_from_camera:
            m = self._init_from_camera(robot, est, m, rng)
        next_cmd = next_filter = t0
        steps = 0
        best, t_best = np.inf, t0
        rejected = 0
        spread = np.inf
        n_cmd = 0
        outcome, reason = None, ""
        retries_left, retreat_until, retreat_targets, n_retries = cfg.retries, None, [], 0
        use_camera = self.camera is not None and cfg.init_from_camera
        recoveries_left, n_recoveries, recovering = cfg.camera_recoveries if use_camera else 0, 0, False
        check, n_failed_checks, n_jams, n_wedged = None, 0, 0, 0
        n_stall_checks, stall_checked = 0, False  # stall_checked: this stall was checked by feel already
        approaching = cfg.strategy == "locally-guided" and cfg.approach_force is not None
        while outcome is None:
            c0 = time.perf_counter()
            if retreat_until is not None and m.t >= retreat_until and (
                    np.linalg.norm(self.robot_model.fk(m.q, H_AD)[:3, 3] - retreat_targets[0][:3, 3]) < cfg.d_T_max
                    or m.t >= retreat_until + 4 * cfg.retreat_s):
                retreat_targets.pop(0)
                retreat_until = m.t
            if retreat_until is not None and not retreat_targets:  # back: spread the cloud, start over
                if use_camera:  # the camera sees the hole again from the start pose: its ray, as at the start
                    m = self._init_from_camera(robot, est, m, rng)
                if not (use_camera and m.detections):
                    est.respread(cfg.retry_keep, rng)
                rejected, recovering = 0, False
                exe = AdaptivePathExecutor(self.path, cfg.d_T_max, cfg.d_R_max, local,
                                           stall_relative=exe.stall_relative, walk_blocked=cfg.walk_blocked,
                                           take_reached_final=cfg.take_reached_final)
                retreat_until, best, t_best, stall_checked = None, np.inf, m.t, False
                approaching = cfg.strategy == "locally-guided" and cfg.approach_force is not None
            if approaching and retreat_until is None and self._contact_force(est, m) > cfg.approach_force:
                approaching = False
            diag = None
            if cfg.filter_rate_hz is None or m.t + 1e-9 >= next_filter:
                next_filter = m.t + (0.0 if cfg.filter_rate_hz is None else 1.0 / cfg.filter_rate_hz)
                collapsed_before = est.filter.n_collapsed
                diag = est.filter.step(m)
                rejected = rejected + 1 if est.filter.n_collapsed > collapsed_before else 0
            H_BC_hat = est.H_BC_hat()
            H_BD = self.robot_model.fk(m.q, H_AD)
            H_BT_hat = H_BC_hat @ self.H_CT
            dist = float(np.linalg.norm(H_BD[:3, 3] - H_BT_hat[:3, 3]))
            R_TD = H_BT_hat[:3, :3].T @ H_BD[:3, :3]
            rot = tilt_and_turn(R_TD)[0] if self.axisymmetric else float(se3.rotation_distance(R_TD, np.eye(3)))
            if diag is not None:
                spread = float(np.max(est.evaluator.state.position(diag.spread[None])))
            if (dist < cfg.goal_tolerance and rot < cfg.goal_rotation_tolerance and not exe.at_last_point
                    and retreat_until is None and check is None):
                exe.press()  # at the estimated goal: what is left of the path is the press below the bottom
            steps += 1
            if mode is not SkillMode.OBSERVE and m.t + 1e-9 >= next_cmd and steps > cfg.wait_steps:
                if retreat_until is not None:
                    target = retreat_targets[0]
                elif check is not None:  # a static hole: the estimate the goal was reached with (the pushes'
                    # contacts move the estimate: measured 0.06 -> 0.7 mm); a moving one: where it is now
                    target = check.target(m.t, H_BC_hat if exe.stall_relative else check.H_BC0)
                else:
                    free = cfg.free_force is not None and self._contact_force(est, m) < cfg.free_force
                    target = exe.next_target(H_BC_hat, H_BD, est.H_BC_particles() if local is not None else None, m.t,
                                             approach=approaching, free=free)
                robot.command(ImpedanceCommand(H_BD=target, stiffness=cfg.stiffness, oscillation=cfg.oscillation,
                                               max_linear_velocity=cfg.max_linear_velocity))
                n_cmd += 1
                next_cmd += period
                tr.cmd_t.append(m.t)
                tr.cmd_H_BD.append(target)
            compute = time.perf_counter() - c0
            if diag is not None:
                x = est.mean()
                tr.t.append(m.t)
                tr.x_hat.append(x)
                tr.spread.append(diag.spread)
                tr.ess.append(diag.ess)
                tr.goal_distance.append(dist)
                tr.compute_s.append(compute)
                tr.path_index.append(exe.l)
                tr.H_BD.append(H_BD)
                tr.H_BT_hat.append(H_BT_hat)
                X = est.filter.X
                tr.histograms.append(np.stack([np.histogram(X[:, j], bins=tr.hist_edges[j])[0] for j in range(d)]))
            if progress is not None:
                phase = ("going back to the camera's view" if recovering else "lifting to retry"
                         if retreat_until is not None else "checking the part is in the hole"
                         if check is not None else f"path point {exe.l + 1}/{len(self.path)}")
                progress({"t": m.t - t0, "phase": phase + (f" (retry {n_retries})" if n_retries else ""),
                          "goal_distance_mm": 1e3 * dist, "spread_mm": 1e3 * float(np.max(diag.spread[:3])) if diag else None,
                          "ess": diag.ess if diag else None})
            # Ending conditions, most specific first.
            togo = exe.remaining(H_BC_hat, H_BD) if cfg.progress == "path" else dist
            if togo < best - cfg.progress_m:
                best, t_best, stall_checked = togo, m.t, False
            at_goal = (mode is not SkillMode.OBSERVE and exe.at_last_point and dist < cfg.goal_tolerance
                       and rot < cfg.goal_rotation_tolerance and spread < cfg.goal_max_spread and retreat_until is None)
            goal_reason = (f"estimated goal distance {1e3 * dist:.2f} mm, {np.rad2deg(rot):.2f} deg, "
                           f"spread {1e3 * spread:.2f} mm")
            failed_check, passed_check = "", False
            if check is not None:  # the sideways check decides, not the estimate
                check.observe(m.t, se3.inv(H_BC_hat if exe.stall_relative else check.H_BC0) @ H_BD)
                if check.done(m.t):
                    passed_check = check.passed
                    if check.sank or check.tilted:  # in the hole but not at the bottom, or wedged
                        n_jams += 1
                        n_wedged += int(check.tilted and not check.sank)
                        est.respread(cfg.retry_keep, rng)
                        best, t_best, stall_checked = np.inf, m.t, False
                    elif passed_check:
                        goal_reason = (f"moved {1e3 * check.moved:.2f} mm when pushed sideways at the estimated goal, "
                                       f"{1e3 * check.deepest:.2f} mm deeper when pressed")
                    else:
                        failed_check = (f"at the estimated goal the part moved {1e3 * check.moved:.1f} mm when pushed "
                                        f"{1e3 * check.step:.0f} mm sideways: it is not in the hole")
                        n_failed_checks += 1
                    check = None
                at_goal = False
            if robot.status is not RobotStatus.OK:
                outcome, reason = SkillOutcome.ROBOT_STOPPED, robot.status.value
            elif passed_check or (at_goal and cfg.verify_lateral is None):
                outcome, reason = SkillOutcome.SUCCEEDED, goal_reason
            elif at_goal or (cfg.verify_lateral is not None and mode is not SkillMode.OBSERVE and check is None
                             and retreat_until is None and exe.at_last_point and not stall_checked
                             and not failed_check and dist < cfg.stall_check_within
                             and m.t - t_best > cfg.retry_after_s):
                # A stall near the estimated goal is checked by feel before it counts as a failure: the part may
                # be at the bottom with the estimate beside it (measured: round peg from +-20 mm, two runs at
                # 0.1 mm from the goal, estimates 1.1 and 2.1 mm off, ended as no_progress). Only near it: the
                # round peg resting on the hole's rim with its chamfer passes the check too (measured: a
                # locally guided run "succeeded" 60 mm above the goal).
                if not at_goal:
                    n_stall_checks += 1
                    stall_checked = True
                H_CB_hat = se3.inv(H_BC_hat)
                check = _LateralCheck(m.t, H_CB_hat @ H_BD, H_CB_hat @ (tr.cmd_H_BD[-1] if tr.cmd_H_BD else H_BD),
                                      cfg.verify_lateral, cfg.verify_s, H_BC_hat, cfg.verify_sink, cfg.overshoot,
                                      tilt_limit=cfg.goal_rotation_tolerance, H_CT=self.H_CT,
                                      axisymmetric=self.axisymmetric)
                next_cmd = m.t
            elif rejected >= cfg.collapse_steps and not recovering:  # (recovering: the camera's next ray decides)
                if recoveries_left > 0 and mode is not SkillMode.OBSERVE:
                    recoveries_left -= 1
                    n_recoveries += 1
                    recovering, check = True, None
                    retreat_until = m.t + cfg.retreat_s
                    # Straight up in B (the estimated axis is lost too) to at least the start pose's height, then
                    # across: the part may have followed the cloud down beside the hole's part (measured: the
                    # peg 112 mm off at the table's height; a straight line back to the start hit the part's
                    # side, the torque limit stopped the arm).
                    start = self.H_BCbar @ se3.make_pose(np.eye(3), np.asarray(cfg.start_offset)) @ self.path.H_CD[0]
                    lift = H_BD.copy()
                    lift[2, 3] = max(H_BD[2, 3] + cfg.retreat, start[2, 3])
                    retreat_targets = [lift, start]
                    next_cmd = m.t
                else:
                    outcome, reason = (SkillOutcome.ESTIMATOR_COLLAPSED,
                                       f"{rejected} measurements in a row no particle explains")
            elif m.t - t0 > cfg.timeout_s:
                outcome = SkillOutcome.OBSERVED if mode is SkillMode.OBSERVE else SkillOutcome.TIMEOUT
                reason = f"{cfg.timeout_s:.0f} s"
            elif check is not None:
                pass  # checking: no stall rules (the timeout holds)
            elif failed_check and not retries_left:
                outcome, reason = SkillOutcome.NO_PROGRESS, failed_check
            elif (retries_left > 0 and retreat_until is None and mode is not SkillMode.OBSERVE
                  and (failed_check or m.t - t_best > cfg.retry_after_s)):
                retries_left -= 1
                n_retries += 1
                if est.exclusions is not None:
                    est.exclusions.add(est.evaluator.state.position(est.point()[None])[0, :2], cfg.retry_exclusion)
                retreat_until = m.t + cfg.retreat_s
                lift = H_BD.copy()
                lift[:3, 3] += cfg.retreat * H_BC_hat[:3, 2]  # up the estimated hole axis
                retreat_targets = [lift]
                if use_camera:  # then back to the start, where the arm does not hide the hole from the camera
                    retreat_targets.append(H_BC_hat @ se3.make_pose(np.eye(3), np.asarray(cfg.start_offset)) @
                                           self.path.H_CD[0])
                next_cmd = m.t
            elif m.t - t_best > cfg.no_progress_s and mode is not SkillMode.OBSERVE and retreat_until is None:
                outcome, reason = SkillOutcome.NO_PROGRESS, (f"estimated way to go stuck at {1e3 * togo:.1f} mm (goal "
                                                              f"distance {1e3 * dist:.1f} mm) for {cfg.no_progress_s:.0f} s")
            if outcome is not None:
                break
            # The next measurement: in realtime mode the arm moved on while we computed.
            t_due = m.t + (compute if timing is TimingMode.REALTIME else 0.0)
            m = robot.measure()
            while m.t + 1e-9 < t_due and robot.status is RobotStatus.OK:
                m = robot.measure()
            if robot.status is RobotStatus.ENDED:
                outcome, reason = SkillOutcome.OBSERVED, "the measurements ended"
        x_hat = est.mean()
        compute = np.array(tr.compute_s) if tr.compute_s else np.array([np.nan])
        details = {
            "strategy": cfg.strategy,
            "n_commands": n_cmd,
            "n_filter_steps": len(tr.t),
            "estimate_x": x_hat.tolist(),
            "H_BC_hat": est.H_BC_hat().tolist(),
            "estimated_goal_distance_mm": 1e3 * dist,
            "estimated_goal_rotation_deg": float(np.rad2deg(rot)),
            "final_spread_mm": 1e3 * spread,
            "median_compute_ms": 1e3 * float(np.median(compute)),
            "max_compute_ms": 1e3 * float(np.max(compute)),
            "n_rejected_updates": est.filter.n_collapsed,
            "path_points_reached": exe.l,
            "path_points": len(self.path),
            "path_points_stalled": exe.n_stalled,
            "retries": n_retries,
            "camera_recoveries": n_recoveries,
            "failed_checks": n_failed_checks,
            "jams_found": n_jams,
            "wedged_found": n_wedged,  # of jams_found, those that ended the check tilted (and did not sink)
            "stall_checks": n_stall_checks,
            "excluded_xy_mm": [] if est.exclusions is None else [(1e3 * c).round(3).tolist() for c in est.exclusions.centres],
        }
        return SkillResult(self.name, mode, timing, outcome, reason, m.t - t0, details)
