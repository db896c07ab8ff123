"""RECAP's policy names (as sb3-contrib's ``MlpPolicy`` aliases): the indicator-conditioned actors of common.policies."""

from sb3_recap.common.policies import FlowMatchingPolicy, GaussianActorPolicy

MlpPolicy = GaussianActorPolicy
FlowMlpPolicy = FlowMatchingPolicy

__all__ = ["MlpPolicy", "FlowMlpPolicy"]
