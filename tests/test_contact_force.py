"""Coulomb friction in the tactile likelihood and the force projection: MuJoCo's contact forces as the oracle."""

import numpy as np
import pytest

from flexasm.errors import ConfigError
from flexasm.estimation.offline import EstimatorConfig, build_contact_model
from flexasm.estimation.propagation import ForceProjection, PureDiffusion
from flexasm.estimation.state_space import PositionState
from flexasm.estimation.tactile import ContactEvaluator, TactileLikelihood, cone_fit, tangent_basis
from flexasm.geometry import se3
from flexasm.robot.interface import NO_OSCILLATION, ImpedanceCommand
from flexasm.sim.robot import SimRobot
from flexasm.sim.scenarios import get_scenario
from flexasm.sim.workcell import SensorConfig, Workcell


def test_cone_fit_is_the_constrained_least_squares_minimum():
    rng = np.random.default_rng(0)
    N = 100
    r, A, rho = rng.normal(size=(N, 7)), rng.normal(size=(N, 7, 2)), rng.uniform(0.0, 1.5, N)
    got = np.linalg.norm(cone_fit(r, A, rho), axis=1)
    th = np.linspace(0.0, 2 * np.pi, 20001)
    for i in range(N):  # oracle: the free minimiser if it lies in the disc, else a dense scan of the circle
        t_free = np.linalg.lstsq(A[i], r[i], rcond=None)[0]
        best = np.linalg.norm(r[i] - A[i] @ t_free) if np.linalg.norm(t_free) <= rho[i] else np.inf
        circle = rho[i] * np.stack([np.cos(th), np.sin(th)], axis=1)
        best = min(best, np.min(np.linalg.norm(r[i] - circle @ A[i].T, axis=1)))
        assert got[i] <= best + 1e-9
        assert got[i] >= best - 1e-6  # the scan's resolution


def test_tangent_basis_is_orthonormal_and_perpendicular():
    u = np.random.default_rng(1).normal(size=(50, 3))
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    u[0] = (1.0, 0.0, 0.0)
    P = tangent_basis(u)
    assert np.allclose(np.einsum("nia,nib->nab", P, P), np.eye(2), atol=1e-12)
    assert np.allclose(np.einsum("ni,nia->na", u, P), 0.0, atol=1e-12)


@pytest.mark.parametrize("mu", [-0.1, float("nan")])
def test_impossible_friction_coefficient(mu):
    with pytest.raises(ConfigError, match="mu"):
        EstimatorConfig(mu=mu)


def _drag_over_the_rim():
    """Press the round peg onto the hole part's top face, 30 mm off the axis, and drag it 10 mm along y."""
    inst = get_scenario("round-peg").build(sensor=SensorConfig(tau_sigma=0.0, lowpass_hz=None))
    wc = Workcell(inst.workcell)
    robot = SimRobot(wc, np.random.default_rng(0))

    def go(p, steps, v=0.02):
        robot.command(ImpedanceCommand(H_BD=inst.H_BCbar @ se3.make_pose(np.eye(3), np.asarray(p)),
                                       max_linear_velocity=v, oscillation=NO_OSCILLATION))
        return [(robot.measure(), robot.latest_ground_truth) for _ in range(steps)]

    go((0.03, -0.005, 0.01), 90)
    go((0.03, -0.005, -0.004), 60)  # 4 mm below the face: 12 N at 3000 N/m
    samples = go((0.03, 0.005, -0.004), 80, v=0.005)  # 2 s at 5 mm/s
    return inst, robot, [(m, gt) for m, gt in samples[10:60] if gt.contact_force > 5.0]


def test_friction_cone_explains_the_torques_of_a_peg_dragged_over_a_face():
    inst, robot, sliding = _drag_over_the_rim()
    assert len(sliding) > 15, "the peg did not slide in contact"
    held, env = inst.workcell.held, inst.workcell.env
    contact = build_contact_model(held, env, EstimatorConfig())
    ev = ContactEvaluator(robot.wc.cfg.arm.robot_model(), robot.H_AD, inst.H_BCbar, PositionState(), contact)
    # The true hole, raised by 0..0.2 mm: the virtual contact needs a little penetration to carry the force.
    X = np.stack([np.zeros(41), np.zeros(41), np.linspace(0.0, 0.2e-3, 41)], axis=1)
    best = {}
    for mu in (0.0, 0.3):
        lik = TactileLikelihood(ev, mu=mu)
        best[mu] = np.median([np.min(np.linalg.norm(lik.residual(X, m)[0], axis=1)) for m, _ in sliding])
    tau = np.median([np.linalg.norm(m.tau_ext) for m, _ in sliding])
    # Oracle: MuJoCo's elliptic cone with the parts' mu = 0.3. Without friction in the model about a
    # third of the measured torque is left unexplained; the cone fit explains most of it.
    assert best[0.0] > 0.2 * tau
    assert best[0.3] < 0.4 * best[0.0]


def test_force_projection_puts_particles_on_the_penetration_of_the_measured_force():
    inst, robot, sliding = _drag_over_the_rim()
    contact = build_contact_model(inst.workcell.held, inst.workcell.env, EstimatorConfig())
    ev = ContactEvaluator(robot.wc.cfg.arm.robot_model(), robot.H_AD, inst.H_BCbar, PositionState(), contact)
    m, gt = sliding[len(sliding) // 2]
    rng = np.random.default_rng(0)
    # Hypotheses around the true hole (x = 0): 1 mm sideways (the peg stays on the flat face), and
    # 0-0.4 mm too high (0 to 160 N of virtual force for the ~12 N MuJoCo carries).
    X = np.column_stack([rng.uniform(-1e-3, 1e-3, (200, 2)), rng.uniform(0.0, 0.4e-3, 200)])
    before = ev.query(X, m.q)
    proj = ForceProjection(ev, PureDiffusion(np.full(3, 1e-12)), contact.stiffness)
    after = ev.query(proj.propagate(X, m, rng), m.q)
    touching = np.linalg.norm(before.wrench_D[:, :3], axis=1) > 0
    assert touching.sum() > 150
    f_before = np.linalg.norm(before.wrench_D[touching, :3], axis=1)
    f_after = np.linalg.norm(after.wrench_D[touching, :3], axis=1)
    # Oracle: MuJoCo's contact force (normal and friction, |f| of the total contact wrench). The
    # projection matches the normal part, |f| / sqrt(1 + mu^2) at most while sliding.
    F = gt.contact_force
    assert np.median(np.abs(f_before - F)) > 2.0 * F  # the unprojected cloud: off by several times F
    assert np.all(np.abs(f_after - F) < 0.2 * F)
    lik = TactileLikelihood(ev, mu=0.3)
    assert np.median(np.linalg.norm(lik.residual(X[touching], m)[0], axis=1)) > 2.0 * np.median(
        np.linalg.norm(lik.residual(proj.propagate(X, m, rng)[touching], m)[0], axis=1))


def test_a_free_force_magnitude_explains_the_torques_at_every_depth_in_contact():
    inst, robot, sliding = _drag_over_the_rim()
    contact = build_contact_model(inst.workcell.held, inst.workcell.env, EstimatorConfig())
    ev = ContactEvaluator(robot.wc.cfg.arm.robot_model(), robot.H_AD, inst.H_BCbar, PositionState(), contact)
    m, _ = sliding[len(sliding) // 2]
    X = np.stack([np.zeros(41), np.zeros(41), np.linspace(0.0, 0.4e-3, 41)], axis=1)  # 0 .. 160 N virtual
    touching = ev.query(X, m.q).state != 0
    assert touching.sum() > 30
    fixed = np.linalg.norm(TactileLikelihood(ev, mu=0.3).residual(X, m)[0], axis=1)[touching]
    free = np.linalg.norm(TactileLikelihood(ev, mu=0.3, sigma_f=1e6).residual(X, m)[0], axis=1)[touching]
    # k_C d fixed: only a shell of depths carries the measured force; free: every depth does, as well as
    # the best depth of the fixed model (the magnitude was its only error there).
    assert fixed.max() > 10.0 * fixed.min()
    assert free.max() < fixed.min() + 0.3
    # sigma_f -> 0 is the fixed model.
    ll_fixed = TactileLikelihood(ev, mu=0.3).log_likelihood(X, m)
    assert np.allclose(TactileLikelihood(ev, mu=0.3, sigma_f=1e-6).log_likelihood(X, m), ll_fixed, rtol=1e-4, atol=1e-3)


def test_correlated_torques_count_by_the_time_between_measurements():
    """TactileLikelihood.correlation_s: a sample 0.03 s after the last counts 0.03 / 0.15 of one; the
    configuration-space term (penetration beyond d_t) counts in full."""
    from dataclasses import replace as dc_replace

    inst, robot, sliding = _drag_over_the_rim()
    contact = build_contact_model(inst.workcell.held, inst.workcell.env, EstimatorConfig())
    ev = ContactEvaluator(robot.wc.cfg.arm.robot_model(), robot.H_AD, inst.H_BCbar, PositionState(), contact)
    m, _ = sliding[len(sliding) // 2]
    X = np.stack([np.zeros(41), np.zeros(41), np.linspace(-1e-3, 4e-3, 41)], axis=1)  # 4 mm: beyond d_t
    full = TactileLikelihood(ev, mu=0.3).log_likelihood(X, m)
    lik = TactileLikelihood(ev, mu=0.3, correlation_s=0.15)
    assert np.allclose(lik.log_likelihood(X, m), full)  # the first measurement counts in full
    later = lik.log_likelihood(X, dc_replace(m, t=m.t + 0.03))
    over = ev.query(X, m.q).distance > contact.d_t
    assert over.any() and (~over).sum() > 10
    assert np.allclose(later[~over], 0.2 * full[~over])
    d_term = -0.5 * ((ev.query(X, m.q).distance[over] - contact.d_t) / lik.sigma_d) ** 2
    assert np.allclose(later[over] - d_term, 0.2 * (full[over] - d_term))
    with pytest.raises(ConfigError, match="correlation_s"):
        TactileLikelihood(ev, correlation_s=0.0)
