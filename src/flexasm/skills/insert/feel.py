"""The check by feel before success (`InsertConfig.verify_lateral`): is the part in the hole, at its bottom?"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from flexasm.geometry import se3
from flexasm.geometry.symmetry import tilt_and_turn


@dataclass
class FeelCheck:
    """Set-points of the check and the measured motion, both relative to the estimated hole C (a carried hole
    moves the part in it along).

    Stages of dwell_s each: k < 4 pushes along PUSHES[k] (C's +x, -x, +y, -y) at the measured depth; 4: back;
    5: pressed again at the measured pose (orientation, x, y), so that neither a side load nor a moment holds
    a jammed part.
    """

    t0: float
    H_CD0: np.ndarray  # measured pose of D relative to the estimated C at the start
    H_Cpress: np.ndarray  # the set-point that pressed the part to the goal, relative to the estimated C
    step: float  # m, the push
    dwell_s: float
    H_BC0: np.ndarray  # the estimated hole at the start
    sink: float = np.inf  # m, the depth the last press may add: more and the part was not at the bottom
    press: float = 0.0  # m, the last press's set-point at least this far below the measured depth
    lo: np.ndarray = field(default_factory=lambda: np.zeros(2))  # m, measured x, y range, relative to H_CD0
    hi: np.ndarray = field(default_factory=lambda: np.zeros(2))
    deepest: float = 0.0  # m, how far below H_CD0 the last press took the part
    # rad: a part that ends the last press tilted this much from the goal's orientation is wedged, not at the
    # goal (the skill's goal_rotation_tolerance). inf: not checked.
    tilt_limit: float = np.inf
    H_CT: np.ndarray | None = None  # the goal pose of D in C, for the tilt
    axisymmetric: bool = False  # a round held part: its turn about the axis is no error
    tilt: float = 0.0  # rad, the rotation error of the last pressed pose observed

    PUSHES = np.array([[1.0, 0.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, -1.0, 0.0]])

    def _stage(self, t: float) -> int:
        return int((t - self.t0) // self.dwell_s)

    def target(self, t: float, H_BC_hat: np.ndarray) -> np.ndarray:
        k = self._stage(t)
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
        k = self._stage(t)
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
        return self._stage(t) >= 6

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
