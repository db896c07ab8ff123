"""SACfD: SAC from demonstrations with the same human (passive or on request), RECAP's RL peer."""

from sb3_recap.sacfd.sacfd import SACfD

__all__ = ["SACfD"]
