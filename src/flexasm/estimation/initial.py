"""Initial particle sets."""

from __future__ import annotations

import numpy as np

from flexasm.errors import ConfigError


def _checked(n: int, centre, spread, name: str) -> tuple[np.ndarray, np.ndarray]:
    """Centre (d,) and a spread broadcast to it; N >= 1, everything finite, spread >= 0."""
    if n < 1:
        raise ConfigError("N", n, "must be >= 1")
    c = np.asarray(centre, dtype=float)
    s = np.broadcast_to(np.asarray(spread, dtype=float), c.shape)
    if np.any(s < 0) or not np.all(np.isfinite(np.concatenate([c, s]))):
        raise ConfigError(name, spread, "must be finite and >= 0")
    return c, s


def uniform_box(n: int, center, half_width, rng: np.random.Generator) -> np.ndarray:
    """N particles uniform in the box center +- half_width (per state variable)."""
    c, h = _checked(n, center, half_width, "half_width")
    return c + rng.uniform(-1.0, 1.0, size=(n, c.size)) * h


def gaussian(n: int, mean, sigma, rng: np.random.Generator) -> np.ndarray:
    """N particles from N(mean, diag(sigma^2))."""
    m, s = _checked(n, mean, sigma, "sigma")
    return m + rng.standard_normal((n, m.size)) * s
