"""A fixed pinhole camera and the visual likelihood of Publication 4 (eq. 7-9, Sec. 4.5).

The camera frame V follows the computer-vision convention: z along the optical
axis, x to the right in the image, y down. Pixels (u, v): u the column, v the row.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from flexasm.errors import ConfigError
from flexasm.geometry import se3
from flexasm.robot.interface import Measurement

# px: for the negative information of an image without a detection, the disc about D's projection within which
# the held part and the arm may hide the hole; twice Publication 4's occlusion radius of 100 px (Sec. 6.2).
MISS_PX = 200.0


@dataclass(frozen=True)
class PinholeCamera:
    H_BV: np.ndarray  # (4, 4) camera pose in the robot base
    fx: float  # px
    fy: float  # px
    cx: float  # px
    cy: float  # px
    width: int
    height: int

    def __post_init__(self):
        H = np.asarray(self.H_BV, dtype=float)
        if H.shape != (4, 4) or not se3.is_rigid(H, atol=1e-6):
            raise ConfigError("camera.H_BV", H.shape, "must be a rigid 4x4 pose")
        object.__setattr__(self, "H_BV", H)
        if min(self.fx, self.fy) <= 0 or self.width < 1 or self.height < 1:
            raise ConfigError("camera", (self.fx, self.fy, self.width, self.height),
                              "needs positive focal lengths and size")

    @classmethod
    def from_fovy(cls, H_BV, fovy_deg: float, width: int, height: int) -> "PinholeCamera":
        """Square pixels, principal point at the image centre, vertical field of view `fovy_deg`."""
        f = 0.5 * height / np.tan(0.5 * np.deg2rad(fovy_deg))
        return cls(H_BV, f, f, 0.5 * width, 0.5 * height, width, height)

    def project(self, p_B: np.ndarray) -> np.ndarray:
        """(N, 3) points in B -> (N, 2) pixels; NaN for points behind the camera."""
        p = np.atleast_2d(p_B)
        H_VB = se3.inv(self.H_BV)
        p_V = p @ H_VB[:3, :3].T + H_VB[:3, 3]
        z = p_V[:, 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            uv = np.column_stack([self.fx * p_V[:, 0] / z + self.cx, self.fy * p_V[:, 1] / z + self.cy])
        uv[z <= 0] = np.nan
        return uv

    def depth(self, p_B: np.ndarray) -> np.ndarray:
        """(N,) distances of points in B along the optical axis (z in V)."""
        H_VB = se3.inv(self.H_BV)
        return np.atleast_2d(p_B) @ H_VB[2, :3] + H_VB[2, 3]

    def in_view(self, uv: np.ndarray) -> np.ndarray:
        return (uv[:, 0] >= 0) & (uv[:, 0] < self.width) & (uv[:, 1] >= 0) & (uv[:, 1] < self.height)

    def ray(self, uv: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Origin (3,) and unit directions (N, 3) in B of the rays through pixels uv (N, 2)."""
        uv = np.atleast_2d(uv)
        d_V = np.column_stack([(uv[:, 0] - self.cx) / self.fx, (uv[:, 1] - self.cy) / self.fy, np.ones(len(uv))])
        d_B = d_V @ self.H_BV[:3, :3].T
        return self.H_BV[:3, 3].copy(), d_B / np.linalg.norm(d_B, axis=1, keepdims=True)


@dataclass
class VisualLikelihood:
    """N(y | project(p_C(x)), Sigma_v) for the hole centre C (eq. 8), with the occlusion rule of Sec. 6.2.

    A particle whose projection lies within `occlusion_px` of the projection of
    the held part's frame D is taken as occluded by the arm: likelihood 1, so
    vision cannot lower its weight. Without a detection every particle gets 1 (the paper).

    Negative information (flexasm's addition, `p_miss` not None): an image in which
    the detector found nothing (`Measurement.frame_t` set, no detection) says that
    the hole is not where it would have been seen. A particle whose hole centre
    projects into the image farther than `MISS_PX` from D's projection (nearer,
    the held part and the arm may hide it) gets likelihood `p_miss`, the
    detector's rate of missing a visible hole. Without it nothing but the contacts
    holds a moving-part estimate while the peg hides the hole (docs/decisions.md,
    "Negative visual information and sensor resetting").
    """

    camera: PinholeCamera
    evaluator: object  # ContactEvaluator: the state space, H_BCbar and the robot's kinematics
    sigma_px: float = 10.0  # Publication 4 Table 1
    occlusion_px: float = 100.0  # Publication 4 Sec. 6.2
    p_miss: float | None = None  # None: no information from an image without a detection (the paper)
    # "particle": the paper's rule, a particle near D's projection gets 1 even when the hole is seen far
    # from the peg; such particles are immune to the camera, and a cloud that moves along with the peg
    # cannot be corrected (docs/decisions.md, "Occlusion rule for detections"). "detection": the rule
    # decides whether the detection is trusted: one within occlusion_px of D's projection (the peg may cut
    # the hole) is ignored, any other weighs every particle (there is one hole, and it was seen there).
    occlusion_rule: str = "particle"

    def __post_init__(self):
        if not self.sigma_px > 0 or not self.occlusion_px >= 0:
            raise ConfigError("sigma_px", self.sigma_px, "must be > 0 (and occlusion_px >= 0)")
        if self.p_miss is not None and not 0.0 < self.p_miss <= 1.0:
            raise ConfigError("p_miss", self.p_miss, "must be None or a probability in (0, 1]")
        if self.occlusion_rule not in ("particle", "detection"):
            raise ConfigError("occlusion_rule", self.occlusion_rule, "must be 'particle' or 'detection'")

    def hole_centres_B(self, X: np.ndarray) -> np.ndarray:
        ev = self.evaluator
        H_BCbar = np.linalg.inv(ev.H_CbarB)
        return (H_BCbar @ ev.state.H_CbarC(X))[:, :3, 3]

    def _uv(self, X: np.ndarray, measurement: Measurement) -> tuple[np.ndarray, np.ndarray]:
        """Projections of the particles' hole centres (N, 2) and their distance to D's projection (N,)."""
        ev = self.evaluator
        uv = self.camera.project(self.hole_centres_B(X))
        uv_D = self.camera.project(ev.robot.fk(measurement.q, ev.H_AD)[None, :3, 3])[0]
        return uv, np.linalg.norm(uv - uv_D, axis=1)

    def log_likelihood(self, X: np.ndarray, measurement: Measurement) -> np.ndarray:
        if not measurement.detections:
            if self.p_miss is None or measurement.frame_t is None:
                return np.zeros(len(X))
            uv, to_D = self._uv(X, measurement)
            seen = np.all(np.isfinite(uv), axis=1) & self.camera.in_view(uv) & (to_D > MISS_PX)
            return np.where(seen, np.log(self.p_miss), 0.0)
        det = measurement.detections[-1]
        uv, to_D = self._uv(X, measurement)
        r = (uv - np.array([det.u, det.v])) / self.sigma_px
        ll = -0.5 * np.einsum("ij,ij->i", r, r)
        if self.occlusion_rule == "detection":
            ev = self.evaluator
            uv_D = self.camera.project(ev.robot.fk(measurement.q, ev.H_AD)[None, :3, 3])[0]
            if np.linalg.norm(np.array([det.u, det.v]) - uv_D) < self.occlusion_px:
                return np.zeros(len(X))
            return np.where(np.isfinite(ll), ll, -np.inf)  # a hole behind the camera cannot have been seen
        occluded = to_D < self.occlusion_px
        return np.where(occluded | ~np.isfinite(ll), 0.0, ll)


def init_along_ray(camera: PinholeCamera, u: float, v: float, z_B: tuple[float, float], n: int,
                   rng: np.random.Generator, H_CbarB: np.ndarray, sigma_px: float = 10.0) -> np.ndarray:
    """Particles (x, 0, y, 0, z, 0) along the camera ray of a detection, z uniform in `z_B` (Pub. 4 Sec. 6.2).

    The height of the hole in B is the constraint that resolves the ray's depth;
    the pixel noise spreads the rays. Returned in the constant-velocity state
    relative to Cbar, at rest.
    """
    if n < 1:
        raise ConfigError("N", n, "must be >= 1")
    uv = np.array([u, v]) + rng.standard_normal((n, 2)) * sigma_px
    o, d = camera.ray(uv)
    z = rng.uniform(z_B[0], z_B[1], n)
    if np.any(np.abs(d[:, 2]) < 1e-9):
        raise ConfigError("camera", "ray", "is parallel to the table: the height cannot fix the depth")
    s = (z - o[2]) / d[:, 2]
    p_B = o + s[:, None] * d
    p_Cbar = p_B @ H_CbarB[:3, :3].T + H_CbarB[:3, 3]
    X = np.zeros((n, 6))
    X[:, 0::2] = p_Cbar
    return X


@dataclass
class SensorResetting:
    """A propagation stage: replace a share of the particles by samples along the ray of a detection that no
    particle explains (sensor-resetting localisation, Lenser and Veloso 2000; not in Publication 4).

    A particle filter whose whole cloud has moved away from a part cannot come back by reweighting alone,
    however clearly the camera sees the part elsewhere (docs/decisions.md, "Negative visual information and
    sensor resetting"). When no particle's hole centre projects within `gate_px` of the detection, `share`
    of the particles (drawn at random, velocities kept) are placed on the detection's ray
    (`init_along_ray`, heights uniform in `z_B`); the likelihood of the same step then weighs them.
    """

    visual: VisualLikelihood
    z_B: tuple[float, float]  # m, the part's possible heights in B
    share: float = 0.1
    gate_px: float = 30.0  # 3 sigma_px

    def __post_init__(self):
        if not 0.0 < self.share <= 1.0:
            raise ConfigError("reset_share", self.share, "must be in (0, 1]")
        if not self.gate_px > 0:
            raise ConfigError("reset_gate_px", self.gate_px, "must be > 0")

    def propagate(self, X: np.ndarray, measurement: Measurement, rng: np.random.Generator) -> np.ndarray:
        if not measurement.detections:
            return X
        det = measurement.detections[-1]
        uv, _ = self.visual._uv(X, measurement)
        dist = np.linalg.norm(uv - np.array([det.u, det.v]), axis=1)
        if np.any(dist <= self.gate_px):  # the cloud explains the detection (NaN, behind the camera: no)
            return X
        vis = self.visual
        k = max(1, int(round(self.share * len(X))))
        idx = rng.choice(len(X), k, replace=False)
        new = init_along_ray(vis.camera, det.u, det.v, self.z_B, k, rng, vis.evaluator.H_CbarB, vis.sigma_px)
        out = X.copy()
        state = vis.evaluator.state
        if hasattr(state, "position_index"):  # constant velocity: positions from the ray, velocities kept
            out[np.ix_(idx, list(state.position_index))] = new[:, 0::2]
        else:  # position or pose state: positions from the ray, rotations kept
            out[idx, :3] = new[:, 0::2]
        return out
