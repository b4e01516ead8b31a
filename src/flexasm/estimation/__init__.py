"""Particle filter for contact sensing: state spaces, propagation, tactile and visual likelihoods.

`EstimatorConfig` (config.py) holds the settings, `Estimator` (estimator.py) wires the filter to a robot,
a grasp and a contact model, and `run_offline` (offline.py) runs it over a recording.
"""

from flexasm.estimation.camera import PinholeCamera, VisualLikelihood
from flexasm.estimation.config import POLICIES, EstimatorConfig
from flexasm.estimation.estimator import Estimator, build_contact_model, draw_prior
from flexasm.estimation.filter import ParticleFilter, StepDiagnostics
from flexasm.estimation.offline import OfflineResult, parts_for, robot_model_for, run_offline
from flexasm.estimation.state_space import ConstantVelocityState, PoseState, PositionState
from flexasm.estimation.tactile import ContactEvaluator, TactileLikelihood

__all__ = [
    "POLICIES",
    "ConstantVelocityState",
    "ContactEvaluator",
    "Estimator",
    "EstimatorConfig",
    "OfflineResult",
    "ParticleFilter",
    "PinholeCamera",
    "PoseState",
    "PositionState",
    "StepDiagnostics",
    "TactileLikelihood",
    "VisualLikelihood",
    "build_contact_model",
    "draw_prior",
    "parts_for",
    "robot_model_for",
    "run_offline",
]
