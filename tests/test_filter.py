"""The particle filter against an exact Kalman filter (filterpy) on a linear-Gaussian model."""

from dataclasses import replace

import numpy as np
import pytest
from filterpy.kalman import KalmanFilter

from flexasm.errors import ConfigError
from flexasm.estimation.filter import ParticleFilter, normalise, systematic_resample
from flexasm.estimation.initial import gaussian, uniform_box
from flexasm.estimation.propagation import PureDiffusion
from flexasm.robot.interface import CameraDetection, Measurement

H = np.array([[1.0, 0.0], [0.0, 2.0]])  # observation matrix
R = np.diag([0.6, 0.8]) ** 2  # observation noise
Q_SIGMA = np.array([0.1, 0.2])  # random-walk noise


class LinearGaussianLikelihood:
    """y = H x + v, v ~ N(0, R); y travels in the measurement's tau_ext field."""

    def log_likelihood(self, X, m):
        r = m.tau_ext - X @ H.T
        return -0.5 * np.einsum("ij,jk,ik->i", r, np.linalg.inv(R), r)


def _measurements(rng, k=15):
    x = np.array([0.5, -1.0])
    out = []
    for i in range(k):
        x = x + rng.standard_normal(2) * Q_SIGMA
        y = H @ x + rng.multivariate_normal(np.zeros(2), R)
        out.append(Measurement(t=i * 0.03, q=np.zeros(7), dq=np.zeros(7), tau_ext=y))
    return out


def test_particle_filter_matches_the_kalman_filter():
    rng = np.random.default_rng(3)
    ms = _measurements(rng)
    m0, s0 = np.array([0.3, -0.5]), np.array([0.5, 0.5])
    kf = KalmanFilter(dim_x=2, dim_z=2)
    kf.x, kf.P, kf.F, kf.H, kf.R, kf.Q = m0.copy(), np.diag(s0**2), np.eye(2), H, R, np.diag(Q_SIGMA**2)
    n = 10_000
    pf = ParticleFilter(gaussian(n, m0, s0, rng), PureDiffusion(Q_SIGMA), LinearGaussianLikelihood(), rng)
    for m in ms:
        kf.predict()
        kf.update(m.tau_ext)
        d = pf.step(m)
        mean = pf.mean()
        var = pf.weights @ (pf.X - mean) ** 2
        # Monte-Carlo error of a weighted mean ~ sd / sqrt(ESS); allow 5 of them.
        sd = np.sqrt(np.diag(kf.P))
        assert np.all(np.abs(mean - kf.x) < 5 * sd / np.sqrt(d.ess)), (mean, kf.x, d.ess)
        assert np.allclose(var, np.diag(kf.P), rtol=0.1), (var, np.diag(kf.P))


def test_systematic_resampling_keeps_proportions():
    rng = np.random.default_rng(0)
    w = np.array([0.5, 0.25, 0.125, 0.125])
    idx = systematic_resample(np.log(w), rng)
    counts = np.bincount(idx, minlength=4)
    assert np.all(np.abs(counts - 4 * w) <= 1)
    idx = systematic_resample(np.log(np.repeat(w, 250)), rng)
    assert np.all(np.abs(np.bincount(idx, minlength=1000) - 1) <= 1)


def test_nan_measurement_is_skipped_and_counted():
    rng = np.random.default_rng(0)
    pf = ParticleFilter(gaussian(100, [0, 0], [1, 1], rng), PureDiffusion(Q_SIGMA), LinearGaussianLikelihood(), rng)
    bad = Measurement(t=0.0, q=np.zeros(7), dq=np.zeros(7), tau_ext=np.array([np.nan, 1.0]))
    X0 = pf.X.copy()
    assert pf.step(bad) is None
    assert pf.n_skipped == 1 and np.array_equal(pf.X, X0)
    assert np.all(np.isfinite(pf.log_w))


def test_impossible_settings_are_refused():
    rng = np.random.default_rng(0)
    with pytest.raises(ConfigError, match="N"):
        uniform_box(0, [0, 0, 0], [1, 1, 1], rng)
    with pytest.raises(ConfigError, match="sigma"):
        PureDiffusion(np.array([-0.1, 0.1]))
    with pytest.raises(ConfigError, match="half_width"):
        uniform_box(10, [0, 0, 0], [-1, 1, 1], rng)
    with pytest.raises(FloatingPointError):
        normalise(np.full(3, -np.inf))


def test_constant_velocity_filter_matches_the_kalman_filter():
    """Eq. 3.50 with position observations: the exact answer is a Kalman filter with F = I3 kron [[1, T], [0, 1]]."""
    from flexasm.estimation.propagation import ConstantVelocity

    T = 0.1
    sig = np.array([0.02, 0.05, 0.02, 0.05, 0.02, 0.02])  # some position noise keeps the particles mixed
    Hobs = np.zeros((3, 6))
    Hobs[0, 0] = Hobs[1, 2] = Hobs[2, 4] = 1.0
    Robs = np.diag([0.05, 0.05, 0.08]) ** 2

    class PositionObservation:
        def log_likelihood(self, X, m):
            r = m.tau_ext - X @ Hobs.T
            return -0.5 * np.einsum("ij,jk,ik->i", r, np.linalg.inv(Robs), r)

    rng = np.random.default_rng(5)
    F = np.kron(np.eye(3), np.array([[1.0, T], [0.0, 1.0]]))
    x = np.array([0.0, 0.2, 0.1, -0.1, 0.0, 0.05])
    ms = []
    for k in range(1, 21):
        x = F @ x + rng.standard_normal(6) * sig
        ms.append(Measurement(t=k * T, q=np.zeros(7), dq=np.zeros(7),
                              tau_ext=Hobs @ x + rng.multivariate_normal(np.zeros(3), Robs)))
    m0, s0 = np.zeros(6), np.array([0.2, 0.3, 0.2, 0.3, 0.2, 0.3])
    kf = KalmanFilter(dim_x=6, dim_z=3)
    kf.x, kf.P, kf.F, kf.H, kf.R, kf.Q = m0.copy(), np.diag(s0**2), F, Hobs, Robs, np.diag(sig**2)
    n = 50_000
    cv = ConstantVelocity(sig, dt_default=T)
    rng = np.random.default_rng(1)
    pf = ParticleFilter(gaussian(n, m0, s0, rng), cv, PositionObservation(), rng)
    for m in ms:
        kf.predict()
        kf.update(m.tau_ext)
        pf.step(m)
        sd = np.sqrt(np.diag(kf.P))
        # The velocities are seen only through several steps of positions, so path degeneracy makes their
        # Monte-Carlo error exceed sd / sqrt(ESS); within a fifth of a posterior standard deviation holds.
        assert np.all(np.abs(pf.mean() - kf.x) < 0.2 * sd), (pf.mean(), kf.x)
    var = pf.weights @ (pf.X - pf.mean()) ** 2
    assert np.allclose(var, np.diag(kf.P), rtol=0.25)


def test_constant_velocity_stops_are_a_poisson_process():
    """Oracle: with stops at rate lambda and no noise, a share exp(-lambda t) still moves after t seconds, and
    the mean distance covered from rest at speed v is v (1 - exp(-lambda t)) / lambda (each particle moves
    until its exponentially distributed stop time)."""
    from flexasm.estimation.propagation import ConstantVelocity

    lam, v, rate, t_end, n = 0.5, 0.01, 33.0, 3.0, 20_000
    cv = ConstantVelocity(np.zeros(6), dt_default=0.0, stop_rate=lam)
    X = np.zeros((n, 6))
    X[:, 3] = v  # yd
    rng = np.random.default_rng(3)
    for k in range(int(round(t_end * rate)) + 1):
        X = cv.propagate(X, Measurement(t=k / rate, q=np.zeros(7), dq=np.zeros(7), tau_ext=np.zeros(7)), rng)
    moving = np.mean(X[:, 3] != 0.0)
    assert moving == pytest.approx(np.exp(-lam * t_end), abs=0.01)
    # Each step moves by the velocity before the stop is drawn, so a stop takes effect one step late.
    expected = v * (1 - np.exp(-lam * t_end)) / lam
    assert X[:, 2].mean() == pytest.approx(expected, rel=0.03)
    assert np.all(X[:, [1, 5]] == 0.0) and np.all(X[:, 3] >= 0.0)
    with pytest.raises(ConfigError, match="stop_rate"):
        ConstantVelocity(np.zeros(6), stop_rate=-1.0)


def test_constant_velocity_starts_draw_the_speed_prior_on_the_axes_that_walk():
    """Oracle: with starts at rate lambda from rest and no noise, in steps that bring a camera detection, a
    share 1 - exp(-lambda t) has started after t seconds, its velocities uniform in +-max_speed (variance
    max_speed^2 / 3) on x and y, never on z (its velocity sigma is 0: the hole stays on the table)."""
    from flexasm.estimation.propagation import ConstantVelocity

    lam, v_max, rate, t_end, n = 0.4, 0.015, 33.0, 2.0, 20_000
    cv = ConstantVelocity(np.array([0.0, 1e-12, 0.0, 1e-12, 0.0, 0.0]), dt_default=0.0, start_rate=lam,
                          max_speed=v_max)
    X = np.zeros((n, 6))
    rng = np.random.default_rng(5)
    seen = Measurement(t=0.0, q=np.zeros(7), dq=np.zeros(7), tau_ext=np.zeros(7),
                       detections=(CameraDetection(0.0, 1.0, 2.0),))
    for k in range(int(round(t_end * rate)) + 1):
        X = cv.propagate(X, replace(seen, t=k / rate), rng)
    # Without a detection nothing would weigh a start: none is drawn.
    X0 = cv.propagate(np.zeros((n, 6)), Measurement(t=t_end + 1.0, q=np.zeros(7), dq=np.zeros(7),
                                                   tau_ext=np.zeros(7)), rng)
    assert np.all(np.abs(X0[:, 1::2]) < 1e-9)
    started = np.abs(X[:, 3]) > 1e-9
    assert np.mean(started) == pytest.approx(1 - np.exp(-lam * t_end), abs=0.01)
    assert np.all(np.abs(X[:, [1, 3]]) <= v_max) and np.all(X[:, 5] == 0.0) and np.all(X[:, 4] == 0.0)
    assert np.var(X[started, 3]) == pytest.approx(v_max**2 / 3, rel=0.05)
    with pytest.raises(ConfigError, match="start_rate"):
        ConstantVelocity(np.zeros(6), start_rate=0.5, max_speed=0.01)  # no axis walks: nowhere to start along
    with pytest.raises(ConfigError, match="max_speed"):
        ConstantVelocity(np.ones(6), start_rate=0.5, max_speed=-1.0)


def test_an_update_no_particle_explains_is_rejected_and_counted():
    class Impossible:
        def log_likelihood(self, X, m):
            return np.full(len(X), -np.inf)

    rng = np.random.default_rng(0)
    pf = ParticleFilter(gaussian(50, [0, 0], [1, 1], rng), PureDiffusion(Q_SIGMA), Impossible(), rng)
    X0 = pf.X.copy()
    m = Measurement(t=0.0, q=np.zeros(7), dq=np.zeros(7), tau_ext=np.zeros(2))
    assert pf.step(m) is None
    assert pf.n_collapsed == 1 and np.array_equal(pf.X, X0) and np.all(np.isfinite(pf.log_w))


class SharpLikelihood:
    """y = x_0 + v, v ~ N(0, r^2), and x_1 > 0 a hard constraint (log 0 elsewhere)."""

    def __init__(self, r):
        self.r = r

    def log_likelihood(self, X, m):
        ll = -0.5 * ((m.tau_ext[0] - X[:, 0]) / self.r) ** 2
        return np.where(X[:, 1] > 0, ll, -np.inf)


def test_tempered_update_is_the_update_with_the_noise_scaled_by_one_over_beta():
    """Oracle: a Gaussian likelihood raised to beta is a Gaussian of variance r^2 / beta, so the tempered
    posterior of a N(0, 1) prior is the Kalman update with that variance; the ESS stays at the floor and the
    hard constraint stays hard."""
    rng = np.random.default_rng(5)
    n, r, y = 20_000, 0.002, 0.3
    X0 = gaussian(n, [0.0, 0.0], [1.0, 1.0], rng)
    m = Measurement(t=0.0, q=np.zeros(7), dq=np.zeros(7), tau_ext=np.array([y]))
    still = PureDiffusion(np.array([1e-12, 1e-12]))
    plain = ParticleFilter(X0.copy(), still, SharpLikelihood(r), rng)
    d = plain.step(m)
    assert d.tempering == 1.0 and d.ess < 60  # a 0.002 wide peak in a unit-variance cloud: ~n r sqrt(2 pi) / 2
    tempered = ParticleFilter(X0.copy(), still, SharpLikelihood(r), rng, ess_threshold=0.0, ess_floor=0.1)
    d = tempered.step(m)
    feasible = np.sum(X0[:, 1] > 0)
    assert 0.0 < d.tempering < 0.01
    assert d.ess == pytest.approx(0.1 * feasible, rel=0.01)
    w = tempered.weights
    assert np.all(w[X0[:, 1] <= 0] == 0)  # the hard constraint
    var = r**2 / d.tempering
    k = 1.0 / (1.0 + var)  # Kalman gain, prior variance 1
    mean = w @ X0[:, 0]
    sd_post = np.sqrt(1.0 - k)
    assert mean == pytest.approx(k * y, abs=5 * sd_post / np.sqrt(d.ess))
    assert w @ (X0[:, 0] - mean) ** 2 == pytest.approx(1.0 - k, rel=0.1)
    # an update the cloud can represent is not changed
    mild = ParticleFilter(X0.copy(), still, SharpLikelihood(1.0), rng, ess_floor=0.1)
    assert mild.step(m).tempering == 1.0
    with pytest.raises(ConfigError, match="ess_floor"):
        ParticleFilter(X0.copy(), still, SharpLikelihood(1.0), rng, ess_floor=1.5)
