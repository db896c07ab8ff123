"""common/request_replay.py and the wrapper's snapshots: a replay from a request is the episode's own continuation
with nothing honoured, and the training run does not notice it."""

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from helpers import TINY_RECAP

import sb3_recap  # noqa: F401  (registers RecapReach-v0)
from sb3_recap import RECAP
from sb3_recap.common.argument_groups import group_arguments
from sb3_recap.common.request_replay import RequestReplayCallback, request_first
from sb3_recap.common.wrappers import InterventionWrapper
from sb3_recap.envs.reach import ReachExpert


def watched(seed: int, **env_kwargs) -> InterventionWrapper:
    env = InterventionWrapper(gym.make("RecapReach-v0", **env_kwargs), expert=ReachExpert(seed=0), trigger="requests")
    env.reset(seed=seed)
    return env


def test_a_restored_episode_steps_and_is_judged_as_its_source():
    """Another env restored from a snapshot: the same observations, judgements and time limit, bit for bit."""
    source, copy = watched(0, max_episode_steps=40), watched(1, max_episode_steps=40)
    generator = np.random.default_rng(0)
    for _ in range(12):
        source.step(generator.uniform(-1, 1, 7).astype(np.float32))
    observation = copy.restore(source.snapshot())
    np.testing.assert_array_equal(observation, source._last_obs)
    for _ in range(40):
        action = generator.uniform(-1, 1, 7).astype(np.float32) * 0.05  # slow: the judgement has to fire
        expected, copied = source.step(action), copy.step(action)
        np.testing.assert_array_equal(copied[0], expected[0])
        assert copied[2:4] == expected[2:4]  # terminated, truncated: the time limit's count came along
        assert copied[4]["passive_would_take_over"] == expected[4]["passive_would_take_over"]
        if expected[2] or expected[3]:
            break
    else:
        pytest.fail("the 40-step limit did not end the episode")


def test_a_snapshot_needs_a_simulator_state():
    env = InterventionWrapper(gym.make("Pendulum-v1"), expert=ReachExpert(), trigger="requests", progress_key="distance")
    with pytest.raises(gym.error.ResetNeeded):
        env.snapshot()
    env.reset(seed=0)
    with pytest.raises(TypeError, match="get_simulation_state"):
        env.snapshot()


def model(**kwargs) -> RECAP:
    settings = {**TINY_RECAP, "n_critics": 2, "target_request_rate": 0.2, **kwargs}
    return RECAP(
        "MlpPolicy",
        "RecapReach-v0",
        expert=ReachExpert(noise=0.5, seed=0),
        intervention="requests",
        seed=0,
        **group_arguments(RECAP, settings),
    )


class SlowReplay(RequestReplayCallback):
    """The robot of the replay barely moves, so that a watching human steps in within the episode."""

    def act(self, observation):
        return np.full(7, 0.01, dtype=np.float32)


def test_a_replay_is_the_continuation_with_nothing_honoured():
    """The lead a replay finds is where the source, played on by the same actions, is first judged."""
    recap = model()
    callback = SlowReplay()
    callback.init_callback(recap)
    source = watched(3)
    for _ in range(5):
        source.step(np.full(7, 0.01, dtype=np.float32))
    lead = callback.replay(source.snapshot())
    steps, info = 0, {}
    while not info.get("passive_would_take_over"):
        _, _, terminated, truncated, info = source.step(np.full(7, 0.01, dtype=np.float32))
        steps += 1
        assert not (terminated or truncated), "the slow robot is judged within the episode"
    assert lead == steps


def test_the_replays_leave_the_run_unchanged():
    plain = model()  # built and run before the other: torch's random state is global, and the seed sets it at build
    plain.learn(800)
    replayed, callback = model(), RequestReplayCallback()
    replayed.learn(800, callback=callback)
    for name, tensor in plain.policy.state_dict().items():
        assert th.equal(tensor, replayed.policy.state_dict()[name])
    np.testing.assert_array_equal(plain.episode_buffer.help_requested, replayed.episode_buffer.help_requested)
    robot_episodes = int((replayed.episode_buffer.sources == 0).sum())
    assert len(callback.timing) == robot_episodes > 0
    asked = [row for row in callback.timing if row[0] >= 0]
    assert asked, "target_request_rate 0.2: some episodes ask"
    assert all(seen in ("online", "replay", "") for _, _, seen, _ in callback.timing)
    # a takeover seen online came before any request; one seen in a replay after the first request
    assert all(takeover > request for request, takeover, seen, _ in callback.timing if seen == "replay")
    assert all(request < 0 or takeover <= request for request, takeover, seen, _ in callback.timing if seen == "online")


def test_request_first_counts_the_episodes_where_both_happen():
    timing = [(5, 12, "replay", True), (8, 3, "online", False), (-1, 4, "online", True), (6, -1, "", True)]
    summary = request_first(timing)
    assert (
        summary["both"] == 2 and summary["request_first"] == 0.5 and summary["median_lead"] == pytest.approx(1.0)
    )  # of +7 and -5
    assert summary["episodes"] == 4 and summary["takeover_seen_in_replay"] == 1
    assert np.isnan(request_first([(-1, -1, "", False)])["request_first"])
    biased = request_first(timing, online_only=True)  # the takeover after the request is not seen: takeover first
    assert biased["both"] == 1 and biased["request_first"] == 0.0
