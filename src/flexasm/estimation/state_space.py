"""State spaces of the uncertainty: particle arrays <-> `H_CbarC` (dissertation eq. 3.46-3.48).

A particle is the pose error of the environment part C relative to its nominal
pose Cbar: `H_BC = H_BCbar H_CbarC(x)`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from flexasm.geometry import se3


@dataclass(frozen=True)
class PositionState:
    """x = (x, y, z) of C in Cbar (Publication 2): orientation known."""

    dim: int = 3
    labels: tuple[str, ...] = ("x", "y", "z")

    def H_CbarC(self, X: np.ndarray) -> np.ndarray:  # (N, 3) -> (N, 4, 4)
        H = np.zeros((len(X), 4, 4))
        H[:, 0, 0] = H[:, 1, 1] = H[:, 2, 2] = H[:, 3, 3] = 1.0
        H[:, :3, 3] = X
        return H

    def H_CCbar(self, X: np.ndarray) -> np.ndarray:
        return self.H_CbarC(-X)

    def position(self, X: np.ndarray) -> np.ndarray:
        return X[:, :3]

    def mean(self, X: np.ndarray, w: np.ndarray) -> np.ndarray:
        return w @ X


@dataclass(frozen=True)
class PoseState:
    """x = (x, y, z, alpha, beta, gamma), ZYX Euler angles (eq. 3.47)."""

    dim: int = 6
    labels: tuple[str, ...] = ("x", "y", "z", "alpha", "beta", "gamma")

    def H_CbarC(self, X: np.ndarray) -> np.ndarray:
        return se3.pose_from_state(X)

    def H_CCbar(self, X: np.ndarray) -> np.ndarray:
        return se3.inv(se3.pose_from_state(X))

    def position(self, X: np.ndarray) -> np.ndarray:
        return X[:, :3]

    def mean(self, X: np.ndarray, w: np.ndarray) -> np.ndarray:
        """Weighted mean position and mean rotation on SO(3) (not the mean of the angles)."""
        R = se3.average_rotations(se3.euler_zyx_to_matrix(X[:, 3:]), w)
        return np.concatenate([w @ X[:, :3], se3.matrix_to_euler_zyx(R)])





@dataclass(frozen=True)
class ConstantVelocityState:
    """x = (x, xd, y, yd, z, zd): position of C in Cbar and its velocity (eq. 3.50, Publication 4)."""

    dim: int = 6
    labels: tuple[str, ...] = ("x", "xd", "y", "yd", "z", "zd")
    position_index: tuple[int, ...] = (0, 2, 4)

    def H_CbarC(self, X: np.ndarray) -> np.ndarray:
        return PositionState().H_CbarC(X[:, list(self.position_index)])

    def H_CCbar(self, X: np.ndarray) -> np.ndarray:
        return self.H_CbarC(-X)

    def position(self, X: np.ndarray) -> np.ndarray:
        return X[:, list(self.position_index)]

    def mean(self, X: np.ndarray, w: np.ndarray) -> np.ndarray:
        return w @ X
StateSpace = PositionState | PoseState | ConstantVelocityState
