"""A sweep of bad inputs: each gives a clear error naming what is wrong (or a documented behaviour), never a silent
wrong label."""

import gymnasium as gym
import numpy as np
import pytest

import sb3_recap  # noqa: F401
from sb3_recap import RECAP
from sb3_recap.common.calibration import threshold_for_request_rate
from sb3_recap.envs import ReachExpert
from sb3_recap.recap.critics import ValueEnsemble

SMALL = {
    "n_steps": 100,
    "n_demo_episodes": 1,
    "pretrain_gradient_steps": 2,
    "policy_gradient_steps": 2,
    "policy_epochs": None,
    "critic_gradient_steps": 2,
    "batch_size": 16,
}


class CorruptObservation(gym.Wrapper):
    """Returns ``value`` in one observation entry from step ``at`` on."""

    def __init__(self, env, value, at=5):
        super().__init__(env)
        self.value, self.at, self.steps = value, at, 0

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        self.steps += 1
        if self.steps >= self.at:
            obs = obs.copy()
            obs[3] = self.value
        return obs, reward, terminated, truncated, info


class NoSuccessKey(gym.Wrapper):
    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        info.pop("is_success", None)
        return obs, reward, terminated, truncated, info


class SuccessAs(gym.Wrapper):
    """Reports ``info["is_success"]`` as ``value`` (an env that says "False" or 0.1 where it means a bool)."""

    def __init__(self, env, value):
        super().__init__(env)
        self.value = value

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        info["is_success"] = self.value
        return obs, reward, terminated, truncated, info


class EndsAtStep5WithTruncatedZero(gym.Wrapper):
    """Terminates at step 5 with ``truncated=0``: SB3's VecEnv then passes the 0 on as ``TimeLimit.truncated``."""

    def reset(self, **kwargs):
        self.steps = 0
        return self.env.reset(**kwargs)

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        self.steps += 1
        return obs, reward, self.steps >= 5, 0, info


class BadExpert:
    def __init__(self, mode):
        self.mode = mode

    def predict(self, observation, deterministic=True):
        if self.mode == "raises":
            raise ZeroDivisionError("division by zero in the controller")
        if self.mode == "nan":
            return np.full(7, np.nan, dtype=np.float32), None
        if self.mode == "inf":
            return np.full(7, np.inf, dtype=np.float32), None
        return np.zeros(6, dtype=np.float32), None  # wrong shape


@pytest.mark.parametrize("value", [np.nan, np.inf, -np.inf])
def test_non_finite_observation_from_the_env(value):
    env = CorruptObservation(gym.make("RecapReach-v0"), value)
    model = RECAP("MlpPolicy", env, expert=None, seed=0, **SMALL)
    with pytest.raises(ValueError, match="non-finite observation"):
        model.learn(200)
    assert model.episode_buffer.n_steps == 0  # nothing corrupt was stored


def test_env_without_is_success():
    model = RECAP("MlpPolicy", NoSuccessKey(gym.make("RecapReach-v0")), expert=None, seed=0, **SMALL)
    with pytest.raises(ValueError, match=r"info\['is_success'\]"):
        model.learn(300)


@pytest.mark.parametrize("value", ["False", "True", 0.1, 1, 0, None, np.float64(1.0), np.array(True)])
def test_a_success_that_is_not_a_bool_is_refused(value):
    model = RECAP("MlpPolicy", SuccessAs(gym.make("RecapReach-v0"), value), expert=None, seed=0, **SMALL)
    with pytest.raises(ValueError, match=rf"info\['is_success'\] must be a bool .*got {type(value).__name__}"):
        model.learn(300)
    assert model.episode_buffer.n_episodes == 0  # refused at the first episode end: nothing stored as a success
    assert not model.ep_success_buffer  # nor kept for rollout/success_rate


@pytest.mark.parametrize("value", [True, False, np.bool_(True), np.bool_(False)])
def test_bool_and_numpy_bool_successes_are_stored(value):
    model = RECAP("MlpPolicy", SuccessAs(gym.make("RecapReach-v0"), value), expert=None, seed=0, **SMALL)
    model.learn(200)
    assert model.episode_buffer.n_episodes >= 1 and model.episode_buffer.successes.all() == bool(value)
    assert model.episode_buffer.successes.any() == bool(value)


def test_a_truncated_flag_that_is_not_a_bool_is_refused():
    model = RECAP("MlpPolicy", EndsAtStep5WithTruncatedZero(gym.make("RecapReach-v0")), expert=None, seed=0, **SMALL)
    with pytest.raises(ValueError, match=r"info\['TimeLimit.truncated'\].* must be a bool .*got int 0"):
        model.learn(100)
    assert model.episode_buffer.n_episodes == 0


@pytest.mark.parametrize(
    ("mode", "error", "message"),
    [
        ("raises", RuntimeError, "expert BadExpert failed.*division by zero"),
        ("nan", ValueError, "non-finite action"),
        ("inf", ValueError, "non-finite action"),
        ("shape", ValueError, r"shape \(6,\), expected \(7,\)"),
    ],
)
@pytest.mark.parametrize("where", ["demonstrations", "corrections"])
def test_bad_expert(mode, error, message, where):
    demos = 1 if where == "demonstrations" else 0
    params = {**SMALL, "n_demo_episodes": demos}
    model = RECAP("MlpPolicy", "RecapReach-v0", expert=BadExpert(mode), intervention="passive", seed=0, **params)
    with pytest.raises(error, match=message):
        model.learn(2000)


def test_train_on_an_empty_buffer():
    model = RECAP("MlpPolicy", "RecapReach-v0", expert=None, seed=0, **SMALL)
    with pytest.raises(RuntimeError, match="episode buffer is empty"):
        model.train()


# Zero-length episodes and NaN rewards/observations/actions offered to the buffer: tests/test_buffers.py
# (test_add_rejects_zero_length_episode, test_add_rejects_non_finite).


@pytest.mark.parametrize("shape", [(5, 23), (5, 25), (24, 5, 1), ()])
def test_value_ensemble_wrong_observation_dimension(shape):
    ensemble = ValueEnsemble(observation_dim=24, n_critics=2)
    with pytest.raises(ValueError, match=r"shape \(n, 24\)"):
        ensemble.values(np.zeros(shape, dtype=np.float32))


def test_value_ensemble_wrong_dimension_through_the_model():
    model = RECAP("MlpPolicy", "RecapReach-v0", expert=None, seed=0, **SMALL)
    with pytest.raises(ValueError, match=r"shape \(n, 24\)"):
        model.values(np.zeros((3, 10), dtype=np.float32))


def test_total_timesteps_zero_collects_nothing():
    model = RECAP("MlpPolicy", "RecapReach-v0", expert=ReachExpert(), seed=0, **SMALL)
    model.learn(0)
    assert model.num_timesteps == 0 and model.episode_buffer.n_steps == 0 and not model.demonstrations_collected


@pytest.mark.parametrize("total_timesteps", [-1, 1.5, "100", None])
def test_bad_total_timesteps(total_timesteps):
    model = RECAP("MlpPolicy", "RecapReach-v0", expert=None, seed=0, **SMALL)
    with pytest.raises(ValueError, match="total_timesteps must be an integer >= 0"):
        model.learn(total_timesteps)


@pytest.mark.parametrize("name", ["target_request_rate", "target_false_negative_rate"])
@pytest.mark.parametrize("value", [0.0, 1.0, -0.1, 1.5, float("nan")])
def test_target_rates_outside_the_open_interval(name, value):
    with pytest.raises(ValueError, match=name):
        RECAP("MlpPolicy", "RecapReach-v0", expert=ReachExpert(), intervention="requests", **{name: value})


@pytest.mark.parametrize("rate", [0.0, 1.0, -0.5, 2.0])
def test_calibration_rejects_degenerate_rates(rate):
    with pytest.raises(ValueError):
        threshold_for_request_rate(np.linspace(0, 1, 50), rate)


@pytest.mark.parametrize("name", ["policy_epochs", "final_policy_epochs"])
@pytest.mark.parametrize("value", [0, -1, float("nan"), float("inf"), True, np.bool_(True), "20", np.int64(0)])
def test_bad_epoch_counts(name, value):
    with pytest.raises(ValueError, match=rf"{name} must be None or a finite number > 0, got"):
        RECAP("MlpPolicy", "RecapReach-v0", expert=None, seed=0, **{**SMALL, name: value})


@pytest.mark.parametrize("value", [20, 2.5, np.int64(20), np.float32(2.5), None])
def test_epoch_counts_from_numpy_are_taken(value):
    """A count read from a numpy array (a search's grid) is a number like any other."""
    model = RECAP("MlpPolicy", "RecapReach-v0", expert=None, seed=0, **{**SMALL, "final_policy_epochs": value})
    assert model.final_policy_epochs == value
