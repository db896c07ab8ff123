"""Success rate and throughput of a model on its own env (sb3_recap/common/evaluation.py)."""

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.wrappers import TimeLimit
from helpers import SuccessAsString
from stable_baselines3.common.vec_env import DummyVecEnv

import sb3_recap  # noqa: F401
from sb3_recap import RECAP
from sb3_recap.common.evaluation import episode_outcomes, evaluate_outcomes, evaluate_success_rate, throughput
from sb3_recap.envs import ReachExpert


class ExpertModel:
    """An SB3-like model acting with the scripted expert, with (optionally) an env of its own."""

    def __init__(self, env=None, noise=0.0):
        self.expert = ReachExpert(noise=noise, seed=0)
        self.env = env

    def predict(self, observation, state=None, episode_start=None, deterministic=True):
        return self.expert.predict(observation, deterministic=True)

    def get_env(self):
        return self.env


class Line(gym.Env):
    """A 1-D walk to 1.0 with no registered spec: the model's env cannot be rebuilt from an id."""

    observation_space = gym.spaces.Box(-5, 5, (1,))
    action_space = gym.spaces.Box(-1, 1, (1,))

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.x = 0.0
        return np.array([self.x], dtype=np.float32), {}

    def step(self, action):
        self.x += 0.5 * float(action[0])
        success = self.x >= 1.0
        return np.array([self.x], dtype=np.float32), 0.0, success, False, {"is_success": success}


def test_the_models_own_env_is_evaluated_with_its_kwargs():
    env = DummyVecEnv([lambda: gym.make("RecapReach-v0", success_threshold=0.5)])
    successes, lengths = evaluate_outcomes(ExpertModel(env), n_episodes=5, seed=3)
    easy = lengths.mean()
    _, default_lengths = evaluate_outcomes(ExpertModel(), "RecapReach-v0", n_episodes=5, seed=3)
    assert successes.all() and easy < default_lengths.mean()  # a 0.5 m target is reached sooner: its kwargs were used


@pytest.mark.parametrize("env, message", [(None, "no env"), (DummyVecEnv([Line]), "no registered spec")])
def test_no_env_or_no_spec_is_an_error_not_another_env(env, message):
    with pytest.raises(ValueError, match=message):
        evaluate_success_rate(ExpertModel(env), n_episodes=2)


def test_seeded_evaluations_repeat_and_differ_across_seeds():
    # a fresh model each time: its noisy expert is seeded once, at construction
    first = evaluate_outcomes(ExpertModel(noise=1.0), "RecapReach-v0", n_episodes=6, seed=11)
    again = evaluate_outcomes(ExpertModel(noise=1.0), "RecapReach-v0", n_episodes=6, seed=11)
    other = evaluate_outcomes(ExpertModel(noise=1.0), "RecapReach-v0", n_episodes=6, seed=12)
    np.testing.assert_array_equal(first[1], again[1])
    assert not np.array_equal(first[1], other[1])


def test_episode_outcomes_count_every_episode():
    env = gym.make("RecapReach-v0")
    env.reset(seed=0)
    successes, lengths = episode_outcomes(ExpertModel(), env, 4)
    assert successes.shape == lengths.shape == (4,) and successes.all() and np.all((lengths > 0) & (lengths <= 100))


def test_throughput():
    figures = throughput(np.array([True, False, True]), np.array([10, 100, 30]))
    assert figures == {
        "success_rate": pytest.approx(2 / 3),
        "mean_success_length": 20.0,
        "successes_per_1000_steps": 2000 / 140,
    }
    assert np.isnan(throughput(np.array([False]), np.array([100]))["mean_success_length"])
    with pytest.raises(ValueError, match="one length"):
        throughput(np.array([True]), np.array([1, 2]))


def test_recap_takes_the_time_limit_from_a_timelimit_wrapper_without_a_spec():
    model = RECAP("MlpPolicy", TimeLimit(Line(), max_episode_steps=37), intervention="none", n_demo_episodes=0)
    assert model.max_episode_steps == 37
    with pytest.raises(ValueError, match="no spec and no gymnasium TimeLimit"):
        RECAP("MlpPolicy", Line(), intervention="none", n_demo_episodes=0)


def test_a_success_that_is_not_a_bool_is_refused():
    """bool("False") is True: a string success would count every episode as a success."""
    env = DummyVecEnv([lambda: SuccessAsString(gym.make("RecapReach-v0"))])
    with pytest.raises(ValueError, match=r"info\['is_success'\] must be a bool .*got str"):
        episode_outcomes(ExpertModel(), env, n_episodes=2)
