"""The adaptive insertion skill (`InsertPart`): its settings, phases, end conditions and trace."""

from flexasm.skills.insert.config import PUB5_ESTIMATOR, STRATEGIES, InsertConfig, Strategy, Uncertainty
from flexasm.skills.insert.feel import FeelCheck
from flexasm.skills.insert.skill import InsertPart
from flexasm.skills.insert.trace import InsertTrace

__all__ = ["FeelCheck", "InsertConfig", "InsertPart", "InsertTrace", "PUB5_ESTIMATOR", "STRATEGIES", "Strategy",
           "Uncertainty"]
