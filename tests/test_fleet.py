"""Fleet (sb3_recap/common/fleet.py): robots sharing few humans, requests queued by priority."""

import gymnasium as gym
import numpy as np
import pytest
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv

import sb3_recap  # noqa: F401
from sb3_recap import RECAP
from sb3_recap.common.argument_groups import group_arguments
from sb3_recap.common.fleet import Fleet
from sb3_recap.common.wrappers import InterventionWrapper
from sb3_recap.envs import ReachExpert


def robots(n, vec_env_cls=DummyVecEnv, trigger="requests", **wrapper_kwargs):
    return make_vec_env(
        "RecapReach-v0",
        n_envs=n,
        seed=0,
        vec_env_cls=vec_env_cls,
        wrapper_class=InterventionWrapper,
        wrapper_kwargs={"expert": ReachExpert(), "trigger": trigger, **wrapper_kwargs},
    )


def hold(fleet, n_steps):
    infos_per_step = []
    for _ in range(n_steps):
        _, _, _, infos = fleet.step(np.zeros((fleet.num_envs, 7), dtype=np.float32))
        infos_per_step.append(infos)
    return infos_per_step


@pytest.mark.parametrize("vec_env_cls", [DummyVecEnv, SubprocVecEnv])
def test_one_human_serves_the_most_uncertain_robot_first(vec_env_cls):
    fleet = Fleet(robots(3, vec_env_cls, response_delay=1, min_takeover_steps=2, max_takeover_steps=2), n_humans=1)
    try:
        fleet.reset()
        accepted = [fleet.env_method("request_help", "why", priority=p, indices=[i])[0] for i, p in enumerate([0.1, 0.3, 0.2])]
        assert accepted == [True, True, True] and fleet.free_humans == 0
        assert fleet.waiting_robots == [1, 2]
        # robot 0 asked first and got the only human; 1 (0.3) and 2 (0.2) wait, paused
        first = hold(fleet, 1)[0]
        assert [info["paused"] for info in first] == [True, True, True]
        assert [info["waiting_for_human"] for info in first] == [False, True, True]
        # robot 0: 1 response step (done) + 2 expert steps, then hands back; robot 1 is next, not robot 2
        steps = hold(fleet, 3)
        assert [info["intervention"] for info in steps[0]] == [True, False, False]
        assert steps[1][0]["human_released"] and steps[1][0]["intervention"]
        assert steps[2][1]["paused"] and not steps[2][1]["waiting_for_human"]  # robot 1 now has the human
        assert steps[2][2]["waiting_for_human"] and fleet.waiting_robots == [2]
        statistics = fleet.statistics()
        assert statistics["robots_per_human"] == 3 and statistics["requests"] == 3 and statistics["waiting_steps"] > 0
    finally:
        fleet.close()


def test_waiting_robots_are_listed_most_uncertain_first():
    fleet = Fleet(robots(3), n_humans=1)
    fleet.reset()
    for robot, priority in enumerate([0.5, 0.2, 0.9]):  # robot 0 gets the human; 2 asked after 1, but is more unsure
        fleet.env_method("request_help", "why", priority=priority, indices=[robot])
    assert fleet.waiting_robots == [2, 1]
    fleet.reset()
    assert fleet.waiting_robots == []


class SuccessAsString(gym.Wrapper):
    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        info["is_success"] = "False"
        return obs, reward, True, truncated, info  # every step ends the episode, "False" its success


def test_fleet_refuses_a_success_that_is_not_a_bool():
    fleet = Fleet(
        make_vec_env(
            "RecapReach-v0",
            n_envs=2,
            seed=0,
            wrapper_class=lambda env: InterventionWrapper(SuccessAsString(env), expert=ReachExpert(), trigger="requests"),
        ),
        n_humans=1,
    )
    fleet.reset()
    with pytest.raises(ValueError, match=r"info\['is_success'\] must be a bool .*got str"):
        hold(fleet, 1)


def test_as_many_humans_as_robots_nobody_waits():
    fleet = Fleet(robots(3, response_delay=1), n_humans=3)
    fleet.reset()
    for index in range(3):
        fleet.env_method("request_help", "why", priority=0.5, indices=[index])
    infos = hold(fleet, 1)[0]
    assert not any(info["waiting_for_human"] for info in infos)
    assert fleet.statistics()["waiting_steps"] == 0


def test_requests_are_not_queued_twice_and_other_methods_pass_through():
    fleet = Fleet(robots(2), n_humans=1)
    fleet.reset()
    assert fleet.env_method("request_help", "why", indices=[0]) == [True]
    assert fleet.env_method("request_help", "again", indices=[0]) == [False]
    assert fleet.statistics()["requests"] == 1
    assert fleet.env_method("set_enabled", True) == [None, None]


@pytest.mark.parametrize(
    "make, message",
    [
        (lambda: Fleet(robots(2), n_humans=0), "n_humans"),
        (lambda: Fleet(robots(2, trigger="passive"), n_humans=1), "trigger='requests'"),
        (lambda: Fleet(make_vec_env("RecapReach-v0", n_envs=2), n_humans=1), "InterventionWrapper"),
    ],
)
def test_bad_fleets(make, message):
    with pytest.raises(ValueError, match=message):
        make()


def small_recap(fleet, **kwargs):
    """RECAP with requests on a fleet, small enough to learn a few iterations in seconds."""
    return RECAP(
        "MlpPolicy",
        fleet,
        expert=ReachExpert(noise=0.5, seed=0),
        intervention="requests",
        n_steps=400,
        n_demo_episodes=2,
        batch_size=64,
        policy_epochs=None,
        pretrain_gradient_steps=10,
        policy_kwargs=dict(net_arch=[32]),
        seed=0,
        **group_arguments(
            RECAP,
            {**kwargs, "policy_gradient_steps": 10, "critic_gradient_steps": 10, "n_critics": 2, "critic_net_arch": [32]},
        ),
    )


def test_recap_learns_with_a_fleet():
    fleet = Fleet(robots(4), n_humans=1)
    model = small_recap(fleet, target_request_rate=0.2)
    model.learn(1200)
    buffer = model.episode_buffer
    assert fleet.statistics()["requests"] > 0 and buffer.help_requested.any() and buffer.paused.any()
    # paused steps are nobody's decision: never labelled, never positive
    assert np.all(model.last_labels[buffer.paused] == -1)


@pytest.mark.parametrize("act_while_waiting", [False, True])
def test_a_waiting_robot_holds_still_or_acts(act_while_waiting):
    """While no human is free the robot holds still, or (act_while_waiting) executes its own action; once a human
    comes it holds still for the response delay either way."""
    fleet = Fleet(robots(2, response_delay=2, act_while_waiting=act_while_waiting), n_humans=1)
    fleet.reset()
    fleet.env_method("request_help", "first", priority=1.0, indices=[0])
    fleet.env_method("request_help", "second", priority=0.5, indices=[1])
    robot_action = np.full((2, 7), 0.5, dtype=np.float32)
    _, _, _, infos = fleet.step(robot_action)
    waiting = infos[1]
    assert waiting["waiting_for_human"] and not waiting["attention"]
    assert waiting["paused"] is (not act_while_waiting)
    np.testing.assert_array_equal(waiting["executed_action"], robot_action[1] if act_while_waiting else np.zeros(7))
    assert infos[0]["paused"] and not infos[0]["waiting_for_human"]  # robot 0 has the human: its response delay


def test_recap_does_not_ask_again_while_its_request_waits():
    """A robot acting while it waits in the queue has asked already: RECAP sends it no second request."""

    class CountingFleet(Fleet):
        def __init__(self, *args, **kwargs):
            super().__init__(*args, **kwargs)
            self.asked_while_waiting = 0

        def env_method(self, method_name, *args, indices=None, **kwargs):
            if method_name == "request_help":
                waiting = set(self.waiting_robots)
                self.asked_while_waiting += sum(robot in waiting for robot in self._get_indices(indices))
            return super().env_method(method_name, *args, indices=indices, **kwargs)

    fleet = CountingFleet(robots(4, act_while_waiting=True), n_humans=1)
    model = small_recap(fleet, threshold=0.0)  # every robot step asks: the queue is never empty
    model.learn(800)
    assert fleet.statistics()["waiting_steps"] > 0 and fleet.statistics()["requests"] > 0
    assert fleet.asked_while_waiting == 0


@pytest.mark.parametrize(
    "fleet_kwargs, served_next, withdrawn",
    [
        ({}, [1, 2], 0),  # the priorities of the requests stand; an update changes nothing
        ({"update_priorities": True}, [2, 1], 0),  # robot 2's latest priority is now the highest
        ({"allow_withdrawal": True}, [2], 1),  # robot 1 no longer needs the human
        ({"update_priorities": True, "allow_withdrawal": True}, [2], 1),
    ],
)
def test_waiting_requests_are_re_ranked_or_withdrawn_only_when_asked(fleet_kwargs, served_next, withdrawn):
    fleet = Fleet(robots(3, act_while_waiting=True), n_humans=1, **fleet_kwargs)
    fleet.reset()
    for robot, priority in enumerate([0.9, 0.5, 0.2]):  # robot 0 gets the human; 1 waits before 2
        fleet.env_method("request_help", "why", priority=priority, indices=[robot])
    assert fleet.waiting_robots == [1, 2]
    changed = [
        fleet.env_method("update_request", 0.4, still_needed=False, indices=[1])[0],
        fleet.env_method("update_request", 3.0, still_needed=True, indices=[2])[0],
        fleet.env_method("update_request", 5.0, still_needed=True, indices=[0])[0],  # served, not waiting: ignored
    ]
    assert fleet.waiting_robots == served_next
    assert fleet.statistics()["withdrawn_requests"] == withdrawn
    assert changed[2] is False and any(changed) is bool(fleet_kwargs)
    modes = fleet.get_attr("mode")
    assert modes[1] == ("robot" if withdrawn else "waiting")  # a withdrawn robot is in control again, and may ask anew
    if withdrawn:
        assert fleet.env_method("request_help", "again", priority=2.0, indices=[1]) == [True]
        # robot 2 at 3.0 (its update) or 0.2 (its request), robot 1 asked anew at 2.0
        assert fleet.waiting_robots == ([2, 1] if "update_priorities" in fleet_kwargs else [1, 2])


def test_an_update_needs_a_finite_priority():
    fleet = Fleet(robots(2), n_humans=1, update_priorities=True)
    fleet.reset()
    with pytest.raises(ValueError, match="robot 1's updated priority must be finite, got nan"):
        fleet.env_method("update_request", float("nan"), indices=[1])


def test_the_wrapper_withdraws_only_a_waiting_request():
    env = InterventionWrapper(gym.make("RecapReach-v0"), expert=ReachExpert(), trigger="requests", response_delay=1)
    env.reset(seed=0)
    assert env.withdraw_request() is False  # nothing asked
    env.request_help("why", defer=True)
    assert env.mode == "waiting" and env.withdraw_request() is True and env.mode == "robot"
    env.request_help("why", defer=True)
    env.grant_human()
    assert env.withdraw_request() is False and env.mode == "paused"  # the human is on the way: it comes


@pytest.mark.parametrize("allow_withdrawal", [False, True])
def test_recap_tells_the_fleet_how_its_waiting_robots_stand(allow_withdrawal):
    """RECAP sends every waiting robot's latest ratio to theta each step; with withdrawal, those below theta leave."""

    class RecordingFleet(Fleet):
        def __init__(self, *args, **kwargs):
            super().__init__(*args, **kwargs)
            self.updates = []

        def update_request(self, robot, priority, still_needed=True):
            self.updates.append((robot, robot in self.waiting_robots, priority, still_needed))
            return super().update_request(robot, priority, still_needed)

    fleet = RecordingFleet(robots(4, act_while_waiting=True), n_humans=1, allow_withdrawal=allow_withdrawal)
    model = small_recap(fleet, target_request_rate=0.2)
    model.learn(1200)
    # a robot hears while its last info said it waits; one granted at the end of that step is ignored (tested above)
    assert fleet.updates and any(waiting for _, waiting, _, _ in fleet.updates)
    assert all((priority > 1) is needed for _, _, priority, needed in fleet.updates)  # novelty alone: ratio > 1 is above
    assert any(not needed for *_, needed in fleet.updates)  # some fall back below theta while they wait
    assert (fleet.statistics()["withdrawn_requests"] > 0) is allow_withdrawal
