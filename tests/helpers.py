"""Small test doubles shared by several test modules (pytest puts tests/ on the path: ``from helpers import ...``)."""

import gymnasium as gym
import numpy as np
from stable_baselines3.common.callbacks import BaseCallback


class StopAt(BaseCallback):
    """Stops learn at ``limit`` env steps: a collection loop that ignores the budget fails the test, not hangs it."""

    def __init__(self, limit):
        super().__init__()
        self.limit = limit

    def _on_step(self) -> bool:
        return self.num_timesteps < self.limit


class StillExpert:
    """An expert of a 2-dimensional action space that never moves."""

    def predict(self, observation, deterministic=True):
        return np.zeros(2, dtype=np.float32), None


class SuccessAsString(gym.Wrapper):
    """Reports ``info["is_success"]`` as the string "True"/"False": ``bool("False")`` is True."""

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        info["is_success"] = str(info["is_success"])
        return obs, reward, terminated, truncated, info
