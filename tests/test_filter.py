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


def test_constant_velocity_noise_with_a_period_wanders_as_fast_per_second_at_any_filter_rate():
    """Oracle: a random walk of step variance sigma^2 T / period has variance sigma^2 t / period after t
    seconds, at 5 Hz (Publication 4's rate) as at 33 Hz; without a period the 33 Hz walk is 6.6 times wider."""
    from flexasm.estimation.propagation import ConstantVelocity

    sig = np.array([0.0, 1e-4, 0.0, 1e-4, 0.0, 0.0])
    n, t_end = 20_000, 2.0
    var = {}
    for rate in (5.0, 33.0):
        for period in (0.2, None):
            cv = ConstantVelocity(sig, dt_default=1.0 / rate, period=period)
            rng = np.random.default_rng(2)
            X = np.zeros((n, 6))
            for k in range(int(round(t_end * rate)) + 1):
                X = cv.propagate(X, Measurement(t=k / rate, q=np.zeros(7), dq=np.zeros(7), tau_ext=np.zeros(7)), rng)
            var[rate, period] = X[:, 1].var()
    expected = sig[1] ** 2 * t_end / 0.2  # the first step (dt_default) adds one more step's share
    assert var[5.0, 0.2] == pytest.approx(expected * 11 / 10, rel=0.05)
    assert var[33.0, 0.2] == pytest.approx(expected * 67 / 66, rel=0.05)
    assert var[33.0, None] / var[5.0, None] == pytest.approx(67 / 11, rel=0.05)
    with pytest.raises(ConfigError, match="period"):
        ConstantVelocity(sig, period=0.0)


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


def test_contact_gated_search_runs_only_while_a_contact_is_felt():
    """In free space the search sampler must not move particles (it carried a moving-hole estimate away
    from the peg at ~20 mm/s); with a contact felt it runs as before."""
    from flexasm.estimation.propagation import ContactGated

    free, search = PureDiffusion(np.full(3, 0.1e-3)), PureDiffusion(np.full(3, 6e-3))
    gated = ContactGated(search, free, tau_contact=3.0)
    X = np.zeros((2000, 3))
    for tau, expect in ((np.full(7, 0.5), free), (np.r_[4.0, np.zeros(6)], search)):
        m = Measurement(t=0.0, q=np.zeros(7), dq=np.zeros(7), tau_ext=tau)
        out = gated.propagate(X, m, np.random.default_rng(3))
        assert np.array_equal(out, expect.propagate(X, m, np.random.default_rng(3)))
    with pytest.raises(ConfigError, match="tau_contact"):
        ContactGated(search, free, tau_contact=0.0)


def test_search_rate_searches_each_particle_as_often_per_second_at_any_filter_rate():
    """A share T / period of the particles gets the search at each step of length T (a binomial count),
    all of them once T reaches the period; the rest only the diffusion."""
    from flexasm.estimation.propagation import SearchRate

    class Mark:  # the "search": moves a particle by exactly 1 along x
        def propagate(self, X, m, rng):
            return X + np.array([1.0, 0.0, 0.0])

    free = PureDiffusion(np.zeros(3))
    rate = SearchRate(Mark(), free, period=0.2)
    X = np.zeros((20_000, 3))
    rng = np.random.default_rng(4)
    counts = []
    for k in range(34):  # 33 Hz for 1 s: the first step has no predecessor and searches all
        out = rate.propagate(X, Measurement(t=k / 33.0, q=np.zeros(7), dq=np.zeros(7), tau_ext=np.zeros(7)), rng)
        counts.append(int(np.sum(out[:, 0] == 1.0)))
        assert np.all((out[:, 0] == 0.0) | (out[:, 0] == 1.0))
    assert counts[0] == len(X)
    share = (1 / 33.0) / 0.2
    sd = np.sqrt(len(X) * share * (1 - share))
    assert all(abs(c - len(X) * share) < 5 * sd for c in counts[1:])
    out = rate.propagate(X, Measurement(t=2.0, q=np.zeros(7), dq=np.zeros(7), tau_ext=np.zeros(7)), rng)
    assert np.all(out[:, 0] == 1.0)  # a step longer than the period: every particle searched
    with pytest.raises(ConfigError, match="search_period"):
        SearchRate(Mark(), free, period=0.0)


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


class _ToyEvaluator:
    """What `ContactMemory` asks of the contact evaluator: the measured pose of D (here x = q[0]) and J_D."""

    def H_CbarD(self, q):
        H = np.eye(4)
        H[0, 3] = q[0]
        return H

    def body_jacobian(self, q):
        return np.zeros((6, 2))


class _StaticGaussian:
    """A static scalar x observed as y = x + N(0, 0.1^2) when tau_ext[1] == 1; tau_ext[1] == 0: no information."""

    def log_likelihood(self, X, m):
        return -0.5 * ((m.tau_ext[0] - X[:, 0]) / 0.1) ** 2 * m.tau_ext[1]


def _static_run(memory, rng, ys, n_blind=60):
    """Uniform prior on [-1, 1], `ys` observed at distinct poses, then n_blind measurements without
    information; big random moves (a search sampler's) at every step."""
    from flexasm.estimation.tactile import BoxSupport, ProductLikelihood

    lik = ProductLikelihood((BoxSupport(np.array([-1.0]), np.array([1.0])), _StaticGaussian()))
    pf = ParticleFilter(uniform_box(4000, [0.0], [1.0], rng), PureDiffusion([0.3]), lik, rng, memory=memory)
    for i, y in enumerate(ys):
        pf.step(Measurement(t=0.03 * i, q=np.r_[0.01 * i, np.zeros(6)], dq=np.zeros(7), tau_ext=np.array([y, 1.0])))
    for k in range(n_blind):
        pf.step(Measurement(t=0.03 * (len(ys) + k), q=np.r_[1.0, np.zeros(6)], dq=np.zeros(7),
                            tau_ext=np.array([0.0, 0.0])))
    return pf


def test_contact_memory_keeps_a_static_posterior_that_the_moves_would_forget():
    """Oracle: the exact posterior of a static parameter. Without the memory, moves that only the current
    (uninformative) measurement judges spread the cloud over the prior again; with it they are
    Metropolis-Hastings steps towards the posterior of the keyframes and the cloud keeps it."""
    from flexasm.estimation.memory import ContactMemory

    ys = np.array([0.31, 0.22, 0.28, 0.35])
    mean, sd = ys.mean(), 0.1 / np.sqrt(len(ys))  # the posterior (the prior is flat over +-1, 14 sd wide)
    forgot = _static_run(None, np.random.default_rng(1), ys)
    assert np.std(forgot.X[:, 0]) > 0.4  # near the prior's 0.58
    mem = ContactMemory(_StaticGaussian(), _ToyEvaluator(), capacity=8)
    kept = _static_run(mem, np.random.default_rng(1), ys)
    x = kept.X[:, 0]
    assert len(mem.keyframes) == 5  # one per informative pose, one for the blind ones (merged)
    assert abs(x.mean() - mean) < 0.2 * sd and abs(np.std(x) / sd - 1.0) < 0.15, (x.mean(), np.std(x), mean, sd)
    assert mem.n_rejected > 0.5 * mem.n_tested  # most 0.3-wide moves leave a 0.05-wide posterior


def test_contact_memory_is_refused_for_a_moving_part():
    from flexasm.estimation.offline import EstimatorConfig

    with pytest.raises(ConfigError, match="memory_keyframes"):
        EstimatorConfig(state="constant-velocity", memory_keyframes=8)
    with pytest.raises(ConfigError, match="memory_keyframes"):
        EstimatorConfig(memory_keyframes=0)
