"""How the environment part moves (ground truth; never shown to the estimator).

- `Carried`: the part follows a commanded trajectory (Publication 4: still for 10
  filter steps, then a 100 mm straight line at 2 mm/s), e.g. on a second arm.
- `Sliding`: the part rests on the table under the planar impedance of
  Publication 3 Sec. IV-A: free in the directions of the motion, 5000 N/m and
  300 Nm/rad in the constrained ones, and a constant friction against the
  motion; it moves only when the inserted peg pushes it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from flexasm.errors import ConfigError

PLANAR_DOFS = ("x", "y", "rz")


@dataclass(frozen=True)
class Carried:
    direction: tuple[float, float, float] = (0.0, 1.0, 0.0)  # in B
    distance: float = 0.100  # m, Publication 4
    speed: float = 0.002  # m/s, Publication 4 (also 0.010)
    start_s: float = 10 / 18.0  # s: 10 filter steps of the 18 Hz detector before the motion starts

    def __post_init__(self):
        d = np.asarray(self.direction, dtype=float)
        if d.shape != (3,) or not np.linalg.norm(d) > 0:
            raise ConfigError("carried.direction", self.direction, "needs a non-zero 3-vector")
        if not (self.distance >= 0 and self.speed > 0 and self.start_s >= 0):
            raise ConfigError("carried", (self.distance, self.speed, self.start_s),
                              "needs distance >= 0, speed > 0, start >= 0")

    def offset(self, t: float) -> np.ndarray:
        """Displacement (3,) of the part from its initial pose at time t."""
        d = np.asarray(self.direction, dtype=float)
        s = np.clip((t - self.start_s) * self.speed, 0.0, self.distance)
        return s * d / np.linalg.norm(d)


@dataclass(frozen=True)
class Sliding:
    free: tuple[str, ...] = ("y",)  # Publication 3: M_t ("y"), M_r ("rz"), M_c ("y", "rz")
    stiffness: float = 5000.0  # N/m in constrained planar directions, Publication 3
    rot_stiffness: float = 300.0  # Nm/rad about the hole axis when constrained, Publication 3
    friction: float = 10.0  # N against a free translation, Publication 3
    rot_friction: float = 0.4  # Nm against a free rotation: 10 N at the 40 mm hole radius; flexasm's choice
    damping: float = 20.0  # Ns/m (Nms/rad x 0.01) for numerical damping; flexasm's choice
    # Until this time the part is held (Publication 3: the passive arm holds it for the insertion);
    # None: free from the start.
    release_s: float | None = None
    lock_stiffness: float = 1.0e6  # N/m (Nm/rad x 0.01) while held

    def __post_init__(self):
        bad = [f for f in self.free if f not in PLANAR_DOFS]
        if bad:
            raise ConfigError("sliding.free", bad, f"directions must be among {PLANAR_DOFS}")
        if min(self.stiffness, self.rot_stiffness, self.friction, self.rot_friction, self.damping) < 0:
            raise ConfigError("sliding", self, "stiffness, friction and damping must be >= 0")


EnvMotion = Carried | Sliding | None
