"""Initial particle sets."""

from __future__ import annotations

import numpy as np

from flexasm.errors import ConfigError


def uniform_box(n: int, center, half_width, rng: np.random.Generator) -> np.ndarray:
    """N particles uniform in the box center +- half_width (per state variable)."""
    if n < 1:
        raise ConfigError("N", n, "must be >= 1")
    c = np.asarray(center, dtype=float)
    h = np.broadcast_to(np.asarray(half_width, dtype=float), c.shape)
    if np.any(h < 0) or not np.all(np.isfinite(np.concatenate([c, h]))):
        raise ConfigError("half_width", half_width, "must be finite and >= 0")
    return c + rng.uniform(-1.0, 1.0, size=(n, c.size)) * h


def gaussian(n: int, mean, sigma, rng: np.random.Generator) -> np.ndarray:
    """N particles from N(mean, diag(sigma^2))."""
    if n < 1:
        raise ConfigError("N", n, "must be >= 1")
    m = np.asarray(mean, dtype=float)
    s = np.broadcast_to(np.asarray(sigma, dtype=float), m.shape)
    if np.any(s < 0) or not np.all(np.isfinite(np.concatenate([m, s]))):
        raise ConfigError("sigma", sigma, "must be finite and >= 0")
    return m + rng.standard_normal((n, m.size)) * s
