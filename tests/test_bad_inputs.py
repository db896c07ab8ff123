"""A sweep of bad inputs: each gives a clear error naming what is wrong (or a documented behaviour), never a silent
wrong label."""

import io
import zipfile

import gymnasium as gym
import numpy as np
import pytest

import sb3_recap  # noqa: F401
from sb3_recap import RECAP
from sb3_recap.common.argument_groups import group_arguments
from sb3_recap.common.buffers import EpisodeBuffer
from sb3_recap.common.calibration import threshold_for_request_rate
from sb3_recap.envs import ReachExpert
from sb3_recap.recap.critics import ValueEnsemble

SMALL = {
    "n_steps": 100,
    "n_demo_episodes": 1,
    "pretrain_gradient_steps": 2,
    "policy_gradient_steps": 2,
    "policy_epochs": None,
    "final_policy_epochs": None,  # RECAP's 80-epoch last fit would be most of a tiny run's time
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
    model = RECAP("MlpPolicy", env, expert=None, seed=0, **group_arguments(RECAP, SMALL))
    with pytest.raises(ValueError, match="non-finite observation"):
        model.learn(200)
    assert model.episode_buffer.n_steps == 0  # nothing corrupt was stored


def test_env_without_is_success():
    model = RECAP("MlpPolicy", NoSuccessKey(gym.make("RecapReach-v0")), expert=None, seed=0, **group_arguments(RECAP, SMALL))
    with pytest.raises(ValueError, match=r"info\['is_success'\]"):
        model.learn(300)


@pytest.mark.parametrize("value", ["False", "True", 0.1, 1, 0, None, np.float64(1.0), np.array(True)])
def test_a_success_that_is_not_a_bool_is_refused(value):
    model = RECAP(
        "MlpPolicy", SuccessAs(gym.make("RecapReach-v0"), value), expert=None, seed=0, **group_arguments(RECAP, SMALL)
    )
    with pytest.raises(ValueError, match=rf"info\['is_success'\] must be a bool .*got {type(value).__name__}"):
        model.learn(300)
    assert model.episode_buffer.n_episodes == 0  # refused at the first episode end: nothing stored as a success
    assert not model.ep_success_buffer  # nor kept for rollout/success_rate


@pytest.mark.parametrize("value", [True, False, np.bool_(True), np.bool_(False)])
def test_bool_and_numpy_bool_successes_are_stored(value):
    model = RECAP(
        "MlpPolicy", SuccessAs(gym.make("RecapReach-v0"), value), expert=None, seed=0, **group_arguments(RECAP, SMALL)
    )
    model.learn(200)
    assert model.episode_buffer.n_episodes >= 1 and model.episode_buffer.successes.all() == bool(value)
    assert model.episode_buffer.successes.any() == bool(value)


def test_a_truncated_flag_that_is_not_a_bool_is_refused():
    model = RECAP(
        "MlpPolicy",
        EndsAtStep5WithTruncatedZero(gym.make("RecapReach-v0")),
        expert=None,
        seed=0,
        **group_arguments(RECAP, SMALL),
    )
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
    model = RECAP(
        "MlpPolicy", "RecapReach-v0", expert=BadExpert(mode), intervention="passive", seed=0, **group_arguments(RECAP, params)
    )
    with pytest.raises(error, match=message):
        model.learn(2000)


def test_train_on_an_empty_buffer():
    model = RECAP("MlpPolicy", "RecapReach-v0", expert=None, seed=0, **group_arguments(RECAP, SMALL))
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
    model = RECAP("MlpPolicy", "RecapReach-v0", expert=None, seed=0, **group_arguments(RECAP, SMALL))
    with pytest.raises(ValueError, match=r"shape \(n, 24\)"):
        model.values(np.zeros((3, 10), dtype=np.float32))


def test_total_timesteps_zero_collects_nothing():
    model = RECAP("MlpPolicy", "RecapReach-v0", expert=ReachExpert(), seed=0, **group_arguments(RECAP, SMALL))
    model.learn(0)
    assert model.num_timesteps == 0 and model.episode_buffer.n_steps == 0 and not model.demonstrations_collected


@pytest.mark.parametrize("total_timesteps", [-1, 1.5, "100", None])
def test_bad_total_timesteps(total_timesteps):
    model = RECAP("MlpPolicy", "RecapReach-v0", expert=None, seed=0, **group_arguments(RECAP, SMALL))
    with pytest.raises(ValueError, match="total_timesteps must be an integer >= 0"):
        model.learn(total_timesteps)


@pytest.mark.parametrize("name", ["target_request_rate", "target_false_negative_rate"])
@pytest.mark.parametrize("value", [0.0, 1.0, -0.1, 1.5, float("nan")])
def test_target_rates_outside_the_open_interval(name, value):
    with pytest.raises(ValueError, match=name):
        RECAP(
            "MlpPolicy",
            "RecapReach-v0",
            expert=ReachExpert(),
            intervention="requests",
            **group_arguments(RECAP, {name: value}),
        )


@pytest.mark.parametrize("rate", [0.0, 1.0, -0.5, 2.0])
def test_calibration_rejects_degenerate_rates(rate):
    with pytest.raises(ValueError):
        threshold_for_request_rate(np.linspace(0, 1, 50), rate)


@pytest.mark.parametrize("name", ["policy_epochs", "final_policy_epochs"])
@pytest.mark.parametrize("value", [0, -1, float("nan"), float("inf"), True, np.bool_(True), "20", np.int64(0)])
def test_bad_epoch_counts(name, value):
    with pytest.raises(ValueError, match=rf"{name} must be None or a finite number > 0, got"):
        RECAP("MlpPolicy", "RecapReach-v0", expert=None, seed=0, **group_arguments(RECAP, {**SMALL, name: value}))


@pytest.mark.parametrize("value", [20, 2.5, np.int64(20), np.float32(2.5), None])
def test_epoch_counts_from_numpy_are_taken(value):
    """A count read from a numpy array (a search's grid) is a number like any other."""
    model = RECAP(
        "MlpPolicy", "RecapReach-v0", expert=None, seed=0, **group_arguments(RECAP, {**SMALL, "final_policy_epochs": value})
    )
    assert model.final_policy_epochs == value


# -- hostile inputs, round three (issue 40): each row's input, and the error that names it -------------------------


class Float64Observations(gym.ObservationWrapper):
    """Declares and returns float64 observations, ``value`` in one entry from the first step on (1e300 is finite)."""

    def __init__(self, env, value):
        super().__init__(env)
        self.value = value
        space = env.observation_space
        self.observation_space = gym.spaces.Box(-np.inf, np.inf, shape=space.shape, dtype=np.float64)

    def observation(self, observation):
        return observation.astype(np.float64)

    def step(self, action):
        obs, reward, terminated, truncated, info = super().step(action)
        obs[3] = self.value
        return obs, reward, terminated, truncated, info


@pytest.mark.parametrize("value", [1e300, -1e39])
def test_an_observation_beyond_float32_is_named_as_the_observation(value):
    model = RECAP(
        "MlpPolicy",
        Float64Observations(gym.make("RecapReach-v0"), value),
        expert=None,
        seed=0,
        **group_arguments(RECAP, SMALL),
    )
    with pytest.raises(ValueError, match="non-finite observation.*float32"):
        model.learn(200)
    assert model.episode_buffer.n_steps == 0


@pytest.mark.parametrize("signal_name", ["novelty", "either"])
@pytest.mark.parametrize("setting", [{"intervention": "requests"}, {"intervention": "passive", "dry_run_requests": True}])
def test_requests_on_disagreement_need_two_members(signal_name, setting):
    with pytest.raises(ValueError, match=r"n_critics >= 2, got n_critics=1"):
        RECAP(
            "MlpPolicy",
            "RecapReach-v0",
            expert=ReachExpert(),
            **group_arguments(RECAP, {**setting, "n_critics": 1, "request_on": signal_name}),
        )


@pytest.mark.parametrize("signal_name", ["risk", "progress"])
def test_requests_on_a_single_members_signals_are_allowed(signal_name):
    RECAP(
        "MlpPolicy",
        "RecapReach-v0",
        expert=ReachExpert(),
        intervention="requests",
        critic_kwargs=dict(n_critics=1),
        request_kwargs=dict(request_on=signal_name),
    )


@pytest.mark.parametrize(
    "name, value",
    [
        ("guidance", np.inf),
        ("guidance", float("nan")),
        ("guidance", "2"),
        ("guidance", True),
        ("collection_guidance", np.inf),
        ("positive_fraction", "0.4"),
        ("indicator_dropout", "0.2"),
        ("failure_cost", "100"),
        ("critic_learning_rate", "3e-4"),
        ("critic_learning_rate", 0.0),
        ("learning_rate", "7e-4"),
        ("policy_ema_decay", "0.99"),
        ("temporal_ensemble_decay", "0.01"),
        ("critic_prior_scale", "1"),
        ("human_weight", "2"),
        ("threshold", "0.1"),
        ("risk_threshold", True),
        ("n_bins", 1),
        ("critic_net_arch", [0]),
        ("critic_net_arch", [-4]),
        ("critic_net_arch", "64"),
        ("critic_net_arch", [64.0]),
    ],
)
def test_a_hyperparameter_of_the_wrong_type_or_range_is_named(name, value):
    with pytest.raises(ValueError, match=rf"\b{name}\b"):
        RECAP("MlpPolicy", "RecapReach-v0", expert=None, **group_arguments(RECAP, {name: value}))


@pytest.mark.parametrize("net_arch", [[0], [64, 0], [-1], "64", [True]])
def test_a_policy_net_arch_without_units_is_named(net_arch):
    with pytest.raises(ValueError, match="net_arch"):
        RECAP("MlpPolicy", "RecapReach-v0", expert=None, policy_kwargs={"net_arch": net_arch})


def rewrite_npz(path, **replaced):
    with np.load(path, allow_pickle=False) as archive:
        contents = {name: archive[name] for name in archive.files}
    contents.update(replaced)
    with open(path, "wb") as file:
        np.savez(file, **contents)


@pytest.mark.parametrize("field, value", [("observations", 1e300), ("actions", -1e39)])
def test_an_episode_file_value_beyond_float32_is_named_at_load(tmp_path, field, value):
    model = RECAP("MlpPolicy", "RecapReach-v0", expert=ReachExpert(), seed=0, **group_arguments(RECAP, SMALL))
    model.learn(150)
    path = model.save_episode_buffer(tmp_path / "episodes.npz")
    array = getattr(model.episode_buffer, field).astype(np.float64)
    array[2, 0] = value
    rewrite_npz(path, **{field: array})
    with pytest.raises(ValueError, match=rf"episodes\.npz.*field '{field}' holds NaN or inf at step 2"):
        EpisodeBuffer.load(path)


def test_an_episode_file_header_claiming_terabytes_is_named_before_allocating(tmp_path):
    model = RECAP("MlpPolicy", "RecapReach-v0", expert=ReachExpert(), seed=0, **group_arguments(RECAP, SMALL))
    model.learn(150)
    path = model.save_episode_buffer(tmp_path / "episodes.npz")
    header = io.BytesIO()
    np.lib.format.write_array_header_1_0(header, {"descr": "<f4", "fortran_order": False, "shape": (10**12, 24)})
    with np.load(path, allow_pickle=False) as archive:
        contents = {name: archive[name] for name in archive.files if name != "observations"}
    with zipfile.ZipFile(path, "w") as archive:
        for name, array in contents.items():
            member = io.BytesIO()
            np.lib.format.write_array(member, array, allow_pickle=False)
            archive.writestr(f"{name}.npy", member.getvalue())
        archive.writestr("observations.npy", b"\x93NUMPY\x01\x00" + header.getvalue()[8:] + b"\x00" * 64)
    with pytest.raises(ValueError, match=r"episodes\.npz.*field 'observations' declares shape \(1000000000000, 24\)"):
        EpisodeBuffer.load(path)
