"""Environments of sb3_recap: RecapReach-v0 and its scripted expert."""

from sb3_recap.envs.reach import ReachExpert, RecapReachEnv

__all__ = ["ReachExpert", "RecapReachEnv"]
