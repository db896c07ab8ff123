"""
What SB3's own suite asks of every algorithm, asked of each of this library's (as SB3's test_save_load,
test_deterministic and test_vec_envs do): save/load round trips, seeded determinism, several envs in a VecEnv,
``set_env`` and ``reset_num_timesteps``. RECAP with either actor, the HG-DAgger peer and SACfD.
"""

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from stable_baselines3.common.env_util import make_vec_env

from sb3_recap import RECAP, HGDAgger, SACfD
from sb3_recap.common.argument_groups import group_arguments
from sb3_recap.common.wrappers import InterventionWrapper
from sb3_recap.envs import ReachExpert

# one worker runs the module: its trained fixtures (module scope) are built once, not once a worker
pytestmark = pytest.mark.xdist_group("conformance")

SMALL_EPISODIC = dict(
    n_steps=200,
    batch_size=32,
    policy_gradient_steps=5,
    policy_epochs=None,
    pretrain_gradient_steps=5,
    n_demo_episodes=1,
    final_policy_epochs=None,  # RECAP's 80-epoch last fit would be most of a tiny run's time
)
SMALL_CRITICS = dict(critic_gradient_steps=5, n_critics=2, critic_net_arch=[16])
ALGORITHMS = {
    "RECAP": (RECAP, "MlpPolicy", {**SMALL_EPISODIC, **SMALL_CRITICS, "labeling": "failure_point"}),
    "RECAP (flow)": (RECAP, "FlowMlpPolicy", {**SMALL_EPISODIC, **SMALL_CRITICS}),
    "HG-DAgger": (HGDAgger, "MlpPolicy", SMALL_EPISODIC),
    "SACfD": (SACfD, "MlpPolicy", dict(n_demo_episodes=1, learning_starts=0, batch_size=32, buffer_size=2000)),
}
BUDGET = 400


def human_envs(n_envs: int = 1):
    return make_vec_env(
        "RecapReach-v0",
        n_envs=n_envs,
        seed=0,
        wrapper_class=InterventionWrapper,
        wrapper_kwargs={"expert": ReachExpert(noise=1.0, seed=0), "trigger": "passive"},
    )


def make(name: str, n_envs: int = 1, seed: int = 0):
    algorithm, policy, kwargs = ALGORITHMS[name]
    if algorithm is not SACfD:  # SACfD's human is the envs' InterventionWrapper alone
        kwargs = {**kwargs, "expert": ReachExpert(noise=1.0, seed=0)}
    return algorithm(
        policy, human_envs(n_envs), seed=seed, policy_kwargs=dict(net_arch=[16]), **group_arguments(algorithm, kwargs)
    )


def observations(n: int = 4) -> np.ndarray:
    return np.stack([gym.make("RecapReach-v0").reset(seed=seed)[0] for seed in range(n)])


def parameters(model) -> dict[str, np.ndarray]:
    return {key: value.cpu().numpy().copy() for key, value in model.policy.state_dict().items()}


@pytest.fixture(scope="module", params=list(ALGORITHMS))
def trained(request):
    th.manual_seed(0)
    model = make(request.param)
    model.learn(BUDGET)
    return request.param, model


def test_save_load_gives_the_same_actions_and_parameters(trained, tmp_path):
    name, model = trained
    model.save(tmp_path / "model")
    extra = {} if isinstance(model, SACfD) else {"expert": ReachExpert()}
    loaded = type(model).load(tmp_path / "model", env=human_envs(), **extra)
    obs = observations()
    np.testing.assert_array_equal(loaded.predict(obs, deterministic=True)[0], model.predict(obs, deterministic=True)[0])
    before, after = parameters(model), parameters(loaded)
    assert before.keys() == after.keys()
    for key in before:
        np.testing.assert_array_equal(after[key], before[key], err_msg=f"{name}: {key}")


@pytest.mark.parametrize("name", list(ALGORITHMS))
def test_the_same_seed_gives_the_same_run(name):
    runs = []
    for seed in (3, 3, 4):  # one after the other: SB3 seeds torch's global generator when a model is built
        model = make(name, seed=seed)
        model.learn(BUDGET)
        runs.append(parameters(model))
    a, b, c = runs
    for key in a:
        np.testing.assert_array_equal(a[key], b[key], err_msg=f"{name}: {key}")
    assert any(not np.array_equal(a[key], c[key]) for key in a), f"{name}: another seed gave the same parameters"


@pytest.mark.parametrize("name", list(ALGORITHMS))
def test_several_envs_each_step_once_per_step(name):
    model = make(name, n_envs=3)
    model.learn(BUDGET)
    assert BUDGET <= model.num_timesteps < BUDGET + 3  # the budget, rounded up to a whole step of every env
    actions, _ = model.predict(observations(3), deterministic=True)
    assert actions.shape == (3, 7) and np.all(np.abs(actions) <= 1.0)


def test_set_env_then_continue_without_resetting_the_step_count(trained):
    _, model = trained
    before, new_env = model.num_timesteps, human_envs()
    model.set_env(new_env)
    model.learn(200, reset_num_timesteps=False)
    assert model.num_timesteps >= before + 200
    assert model.get_env() is new_env


def test_reset_num_timesteps_counts_again_from_zero(trained):
    _, model = trained
    model.learn(200, reset_num_timesteps=True)
    assert 200 <= model.num_timesteps < 200 + 200 + 1
