"""Small test doubles shared by several test modules (pytest puts tests/ on the path: ``from helpers import ...``)."""

import gymnasium as gym
import numpy as np
from stable_baselines3.common.callbacks import BaseCallback

from sb3_recap.common.buffers import Episode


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


# a RECAP run of a few hundred steps: every part runs, nothing is learnt (tests of mechanics, not of learning)
TINY_RECAP = dict(
    n_steps=200,
    n_demo_episodes=2,
    pretrain_gradient_steps=5,
    policy_gradient_steps=5,
    policy_epochs=None,
    final_policy_epochs=None,  # RECAP's 80-epoch last fit would be most of a tiny run's time
    critic_gradient_steps=5,
    batch_size=32,
)


def assert_steps_as(venv, reference, steps: int, seed: int = 0) -> int:
    """
    Step ``venv`` and ``reference`` (VecEnvs of the same envs, reset alike) with the same random actions: the same
    observations, rewards, dones, info keys and terminal observations at every step.

    :return: the episodes that ended (so a caller can check the automatic reset was exercised).
    """
    generator = np.random.default_rng(seed)
    ended = 0
    for _ in range(steps):
        actions = generator.uniform(-1, 1, size=(venv.num_envs, *venv.action_space.shape)).astype(np.float32)
        observations, rewards, dones, infos = venv.step(actions)
        expected = reference.step(actions)
        np.testing.assert_array_equal(observations, expected[0])
        np.testing.assert_array_equal(rewards, expected[1])
        np.testing.assert_array_equal(dones, expected[2])
        for info, other in zip(infos, expected[3], strict=True):
            assert info.keys() == other.keys()
            if "terminal_observation" in info:
                np.testing.assert_array_equal(info["terminal_observation"], other["terminal_observation"])
                assert info["TimeLimit.truncated"] == other["TimeLimit.truncated"]
        ended += int(dones.sum())
    return ended


def robot_episode(observations: np.ndarray, success: bool, action_dim: int = 7, **fields) -> Episode:
    """
    An episode the robot ran alone (no human, no request) with these observations: a success, or a time-out.

    :param fields: any other :class:`Episode` field (``source``, ``iteration``), or one of these to replace
        (``interventions``, ``lapses``).
    """
    length = len(observations)
    alone = dict(
        actions=np.zeros((length, action_dim)),
        rewards=-np.ones(length),
        interventions=np.zeros(length, dtype=bool),
        attention=np.zeros(length, dtype=bool),
        help_requested=np.zeros(length, dtype=bool),
        distances=np.ones(length),
        truncated=not success,
    )
    return Episode(observations=observations, success=success, **{**alone, **fields})
