"""sb3_recap: RECAP (advantage-conditioned policies from experience and corrections) for Stable-Baselines3."""

import importlib
import os
import sys

import gymnasium as gym

from sb3_recap.envs import MetaWorldExpert, ReachExpert, RecapReachEnv, make_metaworld
from sb3_recap.envs.metaworld import register_metaworld
from sb3_recap.hg_dagger import HGDAgger
from sb3_recap.recap import RECAP
from sb3_recap.sacfd import SACfD

with open(os.path.join(os.path.dirname(__file__), "version.txt")) as file_handler:
    __version__ = file_handler.read().strip()

if "RecapReach-v0" not in gym.registry:
    gym.register(id="RecapReach-v0", entry_point="sb3_recap.envs.reach:RecapReachEnv", max_episode_steps=100)
register_metaworld()  # RecapMW-<task> for every Meta-World v3 task; Meta-World is imported only when one is made

# The modules' import paths before version 0.2 (a flat package), kept for one release: user code, YAML import strings
# and saved zips (which name a policy class by its module) keep working. Each is the same module object as its new home.
MOVED_MODULES = {
    "buffers": "sb3_recap.common.buffers",
    "calibration": "sb3_recap.common.calibration",
    "callbacks": "sb3_recap.common.callbacks",
    "checks": "sb3_recap.common.utils",
    "chunking": "sb3_recap.common.chunking",
    "critics": "sb3_recap.recap.critics",
    "evaluation": "sb3_recap.common.evaluation",
    "files": "sb3_recap.common.files",
    "fleet": "sb3_recap.common.fleet",
    "labeling": "sb3_recap.recap.labeling",
    "metrics": "sb3_recap.recap.metrics",
    "policies": "sb3_recap.common.policies",
    "wrappers": "sb3_recap.common.wrappers",
}
for _old, _new in MOVED_MODULES.items():
    sys.modules[f"{__name__}.{_old}"] = importlib.import_module(_new)

__all__ = [
    "RECAP",
    "HGDAgger",
    "SACfD",
    "MetaWorldExpert",
    "ReachExpert",
    "RecapReachEnv",
    "__version__",
    "make_metaworld",
]
