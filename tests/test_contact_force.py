"""Coulomb friction in the tactile likelihood and the force projection: MuJoCo's contact forces as the oracle."""

import numpy as np
import pytest

from flexasm.errors import ConfigError
from flexasm.estimation.config import EstimatorConfig, Touch
from flexasm.estimation.estimator import build_contact_model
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
        EstimatorConfig(touch=Touch(mu=mu))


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


def _press_upright(scenario, x, below, tilt_y=0.0):
    """Bring the held part upright 10 mm above the environment part's entrance, `x` beside its axis, then
    command it `below` under the entrance and hold: the last 60 samples in contact (noise-free torques).
    tilt_y: then turn the set-point by this angle (rad) about C's y axis and hold it (the last 30 samples)."""
    inst = get_scenario(scenario).build(sensor=SensorConfig(tau_sigma=0.0, lowpass_hz=None))
    wc = Workcell(inst.workcell)
    robot = SimRobot(wc, np.random.default_rng(0))

    def go(p, steps, a=0.0):
        robot.command(ImpedanceCommand(H_BD=inst.H_BCbar @ se3.make_pose(se3.exp_so3(np.array([0.0, a, 0.0])),
                                                                         np.asarray(p)),
                                       max_linear_velocity=0.02, oscillation=NO_OSCILLATION))
        return [(robot.measure(), robot.latest_ground_truth) for _ in range(steps)]

    go((x, 0.0, 0.01), 90)
    samples = go((x, 0.0, -below), 120)[60:]
    if tilt_y:
        samples = go((x, 0.0, -below), 60, tilt_y)[30:]
    return inst, robot, [(m, gt) for m, gt in samples if gt.contact_force > 5.0]


def _stand_on_one_wall(x=-0.008):
    """Press the 40 mm profile onto the fixture, `x` beside the slot (the hole at its nominal pose): its -x side
    rests on the -x wall's top, its +x side hangs over the gap between the walls."""
    return _press_upright("profile-fixture", x, 0.006)  # 6 mm below the top: ~18 N at 3000 N/m


def test_the_moment_of_a_profile_standing_on_one_wall_tells_which_wall():
    """Oracle: MuJoCo. Standing 8 mm beside the slot, the profile rests on one wall; the mirror hypothesis (the
    fixture 16 mm further, the profile on the other wall) explains the force as well, only its moment (18 N at
    ~16 mm from D, 0.3 Nm) differs. With the locally guided profile's sigma_tau = 1 Nm (twice the simulated
    joint noise) the truth wins by ~0.08 nats a measurement, e^2 and more within the 1.8 s here; at the papers'
    5 Nm by a hundredth of that (too little: at 5 Nm a run of that grid can hold the mirror image for 60 s)."""
    inst, robot, standing = _stand_on_one_wall()
    assert len(standing) > 30, "the profile did not stand on the wall"
    cfg = EstimatorConfig(touch=Touch(contact_application="pressure"))
    contact = build_contact_model(inst.workcell.held, inst.workcell.env, cfg)
    ev = ContactEvaluator(robot.wc.cfg.arm.robot_model(), robot.H_AD, inst.H_BCbar, PositionState(), contact)
    z = np.linspace(0.0, 0.3e-3, 31)  # raised 0..0.3 mm: the virtual contact needs a little penetration
    hyp = {name: np.stack([np.full(len(z), x), np.zeros(len(z)), z], axis=1)
           for name, x in (("truth", 0.0), ("mirror", -0.016))}
    for name, X in hyp.items():
        assert (ev.query(X, standing[0][0].q).state != 0).sum() > 10, name
    margin, residual = {}, {}
    for sigma_tau in (1.0, 5.0):
        lik = TactileLikelihood(ev, sigma_tau=sigma_tau, mu=0.3, sigma_f=20.0)
        margin[sigma_tau] = sum(np.max(lik.log_likelihood(hyp["truth"], m))
                                - np.max(lik.log_likelihood(hyp["mirror"], m)) for m, _ in standing)
        residual[sigma_tau] = {name: np.median([np.min(np.linalg.norm(lik.residual(X, m)[0], axis=1))
                                                for m, _ in standing]) for name, X in hyp.items()}
    # Measured: 0.04 Nm left at the truth, 0.26 Nm at the mirror; 4.76 nats over the 60 samples at 1 Nm, 0.04 at 5.
    assert residual[1.0]["truth"] < 0.3 * residual[1.0]["mirror"]
    assert margin[1.0] > 2.0
    assert margin[5.0] < 0.1 * margin[1.0]


def test_a_round_peg_rocked_on_the_face_shows_the_side_of_the_hole():
    """Oracle: MuJoCo. Standing flat 20 mm beside the hole, the round peg's contact carries the controller's
    moment anywhere within the hull of the crescent that holds it up: rocked away from the hole (the set-point
    turned 2 mrad, 0.6 Nm at 300 Nm/rad) it carries ~0.45 Nm, pressing at the far rim; rocked towards the hole
    only ~0.06 Nm, where the face ends, and the peg tips. Held upright it carries none, and the force at the
    crescent's pressure centre (~25 mm out) mispredicts 0.3 Nm at the truth, less for a hole farther away,
    so the upright peg favours a hole far from it; rocked away, the truth wins. Why the locally guided round
    grid rocks with 2 Nm (`locally_guided_cases`)."""
    moment = {}
    margin = {}
    for tilt in (0.0, -2e-3, 2e-3):
        inst, robot, s = _press_upright("round-peg-1mm", -0.020, 0.004, tilt_y=tilt)
        assert len(s) > 20, f"the peg did not stand on the face (tilt {tilt})"
        cfg = EstimatorConfig(touch=Touch(contact_application="pressure"))
        contact = build_contact_model(inst.workcell.held, inst.workcell.env, cfg)
        ev = ContactEvaluator(robot.wc.cfg.arm.robot_model(), robot.H_AD, inst.H_BCbar, PositionState(), contact)
        W = [np.linalg.lstsq(ev.body_jacobian(m.q).T, np.asarray(m.tau_ext, float), rcond=None)[0] for m, _ in s]
        moment[tilt] = float(np.median([w[4] for w in W]))  # about y in D, Nm
        lik = TactileLikelihood(ev, sigma_tau=1.0, mu=0.3, sigma_f=20.0)
        z = np.linspace(-0.1e-3, 0.2e-3, 31)
        truth, far = (np.stack([np.full(len(z), x), np.zeros(len(z)), z], axis=1) for x in (0.0, 0.040))
        margin[tilt] = sum(np.max(lik.log_likelihood(truth, m)) - np.max(lik.log_likelihood(far, m)) for m, _ in s)
    # Measured: 0.001, 0.452 and -0.062 Nm; margins -1.65 nats over 60 samples upright, +2.48 over 30 rocked
    # away, 0.02 rocked towards (the tipped peg's contact at the chord fits both holes).
    assert abs(moment[0.0]) < 0.05
    assert abs(moment[-2e-3]) > 5 * abs(moment[2e-3])
    assert margin[0.0] < 0  # upright: the far hole explains the torques better
    assert margin[-2e-3] > 1.0
