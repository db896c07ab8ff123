"""SACfD (sb3_recap/sacfd/sacfd.py): the mixed replay buffer, demonstrations and corrections in SAC, save/load, zoo."""

import os
import pathlib
import subprocess
import sys

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from gymnasium import spaces
from helpers import StillExpert, StopAt, SuccessAsString
from stable_baselines3.common.buffers import ReplayBuffer
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.logger import configure

import sb3_recap  # noqa: F401  (registers RecapReach-v0)
from sb3_recap.common.callbacks import HumanEffortCallback
from sb3_recap.common.wrappers import InterventionWrapper
from sb3_recap.envs import ReachExpert
from sb3_recap.sacfd.sacfd import MixedReplayBuffer, SACfD

REPO = pathlib.Path(__file__).resolve().parent.parent
N_DEMOS = 2
TIMESTEPS = 300
FAST = dict(
    n_demo_episodes=N_DEMOS,
    learning_starts=0,
    batch_size=32,
    buffer_size=2000,
    policy_kwargs=dict(net_arch=[32, 32]),
    seed=0,
)

# -- MixedReplayBuffer ----------------------------------------------------------------------------------------------

OBSERVATION_SPACE = spaces.Box(-np.inf, np.inf, (3,), np.float32)
ACTION_SPACE = spaces.Box(-1.0, 1.0, (2,), np.float32)
HUMAN, ONLINE = 1.0, -1.0  # reward (and observation) marks of the rows of each buffer


def mixed_buffer(n_envs=1, **kwargs):
    return MixedReplayBuffer(100, OBSERVATION_SPACE, ACTION_SPACE, device="cpu", n_envs=n_envs, **kwargs)


def add_rows(buffer, mark, n_rows, intervention=False):
    """``n_rows`` steps of one env, observation/action/reward all equal to ``mark``."""
    for _ in range(n_rows):
        row, action = np.full((1, 3), mark, dtype=np.float32), np.full((1, 2), mark / 2, dtype=np.float32)
        buffer.add(row, row, action, np.array([mark]), np.array([False]), [{"intervention": intervention}])


def filled_buffer(n_human, n_online, **kwargs):
    buffer = mixed_buffer(**kwargs)
    buffer.collecting_demonstrations = True
    add_rows(buffer, HUMAN, n_human)
    buffer.collecting_demonstrations = False
    add_rows(buffer, ONLINE, n_online)
    assert buffer.demonstrations.size() == n_human and buffer.size() == n_online
    return buffer


@pytest.mark.parametrize("fraction", [0.0, 0.25, 0.5, 0.7, 0.9])
@pytest.mark.parametrize("batch_size", [32, 10, 1])
def test_sample_draws_the_demonstration_fraction_from_the_human_buffer(fraction, batch_size):
    """Exactly round(B * f) rows come from the human buffer, and every field of a row comes from the same buffer."""
    buffer = filled_buffer(20, 30, demonstration_fraction=fraction)
    th.manual_seed(0)
    np.random.seed(0)
    batch = buffer.sample(batch_size)
    rewards = batch.rewards.numpy().ravel()
    assert batch.observations.shape == (batch_size, 3) and rewards.shape == (batch_size,)
    assert set(rewards) <= {HUMAN, ONLINE}
    assert int(np.sum(rewards == HUMAN)) == round(batch_size * fraction)
    for field in (batch.observations, batch.next_observations):
        np.testing.assert_array_equal(field.numpy(), np.repeat(rewards[:, None], 3, axis=1))
    np.testing.assert_array_equal(batch.actions.numpy(), np.repeat(rewards[:, None] / 2, 2, axis=1))


@pytest.mark.parametrize(
    "n_human, n_online, expected",
    [(0, 30, ONLINE), (20, 0, HUMAN)],
    ids=["human-buffer-empty", "online-buffer-empty"],
)
def test_sample_with_one_buffer_empty_draws_all_from_the_other(n_human, n_online, expected):
    buffer = filled_buffer(n_human, n_online, demonstration_fraction=0.5)
    batch = buffer.sample(32)
    assert batch.rewards.shape == (32, 1)
    assert np.all(batch.rewards.numpy() == expected)


class ScalingNormalizer:
    """Stands for a VecNormalize in ``sample(env=...)``: observations + 10, rewards * 10."""

    def normalize_obs(self, obs):
        return obs + 10.0

    def normalize_reward(self, reward):
        return reward * 10.0


def test_sample_normalizes_the_rows_of_both_buffers():
    buffer = filled_buffer(20, 30, demonstration_fraction=0.5)
    batch = buffer.sample(32, env=ScalingNormalizer())
    rewards = batch.rewards.numpy().ravel()
    assert np.sum(rewards == 10 * HUMAN) == 16 and np.sum(rewards == 10 * ONLINE) == 16
    np.testing.assert_array_equal(batch.observations.numpy()[:, 0], rewards / 10 + 10)


def test_interventions_go_to_both_buffers_other_steps_only_online():
    """Per env: the intervened row also enters the human buffer, the robot's row does not."""
    buffer = mixed_buffer(n_envs=2)
    obs = np.array([[1, 1, 1], [2, 2, 2]], dtype=np.float32)
    actions = np.array([[0.1, 0.1], [0.2, 0.2]], dtype=np.float32)
    infos = [{"intervention": True}, {"intervention": False}]
    buffer.add(obs, obs + 1, actions, np.array([1.0, 2.0]), np.array([False, False]), infos)
    buffer.add(obs, obs + 1, actions, np.array([1.0, 2.0]), np.array([False, False]), [{}, {"intervention": True}])
    assert buffer.size() == 2  # both steps, both envs, online
    np.testing.assert_array_equal(buffer.rewards[:2], [[1.0, 2.0], [1.0, 2.0]])
    human = buffer.demonstrations
    assert human.size() == 2
    np.testing.assert_array_equal(human.observations[:2, 0], obs)  # env 0's first row, then env 1's second
    np.testing.assert_array_equal(human.next_observations[:2, 0], obs + 1)
    np.testing.assert_array_equal(human.actions[:2, 0], actions)
    np.testing.assert_array_equal(human.rewards[:2, 0], [1.0, 2.0])


def test_collecting_demonstrations_fills_only_the_human_buffer():
    buffer = mixed_buffer(n_envs=2)
    buffer.collecting_demonstrations = True
    obs = np.zeros((2, 3), dtype=np.float32)
    buffer.add(obs, obs, np.zeros((2, 2), dtype=np.float32), np.array([3.0, 4.0]), np.array([False, True]), [{}, {}])
    assert buffer.size() == 0 and buffer.demonstrations.size() == 2
    np.testing.assert_array_equal(buffer.demonstrations.rewards[:2, 0], [3.0, 4.0])
    np.testing.assert_array_equal(buffer.demonstrations.dones[:2, 0], [0.0, 1.0])


def test_human_buffer_size_defaults_to_buffer_size_and_can_be_set():
    assert mixed_buffer().demonstrations.buffer_size == 100
    assert mixed_buffer(demonstration_buffer_size=7).demonstrations.buffer_size == 7


@pytest.mark.parametrize("fraction", [-0.1, 1.0, 1.5, float("nan")])
def test_bad_demonstration_fraction(fraction):
    with pytest.raises(ValueError, match="demonstration_fraction"):
        mixed_buffer(demonstration_fraction=fraction)


# -- SACfD ------------------------------------------------------------------------------------------------------------


def human_env(trigger="passive", n_envs=1):
    return make_vec_env(
        "RecapReach-v0",
        n_envs=n_envs,
        seed=0,
        wrapper_class=InterventionWrapper,
        wrapper_kwargs={"expert": ReachExpert(noise=1.0, seed=0), "trigger": trigger},
    )


class StepRecorder(BaseCallback):
    """Keeps, per env step, what the collection saw: demonstration or not, the info, the policy's buffer action."""

    def __init__(self):
        super().__init__()
        self.steps = []

    def _on_step(self) -> bool:
        demonstration = bool(self.locals.get("demonstration", False))
        for index, info in enumerate(self.locals["infos"]):
            policy_action = None if demonstration else np.array(self.locals["buffer_actions"][index])
            self.steps.append(
                dict(
                    demonstration=demonstration,
                    intervention=bool(info["intervention"]),
                    executed=np.array(info["executed_action"]),
                    policy=policy_action,
                    reward=float(self.locals["rewards"][index]),
                    done=bool(self.locals["dones"][index]),
                )
            )
        return True


@pytest.fixture(scope="module")
def log_folder(tmp_path_factory):
    return tmp_path_factory.mktemp("sacfd_log")


@pytest.fixture(scope="module")
def trained(log_folder):
    """A SACfD model trained for a few hundred steps, with what every step did recorded."""
    model = SACfD("MlpPolicy", human_env(), **FAST)
    model.set_logger(configure(str(log_folder), ["csv"]))
    recorder = StepRecorder()
    model.learn(TIMESTEPS, callback=recorder, log_interval=1)
    return model, recorder.steps


def test_human_buffer_holds_demonstrations_then_interventions(trained):
    model, steps = trained
    demonstrations = [step for step in steps if step["demonstration"]]
    robot = [step for step in steps if not step["demonstration"]]
    interventions = [step for step in robot if step["intervention"]]
    assert sum(step["done"] for step in demonstrations) == N_DEMOS and demonstrations[-1]["done"]
    assert all(step["intervention"] for step in demonstrations)  # the expert controls every demonstration step
    assert interventions, "the passive human never corrected the robot; the test needs at least one correction"
    buffer = model.replay_buffer
    assert isinstance(buffer, MixedReplayBuffer)
    assert buffer.demonstrations.size() == len(demonstrations) + len(interventions)
    assert buffer.size() == len(robot)  # demonstrations are not online transitions
    # every env step, the human's included, counts
    assert model.num_timesteps == len(steps) == len(demonstrations) + len(robot) >= TIMESTEPS
    human_rewards = [step["reward"] for step in steps if step["demonstration"] or step["intervention"]]
    np.testing.assert_allclose(buffer.demonstrations.rewards[: len(human_rewards), 0], human_rewards, rtol=1e-6)


def test_stored_actions_are_the_executed_ones(trained):
    """Demonstration and correction rows store the expert's action, not the placeholder or the policy's."""
    model, steps = trained
    human_steps = [step for step in steps if step["demonstration"] or step["intervention"]]
    human_actions = model.replay_buffer.demonstrations.actions[: len(human_steps), 0]
    executed = np.stack([model.policy.scale_action(step["executed"]) for step in human_steps])
    np.testing.assert_allclose(human_actions, executed, atol=1e-6)
    robot = [step for step in steps if not step["demonstration"]]
    online_actions = model.replay_buffer.actions[: len(robot), 0]
    np.testing.assert_allclose(online_actions, np.stack([step["executed"] for step in robot]), atol=1e-6)
    corrected = [index for index, step in enumerate(robot) if step["intervention"]]
    for index in corrected:  # the expert's action really differs from the one the policy proposed
        assert not np.allclose(robot[index]["policy"], robot[index]["executed"])
        assert not np.allclose(online_actions[index], robot[index]["policy"])


def test_intervention_rows_are_the_same_in_both_buffers(trained):
    model, steps = trained
    buffer, human = model.replay_buffer, model.replay_buffer.demonstrations
    n_demo_steps = sum(step["demonstration"] for step in steps)
    robot = [step for step in steps if not step["demonstration"]]
    online_rows = [index for index, step in enumerate(robot) if step["intervention"]]
    human_rows = n_demo_steps + np.arange(len(online_rows))
    for name in ("observations", "next_observations", "actions", "rewards", "dones"):
        np.testing.assert_array_equal(getattr(human, name)[human_rows, 0], getattr(buffer, name)[online_rows, 0], err_msg=name)


def test_human_effort_is_logged(trained, log_folder):
    model, steps = trained
    human_steps = sum(step["demonstration"] or step["intervention"] for step in steps)
    assert model.logger.name_to_value["human/human_steps"] == human_steps
    assert model.logger.name_to_value["human/demonstration_steps"] == sum(step["demonstration"] for step in steps)
    assert model.logger.name_to_value["human/env_steps"] == model.num_timesteps
    header = (log_folder / "progress.csv").read_text().splitlines()[0].split(",")
    for key in ("human/human_steps", "human/interventions_per_episode", "human/demonstration_steps", "train/actor_loss"):
        assert key in header, key


@pytest.mark.parametrize("with_env", [True, False])
def test_save_load_round_trip(trained, tmp_path, with_env):
    model, _ = trained
    model.save(tmp_path / "sacfd")
    loaded = SACfD.load(tmp_path / "sacfd", env=human_env() if with_env else None)
    assert loaded.n_demo_episodes == N_DEMOS and loaded.demonstrations_collected
    assert isinstance(loaded.replay_buffer, MixedReplayBuffer)
    assert loaded.replay_buffer.demonstration_fraction == loaded.demonstration_fraction == 0.5
    observations = np.stack([model.observation_space.sample() for _ in range(5)])
    np.testing.assert_allclose(
        loaded.predict(observations, deterministic=True)[0], model.predict(observations, deterministic=True)[0], atol=1e-6
    )


def test_learning_again_after_load_records_no_new_demonstrations(trained, tmp_path):
    model, _ = trained
    model.save(tmp_path / "sacfd")
    loaded = SACfD.load(tmp_path / "sacfd", env=human_env())
    recorder = StepRecorder()
    loaded.learn(40, callback=recorder)
    assert len(recorder.steps) == loaded.num_timesteps == 40
    assert not any(step["demonstration"] for step in recorder.steps)
    assert loaded.replay_buffer.demonstrations.size() == sum(step["intervention"] for step in recorder.steps)


def test_logged_human_effort_continues_with_the_training(trained, tmp_path):
    """After learn(reset_num_timesteps=False) the logged human/... figures still cover the whole training."""
    model, _ = trained
    model.save(tmp_path / "sacfd")
    loaded = SACfD.load(tmp_path / "sacfd", env=human_env())
    loaded.learn(20)
    loaded.learn(20, reset_num_timesteps=False)
    assert loaded.num_timesteps == 40
    assert loaded.logger.name_to_value["human/env_steps"] == 40


def test_two_envs_store_each_row_once_per_buffer():
    model = SACfD("MlpPolicy", human_env(n_envs=2), **FAST)
    recorder = StepRecorder()
    model.learn(250, callback=recorder)
    demonstrations = [step for step in recorder.steps if step["demonstration"]]
    robot = [step for step in recorder.steps if not step["demonstration"]]
    assert sum(step["done"] for step in demonstrations) >= N_DEMOS
    assert model.replay_buffer.size() * 2 == len(robot) and model.num_timesteps == len(recorder.steps)
    n_human = len(demonstrations) + sum(step["intervention"] for step in robot)
    assert model.replay_buffer.demonstrations.size() == n_human
    assert model.replay_buffer.sample(32).rewards.shape == (32, 1)


def test_no_demonstrations():
    model = SACfD("MlpPolicy", human_env(), **{**FAST, "n_demo_episodes": 0})
    recorder = StepRecorder()
    model.learn(30, callback=recorder)
    assert len(recorder.steps) == 30 and not any(step["demonstration"] for step in recorder.steps)
    assert model.replay_buffer.size() == 30


@pytest.mark.parametrize(
    "make, message",
    [
        (lambda: SACfD("MlpPolicy", "RecapReach-v0", **FAST), "InterventionWrapper"),
        (lambda: SACfD("MlpPolicy", make_vec_env("RecapReach-v0", n_envs=1), **FAST), "InterventionWrapper"),
        (lambda: SACfD("MlpPolicy", human_env(trigger="requests"), **FAST), "passive"),
        (lambda: SACfD("MlpPolicy", human_env(), **{**FAST, "n_demo_episodes": -1}), "n_demo_episodes"),
        (lambda: SACfD("MlpPolicy", human_env(), **{**FAST, "n_demo_episodes": 1.5}), "n_demo_episodes"),
        (lambda: SACfD("MlpPolicy", human_env(), demonstration_fraction=1.0, **FAST), "demonstration_fraction"),
        (lambda: SACfD("MlpPolicy", human_env(), replay_buffer_class=ReplayBuffer, **FAST), "MixedReplayBuffer"),
        (lambda: SACfD("MlpPolicy", human_env(), max_human_steps=-1, **FAST), "max_human_steps"),
    ],
    ids=[
        "env-id",
        "unwrapped",
        "requests-trigger",
        "negative-demos",
        "fractional-demos",
        "fraction-1",
        "plain-buffer",
        "negative-budget",
    ],
)
def test_bad_arguments(make, message):
    with pytest.raises(ValueError, match=message):
        make()


@pytest.mark.parametrize(
    "env, message",
    [(lambda: make_vec_env("RecapReach-v0", n_envs=1), "InterventionWrapper"), (lambda: human_env("requests"), "passive")],
    ids=["unwrapped", "requests-trigger"],
)
def test_set_env_and_load_check_the_wrapper(env, message, tmp_path):
    model = SACfD("MlpPolicy", human_env(), **FAST)
    with pytest.raises(ValueError, match=message):
        model.set_env(env())
    model.save(tmp_path / "model")
    with pytest.raises(ValueError, match=message):
        SACfD.load(tmp_path / "model", env=env())


@pytest.mark.slow
def test_train_py_runs_sacfd(tmp_path):
    """The zoo entry point trains SACfD from zoo_configs/sacfd.yml with command-line overrides and saves a model."""
    command = [
        "nice", "-n", "19", sys.executable, "train.py", "--algo", "sacfd", "--env", "RecapReach-v0", "-n", "300",
        "--seed", "0", "-f", str(tmp_path), "--eval-freq", "-1", "-params", "n_demo_episodes:2", "batch_size:32",
    ]  # fmt: skip
    # one torch thread, as conftest.py sets for this process: two threads on a busy 2-core machine run 20x slower
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    result = subprocess.run(command, cwd=REPO, env=env, capture_output=True, text=True, timeout=3600)
    assert result.returncode == 0, result.stdout[-3000:] + result.stderr[-3000:]
    models = list(tmp_path.glob("sacfd/RecapReach-v0_*/RecapReach-v0.zip"))
    assert len(models) == 1, list(tmp_path.rglob("*"))
    loaded = SACfD.load(models[0])
    assert loaded.n_demo_episodes == 2 and loaded.batch_size == 32 and loaded.demonstrations_collected
    assert loaded.num_timesteps >= 300


# -- requests driven by SAC's own critic ensemble -------------------------------------------------------------------


@pytest.mark.parametrize(
    "kwargs, message",
    [
        ({"intervention": "sometimes"}, "intervention must be"),
        ({"intervention": "requests", "target_request_rate": 0.0}, "target_request_rate"),
        ({"intervention": "requests", "target_request_rate": 1.0}, "target_request_rate"),
        ({"intervention": "requests", "request_window": 5}, "request_window"),
    ],
)
def test_bad_request_arguments(kwargs, message):
    with pytest.raises(ValueError, match=message):
        SACfD("MlpPolicy", human_env("requests"), **{**FAST, **kwargs})


def test_critic_disagreement_is_the_variance_over_the_critics():
    model = SACfD("MlpPolicy", human_env("requests"), intervention="requests", **{**FAST, "policy_kwargs": {"n_critics": 3}})
    observations = np.random.default_rng(0).normal(size=(5, 24)).astype(np.float32)
    actions = np.random.default_rng(1).uniform(-1, 1, size=(5, 7)).astype(np.float32)
    with th.no_grad():
        values = np.stack([q.numpy()[:, 0] for q in model.critic(th.as_tensor(observations), th.as_tensor(actions))])
    np.testing.assert_allclose(model.critic_disagreement(observations, actions), values.var(axis=0), rtol=1e-5, atol=1e-9)


def test_requests_ask_at_about_the_target_rate_and_save_attention(tmp_path):
    rate = 0.05
    model = SACfD(
        "MlpPolicy",
        human_env("requests"),
        intervention="requests",
        target_request_rate=rate,
        request_window=200,
        **{**FAST, "n_demo_episodes": 1},
    )
    recorder = StepRecorder()
    effort = HumanEffortCallback(log=False)
    model.learn(800, callback=[recorder, effort])
    summary = effort.summary()
    assert np.isfinite(model.uncertainty_threshold)
    assert summary["requests_per_episode"] > 0
    assert summary["attention_steps"] < summary["env_steps"] - summary["demonstration_steps"]  # nobody watches
    # requests are made only on robot-controlled steps, and at most at the target rate of those (plus calibration slack)
    robot_steps = sum(not step["demonstration"] and not step["intervention"] for step in recorder.steps)
    assert summary["requests_per_episode"] * summary["robot_episodes"] <= 2 * rate * robot_steps
    model.save(tmp_path / "model")
    loaded = SACfD.load(tmp_path / "model", env=human_env("requests"))
    assert loaded.intervention == "requests" and loaded._recent_uncertainties.maxlen == 200


# -- budgets and flags ----------------------------------------------------------------------------------------------


class NeverEnds(gym.Env):
    """Never terminates nor truncates (no TimeLimit): the demonstrations would never end."""

    observation_space = OBSERVATION_SPACE
    action_space = ACTION_SPACE

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        return np.zeros(3, dtype=np.float32), {"distance": 1.0}

    def step(self, action):
        return np.zeros(3, dtype=np.float32), -1.0, False, False, {"is_success": False, "distance": 1.0, "disturbed": False}


def test_demonstrations_stop_at_the_budget():
    env = make_vec_env(NeverEnds, wrapper_class=InterventionWrapper, wrapper_kwargs={"expert": StillExpert()})
    model = SACfD("MlpPolicy", env, **FAST)
    model.learn(100, callback=StopAt(1000))
    assert model.num_timesteps == 100 and model.replay_buffer.demonstrations.size() == 100


@pytest.mark.parametrize("budget", [0, 30, 150])
def test_the_human_budget_ends_demonstrations_and_corrections(budget):
    """Past max_human_steps nobody demonstrates, corrects or answers: the human's steps stop at the budget."""
    model = SACfD("MlpPolicy", human_env(), max_human_steps=budget, **FAST)
    recorder = StepRecorder()
    model.learn(TIMESTEPS, callback=recorder)
    human = [step["demonstration"] or step["intervention"] for step in recorder.steps]
    assert sum(human) == budget == model.human_steps == model.human_effort["human_steps"]  # one env: not a step past it
    spent_at = int(np.argmax(np.cumsum(human) >= budget))  # the step that spent it (0 for a budget of 0)
    assert not any(human[spent_at + 1 :]) and not any(model.env.get_attr("enabled"))
    assert model.replay_buffer.demonstrations.size() == budget


def test_without_a_budget_the_human_keeps_correcting():
    model = SACfD("MlpPolicy", human_env(), **FAST)
    recorder = StepRecorder()
    model.learn(TIMESTEPS, callback=recorder)
    assert any(step["intervention"] for step in recorder.steps) and all(model.env.get_attr("enabled"))


def test_a_success_that_is_not_a_bool_is_refused():
    env = make_vec_env(
        "RecapReach-v0",
        seed=0,
        wrapper_class=lambda env: InterventionWrapper(SuccessAsString(env), ReachExpert(noise=1.0, seed=0)),
    )
    model = SACfD("MlpPolicy", env, **FAST)
    with pytest.raises(ValueError, match=r"info\['is_success'\] must be a bool .*got str"):
        model.learn(TIMESTEPS)
    assert not model.ep_success_buffer
