"""The HG-DAgger peer (sb3_recap/hg_dagger/hg_dagger.py): the same loop as RECAP, fitted on the human's steps only."""

import numpy as np
import pytest
from stable_baselines3.common.logger import configure

import sb3_recap  # noqa: F401
from sb3_recap.common.argument_groups import group_arguments
from sb3_recap.common.buffers import SOURCE_DEMONSTRATION
from sb3_recap.common.evaluation import evaluate_success_rate
from sb3_recap.envs import ReachExpert
from sb3_recap.hg_dagger.hg_dagger import HGDAgger, human_labels
from sb3_recap.recap import labeling

FAST = dict(
    n_steps=200,
    batch_size=64,
    policy_gradient_steps=20,
    policy_epochs=None,
    policy_reset=False,
    pretrain_gradient_steps=20,
    n_demo_episodes=2,
    policy_kwargs=dict(net_arch=[32, 32]),
)


def fast_peer(**kwargs):
    return HGDAgger(
        "MlpPolicy",
        "RecapReach-v0",
        **group_arguments(HGDAgger, {**FAST, "expert": ReachExpert(noise=0.5, seed=0), "seed": 0, **kwargs}),
    )


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    model = fast_peer()
    model.set_logger(configure(str(tmp_path_factory.mktemp("log")), ["csv"]))
    model.learn(800)
    return model


def test_human_labels_keep_only_the_humans_steps(trained):
    buffer = trained.episode_buffer
    labels = human_labels(buffer)
    np.testing.assert_array_equal(labels == labeling.POSITIVE, buffer.interventions & ~buffer.paused)
    assert np.all(labels[~buffer.interventions] == labeling.DISCARDED)
    demonstration = buffer.sources[buffer.episode_index()] == SOURCE_DEMONSTRATION
    corrections = buffer.interventions & ~demonstration
    assert corrections.any() and np.all(labels[corrections] == labeling.POSITIVE)
    np.testing.assert_array_equal(trained.last_labels, labels)


def test_the_fit_sees_only_human_steps(trained, monkeypatch):
    """Every observation of every minibatch is one the human acted in."""
    buffer = trained.episode_buffer
    human = buffer.observations[buffer.interventions]
    seen = []
    original = trained.policy.imitation_loss

    def recording(observations, chunks, valid, indicators):
        seen.append(observations.detach().numpy().copy())
        assert np.all(indicators.numpy() == labeling.POSITIVE)  # no dropout: the policy acts on what it learnt
        return original(observations, chunks, valid, indicators)

    monkeypatch.setattr(trained.policy, "imitation_loss", recording)
    trained.train(policy_gradient_steps=5)
    drawn = np.concatenate(seen)
    assert all(np.any(np.all(row == human, axis=1)) for row in drawn)


def test_no_value_is_fitted_and_figures_are_logged(trained):
    figures = trained.train(policy_gradient_steps=1)
    assert (
        "train/value_loss" not in figures
        and figures["hg_dagger/human_steps_fitted"] == trained.episode_buffer.interventions.sum()
    )
    assert not hasattr(trained, "critics") and trained.indicator_dropout == 0.0


def test_save_load_round_trip(trained, tmp_path):
    observations = trained.episode_buffer.observations[:16]
    actions, _ = trained.predict(observations, deterministic=True)
    trained.save(tmp_path / "peer")
    loaded = HGDAgger.load(tmp_path / "peer", expert=ReachExpert())
    assert isinstance(loaded, HGDAgger)
    np.testing.assert_array_equal(loaded.predict(observations, deterministic=True)[0], actions)


def test_policy_epochs_and_reset_reach_the_fit():
    model = fast_peer(policy_epochs=1.0, policy_reset=True, n_iterations=0)
    model.learn(10_000)  # demonstrations and pre-training only
    pretrained = model.policy
    model.n_iterations = None
    model.learn(300, reset_num_timesteps=False)
    assert model.policy is not pretrained
    human = int(model.episode_buffer.interventions.sum())
    assert model.policy_fit_steps(human) == int(np.ceil(human / 64))


@pytest.mark.slow
def test_imitation_of_a_clean_expert_learns():
    """
    Fitted on a clean expert's steps, the peer must succeed more often than its short pre-training. Without the fit
    the policy and the evaluation episodes are the same, so the gain is exactly 0; seeds 0-2 gain 0.27-0.43 here.
    """
    model = fast_peer(
        expert=ReachExpert(noise=0.0, seed=0),
        n_demo_episodes=3,
        pretrain_gradient_steps=20,
        n_steps=1000,
        policy_epochs=20,
        n_iterations=0,
    )
    model.learn(10_000)  # demonstrations and pre-training only
    before = evaluate_success_rate(model, n_episodes=30, seed=5)
    model.n_iterations = None
    model.learn(5000, reset_num_timesteps=False)
    after = evaluate_success_rate(model, n_episodes=30, seed=5)
    assert after >= before + 0.2, (before, after)


@pytest.mark.parametrize(
    "kwargs, message",
    [
        ({"intervention": "requests"}, "value function"),
        ({"expert": None}, "expert"),
        ({"policy_epochs": -1}, "policy_epochs"),
        ({"n_steps": 0}, "n_steps"),
    ],
)
def test_bad_arguments(kwargs, message):
    with pytest.raises(ValueError, match=message):
        fast_peer(**kwargs)
