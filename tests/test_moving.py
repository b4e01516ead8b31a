"""Velocity- and constraint-based propagation (Publication 3) on the real arm model and contact model."""

import numpy as np
import pytest

from flexasm.contact import ContactModel, PointShell, VoxelMap
from flexasm.estimation.moving import ConstraintBased, VelocityBased, spatial_inertia
from flexasm.estimation.state_space import PoseState
from flexasm.estimation.tactile import ContactEvaluator
from flexasm.geometry import parts, se3
from flexasm.robot.interface import Measurement
from flexasm.robot.kinematics import RobotModel
from flexasm.sim.part_geoms import part_inertial

Q0 = np.array([0.0, 0.9, 0.0, -1.3, 0.0, 0.9, 0.0])
H_AD = se3.make_pose(np.diag([1.0, -1.0, -1.0]), np.array([0.0, 0.0, 0.1]))


@pytest.fixture(scope="module")
def setup():
    robot = RobotModel.iiwa14()
    hole = parts.round_hole()
    model = ContactModel(VoxelMap.from_part(hole, resolution=1e-3), PointShell.from_part(parts.round_peg()))
    mass, com, I = part_inertial(hole)
    return robot, model, spatial_inertia(mass, com, I)


def _evaluator(robot, model, H_CD):
    """A nominal hole pose such that the zero state puts D at H_CD in C at Q0."""
    H_BD = robot.fk(Q0, H_AD)
    return ContactEvaluator(robot, H_AD, H_BD @ se3.inv(H_CD), PoseState(), model)


def _measurements(robot, t_D, dt=0.002):
    """Two measurements of the arm moving D with body twist t_D."""
    J = robot.body_jacobian(Q0, H_AD)
    dq = np.linalg.pinv(J) @ t_D
    m0 = Measurement(t=0.0, q=Q0, dq=dq, tau_ext=np.zeros(7))
    m1 = Measurement(t=dt, q=Q0 + dq * dt, dq=dq, tau_ext=np.zeros(7))
    return m0, m1


def test_velocity_based_keeps_the_relative_pose(setup):
    robot, model, _ = setup
    H_CD = se3.make_pose(np.eye(3), np.array([0.0, 0.0, -0.03]))
    ev = _evaluator(robot, model, H_CD)
    t_D = np.array([0.02, -0.01, 0.005, 0.05, -0.02, 0.1])
    m0, m1 = _measurements(robot, t_D)
    prop = VelocityBased(ev, np.zeros(6))
    rng = np.random.default_rng(0)
    X = np.random.default_rng(1).normal(0, [1e-3, 1e-3, 1e-3, 0.01, 0.01, 0.01], size=(20, 6))
    H0 = ev.H_CD(X, m0.q)
    X0 = prop.propagate(X, m0, rng)
    X1 = prop.propagate(X0, m1, rng)
    H1 = ev.H_CD(X1, m1.q)
    assert np.abs(H1 - H0).max() < 2e-6  # second order in dt
    assert np.abs(se3.state_from_pose(ev.state.H_CbarC(X1)) - X).max() > 1e-5  # the samples did move


def test_constraint_based_moves_the_hole_only_against_the_violated_contact(setup):
    robot, model, M_C = setup
    # The peg half inserted, pressed 0.3 mm into the +x wall (0.1 mm clearance): the wall pushes D towards -x.
    H_CD = se3.make_pose(np.eye(3), np.array([0.0004, 0.0, -0.03]))
    ev = _evaluator(robot, model, H_CD)
    w = model.query(H_CD).wrench_D
    assert w[0] < -1.0 and abs(w[2]) < 0.05 * abs(w[0])
    # D moves into the wall (+x) while sliding down and turning about the axis.
    t_D = np.array([0.01, 0.0, -0.01, 0.0, 0.0, 0.2])
    m0, m1 = _measurements(robot, t_D)
    prop = ConstraintBased(ev, np.zeros(6), M_C)
    rng = np.random.default_rng(0)
    X = np.zeros((1, 6))
    prop.propagate(X, m0, rng)
    X1 = prop.propagate(X, m1, rng)
    assert prop.n_compensated == 1
    moved = X1[0] / m1.t  # state rate: (x, y, z) m/s and ZYX angles rad/s of C in Cbar
    assert moved[0] == pytest.approx(0.01, rel=0.15)  # pushed along with the peg
    assert abs(moved[2]) < 0.15 * 0.01  # not dragged down: sliding along the axis is free
    assert abs(moved[3]) < 0.15 * 0.2  # not turned: rotation about the axis is free


def test_constraint_based_leaves_samples_alone_when_the_motion_leaves_the_contact(setup):
    robot, model, M_C = setup
    H_CD = se3.make_pose(np.eye(3), np.array([0.0004, 0.0, -0.03]))
    ev = _evaluator(robot, model, H_CD)
    m0, m1 = _measurements(robot, np.array([-0.01, 0.0, 0.0, 0.0, 0.0, 0.0]))  # away from the wall
    prop = ConstraintBased(ev, np.zeros(6), M_C)
    rng = np.random.default_rng(0)
    X = np.zeros((1, 6))
    prop.propagate(X, m0, rng)
    X1 = prop.propagate(X, m1, rng)
    assert prop.n_compensated == 0 and np.array_equal(X1, X)


def test_twist_propagations_refuse_a_state_without_orientation():
    """The constraint-based model moves poses by the contact's twist space: a position-only state is refused
    before the run, naming the propagation."""
    from flexasm.errors import ConfigError
    from flexasm.estimation.moving import ConstraintBased, VelocityBased
    from flexasm.estimation.state_space import PositionState

    class _Evaluator:
        state = PositionState()

    sigma = np.r_[np.full(3, 1e-4), np.full(3, 1e-3)]
    for make in (lambda: ConstraintBased(_Evaluator(), sigma, np.eye(6)), lambda: VelocityBased(_Evaluator(), sigma)):
        with pytest.raises(ConfigError, match="6-D pose state") as e:
            make()
        assert e.value.field == "propagation"


def test_a_carried_hole_that_leaves_the_workspace_is_refused_before_the_run():
    from flexasm.errors import ConfigError
    from flexasm.sim.environment import Carried
    from flexasm.experiments.insert_run import run_insertion
    from flexasm.sim.robot import TimingMode

    with pytest.raises(ConfigError, match="leaves the workspace") as e:
        run_insertion("square-peg", env_motion=Carried(distance=2.0), timing=TimingMode.LOCKSTEP)
    assert e.value.field == "carried"
