"""The estimator's settings (`EstimatorConfig`): a frozen dataclass, validated on construction; the defaults
are Publication 2's unless a field's comment gives another source or reason."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np

from flexasm.errors import (ConfigError, check_fraction, check_in, check_nonnegative, check_optional_positive,
                            check_positive)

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
