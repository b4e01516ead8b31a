"""Run the tactile particle filter over a recording, as the publications evaluated theirs.

Only the recording's measurements and its sidecar (robot, parts, grasp `H_AD`,
nominal `H_BCbar`) reach the filter; ground truth is left to the caller.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field, replace
from typing import Callable, Literal

import numpy as np

from flexasm.errors import (ConfigError, RecordingError, check_fraction, check_in, check_nonnegative,
                            check_optional_positive, check_positive)
from flexasm.estimation.filter import ParticleFilter
from flexasm.estimation.initial import gaussian, uniform_box
from flexasm.estimation.propagation import (BridgeTest, Chain, ConstantVelocity, ForceProjection, GaussianSampler,
                                           PureDiffusion)
from flexasm.estimation.state_space import ConstantVelocityState, PoseState, PositionState
from flexasm.estimation.tactile import (BoxSupport, ContactEvaluator, ExcludedRegions, ProductLikelihood,
                                       TactileLikelihood)
from flexasm.geometry.parts import Part, get_part
from flexasm.robot.kinematics import RobotModel, iiwa14_path

Policy = Literal["diffusion", "gaussian", "bridge"]
POLICIES: tuple[str, ...] = ("diffusion", "gaussian", "bridge")


@dataclass(frozen=True)
class EstimatorConfig:
    """Defaults: Publication 2 Sec. IV-B/C (position-only state, narrow-passage experiment)."""

    policy: Policy = "bridge"
    n: int = 1000
    state: Literal["position", "pose", "constant-velocity"] = "position"
    sigma_p: float = 0.1e-3  # m, pure diffusion
    sigma_g: float = 2.0e-3  # m, Gaussian sampler (<= d_t)
    sigma_b: float = 6.0e-3  # m, bridge test (>= 2 d_t)
    l_max: int = 5
    sigma_tau: float = 5.0  # Nm
    sigma_d: float = 0.1e-3  # m
    # Coulomb coefficient of the part pair in the likelihood (`TactileLikelihood.mu`); 0: the papers'
    # frictionless model.
    mu: float = 0.0
    sigma_f: float | None = None  # N, `TactileLikelihood.sigma_f`; None: the papers' force k_C d
    # Project particles in contact onto the penetration that carries the measured force
    # (`propagation.ForceProjection`, not in the papers); False: the papers' propagation.
    force_projection: bool = False
    d_t: float = 2.0e-3  # m
    sigma_v: float = 0.1e-3  # m/s per step, velocity noise in x and y of the constant-velocity state (Pub. 4
    # Table 1: Sigma_x = diag(0, 0.1 mm/s, 0, 0.1 mm/s, 0, 0): the hole moves on the table, not up or down)
    # 1/s: rate at which a moving part may stop (`ConstantVelocity.stop_rate`); 0: the paper's constant velocity.
    stop_rate: float = 0.0
    # 1/s and m/s: rate at which a particle's velocity is drawn anew within +-max_speed in x and y (a part may
    # start moving or change speed, `ConstantVelocity.start_rate`); 0: none (the paper).
    start_rate: float = 0.0
    max_speed: float = 0.0
    tactile: bool = True  # False: the visual likelihood alone (Publication 4 Fig. 16's "vision only")
    travel: float = 0.15  # m, how far a moving part may go from its prior in x and y (its support there)
    sigma_px: float = 10.0  # px, Sigma_v of the visual likelihood (Pub. 4 Table 1)
    occlusion_px: float = 100.0  # px, Pub. 4 Sec. 6.2
    # Negative visual information (`VisualLikelihood.p_miss`): None, the paper's rule (an image without a
    # detection tells nothing).
    p_miss: float | None = None
    # With a camera: share of the particles put on the ray of a detection no particle explains
    # (`camera.SensorResetting`); 0: off (the paper).
    reset_share: float = 0.0
    occlusion_rule: Literal["particle", "detection"] = "particle"  # `VisualLikelihood.occlusion_rule`
    # N/m, k_C of the virtual contact. Publication 2 gives none; Publication 4's 25 kN/m needs 1.2 mm of
    # virtual penetration to explain the 30 N of the final push, a bias of the estimate along z
    # (measured: 1.4-1.6 mm; 0.3 mm at 100 kN/m, 0.06 mm at 400 kN/m).
    stiffness: float = 4.0e5
    # Where the virtual contact force acts (`ContactModel.application`): "deepest", the dissertation's
    # deepest point, or "pressure", the penetration-weighted centre of the penetrating points.
    contact_application: Literal["deepest", "pressure"] = "deepest"
    voxel_size: float = 1.0e-3  # m (Publication 2)
    point_spacing: float | None = None  # m; None: the contact model's default for the part
    init: Literal["uniform", "gaussian"] = "uniform"  # initial distribution (Pub. 5 Table I uses both)
    init_half_width: tuple[float, ...] = (10e-3, 10e-3, 10e-3)  # m: a 20 mm cube (uniform); sigma (gaussian)
    init_offset: tuple[float, ...] = (20e-3 / 3, 20e-3 / 3, 20e-3 / 3)  # m: mean shifted by a third of the side
    ess_threshold: float = 1.0  # resample every step
    ess_floor: float | None = None  # `ParticleFilter.ess_floor` (adaptive tempering); None: the papers' update
    # A static state's posterior is zero outside its prior's support: the initial box (uniform) or 4 sigma
    # (Gaussian). Not in the papers, whose particles may leave it; False reproduces the papers' filter.
    prior_support: bool = True
    # m added to the support's half widths in x and y (a static state; the height keeps its box): a hole on
    # the box's edge or corner, as in Publication 5's grid (+-20 mm offsets in a +-20 mm box), loses the
    # particles that diffusion and the search move past it (traced, the round grid's (-20, -20) mm: the peg
    # stood on the hole's axis, tilted, with the estimate 22 mm inside the box). A margin in z as well let
    # the estimate rise 8 mm while the peg slid on the top face, and the cloud left the box (measured:
    # estimator_collapsed twice in 25). 0: the prior's own box.
    support_margin: float = 0.0

    def __post_init__(self):
        check_in(self, "policy", POLICIES, f"must be one of {', '.join(POLICIES)}")
        if self.n < 1:
            raise ConfigError("N", self.n, "must be >= 1")
        check_positive(self, "sigma_p", "sigma_g", "sigma_b", "sigma_tau", "sigma_d", "d_t", "stiffness", "voxel_size")
        check_nonnegative(self, "mu", problem="must be a finite number >= 0 (the Coulomb coefficient of the parts)")
        check_optional_positive(self, "point_spacing", quantity="length", unit="m")
        check_in(self, "contact_application", ("deepest", "pressure"))
        check_nonnegative(self, "support_margin", quantity="length", unit="m")
        check_in(self, "occlusion_rule", ("particle", "detection"), "must be 'particle' (Pub. 4) or 'detection'")
        check_nonnegative(self, "stop_rate", "start_rate", quantity="rate", unit="1/s")
        check_nonnegative(self, "max_speed", quantity="speed", unit="m/s")
        if self.start_rate > 0 and not (self.max_speed > 0 and self.sigma_v > 0):
            raise ConfigError("start_rate", self.start_rate, "needs max_speed > 0 and sigma_v > 0")
        if self.ess_floor is not None and not (np.isfinite(self.ess_floor) and 0.0 < self.ess_floor < 1.0):
            raise ConfigError("ess_floor", self.ess_floor, "must be null or lie in (0, 1)")
        check_fraction(self, "reset_share")
        check_optional_positive(self, "sigma_f", quantity="force", unit="N")
        if self.l_max < 0:
            raise ConfigError("l_max", self.l_max, "must be >= 0")
        check_in(self, "init", ("uniform", "gaussian"))
        check_in(self, "state", ("position", "pose", "constant-velocity"))
        dim = 3 if self.state == "position" else 6
        if self.state == "constant-velocity":  # 3 position values: the part starts at rest
            for name in ("init_half_width", "init_offset"):
                v = tuple(getattr(self, name))
                if len(v) == 3:
                    object.__setattr__(self, name, (v[0], 0.0, v[1], 0.0, v[2], 0.0))
        if len(self.init_half_width) != dim or len(self.init_offset) != dim:
            raise ConfigError("init_half_width", self.init_half_width, f"needs {dim} values for state {self.state!r}")


def robot_model_for(meta) -> RobotModel:
    """The robot's own kinematic model named by a recording's sidecar."""
    name = meta.robot.model_file
    if name in (None, iiwa14_path().name):
        return RobotModel.iiwa14()
    return RobotModel.from_file(name)


def parts_for(meta) -> tuple[Part, Part]:
    """(held, environment) parts named by a recording's sidecar (parametric generators or mesh files)."""
    out = []
    for role in ("held", "environment"):
        info = meta.parts.get(role)
        if info is None:
            raise RecordingError("meta.json", f"field parts.{role}: missing (the estimator needs both parts)")
        if info.generator:
            part = _part_from_generator(info.generator, role)
            if info.mesh_sha256 and part.mesh_hash != info.mesh_sha256:
                raise RecordingError("meta.json", f"field parts.{role}.mesh_sha256: the rebuilt {part.name} differs "
                                     "from the recorded one (another flexasm version or parameters?)")
            out.append(part)
        elif info.mesh_file:
            from flexasm.geometry.parts import mesh_part

            out.append(mesh_part(info.mesh_file, kind="peg" if role == "held" else "hole"))
        else:
            raise RecordingError("meta.json", f"field parts.{role}: names neither a generator nor a mesh file")
    return out[0], out[1]


def _part_from_generator(generator: str, role: str) -> Part:
    """`flexasm.geometry.parts:name` or `...:name(k=v, ...)` with literal values -> the part."""
    import ast

    spec = generator.rsplit(":", 1)[-1]
    name, _, rest = spec.partition("(")
    params = {}
    if rest:
        try:
            call = ast.parse(f"f({rest}", mode="eval").body
            params = {kw.arg: ast.literal_eval(kw.value) for kw in call.keywords}
        except (SyntaxError, ValueError) as e:
            raise RecordingError("meta.json",
                                 f"field parts.{role}.generator: cannot read {generator!r} ({e})") from None
    return get_part(name.strip(), **params)


def build_contact_model(held: Part, env: Part, cfg: EstimatorConfig):
    from flexasm.contact import ContactModel, PointShell, VoxelMap

    vm = VoxelMap.from_part(env, resolution=cfg.voxel_size)
    ps = PointShell.from_part(held, **({} if cfg.point_spacing is None else {"spacing": cfg.point_spacing}))
    return ContactModel(vm, ps, stiffness=cfg.stiffness, d_t=cfg.d_t, application=cfg.contact_application)


def draw_prior(cfg: EstimatorConfig, n: int, rng: np.random.Generator, centre=None) -> np.ndarray:
    """n samples of the configured initial distribution; `centre` replaces its mean."""
    c = cfg.init_offset if centre is None else centre
    if cfg.init == "gaussian":
        return gaussian(n, c, cfg.init_half_width, rng)
    return uniform_box(n, c, cfg.init_half_width, rng)


@dataclass
class Estimator:
    """A particle filter wired to a robot, a grasp, a nominal pose and a contact model."""

    filter: ParticleFilter
    evaluator: ContactEvaluator
    config: EstimatorConfig
    # Where a static part is known not to be (failed attempts, `ExcludedRegions`); None for a moving part.
    exclusions: ExcludedRegions | None = None

    @classmethod
    def create(cls, robot: RobotModel, H_AD, H_BCbar, contact, cfg: EstimatorConfig, rng: np.random.Generator,
               camera=None):
        """The filter of Publication 2 (position), 5 (pose) or 4 (constant velocity, with `camera` fused)."""
        state = {"position": PositionState, "pose": PoseState, "constant-velocity": ConstantVelocityState}[cfg.state]()
        ev = ContactEvaluator(robot, H_AD, H_BCbar, state, contact)

        def sig(s):  # a search spread on the positions; rotations 0.1 deg; velocities untouched
            if cfg.state == "position":
                return np.full(3, s)
            if cfg.state == "pose":
                return np.r_[np.full(3, s), np.full(3, np.deg2rad(0.1))]
            return np.array([s, 0.0, s, 0.0, s, 0.0])

        diffusion = PureDiffusion(sig(cfg.sigma_p))
        # Without touch the samplers' contact states are no evidence either: the bridge test puts the hole
        # wherever the peg would fit, and a peg resting beside the hole "fits" only in a hole under it
        # (measured, vision alone, static hole: the estimate followed the peg 30 mm off, the arm chasing it).
        if cfg.policy == "diffusion" or not cfg.tactile:
            prop = diffusion
        elif cfg.policy == "gaussian":
            prop = GaussianSampler(ev, sig(cfg.sigma_g), diffusion, cfg.l_max)
        else:
            prop = BridgeTest(ev, sig(cfg.sigma_b), diffusion, cfg.l_max)
        if cfg.force_projection:
            prop = ForceProjection(ev, prop, contact.stiffness)
        if cfg.state == "constant-velocity":  # Pub. 4 Alg. 1: constant velocity, then the search sampler
            prop = Chain((ConstantVelocity(np.array([0.0, cfg.sigma_v, 0.0, cfg.sigma_v, 0.0, 0.0]),
                                           stop_rate=cfg.stop_rate, start_rate=cfg.start_rate,
                                           max_speed=cfg.max_speed), prop))
        X0 = draw_prior(cfg, cfg.n, rng)
        lik = TactileLikelihood(ev, cfg.sigma_tau, cfg.sigma_d, cfg.mu, cfg.sigma_f)
        if not cfg.tactile:
            if camera is None:
                raise ConfigError("tactile", False, "needs a camera: without touch and vision nothing is observed")
            lik = None
        if cfg.prior_support:
            # A static part cannot leave its prior's support: the box, or 4 sigma of a Gaussian (the
            # Gaussian's mass beyond is 6e-5 per variable; without a bound a static estimate ran away by
            # 161 mm on the profile grid). A part moving on the table keeps its height and stays within
            # `travel` of its prior in x and y (velocities free).
            c, h = np.asarray(cfg.init_offset, dtype=float), np.asarray(cfg.init_half_width, dtype=float)
            if cfg.init == "gaussian":
                h = 4.0 * h
            if cfg.state != "constant-velocity":
                h = h + np.r_[np.full(2, cfg.support_margin), np.zeros(len(h) - 2)]  # x, y only
            if cfg.state == "constant-velocity":
                h = h + np.array([cfg.travel, np.inf, cfg.travel, np.inf, 0.0, np.inf])
            lik = BoxSupport(c - h, c + h) if lik is None else ProductLikelihood((BoxSupport(c - h, c + h), lik))
        if camera is not None:  # eq. 9 of Pub. 4: the product of the tactile and the visual likelihood
            from flexasm.estimation.camera import VisualLikelihood

            vis = VisualLikelihood(camera, ev, cfg.sigma_px, cfg.occlusion_px, cfg.p_miss, cfg.occlusion_rule)
            if cfg.reset_share > 0:
                from flexasm.estimation.camera import SensorResetting

                z_index = 4 if cfg.state == "constant-velocity" else 2
                c_z = cfg.init_offset[z_index]
                h_z = cfg.init_half_width[z_index] * (2.0 if cfg.init == "gaussian" else 1.0)
                z0 = float(np.linalg.inv(ev.H_CbarB)[2, 3])  # Cbar's z axis is the table normal
                prop = Chain((prop, SensorResetting(vis, (z0 + c_z - h_z, z0 + c_z + h_z), cfg.reset_share,
                                                    3.0 * cfg.sigma_px)))
            lik = vis if lik is None else ProductLikelihood((lik, vis))
        exclusions = None
        if cfg.state != "constant-velocity":
            exclusions = ExcludedRegions(state)
            factors = lik.factors if isinstance(lik, ProductLikelihood) else (lik,)
            lik = ProductLikelihood((*factors, exclusions))
        pf = ParticleFilter(X0, prop, lik, rng, cfg.ess_threshold, ess_floor=cfg.ess_floor)
        return cls(pf, ev, cfg, exclusions)

    @classmethod
    def warm_up(cls, robot: RobotModel, H_AD, H_BCbar, contact, cfg: EstimatorConfig, measurement, camera=None,
                n: int = 64) -> None:
        """One step of a small throwaway estimator of this configuration on `measurement`: the first call of
        each numba kernel in a process compiles it, or loads it from the on-disk cache, which a loop that
        keeps up with the robot must not pay (a real cell does it at start-up, the arm at rest). Nothing of
        any other estimator, random stream included, is touched."""
        est = cls.create(robot, H_AD, H_BCbar, contact, replace(cfg, n=n), np.random.default_rng(0), camera=camera)
        est.filter.step(measurement)

    def mean(self) -> np.ndarray:
        return self.evaluator.state.mean(self.filter.X, self.filter.weights)

    def respread(self, keep: float, rng: np.random.Generator) -> None:
        """Forget what the estimate has become, in part: a share `keep` of the particles stays (drawn by
        weight), the rest is drawn afresh from the prior, all with equal weights.

        For a retry after a stall, which is evidence against the estimate. A static part's prior is the
        initial distribution; a moving part's is its shape around the current estimate (the part has
        moved since the start), velocities as estimated.
        """
        if not 0.0 <= keep <= 1.0:
            raise ConfigError("retry_keep", keep, "must be in [0, 1]")
        f = self.filter
        n_keep = int(round(keep * f.n))
        kept = f.X[rng.choice(f.n, size=n_keep, p=f.weights / f.weights.sum())] if n_keep else f.X[:0]
        if self.config.state == "constant-velocity":
            mean = f.weights @ f.X
            fresh = draw_prior(self.config, f.n - n_keep, rng, centre=mean * np.array([1, 0, 1, 0, 1, 0]))
            fresh[:, 1::2] = mean[1::2]
        else:
            fresh = draw_prior(self.config, f.n - n_keep, rng)
        f.X = np.concatenate([kept, fresh])
        f.log_w = np.full(f.n, -np.log(f.n))

    def point(self) -> np.ndarray:
        """The state the skills steer by: the weighted mean (`mean`)."""
        return self.mean()

    def H_BC_hat(self) -> np.ndarray:
        """ESTIMATEPARTPOSE: the estimated pose of the environment part in B (of `point()`)."""
        return np.linalg.inv(self.evaluator.H_CbarB) @ self.evaluator.state.H_CbarC(self.point()[None])[0]

    def H_BC_particles(self) -> np.ndarray:
        """(N, 4, 4) hole poses of the particles, for the locally guided generator."""
        return np.linalg.inv(self.evaluator.H_CbarB) @ self.evaluator.state.H_CbarC(self.filter.X)


@dataclass
class OfflineResult:
    t: np.ndarray  # (K,) times of the filtered steps
    mean: np.ndarray  # (K, d) estimate after each step
    spread: np.ndarray  # (K, d)
    ess: np.ndarray  # (K,)
    n_skipped: int
    wall_s: float  # filter time (excluding setup)
    n_queries: int
    histograms: np.ndarray | None = None  # (K, d, bins) particle counts, for sample-evolution figures
    hist_edges: np.ndarray | None = None  # (d, bins + 1)
    final: np.ndarray = field(default=None)

    @property
    def steps_per_s(self) -> float:
        return len(self.t) / self.wall_s if self.wall_s > 0 else float("inf")


def run_offline(recording, cfg: EstimatorConfig, seed: int = 0, contact=None, keep_histograms: bool = False,
                hist_range: float = 15e-3, bins: int = 120,
                progress: Callable[[int, int], None] | None = None) -> OfflineResult:
    """Filter every measurement of a recording; returns the estimates (no ground truth involved)."""
    meta = recording.meta
    robot = robot_model_for(meta)
    if robot.n_joints != meta.robot.n_joints:
        raise RecordingError("meta.json", f"field robot.n_joints: {meta.robot.n_joints}, "
                             f"but the robot model has {robot.n_joints}")
    if contact is None:
        contact = build_contact_model(*parts_for(meta), cfg)
    rng = np.random.default_rng(seed)
    est = Estimator.create(robot, meta.H_AD, meta.H_BCbar, contact, cfg, rng)
    ms = recording.measurements
    if len(ms):  # compiled before the clock starts: the steps per second are the filter's
        Estimator.warm_up(robot, meta.H_AD, meta.H_BCbar, contact, cfg, ms[0])
    K = len(ms)
    d = est.evaluator.state.dim
    t, mean, spread, ess = [], [], [], []
    edges = np.stack([np.linspace(-hist_range, hist_range, bins + 1) for _ in range(d)]) if keep_histograms else None
    hists = []
    wall0 = time.perf_counter()
    for k in range(K):
        diag = est.filter.step(ms[k])
        if diag is not None:
            t.append(diag.t)
            mean.append(est.mean())
            spread.append(diag.spread)
            ess.append(diag.ess)
            if keep_histograms:
                X = est.filter.X
                hists.append(np.stack([np.histogram(X[:, j], bins=edges[j])[0] for j in range(d)]))
        if progress is not None:
            progress(k + 1, K)
    wall = time.perf_counter() - wall0
    mean_arr = np.array(mean).reshape(-1, d)
    return OfflineResult(t=np.array(t), mean=mean_arr, spread=np.array(spread).reshape(-1, d), ess=np.array(ess),
                         n_skipped=est.filter.n_skipped, wall_s=wall, n_queries=est.evaluator.n_queries,
                         histograms=np.array(hists) if keep_histograms else None, hist_edges=edges,
                         final=mean_arr[-1] if len(mean_arr) else None)
