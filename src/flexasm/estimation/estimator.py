"""The tactile particle filter wired to a robot, a grasp, a nominal pose and a contact model.

`Estimator.create` builds the filter of Publication 2 (position), 5 (pose) or 4 (constant velocity, with a
camera fused) from an `EstimatorConfig`; the skills and `offline.run_offline` step it with `Measurement`s.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from flexasm.errors import ConfigError
from flexasm.estimation.camera import SensorResetting, VisualLikelihood
from flexasm.estimation.config import EstimatorConfig
from flexasm.estimation.filter import ParticleFilter
from flexasm.estimation.initial import gaussian, uniform_box
from flexasm.estimation.propagation import (BridgeTest, Chain, ConstantVelocity, ForceProjection, GaussianSampler,
                                           PureDiffusion)
from flexasm.estimation.state_space import ConstantVelocityState, PoseState, PositionState
from flexasm.estimation.tactile import (BoxSupport, ContactEvaluator, ExcludedRegions, ProductLikelihood,
                                       TactileLikelihood)
from flexasm.geometry.parts import Part
from flexasm.robot.kinematics import RobotModel


def build_contact_model(held: Part, env: Part, cfg: EstimatorConfig):
    """The contact model of the pair: the voxel map of `env` and the point shell of `held`, with the
    configuration's resolutions, stiffness k_C, d_t and point of application."""
    from flexasm.contact import ContactModel, PointShell, VoxelMap

    vm = VoxelMap.from_part(env, resolution=cfg.touch.voxel_size)
    t = cfg.touch
    ps = PointShell.from_part(held, **({} if t.point_spacing is None else {"spacing": t.point_spacing}))
    return ContactModel(vm, ps, stiffness=t.stiffness, d_t=t.d_t, application=t.contact_application)


def draw_prior(cfg: EstimatorConfig, n: int, rng: np.random.Generator, centre=None) -> np.ndarray:
    """n samples of the configured initial distribution; `centre` replaces its mean."""
    c = cfg.prior.offset if centre is None else centre
    if cfg.prior.kind == "gaussian":
        return gaussian(n, c, cfg.prior.half_width, rng)
    return uniform_box(n, c, cfg.prior.half_width, rng)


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

        diffusion = PureDiffusion(sig(cfg.search.sigma_p))
        # Without touch the samplers' contact states are no evidence either: the bridge test puts the hole
        # wherever the peg would fit, and a peg resting beside the hole "fits" only in a hole under it
        # (measured, vision alone, static hole: the estimate followed the peg 30 mm off, the arm chasing it).
        if cfg.policy == "diffusion" or not cfg.tactile:
            prop = diffusion
        elif cfg.policy == "gaussian":
            prop = GaussianSampler(ev, sig(cfg.search.sigma_g), diffusion, cfg.search.l_max)
        else:
            prop = BridgeTest(ev, sig(cfg.search.sigma_b), diffusion, cfg.search.l_max)
        if cfg.search.force_projection:
            prop = ForceProjection(ev, prop, contact.stiffness)
        if cfg.state == "constant-velocity":  # Pub. 4 Alg. 1: constant velocity, then the search sampler
            mo = cfg.motion
            prop = Chain((ConstantVelocity(np.array([0.0, mo.sigma_v, 0.0, mo.sigma_v, 0.0, 0.0]),
                                           stop_rate=mo.stop_rate, start_rate=mo.start_rate,
                                           max_speed=mo.max_speed), prop))
        X0 = draw_prior(cfg, cfg.n, rng)
        lik = TactileLikelihood(ev, cfg.touch.sigma_tau, cfg.touch.sigma_d, cfg.touch.mu, cfg.touch.sigma_f)
        if not cfg.tactile:
            if camera is None:
                raise ConfigError("tactile", False, "needs a camera: without touch and vision nothing is observed")
            lik = None
        if cfg.prior.support:
            # A static part cannot leave its prior's support: the box, or 4 sigma of a Gaussian (the
            # Gaussian's mass beyond is 6e-5 per variable; without a bound a static estimate ran away by
            # 161 mm on the profile grid). A part moving on the table keeps its height and stays within
            # `travel` of its prior in x and y (velocities free).
            c, h = np.asarray(cfg.prior.offset, dtype=float), np.asarray(cfg.prior.half_width, dtype=float)
            if cfg.prior.kind == "gaussian":
                h = 4.0 * h
            if cfg.state != "constant-velocity":
                h = h + np.r_[np.full(2, cfg.prior.support_margin), np.zeros(len(h) - 2)]  # x, y only
            if cfg.state == "constant-velocity":
                h = h + np.array([cfg.motion.travel, np.inf, cfg.motion.travel, np.inf, 0.0, np.inf])
            lik = BoxSupport(c - h, c + h) if lik is None else ProductLikelihood((BoxSupport(c - h, c + h), lik))
        if camera is not None:  # eq. 9 of Pub. 4: the product of the tactile and the visual likelihood
            v = cfg.vision
            vis = VisualLikelihood(camera, ev, v.sigma_px, v.occlusion_px, v.p_miss, v.occlusion_rule)
            if cfg.vision.reset_share > 0:
                z_index = 4 if cfg.state == "constant-velocity" else 2
                c_z = cfg.prior.offset[z_index]
                h_z = cfg.prior.half_width[z_index] * (2.0 if cfg.prior.kind == "gaussian" else 1.0)
                z0 = float(np.linalg.inv(ev.H_CbarB)[2, 3])  # Cbar's z axis is the table normal
                prop = Chain((prop, SensorResetting(vis, (z0 + c_z - h_z, z0 + c_z + h_z), cfg.vision.reset_share,
                                                    3.0 * cfg.vision.sigma_px)))
            lik = vis if lik is None else ProductLikelihood((lik, vis))
        exclusions = None
        if cfg.state != "constant-velocity":
            exclusions = ExcludedRegions(state)
            factors = lik.factors if isinstance(lik, ProductLikelihood) else (lik,)
            lik = ProductLikelihood((*factors, exclusions))
        pf = ParticleFilter(X0, prop, lik, rng, cfg.resampling.ess_threshold, ess_floor=cfg.resampling.ess_floor)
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

    def H_BC_hat(self) -> np.ndarray:
        """ESTIMATEPARTPOSE: the estimated pose of the environment part in B (of the weighted mean)."""
        return np.linalg.inv(self.evaluator.H_CbarB) @ self.evaluator.state.H_CbarC(self.mean()[None])[0]

    def H_BC_particles(self) -> np.ndarray:
        """(N, 4, 4) hole poses of the particles, for the locally guided generator."""
        return np.linalg.inv(self.evaluator.H_CbarB) @ self.evaluator.state.H_CbarC(self.filter.X)
