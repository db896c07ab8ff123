"""InterventionWrapper (sb3_recap/common/wrappers.py): the passive human's state machine, with a fake env and expert."""

import warnings

import gymnasium as gym
import numpy as np
import pytest
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv

import sb3_recap  # noqa: F401
from sb3_recap.common.wrappers import InterventionWrapper, load_expert
from sb3_recap.envs import ReachExpert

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
        ({"act_while_waiting": "yes"}, "act_while_waiting must be True or False"),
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


# -- active requests (trigger="requests"): request -> pause for response_delay steps -> expert -> hand back -----------

ROBOT_ACTION = np.full(2, -0.25, dtype=np.float32)
ZEROS = np.zeros(2, dtype=np.float32)


def steps(wrapper, n_steps):
    """Step without resetting first; stops at an episode end."""
    infos = []
    for _ in range(n_steps):
        _, _, terminated, truncated, info = wrapper.step(ROBOT_ACTION)
        infos.append(info)
        if terminated or truncated:
            break
    return infos


def indices(infos, key):
    return [index for index, info in enumerate(infos) if info.get(key, False)]


def requests_wrapper(distances, episode_length=None, expert=None, **kwargs):
    env = ScriptedDistanceEnv(distances, episode_length=episode_length)
    wrapper = InterventionWrapper(env, expert or FakeExpert(), trigger="requests", **kwargs)
    return env, wrapper


def test_request_pause_takeover_hand_back():
    # distances[t] after step t (t = index + 1); the request comes after two robot steps, at 0.8
    distances = [1.0, 0.9, 0.8, 0.8, 0.8, 0.5, 0.35, 0.3, 0.3, 0.3, 0.3]
    expert = FakeExpert()
    env, wrapper = requests_wrapper(distances, expert=expert, response_delay=2, min_takeover_steps=3, max_takeover_steps=10)
    wrapper.reset(seed=0)
    infos = steps(wrapper, 2)
    assert wrapper.request_help("unsure") is True
    infos += steps(wrapper, 20)
    assert len(infos) == 10
    # indices 2, 3 paused (response delay 2); the expert takes over at 0.8 (after index 3) and acts from index 4;
    # 0.35 <= 0.4 after index 5 is only its 2nd step (< min 3), so it hands back after index 6
    assert indices(infos, "paused") == [2, 3]
    assert indices(infos, "intervention") == [4, 5, 6]
    assert indices(infos, "attention") == [2, 3, 4, 5, 6]
    assert indices(infos, "human_released") == [6]
    assert indices(infos, "help_requested") == [2]
    assert "help_reason" not in infos[3] and "help_reason" not in infos[1]
    assert "unsure" in infos[2]["help_reason"] and "at distance 0.80 m" in infos[2]["help_reason"]
    assert not any(flags(infos, "takeover"))  # "takeover" is the passive human's flag
    expected = [ROBOT_ACTION] * 2 + [ZEROS] * 2 + [EXPERT_ACTION] * 3 + [ROBOT_ACTION] * 3
    for index, action in enumerate(expected):
        np.testing.assert_array_equal(env.received_actions[index], action)
        np.testing.assert_array_equal(infos[index]["executed_action"], action)
    assert expert.calls == 3  # not asked during the pause


def test_request_max_takeover_steps_hands_back_without_recovery():
    env, wrapper = requests_wrapper([1.0] * 20, response_delay=1, min_takeover_steps=2, max_takeover_steps=4)
    wrapper.reset(seed=0)
    assert wrapper.request_help("stuck")
    infos = steps(wrapper, 10)
    assert indices(infos, "paused") == [0]
    assert indices(infos, "intervention") == [1, 2, 3, 4]
    assert indices(infos, "human_released") == [4]
    assert not any(flags(infos[5:], "attention"))


def test_request_while_asked_or_in_control_is_ignored():
    distances = [1.0] * 4 + [0.4] * 16
    _, wrapper = requests_wrapper(distances, response_delay=2, min_takeover_steps=2, max_takeover_steps=10)
    wrapper.reset(seed=0)
    assert wrapper.request_help("first") is True
    assert wrapper.request_help("again") is False  # before any step
    infos = steps(wrapper, 1)
    assert wrapper.request_help("during the pause") is False
    infos += steps(wrapper, 2)
    assert infos[-1]["intervention"]
    assert wrapper.request_help("during the takeover") is False
    infos += steps(wrapper, 5)
    # paused 0, 1; expert 2, 3 (takeover at 1.0, 0.4 <= 0.5 after its 2nd step); no extra pause or request
    assert indices(infos, "paused") == [0, 1]
    assert indices(infos, "intervention") == [2, 3]
    assert indices(infos, "help_requested") == [0]
    assert "first" in infos[0]["help_reason"]
    assert indices(infos, "human_released") == [3]
    assert wrapper.request_help("after hand back") is True  # back with the robot: a new request is accepted
    infos = steps(wrapper, 1)
    assert infos[0]["paused"] and infos[0]["help_requested"] and "after hand back" in infos[0]["help_reason"]


def test_request_ignored_while_disabled_or_under_expert_control():
    _, wrapper = requests_wrapper([1.0] * 10)
    wrapper.reset(seed=0)
    wrapper.set_enabled(False)
    assert wrapper.request_help("disabled") is False
    assert not any(flags(steps(wrapper, 3), "paused"))
    wrapper.set_enabled(True)
    wrapper.set_expert_control(True)
    assert wrapper.request_help("demonstrating") is False
    infos = steps(wrapper, 3)
    assert all(flags(infos, "intervention")) and not any(flags(infos, "paused"))


@pytest.mark.parametrize("response_delay", [1, 10])  # the episode ends inside the takeover / inside the pause
def test_episode_end_during_request_releases_and_resets(response_delay):
    _, wrapper = requests_wrapper(
        [1.0] * 10, episode_length=5, response_delay=response_delay, min_takeover_steps=5, max_takeover_steps=10
    )
    wrapper.reset(seed=0)
    assert wrapper.request_help("why")
    infos = steps(wrapper, 10)
    assert len(infos) == 5
    assert indices(infos, "human_released") == [4]  # only on the final step
    assert all(flags(infos, "attention"))
    if response_delay == 1:
        assert indices(infos, "intervention") == [1, 2, 3, 4]
    else:
        assert indices(infos, "paused") == [0, 1, 2, 3, 4]
    _, reset_info = wrapper.reset(seed=0)
    assert not reset_info["paused"] and not reset_info["intervention"] and not reset_info["attention"]
    assert not wrapper.in_takeover
    infos = steps(wrapper, 4)
    for key in ("paused", "intervention", "attention", "human_released", "help_requested"):
        assert indices(infos, key) == [], key


@pytest.mark.parametrize("steps_before_reset", [0, 1, 3])  # pending request / paused / in takeover
def test_reset_mid_request_returns_to_robot(steps_before_reset):
    env, wrapper = requests_wrapper([1.0] * 20, response_delay=2, min_takeover_steps=5, max_takeover_steps=10)
    wrapper.reset(seed=0)
    assert wrapper.request_help("why")
    before = steps(wrapper, steps_before_reset)
    if steps_before_reset == 3:
        assert before[-1]["intervention"]
    elif steps_before_reset == 1:
        assert before[-1]["paused"]
    wrapper.reset(seed=0)
    infos = steps(wrapper, 4)
    assert indices(infos, "paused") == [] and indices(infos, "intervention") == []
    assert indices(infos, "attention") == [] and indices(infos, "help_requested") == []
    for action in env.received_actions[steps_before_reset:]:
        np.testing.assert_array_equal(action, ROBOT_ACTION)
    assert wrapper.request_help("a fresh request") is True


def test_zero_response_delay_goes_straight_to_the_expert():
    distances = [1.0, 0.8, 0.6, 0.5, 0.4, 0.3, 0.3, 0.3]
    env, wrapper = requests_wrapper(distances, response_delay=0, min_takeover_steps=1, max_takeover_steps=10)
    wrapper.reset(seed=0)
    steps(wrapper, 1)
    assert wrapper.request_help("now")  # at 0.8
    infos = steps(wrapper, 6)
    # expert from the first step after the request; 0.4 <= 0.5 * 0.8 after its 3rd step -> hands back
    assert indices(infos, "paused") == []
    assert indices(infos, "intervention") == [0, 1, 2]
    assert indices(infos, "attention") == [0, 1, 2]
    assert indices(infos, "human_released") == [2]
    assert indices(infos, "help_requested") == [0] and "at distance 0.80 m" in infos[0]["help_reason"]
    np.testing.assert_array_equal(env.received_actions[1], EXPERT_ACTION)


def test_deferred_request_waits_for_grant_human():
    expert = FakeExpert()
    env, wrapper = requests_wrapper([1.0] * 20, expert=expert, response_delay=2, min_takeover_steps=2, max_takeover_steps=2)
    wrapper.reset(seed=0)
    wrapper.grant_human()  # nothing to grant: stays with the robot
    assert not wrapper.in_takeover
    assert wrapper.request_help("queued", defer=True) is True
    infos = steps(wrapper, 3)
    assert wrapper.request_help("again", defer=True) is False
    # waiting: paused, but no human attends yet (and none arrives without grant_human)
    assert flags(infos, "paused") == [True] * 3
    assert flags(infos, "attention") == [False] * 3
    assert flags(infos, "intervention") == [False] * 3
    assert indices(infos, "help_requested") == [0] and "queued" in infos[0]["help_reason"]
    wrapper.grant_human()
    infos = steps(wrapper, 6)
    assert indices(infos, "paused") == [0, 1]
    assert indices(infos, "attention") == [0, 1, 2, 3]
    assert indices(infos, "intervention") == [2, 3]
    assert indices(infos, "human_released") == [3]
    assert indices(infos, "help_requested") == []  # reported once, when the request was made
    assert expert.calls == 2
    for action in env.received_actions[:5]:
        np.testing.assert_array_equal(action, ZEROS)


def test_requests_without_a_request_nobody_attends():
    _, wrapper = requests_wrapper([1.0] * 30)  # never makes progress: a passive human would step in
    _, reset_info = wrapper.reset(seed=0)
    assert reset_info["attention"] is False
    infos = steps(wrapper, 29)
    assert len(infos) == 29
    for key in ("attention", "intervention", "paused", "takeover", "human_released", "help_requested"):
        assert indices(infos, key) == [], key


def test_custom_pause_action_is_sent_while_paused():
    pause = np.array([0.1, -0.1], dtype=np.float32)
    env, wrapper = requests_wrapper([1.0] * 10, response_delay=2, pause_action=pause)
    wrapper.reset(seed=0)
    wrapper.request_help()
    infos = steps(wrapper, 2)
    assert flags(infos, "paused") == [True, True]
    assert infos[0]["help_reason"] == "help requested at distance 1.00 m"
    for index in range(2):
        np.testing.assert_array_equal(env.received_actions[index], pause)
        np.testing.assert_array_equal(infos[index]["executed_action"], pause)


@pytest.mark.parametrize("trigger", ["passive", "requests"])
def test_note_request_is_reported_once_and_changes_nothing(trigger):
    """A dry-run request shows in the next step's info only; the robot acts, nobody comes, the passive human judges on."""
    distances = [1.0] * 30  # no progress: the passive human steps in after its patience
    noted = InterventionWrapper(ScriptedDistanceEnv(distances), FakeExpert(), trigger=trigger, patience=4)
    plain = InterventionWrapper(ScriptedDistanceEnv(distances), FakeExpert(), trigger=trigger, patience=4)
    infos, plain_infos = [], run(plain, 12)
    noted.reset(seed=0)
    for index in range(12):
        if index in (1, 2, 7):
            expected = not (trigger == "passive" and index == 7)  # at step 7 the passive human is in control
            assert noted.note_request("why" if index == 1 else "") == expected
        infos.append(noted.step(np.full(2, -0.25, dtype=np.float32))[4])
    assert [index for index, info in enumerate(infos) if info.get("dry_run_request")] == (
        [1, 2] if trigger == "passive" else [1, 2, 7]
    )
    assert infos[1]["dry_run_reason"] == "why" and infos[2]["dry_run_reason"] == "help requested"
    for key in ("intervention", "paused", "attention", "passive_would_take_over", "help_requested"):
        assert [bool(info.get(key, False)) for info in infos] == [bool(info.get(key, False)) for info in plain_infos], key
    np.testing.assert_array_equal(noted.env.received_actions, plain.env.received_actions)


def test_request_help_on_a_passive_wrapper_raises():
    wrapper = InterventionWrapper(ScriptedDistanceEnv([1.0] * 5), FakeExpert())
    wrapper.reset(seed=0)
    with pytest.raises(RuntimeError, match="requests"):
        wrapper.request_help("why")


@pytest.mark.parametrize(
    "kwargs, message",
    [
        ({"pause_action": np.zeros(3, dtype=np.float32)}, "pause_action"),
        ({"pause_action": np.zeros((1, 2), dtype=np.float32)}, "pause_action"),
        ({"response_delay": -1}, "response_delay"),
    ],
)
def test_bad_request_arguments(kwargs, message):
    with pytest.raises(ValueError, match=message):
        InterventionWrapper(ScriptedDistanceEnv([1.0] * 5), FakeExpert(), trigger="requests", **kwargs)


def test_env_method_request_pauses_only_that_env():
    def make():
        return InterventionWrapper(ScriptedDistanceEnv([1.0] * 20), FakeExpert(), trigger="requests", response_delay=2)

    env = DummyVecEnv([make, make])
    try:
        env.reset()
        assert env.env_method("request_help", "why", indices=[1]) == [True]
        actions = np.tile(ROBOT_ACTION, (2, 1))
        _, _, _, infos = env.step(actions)
        assert not infos[0]["paused"] and not infos[0]["attention"] and "help_requested" not in infos[0]
        assert infos[1]["paused"] and infos[1]["attention"] and infos[1]["help_requested"]
        assert "why" in infos[1]["help_reason"]
        np.testing.assert_array_equal(env.envs[0].unwrapped.received_actions[-1], ROBOT_ACTION)
        np.testing.assert_array_equal(env.envs[1].unwrapped.received_actions[-1], ZEROS)
        assert env.get_attr("in_takeover") == [False, True]
    finally:
        env.close()


class NoPushFlagEnv(ScriptedDistanceEnv):
    """The scripted env without the ``disturbed`` flag in its info."""

    def step(self, action):
        observation, reward, terminated, truncated, info = super().step(action)
        del info["disturbed"]
        return observation, reward, terminated, truncated, info


@pytest.mark.parametrize("env_class, warnings_expected", [(NoPushFlagEnv, 1), (ScriptedDistanceEnv, 0)])
def test_a_missing_push_flag_warns_once(env_class, warnings_expected):
    wrapper = InterventionWrapper(env_class([1.0, 0.9, 0.8, 0.7, 0.6, 0.5]), FakeExpert())
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        run(wrapper, 5)
        run(wrapper, 5)
    pushes = [warning for warning in caught if "'disturbed'" in str(warning.message)]
    assert len(pushes) == warnings_expected
