"""Callbacks (sb3_recap/common/callbacks.py): the human's effort counted from the infos, and learning curves."""

import numpy as np
import pytest
from helpers import TINY_RECAP
from stable_baselines3 import PPO
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.logger import Logger
from stable_baselines3.common.vec_env import VecNormalize

import sb3_recap  # noqa: F401  (registers RecapReach-v0)
from sb3_recap import RECAP
from sb3_recap.common.argument_groups import group_arguments
from sb3_recap.common.buffers import SOURCE_DEMONSTRATION, SOURCE_ROLLOUT
from sb3_recap.common.callbacks import HumanEffortCallback, LearningCurveCallback
from sb3_recap.common.wrappers import InterventionWrapper
from sb3_recap.envs import ReachExpert
from sb3_recap.sacfd import SACfD

# -- HumanEffortCallback driven by hand-made infos --------------------------------------------------------------------


def attached(callback, n_envs=1):
    """The callback, initialised on a small model with ``n_envs`` envs and a logger that writes nothing."""
    model = PPO("MlpPolicy", make_vec_env("Pendulum-v1", n_envs=n_envs), n_steps=16, batch_size=16)
    model.set_logger(Logger(folder=None, output_formats=[]))
    callback.init_callback(model)
    return callback


def step(intervention=False, attention=True, done=False, **flags):
    """One env's (info, done) as the InterventionWrapper would give it."""
    return {"intervention": intervention, "attention": attention, **flags}, done


def feed(callback, steps, demonstration=False):
    """Feed single-env steps (or tuples of per-env steps) to the callback, one on_step each."""
    for entry in steps:
        per_env = entry if isinstance(entry, list) else [entry]
        infos = [info for info, _ in per_env]
        dones = np.array([done for _, done in per_env])
        callback.update_locals({"infos": infos, "dones": dones, "demonstration": demonstration})
        assert callback.on_step()


ROBOT, EXPERT = step(), step(intervention=True)

# a demonstration episode of three steps, then two robot episodes
DEMONSTRATION = [step(attention=False), step(), step(done=True, is_success=True)]
EPISODE_1 = [
    ROBOT,
    step(passive_would_take_over=True),  # the human would act from the next step (position 2)
    EXPERT,
    EXPERT,
    ROBOT,
    EXPERT,
    step(intervention=True, done=True, is_success=True),
]
EPISODE_2 = [
    EXPERT,  # a new segment: the one that ended episode 1 does not continue
    step(attention=False, paused=True, help_requested=True),  # first request at position 1
    step(attention=False, paused=True, help_requested=True, passive_would_take_over=True),
    step(attention=False, done=True),
]


@pytest.mark.parametrize("value", ["False", 0.1, 1, np.float64(1.0)])
def test_human_effort_refuses_a_success_that_is_not_a_bool(value):
    callback = attached(HumanEffortCallback())
    with pytest.raises(ValueError, match=rf"info\['is_success'\] must be a bool .*got {type(value).__name__}"):
        feed(callback, [ROBOT, step(done=True, is_success=value)])


def test_human_effort_counts_exactly():
    callback = attached(HumanEffortCallback(log=False))
    feed(callback, DEMONSTRATION, demonstration=True)
    feed(callback, EPISODE_1 + EPISODE_2)
    assert callback.env_steps == 3 + 7 + 4
    assert callback.demonstration_steps == 3 and callback.demonstration_episodes == 1
    assert callback.expert_steps == 3 + 5  # demonstration steps are expert steps whatever the info says
    assert callback.attention_steps == 3 + 7 + 1
    assert callback.interventions == 3  # steps 2-3 and 5-6 of episode 1, step 0 of episode 2
    assert callback.robot_steps == 11 and callback.paused_steps == 2 and callback.requests == 2
    assert callback.robot_episodes == 2 and callback.robot_successes == 1
    assert callback.takeover_timing == [(7, -1, 2, True), (4, 1, 3, False)]
    summary = callback.summary()
    assert summary["human_steps"] == 8 and summary["expert_steps"] == 5 and summary["demonstration_steps"] == 3
    assert summary["human_attention_steps"] == 11 and summary["attention_steps"] == 8
    assert summary["interventions_per_episode"] == 1.5 and summary["expert_steps_per_episode"] == 2.5
    assert summary["attention_fraction"] == pytest.approx(8 / 11)
    assert summary["requests_per_episode"] == 1.0 and summary["robot_success_rate"] == 0.5
    assert summary["robot_episodes"] == 2 and summary["paused_steps"] == 2 and summary["env_steps"] == 14


@pytest.mark.parametrize(
    "steps, expected_interventions",
    [
        ([EXPERT, EXPERT], 1),
        ([step(intervention=True, done=True), EXPERT], 2),
        ([EXPERT, ROBOT, EXPERT], 2),
        ([ROBOT, step(done=True), ROBOT], 0),
    ],
    ids=["one-segment", "across-episode-end", "handed-back-and-taken-again", "robot-only"],
)
def test_interventions_are_expert_segments_within_episodes(steps, expected_interventions):
    callback = attached(HumanEffortCallback(log=False))
    feed(callback, steps)
    assert callback.interventions == expected_interventions


def test_envs_are_counted_apart():
    """Env 1's episode end does not split env 0's segment; env 1 starts a new one."""
    callback = attached(HumanEffortCallback(log=False), n_envs=2)
    feed(
        callback,
        [
            [EXPERT, step(intervention=True, done=True)],
            [EXPERT, EXPERT],
            [step(intervention=True, done=True), step(passive_would_take_over=True)],
            [ROBOT, step(done=True)],
        ],
    )
    assert callback.env_steps == 8 and callback.expert_steps == 5
    assert callback.interventions == 2 + 0 + 1  # env 0: one segment; env 1: two (split by its episode end)
    assert callback.robot_episodes == 3
    assert sorted(callback.takeover_timing) == [(1, -1, -1, False), (3, -1, -1, False), (3, -1, 2, False)]


def test_dry_run_timing_is_the_first_noted_request_against_the_passive_human():
    """dry_run_timing: (length, first noted request, first passive takeover, success) per robot episode."""
    callback = attached(HumanEffortCallback(log=False))
    feed(
        callback,
        [
            ROBOT,
            step(dry_run_request=True),
            step(dry_run_request=True, passive_would_take_over=True),  # the human acts from position 3
            EXPERT,
            step(done=True, is_success=True),
            step(passive_would_take_over=True),
            step(dry_run_request=True, done=True),  # noted after the human's step: not first
            step(done=True),
        ],
    )
    assert callback.dry_run_timing == [(5, 1, 3, True), (2, 1, 1, False), (1, -1, -1, False)]
    assert callback.requests == 0 and callback.takeover_timing == [(5, -1, 3, True), (2, -1, 1, False), (1, -1, -1, False)]


def test_demonstration_after_robot_steps_starts_no_intervention():
    """Demonstration steps never count as interventions, nor start a segment for the robot's next episode."""
    callback = attached(HumanEffortCallback(log=False))
    feed(callback, [step(done=True)], demonstration=True)
    feed(callback, [EXPERT, step(done=True)])
    assert callback.interventions == 1 and callback.robot_episodes == 1 and callback.demonstration_episodes == 1


@pytest.mark.parametrize("log", [True, False])
def test_summary_is_logged_at_rollout_end_only_when_asked(log):
    callback = attached(HumanEffortCallback(log=log))
    feed(callback, EPISODE_1)
    callback.on_rollout_end()
    logged = callback.model.logger.name_to_value
    if log:
        assert logged["human/human_steps"] == 4 and logged["human/robot_episodes"] == 1
        assert set(callback.summary()) == {key.removeprefix("human/") for key in logged}
    else:
        assert not any(key.startswith("human/") for key in logged)


@pytest.mark.parametrize("continued", [False, True], ids=["one-learn", "learn-then-continue"])
def test_episode_lengths_match_the_monitor(continued):
    """takeover_timing's episode lengths are the Monitor's, also when learn(reset_num_timesteps=False) continues."""
    model = ppo("RecapReach-v0")
    callback = HumanEffortCallback(log=False)
    if continued:
        model.learn(128, callback=callback)  # stops in the middle of the second episode (PPO: whole rollouts of 64)
        model.learn(192, callback=callback, reset_num_timesteps=False)
    else:
        model.learn(320, callback=callback)
    monitored = [int(info["l"]) for info in model.ep_info_buffer]
    assert len(monitored) >= 2
    assert [row[0] for row in callback.takeover_timing] == monitored
    assert callback.robot_episodes == len(monitored) and callback.env_steps == model.num_timesteps == 320


# -- HumanEffortCallback on RECAP: the same accounting ------------------------------------------------------------------


def test_consistent_with_recaps_own_accounting():
    model = RECAP(
        "MlpPolicy",
        "RecapReach-v0",
        expert=ReachExpert(noise=1.0),
        seed=0,
        **group_arguments(RECAP, TINY_RECAP),
    )
    callback = HumanEffortCallback(log=False)
    model.learn(600, callback=callback)
    buffer = model.episode_buffer
    running = model._in_progress
    summary = callback.summary()
    assert summary["env_steps"] == model.num_timesteps == buffer.n_steps + sum(len(record["actions"]) for record in running)
    assert summary["human_steps"] == buffer.interventions.sum() + sum(sum(record["interventions"]) for record in running)
    assert summary["human_attention_steps"] == buffer.attention.sum() + sum(sum(record["attention"]) for record in running)
    assert summary["demonstration_steps"] == buffer.episode_lengths[buffer.sources == SOURCE_DEMONSTRATION].sum()
    assert summary["robot_episodes"] == np.sum(buffer.sources == SOURCE_ROLLOUT)
    assert summary["human_steps"] > summary["demonstration_steps"] > 0  # corrections happened too


# -- LearningCurveCallback ------------------------------------------------------------------------------------------


def ppo(env):
    return PPO("MlpPolicy", env, n_steps=64, batch_size=32, n_epochs=1, policy_kwargs=dict(net_arch=[16]), seed=0)


def sacfd():
    env = make_vec_env(
        "RecapReach-v0",
        n_envs=1,
        seed=0,
        wrapper_class=InterventionWrapper,
        wrapper_kwargs={"expert": ReachExpert(noise=1.0, seed=0), "trigger": "passive"},
    )
    return SACfD(
        "MlpPolicy",
        env,
        n_demo_episodes=1,
        learning_starts=0,
        batch_size=32,
        buffer_size=1000,
        policy_kwargs=dict(net_arch=[16]),
    )


@pytest.mark.parametrize("algorithm", ["ppo", "sacfd"])
def test_learning_curve_rows(algorithm):
    model = ppo("RecapReach-v0") if algorithm == "ppo" else sacfd()
    callback = LearningCurveCallback(eval_freq=64, n_eval_episodes=1)
    model.learn(192, callback=callback)
    curve = np.array(callback.curve)
    env_steps, human_steps, attention_steps, success = curve[:, 0], curve[:, 1], curve[:, 2], curve[:, 3]
    assert list(env_steps) == [64, 128, 192][: len(curve)] and len(curve) == model.num_timesteps // 64
    assert np.all(np.diff(env_steps) >= 0) and np.all(np.diff(human_steps) >= 0)
    assert np.all((success >= 0) & (success <= 1))
    assert np.all(human_steps <= env_steps) and np.all(human_steps <= attention_steps)
    assert np.all(curve[:, 4] >= 0)  # training seconds
    if algorithm == "ppo":  # no human at all
        assert not human_steps.any() and not attention_steps.any()
    else:  # the passive human attends every step; the demonstration comes before the first evaluation
        np.testing.assert_array_equal(attention_steps, env_steps)
        assert 0 < callback.demonstration_steps <= 64 and np.all(human_steps >= callback.demonstration_steps)


def test_evaluations_keep_their_pace_over_several_learn_calls():
    """A callback reused by learn(reset_num_timesteps=False) still evaluates every eval_freq env steps."""
    model = ppo("RecapReach-v0")
    callback = LearningCurveCallback(eval_freq=64, n_eval_episodes=1)
    model.learn(128, callback=callback)
    model.learn(128, callback=callback, reset_num_timesteps=False)
    assert [row[0] for row in callback.curve] == [64, 128, 192, 256]


def test_vec_normalize_statistics_are_copied_and_frozen():
    model = ppo(VecNormalize(make_vec_env("RecapReach-v0", n_envs=1)))
    callback = LearningCurveCallback(eval_freq=64, n_eval_episodes=1)
    model.learn(128, callback=callback)
    assert len(callback.curve) == 2
    training, evaluation = model.get_vec_normalize_env(), callback.eval_env
    assert isinstance(evaluation, VecNormalize) and not evaluation.training and not evaluation.norm_reward
    assert evaluation.obs_rms is not training.obs_rms  # a copy: the evaluation never changes the training statistics
    assert evaluation.obs_rms.count == training.obs_rms.count > 64
    np.testing.assert_allclose(evaluation.obs_rms.mean, training.obs_rms.mean)
    np.testing.assert_allclose(evaluation.obs_rms.var, training.obs_rms.var)


@pytest.mark.parametrize("kwargs", [{"eval_freq": 0}, {"eval_freq": -5}, {"n_eval_episodes": 0}])
def test_bad_learning_curve_arguments(kwargs):
    with pytest.raises(ValueError, match="eval_freq and n_eval_episodes must be >= 1"):
        LearningCurveCallback(**kwargs)
