"""Environments of sb3_recap: RecapReach-v0 and its scripted expert; Meta-World v3 (RecapMW-<task>) and its human."""

from sb3_recap.envs.metaworld import MetaWorldEnv, MetaWorldExpert, make_metaworld
from sb3_recap.envs.reach import ReachExpert, RecapReachEnv

__all__ = ["MetaWorldEnv", "MetaWorldExpert", "ReachExpert", "RecapReachEnv", "make_metaworld"]
