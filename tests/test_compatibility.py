"""What version 0.1 users had keeps working for one release: its zips load and act the same, its import paths resolve."""

import importlib
import pathlib

import gymnasium as gym
import numpy as np
import pytest

import sb3_recap
from sb3_recap import RECAP, HGDAgger
from sb3_recap.common.policies import FlowMatchingPolicy, GaussianActorPolicy

DATA = pathlib.Path(__file__).parent / "data"


@pytest.mark.parametrize(
    "name, algorithm, policy_class",
    [
        ("recap_gaussian", RECAP, GaussianActorPolicy),
        ("recap_flow", RECAP, FlowMatchingPolicy),
        ("hg_dagger", HGDAgger, GaussianActorPolicy),
    ],
)
def test_a_zip_saved_by_version_0_1_loads_and_acts_the_same(name, algorithm, policy_class):
    # saved by sb3_recap 0.1.0 (the flat layout): 300 env steps, policy net [8]; the actions it gave then are beside it
    model = algorithm.load(DATA / f"{name}_0.1.0.zip")
    assert isinstance(model.policy, policy_class)
    observations = np.linspace(-1, 1, 24 * 3).reshape(3, 24).astype(np.float32)
    actions, _ = model.predict(observations, deterministic=True)
    # float32 sums differ in the last bits between CPUs' BLAS kernels (Intel vs AMD); a wrong weight is far larger
    np.testing.assert_allclose(actions, np.load(DATA / f"{name}_0.1.0_actions.npy"), rtol=0, atol=1e-6)
    model.set_env(gym.make("RecapReach-v0"))  # its expert was saved as an import string and is rebuilt
    model.learn(200, reset_num_timesteps=False)  # and it trains on
    assert model.num_timesteps >= 500


@pytest.mark.parametrize("old, new", sorted(sb3_recap.MOVED_MODULES.items()))
def test_the_old_import_paths_are_the_new_modules(old, new):
    assert importlib.import_module(f"sb3_recap.{old}") is importlib.import_module(new)


def test_the_old_names_are_the_new_classes():
    from sb3_recap.policies import AdvantageConditionedPolicy  # 0.1's name of the Gaussian actor

    from sb3_recap.recap import FlowMlpPolicy, MlpPolicy

    assert AdvantageConditionedPolicy is GaussianActorPolicy is MlpPolicy and FlowMlpPolicy is FlowMatchingPolicy
