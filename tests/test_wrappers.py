"""InterventionWrapper (sb3_recap/wrappers.py): the passive human's state machine, with a fake env and expert."""

import gymnasium as gym
import numpy as np
import pytest
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv

import sb3_recap  # noqa: F401
from sb3_recap.envs import ReachExpert
from sb3_recap.wrappers import InterventionWrapper, load_expert

EXPERT_ACTION = np.full(2, 0.5, dtype=np.float32)


class ScriptedDistanceEnv(gym.Env):
    """An env whose distance follows a script; a push is announced at the scripted steps."""

    observation_space = gym.spaces.Box(-np.inf, np.inf, (3,), np.float64)
    action_space = gym.spaces.Box(-1.0, 1.0, (2,), np.float32)

    def __init__(self, distances, pushes=(), episode_length=None):
        self.distances = list(distances)
        self.pushes = set(pushes)
        self.episode_length = episode_length or len(self.distances) - 1
        self.received_actions = []

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.t = 0
        return np.array([0.0, self.distances[0], 0.0]), {"distance": self.distances[0]}

    def step(self, action):
        self.received_actions.append(np.array(action))
        self.t += 1
        distance = self.distances[min(self.t, len(self.distances) - 1)]
        done = self.t >= self.episode_length
        info = {"distance": distance, "is_success": False, "disturbed": self.t in self.pushes}
        return np.array([float(self.t), distance, 0.0]), -1.0, done, False, info


class FakeExpert:
    def __init__(self, action=EXPERT_ACTION):
        self.action = action
        self.calls = 0

    def predict(self, observation, state=None, episode_start=None, deterministic=True):
        self.calls += 1
        return self.action, None


def run(wrapper, n_steps):
    wrapper.reset(seed=0)
    robot_action = np.full(2, -0.25, dtype=np.float32)
    infos = []
    for _ in range(n_steps):
        _, _, terminated, truncated, info = wrapper.step(robot_action)
        infos.append(info)
        if terminated or truncated:
            break
    return infos


def flags(infos, key):
    return [bool(info[key]) for info in infos]


def segment_lengths(mask):
    """Lengths of the runs of True in a list of booleans."""
    lengths, current = [], 0
    for value in [*mask, False]:
        if value:
            current += 1
        elif current:
            lengths.append(current)
            current = 0
    return lengths


def test_no_takeover_while_progressing():
    env = ScriptedDistanceEnv(np.linspace(1.0, 0.1, 30))
    infos = run(InterventionWrapper(env, FakeExpert(), patience=5), 29)
    assert not any(flags(infos, "intervention"))
    assert all(flags(infos, "attention"))  # passive: a human watches every step
    np.testing.assert_array_equal(env.received_actions[0], np.full(2, -0.25))


def test_stall_triggers_takeover_then_hand_back():
    # progress for 3 steps, then stuck at 0.7 (the robot makes no progress), then the expert halves the distance
    distances = [1.0, 0.9, 0.8, 0.7] + [0.7] * 6 + [0.6, 0.5, 0.4, 0.3, 0.2, 0.2, 0.2, 0.2, 0.2, 0.2]
    env = ScriptedDistanceEnv(distances)
    expert = FakeExpert()
    wrapper = InterventionWrapper(env, expert, patience=4, min_takeover_steps=3, max_takeover_steps=10)
    infos = run(wrapper, len(distances) - 1)
    interventions = flags(infos, "intervention")
    takeovers = flags(infos, "takeover")
    # stalled after step 3: steps 4..7 make no progress -> takeover decided after step 7, expert acts from step 8
    first = interventions.index(True)
    assert takeovers.index(True) == first - 1 == 6
    # hands back once the distance is at most half of 0.7 after at least 3 expert steps: the step that reaches 0.3
    first_length = segment_lengths(interventions)[0]
    last = first + first_length - 1
    assert first_length >= 3 and distances[last + 1] == 0.3
    for index, info in enumerate(infos):
        expected = EXPERT_ACTION if interventions[index] else np.full(2, -0.25)
        np.testing.assert_array_equal(info["executed_action"], expected)
        np.testing.assert_array_equal(env.received_actions[index], expected)
    assert expert.calls == sum(interventions)


def test_push_that_sends_the_robot_away_triggers_takeover():
    distances = [1.0, 0.8, 0.6, 0.5, 0.58, 0.66, 0.7, 0.5, 0.3, 0.2]
    env = ScriptedDistanceEnv(distances, pushes={3})
    infos = run(InterventionWrapper(env, FakeExpert(), patience=50, drift_tolerance=0.1), 9)
    # distance at the push 0.5; 0.66 > 0.5 + 0.1 after step 5 -> the expert acts from step 6 (index 5)
    assert flags(infos, "takeover").index(True) == 4
    assert flags(infos, "intervention").index(True) == 5


def test_max_takeover_steps_hands_back_even_without_recovery():
    distances = [1.0] * 40
    env = ScriptedDistanceEnv(distances)
    infos = run(InterventionWrapper(env, FakeExpert(), patience=3, min_takeover_steps=2, max_takeover_steps=4), 39)
    lengths = segment_lengths(flags(infos, "intervention"))
    assert len(lengths) >= 2
    assert all(length == 4 for length in lengths[:-1])


def test_episode_end_and_reset_mid_takeover_start_fresh():
    env = ScriptedDistanceEnv([1.0] * 12, episode_length=8)
    wrapper = InterventionWrapper(env, FakeExpert(), patience=3, min_takeover_steps=5, max_takeover_steps=10)
    infos = run(wrapper, 20)
    assert len(infos) == 8 and infos[-1]["intervention"]  # the episode ended inside a takeover
    infos = run(wrapper, 3)  # run() resets first
    assert not any(flags(infos, "intervention"))


def test_expert_control_and_disabled_judgement():
    env = ScriptedDistanceEnv([1.0] * 12)
    wrapper = InterventionWrapper(env, FakeExpert(), patience=2)
    wrapper.set_expert_control(True)
    assert all(flags(run(wrapper, 5), "intervention"))
    wrapper.set_expert_control(False)
    wrapper.set_enabled(False)
    infos = run(wrapper, 10)
    assert not any(flags(infos, "intervention")) and not any(flags(infos, "attention"))


@pytest.mark.parametrize(
    "bad_action, error",
    [(np.zeros(3, dtype=np.float32), ValueError), (np.array([np.nan, 0.0], dtype=np.float32), ValueError)],
)
def test_expert_with_bad_actions_raises(bad_action, error):
    wrapper = InterventionWrapper(ScriptedDistanceEnv([1.0] * 5), FakeExpert(bad_action))
    wrapper.set_expert_control(True)
    wrapper.reset(seed=0)
    with pytest.raises(error, match="expert"):
        wrapper.step(np.zeros(2, dtype=np.float32))


def test_expert_that_raises_is_named():
    class Broken:
        def predict(self, observation, deterministic=True):
            raise RuntimeError("robot arm unplugged")

    wrapper = InterventionWrapper(ScriptedDistanceEnv([1.0] * 5), Broken())
    wrapper.set_expert_control(True)
    wrapper.reset(seed=0)
    with pytest.raises(RuntimeError, match="Broken failed.*unplugged"):
        wrapper.step(np.zeros(2, dtype=np.float32))


@pytest.mark.parametrize(
    "kwargs, message",
    [
        ({"trigger": "telepathy"}, "trigger"),
        ({"min_takeover_steps": 5, "max_takeover_steps": 2}, "takeover"),
        ({"patience": 0}, "patience"),
        ({"expert": None}, "expert"),
        ({"expert": object()}, "predict"),
        ({"expert": "sb3_recap.envs:NoSuchExpert"}, "cannot import"),
        ({"expert": "not-an-import-string"}, "import string"),
    ],
)
def test_bad_arguments(kwargs, message):
    arguments = {"expert": FakeExpert(), **kwargs}
    with pytest.raises(ValueError, match=message):
        InterventionWrapper(ScriptedDistanceEnv([1.0] * 5), **arguments)


def test_env_without_distance_is_reported():
    class NoDistance(ScriptedDistanceEnv):
        def step(self, action):
            obs, reward, terminated, truncated, info = super().step(action)
            del info["distance"]
            return obs, reward, terminated, truncated, info

    wrapper = InterventionWrapper(NoDistance([1.0] * 5), FakeExpert())
    wrapper.reset(seed=0)
    with pytest.raises(KeyError, match="distance"):
        wrapper.step(np.zeros(2, dtype=np.float32))


def test_load_expert_from_import_string():
    expert = load_expert("sb3_recap.envs:ReachExpert", {"noise": 0.5})
    assert isinstance(expert, ReachExpert) and expert.noise == 0.5


@pytest.mark.parametrize("vec_env_cls", [DummyVecEnv, SubprocVecEnv])
def test_wrapper_in_vec_envs(vec_env_cls):
    env = make_vec_env(
        "RecapReach-v0",
        n_envs=2,
        seed=0,
        vec_env_cls=vec_env_cls,
        wrapper_class=InterventionWrapper,
        wrapper_kwargs={"expert": "sb3_recap.envs:ReachExpert"},
    )
    try:
        assert env.env_is_wrapped(InterventionWrapper) == [True, True]
        env.env_method("set_expert_control", True)
        env.reset()
        _, _, _, infos = env.step(np.zeros((2, 7), dtype=np.float32))
        assert all(info["intervention"] for info in infos)
        assert not np.allclose(infos[0]["executed_action"], 0.0)
    finally:
        env.close()
