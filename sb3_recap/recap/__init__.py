"""RECAP: the algorithm, its value ensemble, its labelling and the measurements of its labels."""

from sb3_recap.recap.policies import FlowMlpPolicy, MlpPolicy
from sb3_recap.recap.recap import RECAP

__all__ = ["RECAP", "MlpPolicy", "FlowMlpPolicy"]
