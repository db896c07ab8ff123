"""Meta-World v3 as a task family: RecapMW-<task> envs, the lapsing human, lapses in the buffer (skipped without it)."""

import gymnasium as gym
import numpy as np
import pytest
from stable_baselines3.common.env_checker import check_env

import sb3_recap  # noqa: F401  (registers RecapMW-<task>)
from sb3_recap import RECAP
from sb3_recap.common.buffers import SOURCE_DEMONSTRATION
from sb3_recap.common.wrappers import InterventionWrapper
from sb3_recap.envs import metaworld as mw

metaworld = pytest.importorskip("metaworld")

STUDY_TASKS = ("push-v3", "pick-place-v3", "assembly-v3")


def test_the_task_list_is_metaworlds():
    from metaworld.env_dict import ALL_V3_ENVIRONMENTS

    assert tuple(sorted(ALL_V3_ENVIRONMENTS)) == mw.TASKS
    assert all(f"RecapMW-{task}" in gym.registry for task in mw.TASKS)


@pytest.mark.parametrize("task", STUDY_TASKS)
def test_check_env_passes(task):
    env = gym.make(f"RecapMW-{task}")
    check_env(env.unwrapped)
    assert env.spec.max_episode_steps == mw.horizon(task)
    observation, _ = env.reset(seed=0)
    assert env.observation_space.contains(observation)
    assert np.any(observation[-3:] != 0), "the goal is observed"


def test_reset_seed_gives_the_layout():
    env = mw.make_metaworld("pick-place-v3", max_episode_steps=20)
    first, _ = env.reset(seed=3)
    again, _ = env.reset(seed=3)
    other, _ = env.reset(seed=4)
    np.testing.assert_array_equal(first, again)
    assert not np.array_equal(first[4:7], other[4:7]), "another seed, another object position"
    unseeded = [env.reset()[0][4:7] for _ in range(3)]
    assert not np.array_equal(unseeded[0], unseeded[1]), "each reset draws a new layout"


def test_make_metaworld_seed_and_horizon():
    env = mw.make_metaworld("push-v3", seed=5, max_episode_steps=7)
    assert env.spec.max_episode_steps == 7
    assert mw.make_metaworld("push-v3").spec.max_episode_steps == mw.horizon("push-v3")
    # the seed given at make holds for the resets after it
    np.testing.assert_array_equal(env.reset()[0], mw.make_metaworld("push-v3", seed=5).reset()[0])


@pytest.mark.parametrize("task", STUDY_TASKS)
def test_a_simulation_state_carries_the_episode_into_another_env(task):
    """A copy in another layout, put in the source's state, steps on bit for bit (the failure ceiling's copies)."""
    source, copy = mw.MetaWorldEnv(task), mw.MetaWorldEnv(task)
    human = mw.MetaWorldExpert(task, seed=0)
    observation, _ = source.reset(seed=3)
    copy.reset(seed=5)  # another layout: another goal, another object
    for _ in range(30):
        observation, *_ = source.step(human.predict(observation)[0])
    copy.set_simulation_state(source.get_simulation_state())
    for _ in range(60):
        action = human.predict(observation)[0]
        observation, reward, terminated, _, info = source.step(action)
        copied = copy.step(action)
        np.testing.assert_array_equal(copied[0], observation)  # bit for bit
        assert copied[1:] == (reward, terminated, False, info)


@pytest.mark.parametrize(
    "change, message",
    [
        (lambda state: {"mujoco": state["mujoco"]}, "the dict get_simulation_state"),
        (lambda state: state | {"task": "push-v3"}, "this env is 'pick-place-v3'; the state is of 'push-v3'"),
    ],
)
def test_bad_simulation_states_raise(change, message):
    env = mw.MetaWorldEnv("pick-place-v3")
    env.reset(seed=0)
    with pytest.raises(ValueError, match=message):
        env.set_simulation_state(change(env.get_simulation_state()))


@pytest.mark.parametrize("bad", [dict(task="pick-place-v2"), dict(task="pick-place-v3", reward_type="shaped")])
def test_bad_env_arguments_are_named(bad):
    with pytest.raises(ValueError, match="task|reward_type"):
        mw.MetaWorldEnv(**bad)


@pytest.mark.parametrize("task", ["pick-place-v3", "push-v3"])
def test_the_clean_human_succeeds_and_the_episode_ends_there(task):
    env = mw.make_metaworld(task, max_episode_steps=200)
    expert = mw.MetaWorldExpert(task, noise=0.0, lapse_rate=0.0)
    observation, info = env.reset(seed=0)
    assert info["is_success"] is False
    distances = []
    for _ in range(200):
        observation, reward, terminated, truncated, info = env.step(expert.predict(observation)[0])
        distances.append(info["distance"])
        if terminated or truncated:
            break
    assert terminated and not truncated and info["is_success"] is True and reward == 0.0
    assert distances[-1] < 0.5 * distances[0]
    # the progress the watching human sees moves before the object does (the approach counts): by the halfway step
    assert distances[len(distances) // 2] < distances[0] - 0.05


def test_dense_reward_is_the_shaped_one():
    env = mw.make_metaworld("push-v3", reward_type="dense", max_episode_steps=5)
    env.reset(seed=0)
    _, reward, _, _, info = env.step(np.zeros(4, dtype=np.float32))
    assert reward == info["shaped_reward"] > 0


def test_lapses_are_bursts_of_the_named_wrong_action():
    observation, _ = mw.make_metaworld("pick-place-v3").reset(seed=0)
    expert = mw.MetaWorldExpert("pick-place-v3", noise=0.0, lapse_rate=0.2, lapse_steps=(3, 3), lapse_kinds=("release",))
    clean = mw.MetaWorldExpert("pick-place-v3", noise=0.0, lapse_rate=0.0)
    flags = []
    for _ in range(200):
        action, _ = expert.predict(observation)
        flags.append(expert.lapsing)
        if expert.lapsing:
            assert action[3] == -1.0
        else:
            np.testing.assert_array_equal(action, clean.predict(observation)[0])
    flags = np.array(flags)
    assert 0 < flags.mean() < 1
    starts = np.flatnonzero(flags[1:] & ~flags[:-1]) + 1
    assert all(flags[start : start + 3].all() for start in starts if start + 3 <= len(flags))


def test_the_human_is_seeded():
    observation, _ = mw.make_metaworld("push-v3").reset(seed=0)
    actions = []
    for _ in range(2):
        expert = mw.MetaWorldExpert("push-v3", seed=1, lapse_rate=0.1)
        actions.append([expert.predict(observation)[0] for _ in range(30)])
    np.testing.assert_array_equal(actions[0], actions[1])


@pytest.mark.parametrize(
    "bad, named",
    [
        (dict(task="push"), "task"),
        (dict(task="push-v3", noise=-1), "noise"),
        (dict(task="push-v3", lapse_rate=1.0), "lapse_rate"),
        (dict(task="push-v3", lapse_steps=(5, 2)), "lapse_steps"),
        (dict(task="push-v3", lapse_kinds=("sneeze",)), "lapse kind"),
    ],
)
def test_bad_expert_arguments_are_named(bad, named):
    with pytest.raises(ValueError, match=named):
        mw.MetaWorldExpert(**bad)


def test_the_wrapper_reports_lapses_and_ends_them_at_reset():
    expert = mw.MetaWorldExpert("push-v3", noise=0.0, lapse_rate=0.3, seed=0)
    env = InterventionWrapper(mw.make_metaworld("push-v3", max_episode_steps=40), expert)
    env.set_expert_control(True)
    env.reset(seed=0)
    lapses = [env.step(np.zeros(4, dtype=np.float32))[4]["lapse"] for _ in range(30)]
    assert any(lapses) and not all(lapses)
    env.reset(seed=1)
    assert not expert.lapsing and expert._lapse_left == 0


@pytest.mark.parametrize("intervention", ["none", "passive"])
def test_lapses_reach_the_buffer_only_on_human_steps(intervention):
    expert = mw.MetaWorldExpert("pick-place-v3", lapse_rate=0.1, seed=0)
    model = RECAP(
        "MlpPolicy",
        "RecapMW-pick-place-v3",
        expert=expert,
        intervention=intervention,
        n_steps=150,
        n_demo_episodes=2,
        batch_size=32,
        policy_epochs=None,
        pretrain_gradient_steps=5,
        max_episode_steps=60,
        seed=0,
        fit_kwargs=dict(policy_gradient_steps=5, final_policy_epochs=None),
        critic_kwargs=dict(critic_gradient_steps=5, n_critics=2),
    )
    model.learn(420)
    buffer = model.episode_buffer
    demonstration_steps = (buffer.sources == SOURCE_DEMONSTRATION)[buffer.episode_index()]
    assert buffer.lapses[demonstration_steps].any()
    assert not (buffer.lapses & ~buffer.interventions).any()
    assert model.human_steps == int(buffer.interventions.sum())
