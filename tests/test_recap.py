"""RECAP as an SB3 algorithm (sb3_recap/recap/recap.py): runs, save/load conformance, VecEnvs, bad input."""

import json
import zipfile

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from helpers import TINY_RECAP, StillExpert, StopAt
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.evaluation import evaluate_policy
from stable_baselines3.common.logger import configure
from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv

import sb3_recap  # noqa: F401
from sb3_recap import RECAP, calibration, labeling, metrics
from sb3_recap.common.argument_groups import group_arguments
from sb3_recap.common.buffers import SOURCE_DEMONSTRATION, SOURCE_ROLLOUT
from sb3_recap.common.evaluation import evaluate_success_rate
from sb3_recap.common.persistence import saved_arguments
from sb3_recap.common.policies import FlowMatchingPolicy
from sb3_recap.common.wrappers import InterventionWrapper
from sb3_recap.envs import ReachExpert
from sb3_recap.hg_dagger import HGDAgger

FAST = dict(
    n_steps=200,
    batch_size=64,
    policy_gradient_steps=20,
    policy_epochs=None,
    final_policy_epochs=None,  # RECAP's 80-epoch last fit would be most of a tiny run's time (its own tests set it)
    policy_reset=False,
    critic_gradient_steps=20,
    pretrain_gradient_steps=20,
    n_demo_episodes=2,
    n_critics=2,
    critic_net_arch=[32, 32],
    policy_kwargs=dict(net_arch=[32, 32]),
)


def fast_model(env="RecapReach-v0", policy="MlpPolicy", **kwargs):
    arguments = {**FAST, "expert": ReachExpert(noise=0.5, seed=0), "seed": 0, **kwargs}
    return RECAP(policy, env, **group_arguments(RECAP, arguments))


def train_fast_model(log_folder):
    model = fast_model()
    model.set_logger(configure(str(log_folder), ["csv"]))
    model.learn(600)
    return model


@pytest.fixture(scope="module")
def shared_log(tmp_path_factory):
    return tmp_path_factory.mktemp("log")


@pytest.fixture(scope="module")
def shared(shared_log):
    """A trained model for the tests that only read it."""
    return train_fast_model(shared_log)


@pytest.fixture
def trained(tmp_path):
    """A trained model of the test's own, for the tests that change it."""
    return train_fast_model(tmp_path / "log")


@pytest.mark.xdist_group("test_recap_shared")
def test_learn_collects_demonstrations_then_iterates(shared, shared_log):
    trained = shared
    buffer = trained.episode_buffer
    assert trained.num_timesteps >= 600
    demos = buffer.sources == SOURCE_DEMONSTRATION
    assert demos.sum() == 2 and (buffer.sources == SOURCE_ROLLOUT).sum() >= 1
    episode_of_step = buffer.episode_index()
    assert buffer.interventions[demos[episode_of_step]].all()  # demonstrations are expert steps throughout
    # every stored step was an env step (budget counts human steps too); steps of running episodes are not stored yet
    assert buffer.n_steps <= trained.num_timesteps
    assert trained.iteration >= 2
    logged = (shared_log / "progress.csv").read_text().splitlines()[0].split(",")
    for key in (
        "rollout/success_rate",
        "rollout/ep_len_mean",
        "train/value_loss",
        "train/policy_loss",
        "recap/positive_fraction",
        "recap/interventions_per_episode",
        "recap/human_steps",
        "time/fps",
    ):
        assert key in logged, key


@pytest.mark.parametrize("demonstration_labels", ["advantage", "positive"])
@pytest.mark.parametrize("correction_labels", ["advantage", "positive"])
@pytest.mark.xdist_group("test_recap_shared")
def test_positive_fraction_and_forced_positives(shared, demonstration_labels, correction_labels):
    shared.demonstration_labels, shared.correction_labels = demonstration_labels, correction_labels
    buffer = shared.episode_buffer
    values, _, _ = shared.values(buffer.observations)
    _, labels, _ = shared.compute_labels(values, shared.value_targets())
    demo_step = buffer.sources[buffer.episode_index()] == SOURCE_DEMONSTRATION
    corrections = buffer.interventions & ~demo_step
    assert corrections.any()
    nothing = np.zeros_like(corrections)
    forced = (corrections if correction_labels == "positive" else nothing) | (
        demo_step if demonstration_labels == "positive" else nothing
    )
    np.testing.assert_array_equal(shared.forced_positive_steps(), forced)
    ranked = ~forced & ~buffer.paused
    assert abs(np.sum(labels[ranked] == 1) - round(shared.positive_fraction * ranked.sum())) <= 1
    assert np.all(labels[forced] == 1)
    shared.demonstration_labels, shared.correction_labels = "advantage", "positive"


@pytest.mark.parametrize("failure_margin", ["hard", "soft"])
@pytest.mark.parametrize("human_weight", [1.0, 3.0])
@pytest.mark.xdist_group("test_recap_shared")
def test_human_weight_scales_the_human_steps_loss(shared, failure_margin, human_weight):
    labeling, margin, weight = shared.labeling, shared.failure_margin, shared.human_weight
    shared.labeling, shared.failure_margin, shared.human_weight = "failure_point", failure_margin, human_weight
    try:
        buffer = shared.episode_buffer
        values, _, _ = shared.values(buffer.observations)
        _, labels, _ = shared.compute_labels(values, shared.value_targets())
        weights, _ = shared.loss_weights(labels, values)
        shared.human_weight = 1.0
        unweighted, _ = shared.loss_weights(labels, values)
    finally:
        shared.labeling, shared.failure_margin, shared.human_weight = labeling, margin, weight
    human = buffer.interventions
    assert human.any() and (~human).any()
    np.testing.assert_allclose(weights[human], human_weight * unweighted[human])
    np.testing.assert_array_equal(weights[~human], unweighted[~human])


@pytest.mark.parametrize("human_weight", [0, -1.0, float("nan"), float("inf"), "2", True])
def test_bad_human_weight(human_weight):
    with pytest.raises(ValueError, match="human_weight"):
        fast_model(human_weight=human_weight)


@pytest.mark.xdist_group("test_recap_shared")
def test_fit_policy_outside_learn_fits_the_given_labels(shared):
    """A fresh model (no learn, no logger) fitted on another's episodes moves its positive actions onto them."""
    buffer = shared.episode_buffer
    model = fast_model()
    observations = buffer.observations[:64]
    target = np.full((64, 7), 0.5, dtype=np.float32)
    fake = buffer.subset(np.arange(buffer.n_episodes))
    fake.actions[:] = 0.5  # every stored action the same: the fit must learn it
    labels = np.full(fake.n_steps, labeling.POSITIVE, dtype=np.int8)
    before = np.abs(model.predict(observations, deterministic=True)[0] - target).mean()
    loss = model.fit_policy(labels, fake, gradient_steps=300)
    after = np.abs(model.predict(observations, deterministic=True)[0] - target).mean()
    assert np.isfinite(loss) and after < 0.05 < before
    assert model._n_updates == 300


@pytest.mark.xdist_group("test_recap_shared")
def test_fit_policy_draws_only_usable_steps(shared, monkeypatch):
    buffer = shared.episode_buffer
    model = fast_model()
    labels = np.full(buffer.n_steps, labeling.DISCARDED, dtype=np.int8)
    labels[:5] = labeling.POSITIVE
    weights = np.ones(buffer.n_steps)
    weights[0] = 0.0
    seen = []
    original = model.policy.imitation_loss

    def recording(observations, chunks, valid, indicators):
        seen.append(observations.detach().numpy().copy())
        return original(observations, chunks, valid, indicators)

    monkeypatch.setattr(model.policy, "imitation_loss", recording)
    model.fit_policy(labels, buffer, weights, gradient_steps=5)
    drawn = np.concatenate(seen)
    allowed = buffer.observations[1:5]
    assert all(np.any(np.all(row == allowed, axis=1)) for row in drawn)
    assert np.isnan(model.fit_policy(np.full(buffer.n_steps, labeling.DISCARDED, dtype=np.int8), buffer))


@pytest.mark.parametrize(
    "labels, weights, message",
    [
        ("short", None, "one entry per step"),
        ("unknown", None, "POSITIVE, NEGATIVE or DISCARDED"),
        (None, "negative", "weights"),
        (None, "nan", "weights"),
    ],
)
@pytest.mark.xdist_group("test_recap_shared")
def test_fit_policy_bad_input(shared, labels, weights, message):
    buffer = shared.episode_buffer
    good = np.full(buffer.n_steps, labeling.POSITIVE, dtype=np.int8)
    labels = {None: good, "short": good[:3], "unknown": np.full(buffer.n_steps, 5, dtype=np.int8)}[labels]
    weights = {None: None, "negative": -np.ones(buffer.n_steps), "nan": np.full(buffer.n_steps, np.nan)}[weights]
    with pytest.raises(ValueError, match=message):
        fast_model().fit_policy(labels, buffer, weights, gradient_steps=1)


@pytest.mark.parametrize("decay", [0.0, 0.9])
@pytest.mark.xdist_group("test_recap_shared")
def test_fit_policy_ends_at_the_moving_average_of_its_iterates(shared, decay):
    """The fitted weights are the warmed-up moving average of the weights after each minibatch (0: the last ones)."""
    buffer = shared.episode_buffer
    model = fast_model(policy_ema_decay=decay)
    parameters = list(model.policy.parameters())
    iterates = [[parameter.detach().clone() for parameter in parameters]]
    optimizer_step = model.policy.optimizer.step

    def recording_step(*args, **kwargs):
        result = optimizer_step(*args, **kwargs)
        iterates.append([parameter.detach().clone() for parameter in parameters])
        return result

    model.policy.optimizer.step = recording_step
    model.fit_policy(np.full(buffer.n_steps, labeling.POSITIVE, dtype=np.int8), buffer, gradient_steps=30)
    expected = iterates[0] if decay > 0 else iterates[-1]
    for step, weights in enumerate(iterates[1:] if decay > 0 else []):
        kept = min(decay, (1 + step) / (10 + step))
        expected = [kept * average + (1 - kept) * new for average, new in zip(expected, weights, strict=True)]
    for parameter, average, last in zip(parameters, expected, iterates[-1], strict=True):
        th.testing.assert_close(parameter.detach(), average, rtol=1e-5, atol=1e-6)
        if decay > 0 and parameter.numel() > 1:
            assert not th.allclose(parameter.detach(), last)  # the average, not the last iterate


@pytest.mark.parametrize("decay", [-0.1, 1.0, float("nan"), "0.9", True])
@pytest.mark.parametrize("algorithm", ["recap", "hg_dagger"])
def test_bad_policy_ema_decay(decay, algorithm):
    with pytest.raises(ValueError, match="policy_ema_decay"):
        if algorithm == "recap":
            fast_model(policy_ema_decay=decay)
        else:
            HGDAgger("MlpPolicy", "RecapReach-v0", expert=ReachExpert(), fit_kwargs=dict(policy_ema_decay=decay))


@pytest.mark.parametrize("epochs, usable, expected", [(None, 1000, 20), (1, 640, 10), (2.5, 640, 25), (1, 10, 1)])
def test_policy_fit_steps_follow_epochs(epochs, usable, expected):
    model = fast_model(policy_epochs=epochs)  # batch 64, policy_gradient_steps 20
    assert model.policy_fit_steps(usable) == expected


def test_policy_epochs_grow_the_fit_with_the_data(tmp_path):
    model = fast_model(policy_epochs=2.0)
    model.set_logger(configure(str(tmp_path), ["csv"]))
    model.learn(600)
    rows = (tmp_path / "progress.csv").read_text().splitlines()
    header = rows[0].split(",")
    updates = [int(float(row.split(",")[header.index("train/n_updates")])) for row in rows[1:]]
    increments = np.diff([0, *updates])
    # after pre-training (20 steps), each iteration fits ceil(2 * usable / 64) steps, and usable grows
    assert increments[0] == 20 and np.all(np.diff(increments[1:]) > 0)


@pytest.mark.parametrize("algorithm", ["recap", "hg_dagger"])
@pytest.mark.parametrize("final_epochs", [None, 6.0])
def test_final_policy_epochs_set_only_the_last_fit_of_learn(algorithm, final_epochs, monkeypatch):
    settings = dict(policy_epochs=1.0, final_policy_epochs=final_epochs, n_demo_episodes=2)
    if algorithm == "recap":
        model = fast_model(**settings)
    else:
        peer = {key: value for key, value in FAST.items() if "critic" not in key}
        model = HGDAgger(
            "MlpPolicy",
            "RecapReach-v0",
            **group_arguments(HGDAgger, {**peer, "expert": ReachExpert(noise=0.5, seed=0), **settings}),
        )
    fits = []
    fit_policy = type(model).fit_policy

    def spy_fit_policy(self, labels, buffer=None, weights=None, gradient_steps=None):
        drawn = np.asarray(labels) != labeling.DISCARDED
        usable = int((drawn & (weights > 0) if weights is not None else drawn).sum())
        if gradient_steps is None:  # an iteration's fit (the pre-training passes its own count)
            fits.append((self.policy_fit_steps(usable), usable))
        return fit_policy(self, labels, buffer, weights, gradient_steps)

    monkeypatch.setattr(type(model), "fit_policy", spy_fit_policy)
    model.learn(700)  # demonstrations, then iterations of 200 steps: the last collects what is left
    iterations = [(steps, usable) for steps, usable in fits if usable]
    assert len(iterations) >= 2
    assert all(steps == int(np.ceil(usable / model.batch_size)) for steps, usable in iterations[:-1])
    steps, usable = iterations[-1]
    assert steps == int(np.ceil((final_epochs or 1.0) * usable / model.batch_size))
    assert model.policy_epochs == 1.0 and model.policy_fit_steps(640) == 10  # one epoch again after learn


def test_policy_reset_refits_from_fresh_weights(monkeypatch):
    model = fast_model(policy_reset=True, n_iterations=0)
    model.learn(10_000)  # demonstrations and pre-training only
    pretrained = model.policy
    model.n_iterations = None
    model.learn(400, reset_num_timesteps=False)
    assert model.policy is not pretrained
    kept = fast_model(policy_reset=False, n_iterations=0)
    kept.learn(10_000)
    first = kept.policy
    kept.n_iterations = None
    kept.learn(400, reset_num_timesteps=False)
    assert kept.policy is first


@pytest.mark.slow
@pytest.mark.parametrize("fit", [True, False])
def test_recap_with_corrections_learns_where_pretraining_fails(fit):
    """
    SB3's test_identity idea on the reach task: three demonstrations and a short pre-training leave a policy that
    almost never succeeds; 8,000 env steps of RECAP with a passive human must lift it by a clear margin on the same
    seeded episodes. The control (``fit=False``: no policy fit after pre-training) shows that the margin comes from
    the fit, not from the test.
    """
    model = RECAP(
        "MlpPolicy",
        "RecapReach-v0",
        expert=ReachExpert(noise=0.3, seed=0),
        seed=0,
        n_demo_episodes=3,
        pretrain_gradient_steps=100,
        n_steps=1000,
        batch_size=128,
        policy_epochs=10 if fit else None,
        learning_rate=3e-4,
        positive_fraction=0.3,
        policy_kwargs=dict(net_arch=[64, 64]),
        n_iterations=0,
        fit_kwargs=dict(final_policy_epochs=None, policy_gradient_steps=0, policy_reset=False, indicator_dropout=0.3),
        labeling_kwargs=dict(advantage_n_steps=None),
        critic_kwargs=dict(critic_gradient_steps=100, n_critics=2, critic_net_arch=[64, 64]),
    )
    model.learn(10_000)  # demonstrations and pre-training only
    before = evaluate_success_rate(model, n_episodes=50, seed=123)
    model.n_iterations = None
    model.learn(8000, reset_num_timesteps=False)  # 8,000 more env steps
    after = evaluate_success_rate(model, n_episodes=50, seed=123)
    if fit:
        assert before <= 0.2 and after >= before + 0.4, (before, after)
    else:
        assert abs(after - before) <= 0.1, (before, after)


@pytest.mark.xdist_group("test_recap_shared")
def test_predict_single_and_batched(shared):
    trained = shared
    env = gym.make("RecapReach-v0")
    obs, _ = env.reset(seed=0)
    action, state = trained.predict(obs, deterministic=True)
    assert action.shape == (7,) and state is None
    batch = np.stack([obs, env.reset(seed=1)[0]])
    actions, _ = trained.predict(batch, deterministic=True)
    assert actions.shape == (2, 7)
    np.testing.assert_allclose(actions[0], action, atol=1e-6)
    stochastic = np.stack([trained.predict(obs, deterministic=False)[0] for _ in range(5)])
    assert np.all(np.abs(stochastic) <= 1.0) and np.ptp(stochastic, axis=0).max() > 0


@pytest.mark.parametrize("guidance, collection_guidance, collected_with", [(2.0, 1.0, 1.0), (2.0, None, 2.0), (1.0, 1.5, 1.5)])
def test_collection_acts_with_collection_guidance_and_predict_with_guidance(
    guidance, collection_guidance, collected_with, tmp_path, monkeypatch
):
    model = fast_model(guidance=guidance, collection_guidance=collection_guidance, n_iterations=2)
    model.set_logger(configure(str(tmp_path), ["csv"]))
    collected, predicted = [], []
    forward = type(model.policy).forward

    def spy_forward(policy, obs, deterministic=False):
        collected.append(policy.guidance)
        return forward(policy, obs, deterministic)

    monkeypatch.setattr(type(model.policy), "forward", spy_forward)
    observation = gym.make("RecapReach-v0").reset(seed=0)[0]

    class PredictEveryStep(BaseCallback):  # a callback's evaluation between collection steps sees the deployed policy
        def _on_step(self) -> bool:
            predicted.append(self.model.policy.guidance)
            self.model.predict(observation, deterministic=True)
            return True

    model.learn(400, callback=PredictEveryStep())
    assert collected and set(collected) == {collected_with}
    assert predicted and set(predicted) == {guidance} and model.policy.guidance == guidance
    model.save(tmp_path / "recap")
    loaded = RECAP.load(tmp_path / "recap", expert=ReachExpert())
    assert loaded.policy.guidance == guidance and loaded.collection_guidance == collection_guidance


@pytest.mark.parametrize("guidance", [1.0, 2.0])
def test_a_zip_saved_before_collection_guidance_collects_with_guidance(guidance, tmp_path):
    model = fast_model(guidance=guidance)
    model.save(tmp_path / "new")
    with zipfile.ZipFile(tmp_path / "new.zip") as archive:
        parts = {name: archive.read(name) for name in archive.namelist()}
    data = json.loads(parts["data"])
    del data["collection_guidance"]
    with zipfile.ZipFile(tmp_path / "old.zip", "w") as archive:
        for name, content in {**parts, "data": json.dumps(data).encode()}.items():
            archive.writestr(name, content)
    assert RECAP.load(tmp_path / "new", expert=ReachExpert()).collection_guidance == 1.0
    old = RECAP.load(tmp_path / "old", expert=ReachExpert())
    assert old.collection_guidance is None and old.policy.guidance == guidance
    assert RECAP.load(tmp_path / "old", expert=ReachExpert(), collection_guidance=1.25).collection_guidance == 1.25


@pytest.mark.parametrize("name", sorted(RECAP.added_since_first_save))
def test_a_zip_saved_before_an_argument_existed_loads_as_it_was_saved(name, tmp_path):
    fast_model().save(tmp_path / "new")
    with zipfile.ZipFile(tmp_path / "new.zip") as archive:
        parts = {part: archive.read(part) for part in archive.namelist()}
    data = json.loads(parts["data"])
    del data[name]
    with zipfile.ZipFile(tmp_path / "old.zip", "w") as archive:
        for part, content in {**parts, "data": json.dumps(data).encode()}.items():
            archive.writestr(part, content)
    assert getattr(RECAP.load(tmp_path / "old", expert=ReachExpert()), name) == RECAP.added_since_first_save[name]


def test_critic_bootstrap_and_priors_reach_the_ensemble_its_fit_and_a_saved_model(tmp_path, monkeypatch):
    model = fast_model(critic_bootstrap=True, critic_prior_scale=2.0)
    assert model.critics.bootstrap and model.critics.prior_scale == 2.0
    fitted_with = []
    fit = model.critics.fit
    monkeypatch.setattr(model.critics, "fit", lambda *args, **kwargs: fitted_with.append(kwargs) or fit(*args, **kwargs))
    model.learn(600)
    buffer = model.episode_buffer
    # every iteration's fit weighs the steps by their episodes, so that a member's draw of an episode holds for all its
    # steps and every later fit: each fit's ids are the start of the final buffer's
    sizes = [len(kwargs["episodes"]) for kwargs in fitted_with]
    assert len(sizes) >= 2 and sizes == sorted(sizes) and sizes[-1] <= buffer.n_steps
    assert all(np.array_equal(kwargs["episodes"], buffer.episode_index()[: len(kwargs["episodes"])]) for kwargs in fitted_with)
    model.save(tmp_path / "bootstrapped")
    loaded = RECAP.load(tmp_path / "bootstrapped", expert=ReachExpert())
    assert loaded.critic_bootstrap and loaded.critic_prior_scale == 2.0
    np.testing.assert_array_equal(
        loaded.critics.bootstrap_weights(np.arange(50)), model.critics.bootstrap_weights(np.arange(50))
    )
    # the per-member values: the fixed priors came back with the trained weights
    np.testing.assert_array_equal(loaded.values(buffer.observations[:20])[2], model.values(buffer.observations[:20])[2])
    assert not fast_model().critics.bootstrap  # the default: members differ by their initialisations only


@pytest.mark.xdist_group("test_recap_shared")
def test_save_load_identical_actions_and_values(shared, tmp_path):
    trained = shared
    observations = np.stack([gym.make("RecapReach-v0").reset(seed=seed)[0] for seed in range(8)])
    actions, _ = trained.predict(observations, deterministic=True)
    values = trained.values(observations)
    trained.save(tmp_path / "recap")
    loaded = RECAP.load(tmp_path / "recap", expert=ReachExpert())
    np.testing.assert_array_equal(loaded.predict(observations, deterministic=True)[0], actions)
    for original, reloaded in zip(values, loaded.values(observations), strict=True):
        np.testing.assert_array_equal(original, reloaded)
    assert loaded.policy.net_arch == [32, 32] and loaded.critics.n_critics == 2
    assert loaded.iteration == trained.iteration and loaded.num_timesteps == trained.num_timesteps


def test_learn_again_after_load_and_continue_timesteps(trained, tmp_path):
    trained.save(tmp_path / "recap")
    trained.save_episode_buffer(tmp_path / "episodes")
    env = make_vec_env(
        "RecapReach-v0", n_envs=1, seed=3, wrapper_class=InterventionWrapper, wrapper_kwargs={"expert": ReachExpert()}
    )
    loaded = RECAP.load(tmp_path / "recap", env=env, expert=ReachExpert())
    loaded.load_episode_buffer(tmp_path / "episodes")
    assert loaded.episode_buffer.n_episodes == trained.episode_buffer.n_episodes
    before = loaded.num_timesteps
    loaded.learn(200, reset_num_timesteps=False)
    assert loaded.num_timesteps >= before + 200
    # demonstrations are not collected twice
    assert (loaded.episode_buffer.sources == SOURCE_DEMONSTRATION).sum() == 2


def test_reset_num_timesteps_false_continues(trained):
    start = trained.num_timesteps
    iteration = trained.iteration
    trained.learn(200, reset_num_timesteps=False)
    assert trained.num_timesteps >= start + 200 and trained.iteration == iteration + 1
    trained.learn(200)  # reset: the counter starts again
    assert 200 <= trained.num_timesteps < start


def test_exclude_and_include_params(trained, tmp_path):
    defaults = saved_arguments(RECAP)
    trained.positive_fraction = 0.25
    trained.save(tmp_path / "recap", exclude=["positive_fraction"])
    with pytest.warns(UserWarning, match=r"does not hold \['positive_fraction'\]: loading it with today's defaults"):
        assert RECAP.load(tmp_path / "recap").positive_fraction == defaults["positive_fraction"]  # the constructor's
    trained.positive_fraction = 0.2
    trained.save(tmp_path / "recap", exclude=["policy_gradient_steps"], include=["positive_fraction"])
    with pytest.warns(UserWarning, match=r"policy_gradient_steps=500"):
        loaded = RECAP.load(tmp_path / "recap")
    assert loaded.positive_fraction == 0.2 and loaded.policy_gradient_steps == defaults["policy_gradient_steps"]


@pytest.mark.xdist_group("test_recap_shared")
def test_set_parameters_errors_and_round_trip(shared):
    trained = shared
    params = trained.get_parameters()
    assert set(params) == {"policy", "policy.optimizer", "critics", "critics.optimizer"}
    other = fast_model(seed=1)
    other.set_parameters(params, exact_match=True)
    obs = gym.make("RecapReach-v0").reset(seed=0)[0]
    np.testing.assert_array_equal(other.predict(obs, deterministic=True)[0], trained.predict(obs, deterministic=True)[0])
    with pytest.raises(ValueError):
        other.set_parameters({"policy": params["policy"]}, exact_match=True)
    broken = {**params, "policy": {**params["policy"], "mean_head.weight": th.zeros(3, 3)}}
    with pytest.raises(RuntimeError):
        other.set_parameters(broken, exact_match=True)


def test_set_env_wraps_and_checks(trained):
    trained.set_env(gym.make("RecapReach-v0"))
    assert trained.get_env().env_is_wrapped(InterventionWrapper) == [True]
    with pytest.raises(ValueError, match="InterventionWrapper"):
        trained.set_env(make_vec_env("RecapReach-v0", n_envs=1))
    pendulum = make_vec_env(
        "Pendulum-v1",
        n_envs=1,
        wrapper_class=InterventionWrapper,
        wrapper_kwargs={"expert": ReachExpert(), "trigger": "passive"},
    )
    with pytest.raises(ValueError, match="Observation spaces do not match"):  # wrapped as asked: the spaces are what's wrong
        trained.set_env(pendulum)
    requests_envs = make_vec_env(
        "RecapReach-v0",
        n_envs=1,
        wrapper_class=InterventionWrapper,
        wrapper_kwargs={"expert": ReachExpert(), "trigger": "requests"},
    )
    with pytest.raises(ValueError, match="must match"):
        trained.set_env(requests_envs)  # the model's intervention is "passive"


def test_expert_import_string_survives_save(tmp_path):
    model = fast_model(expert="sb3_recap.envs:ReachExpert", expert_kwargs={"noise": 0.5})
    model.save(tmp_path / "recap")
    loaded = RECAP.load(tmp_path / "recap")
    assert isinstance(loaded.expert, ReachExpert) and loaded.expert.noise == 0.5


@pytest.mark.parametrize("vec_env_cls", [DummyVecEnv, SubprocVecEnv])
def test_vec_envs(vec_env_cls):
    env = make_vec_env(
        "RecapReach-v0",
        n_envs=2,
        seed=0,
        vec_env_cls=vec_env_cls,
        wrapper_class=InterventionWrapper,
        wrapper_kwargs={"expert": "sb3_recap.envs:ReachExpert"},
    )
    model = fast_model(env, expert="sb3_recap.envs:ReachExpert")
    model.learn(400)
    assert model.num_timesteps >= 400 and model.episode_buffer.n_episodes >= 2
    mean_reward, _ = evaluate_policy(model, model.get_env(), n_eval_episodes=2, warn=False)
    assert np.isfinite(mean_reward)
    env.close()


def test_autonomous_without_expert(capsys):
    model = fast_model(expert=None, verbose=1)
    model.learn(300)
    assert "autonomous" in capsys.readouterr().out
    buffer = model.episode_buffer
    assert not buffer.interventions.any() and not (buffer.sources == SOURCE_DEMONSTRATION).any()


def test_progress_bar_and_evaluate_policy():
    model = fast_model(n_demo_episodes=0)
    model.learn(200, progress_bar=True)
    mean_reward, _ = evaluate_policy(model, gym.make("RecapReach-v0"), n_eval_episodes=2, warn=False)
    assert -200 <= mean_reward <= 0


def test_total_timesteps_zero_does_nothing():
    model = fast_model()
    model.learn(0)
    assert model.num_timesteps == 0 and model.episode_buffer.n_episodes == 0


def test_the_last_iteration_collects_only_what_is_left_of_the_budget():
    model = fast_model(expert=None)  # n_steps=200
    model.learn(250)
    assert model.num_timesteps == 250 and model.iteration == 2


@pytest.mark.parametrize("n_iterations", [0, 2])
def test_n_iterations_stops_learn_with_budget_left(n_iterations):
    model = fast_model(n_iterations=n_iterations)
    model.learn(5000)
    assert model.iteration == n_iterations and model.num_timesteps < 5000 and model.demonstrations_collected
    assert model.episode_buffer.iterations.max() == n_iterations  # 0: the demonstrations alone (behaviour cloning)


class NeverEnds(gym.Env):
    """Never terminates nor truncates, with no spec and no TimeLimit: only max_episode_steps can end an episode."""

    observation_space = gym.spaces.Box(-1.0, 1.0, (3,), np.float32)
    action_space = gym.spaces.Box(-1.0, 1.0, (2,), np.float32)

    def __init__(self):
        self.resets = 0

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.resets += 1
        return self.np_random.uniform(-1, 1, 3).astype(np.float32), {"distance": float(self.resets)}

    def step(self, action):
        return self.np_random.uniform(-1, 1, 3).astype(np.float32), -1.0, False, False, {"is_success": False}


NEVER_ENDS = dict(  # n_steps and n_demo_episodes stay at their defaults, 2000 and 20: the budget must stop both
    batch_size=32,
    policy_gradient_steps=5,
    policy_epochs=None,
    critic_gradient_steps=5,
    pretrain_gradient_steps=5,
    n_critics=2,
    intervention="none",
    max_episode_steps=100,
    seed=0,
)


@pytest.mark.parametrize("expert", [StillExpert(), None], ids=["demonstrations", "autonomous"])
def test_episodes_that_never_end_are_truncated_at_max_episode_steps(expert):
    model = RECAP("MlpPolicy", NeverEnds(), expert=expert, **group_arguments(RECAP, NEVER_ENDS))
    model.learn(300, callback=StopAt(3000))  # the demonstrations never ended here before
    buffer = model.episode_buffer
    assert model.num_timesteps == 300
    np.testing.assert_array_equal(buffer.episode_lengths, [100, 100, 100])
    assert buffer.truncations.all() and not buffer.successes.any()
    np.testing.assert_array_equal(buffer.initial_distances, [1, 2, 3])  # each episode's from its own reset
    assert (buffer.sources == (SOURCE_ROLLOUT if expert is None else SOURCE_DEMONSTRATION)).all()


def test_each_env_is_truncated_on_its_own():
    model = RECAP("MlpPolicy", make_vec_env(NeverEnds, n_envs=2, seed=0), expert=None, **group_arguments(RECAP, NEVER_ENDS))
    model.learn(300, callback=StopAt(3000))
    assert model.num_timesteps == 300
    np.testing.assert_array_equal(model.episode_buffer.episode_lengths, [100, 100])
    assert [len(record["actions"]) for record in model._in_progress] == [50, 50]  # the next episodes, half-way


def test_a_budget_shorter_than_one_demonstration():
    model = RECAP("MlpPolicy", NeverEnds(), expert=StillExpert(), **group_arguments(RECAP, NEVER_ENDS))
    model.learn(50, callback=StopAt(3000))
    assert model.num_timesteps == 50 and model.episode_buffer.n_episodes == 0


def test_an_episode_past_max_episode_steps_under_a_vec_env_wrapper_is_refused():
    from stable_baselines3.common.vec_env import VecMonitor

    model = RECAP(
        "MlpPolicy",
        VecMonitor(DummyVecEnv([NeverEnds])),
        expert=None,
        **group_arguments(RECAP, {**NEVER_ENDS, "max_episode_steps": 10}),
    )
    with pytest.raises(ValueError, match=r"env 0's episode reached max_episode_steps=10 without ending.*VecMonitor"):
        model.learn(100)


class DiscreteActions(gym.Env):
    observation_space = gym.spaces.Box(-1, 1, (3,))
    action_space = gym.spaces.Discrete(3)


class DictObservations(gym.Env):
    observation_space = gym.spaces.Dict({"x": gym.spaces.Box(-1, 1, (3,))})
    action_space = gym.spaces.Box(-1, 1, (2,))


@pytest.mark.parametrize(
    "kwargs, message",
    [
        ({"env": DiscreteActions()}, "Box action spaces"),
        ({"env": DictObservations()}, "flat Box observation"),
        ({"n_critics": 0}, "n_critics"),
        ({"positive_fraction": 0.0}, "positive_fraction"),
        ({"positive_fraction": 1.0}, "positive_fraction"),
        ({"positive_fraction": float("nan")}, "positive_fraction"),
        ({"indicator_dropout": 1.0}, "indicator_dropout"),
        ({"guidance": 0.5}, "guidance"),
        ({"collection_guidance": 0.5}, "guidance"),
        ({"collection_guidance": float("nan")}, "guidance"),
        ({"labeling": "by_vibes"}, "labeling"),
        ({"intervention": "telepathy"}, "intervention"),
        ({"n_steps": 0}, "n_steps"),
        ({"failure_cost": -1.0}, "failure_cost"),
        ({"failure_cost": "automatic"}, "failure_cost"),
        ({"advantage_n_steps": 0}, "advantage_n_steps"),
        ({"relabel_steps": 0}, "relabel_steps"),
        ({"demonstration_labels": "sometimes"}, "demonstration_labels"),
        ({"correction_labels": "never"}, "correction_labels"),
        ({"policy_epochs": 0}, "policy_epochs"),
        ({"policy_epochs": float("inf")}, "policy_epochs"),
        ({"policy_epochs": "10"}, "policy_epochs"),
        ({"final_policy_epochs": 0}, "final_policy_epochs"),
        ({"final_policy_epochs": float("nan")}, "final_policy_epochs"),
        ({"policy_reset": "yes"}, "policy_reset"),
        ({"n_iterations": -1}, "n_iterations"),
        ({"n_iterations": 1.5}, "n_iterations"),
        ({"expert": object()}, "predict"),
        ({"critic_bootstrap": "yes"}, "critic_bootstrap must be a bool"),
        ({"critic_bootstrap": 1}, "critic_bootstrap must be a bool"),
        ({"critic_prior_scale": -1.0}, "critic_prior_scale must be a finite number >= 0"),
        ({"critic_prior_scale": float("nan")}, "critic_prior_scale"),
        ({"critic_prior_scale": True}, "critic_prior_scale"),
    ],
)
def test_bad_arguments(kwargs, message):
    arguments = {"env": "RecapReach-v0", **kwargs}
    with pytest.raises(ValueError, match=message):
        fast_model(**arguments)


@pytest.mark.parametrize("bad_action", [np.zeros(6, dtype=np.float32), np.full(7, np.nan, dtype=np.float32)])
def test_expert_returning_bad_actions(bad_action):
    class BadExpert:
        def predict(self, observation, deterministic=True):
            return bad_action, None

    model = fast_model(expert=BadExpert())
    with pytest.raises(ValueError, match="expert BadExpert returned"):
        model.learn(200)


@pytest.mark.parametrize(
    "variant",
    [
        {"labeling": "failure_point"},
        {"labeling": "failure_point", "success_labels": "all_positive", "failure_point_smoothing": 3},
        {"labeling": "failure_point", "failure_margin": "soft"},
        {"labeling": "trajectory", "value_training_data": "success"},
        {"advantage_n_steps": 10},
    ],
)
def test_labelling_variants_run_and_log(variant, tmp_path):
    model = fast_model(**variant)
    model.set_logger(configure(str(tmp_path), ["csv"]))
    model.learn(600)
    buffer = model.episode_buffer
    labels, values = model.last_labels, model.last_values
    assert labels.shape == values.shape == (buffer.n_steps,)
    assert np.all(labels[model.forced_positive_steps()] == 1)
    robot_failed = ~buffer.successes[buffer.episode_index()] & ~model.forced_positive_steps()
    assert robot_failed.any()
    if variant.get("labeling") == "failure_point":
        # failed episodes: discarded before K (or the soft margin), negative from it on; never positive
        assert set(np.unique(labels[robot_failed])) <= {-1, 0}
    else:
        assert not np.any(labels == -1)  # nothing is discarded without failure point detection
    header = (tmp_path / "progress.csv").read_text().splitlines()[0].split(",")
    for key in ("labels/negative_precision", "labels/negative_recall", "labels/failure_point_error"):
        assert key in header


def model_with_iterations(n_iterations=4, **kwargs):
    """A model whose buffer holds n_iterations of (noisy expert) episodes, without training between them."""
    model = fast_model(**kwargs)
    model.set_logger(configure(None, []))
    model.learn(model.n_steps)  # demonstrations and pre-training, then one iteration of what is left of n_steps
    env = model.env
    for _ in range(n_iterations - 1):
        model.iteration += 1
        model.collect_rollouts(env, model._init_callback(None), model.n_steps)
    return model


@pytest.mark.parametrize("labeling", ["trajectory", "failure_point"])
def test_relabel_steps_caps_the_labelled_steps(labeling, monkeypatch):
    model = model_with_iterations(relabel_steps=300, labeling=labeling, intervention="requests")
    buffer = model.episode_buffer
    assert buffer.n_steps > 2 * model.relabel_steps
    seen = []
    forward = model.critics.values_and_risk  # values() and failure_probability() read it

    def counted(observations, *args):
        seen.append(len(observations))
        return forward(observations, *args)

    monkeypatch.setattr(model.critics, "values_and_risk", counted)
    figures = model.train()
    chosen = model.last_relabelled
    newest = np.flatnonzero(buffer.iterations == buffer.iterations.max())
    assert set(newest) <= set(chosen)  # the newest iteration's episodes are always relabelled
    relabelled_steps = int(buffer.episode_lengths[chosen].sum())
    longest = int(buffer.episode_lengths.max())
    assert model.relabel_steps - longest < relabelled_steps <= model.relabel_steps
    assert seen == [relabelled_steps]  # the critics scored the relabelled steps only
    assert model.last_labels.shape == model.last_values.shape == (relabelled_steps,)
    assert figures["recap/relabelled_steps"] == relabelled_steps
    assert figures["recap/buffer_steps"] == buffer.n_steps


def test_relabelled_older_episodes_are_a_uniform_sample():
    # room beside the newest iteration's ~200 steps for the longest (100-step) older episode: each one can be drawn
    model = model_with_iterations(relabel_steps=400)
    buffer = model.episode_buffer
    older = np.flatnonzero(buffer.iterations != buffer.iterations.max())
    draws = 400
    counts = np.zeros(buffer.n_episodes)
    for _ in range(draws):
        counts[model.relabelled_episodes()] += 1
    share = counts[older] / draws
    # a long episode is as likely to be drawn as a short one: no share strays far from the mean
    assert share.std() < 0.1 and share.min() > 0 and share.max() < 1, share


def test_everything_is_relabelled_under_the_cap_or_without_one():
    for relabel_steps in (None, 10**6):
        model = model_with_iterations(n_iterations=2, relabel_steps=relabel_steps)
        state = model._rng.bit_generator.state
        np.testing.assert_array_equal(model.relabelled_episodes(), np.arange(model.episode_buffer.n_episodes))
        assert model._rng.bit_generator.state == state  # no draw: runs under the cap are as before the cap existed


def test_value_training_data_success_fits_on_successes_only():
    model = fast_model(value_training_data="success")
    model.learn(600)
    buffer = model.episode_buffer
    chosen = model.value_training_steps()
    if buffer.successes.any():
        np.testing.assert_array_equal(chosen, buffer.successes[buffer.episode_index()])
    else:
        assert chosen.all()


@pytest.mark.parametrize(
    "kwargs, message",
    [
        ({"labeling": "failure_point", "success_labels": "some"}, "success_labels"),
        ({"failure_margin": "wide"}, "failure_margin"),
        ({"value_training_data": "failures"}, "value_training_data"),
        ({"failure_point_smoothing": 0}, "failure_point_smoothing"),
        ({"margin_decay": 1.0}, "margin_decay"),
    ],
)
def test_bad_labelling_arguments(kwargs, message):
    with pytest.raises(ValueError, match=message):
        fast_model(**kwargs)


def test_requests_mode_asks_calibrates_and_accounts(tmp_path):
    model = fast_model(intervention="requests", target_request_rate=0.1)
    model.set_logger(configure(str(tmp_path), ["csv"]))
    model.learn(1000)
    buffer = model.episode_buffer
    assert np.isfinite(model.uncertainty_threshold)
    rollout_steps = ~(buffer.sources == SOURCE_DEMONSTRATION)[buffer.episode_index()]
    assert buffer.help_requested[rollout_steps].any() and buffer.paused[rollout_steps].any()
    # nobody watches: attention only while the human responds or controls
    attention = buffer.attention & rollout_steps
    assert np.all(attention <= (buffer.paused | buffer.interventions))
    assert attention.sum() < rollout_steps.sum()
    header = (tmp_path / "progress.csv").read_text().splitlines()[0].split(",")
    for key in ("human/attention_steps", "human/threshold", "human/uncertainty_auroc", "human/request_rate"):
        assert key in header


class HelpReasons(BaseCallback):
    """Every ``info["help_reason"]`` of the rollouts."""

    def __init__(self):
        super().__init__()
        self.reasons = []

    def _on_step(self) -> bool:
        self.reasons += [info["help_reason"] for info in self.locals["infos"] if info.get("help_reason")]
        return True


@pytest.mark.parametrize("request_on", ["novelty", "risk", "either", "progress"])
def test_request_on_asks_on_its_signal_with_its_own_threshold(request_on, tmp_path):
    model = fast_model(intervention="requests", request_on=request_on, target_request_rate=0.1)
    model.set_logger(configure(str(tmp_path), ["csv"]))
    reasons = HelpReasons()
    model.learn(1000, callback=reasons)
    novelty_used, risk_used = request_on in ("novelty", "either"), request_on in ("risk", "either")
    assert np.isfinite(model.uncertainty_threshold) == novelty_used
    assert np.isfinite(model.failure_risk_threshold) == risk_used
    assert 0.0 <= model.failure_risk_threshold <= 1.0 or not risk_used
    assert np.isfinite(model.steps_lost_threshold) == (request_on == "progress")
    assert reasons.reasons, "no request was made"
    kinds = {reason.split(":")[0] for reason in reasons.reasons}
    signals = {"value ensemble disagrees": novelty_used, "failure risk": risk_used, "no progress": request_on == "progress"}
    allowed = {kind for kind, used in signals.items() if used}
    assert kinds <= allowed, kinds
    header = (tmp_path / "progress.csv").read_text().splitlines()[0].split(",")
    assert "human/risk_threshold" in header and "human/risk_auroc" in header and "human/progress_threshold" in header


def test_steps_lost_counts_the_robots_own_recent_steps():
    """Steps lost over the window, per env: NaN until a full window; restarted by a new episode and by the human."""
    model = fast_model(intervention="requests", request_on="progress", progress_window=2, progress_threshold=1.0)
    assert model.max_episode_steps == 100

    def lost(steps_to_success, starts=(False, False), busy=(False, False)):
        model._last_episode_starts, model._human_busy = np.array(starts), np.array(busy)
        return model.steps_lost(-np.array(steps_to_success, dtype=float) / 100)

    assert np.isnan(lost([50, 50], starts=(True, True))).all()
    assert np.isnan(lost([49, 50])).all()
    np.testing.assert_allclose(lost([48, 50]), [0.0, 2.0], atol=1e-9)  # env 0 gains a step a step; env 1 stands still
    result = lost([30, 52], starts=(True, False))  # env 0 starts a new episode; env 1 drifts away
    assert np.isnan(result[0]) and result[1] == pytest.approx(2 - (50 - 52))
    assert np.isnan(lost([29, 52], busy=(False, True))).all()  # env 0's window refills; env 1 is the human's
    assert lost([28, 52])[0] == pytest.approx(0.0, abs=1e-9) and np.isnan(lost([27, 52])[1])
    np.testing.assert_allclose(lost([26, 52]), [0.0, 2.0], atol=1e-9)
    model.learn(300)
    assert model.steps_lost_threshold == 1.0  # fixed: never recalibrated
    model._progress_history = np.zeros((1, 3))
    model.train()  # a refit of the value starts every window afresh: the old value's steps are not the new one's
    assert model._progress_history is None


def test_stored_steps_lost_follow_the_online_rule():
    """metrics.steps_lost_over_window over stored episodes gives what RECAP.steps_lost said step by step."""
    model = fast_model(intervention="requests", request_on="progress", progress_window=3)
    model.learn(400)
    buffer = model.episode_buffer
    generator = np.random.default_rng(0)
    steps_to_success = generator.uniform(0, 100, buffer.n_steps)
    robot = generator.random(buffer.n_steps) < 0.8
    stored = metrics.steps_lost_over_window(buffer, steps_to_success, robot, 3)
    _, position, _ = labeling.episode_layout(buffer.episode_starts, buffer.episode_lengths)
    model._progress_history = None
    online = np.empty(buffer.n_steps)
    for step in range(buffer.n_steps):
        model._last_episode_starts, model._human_busy = np.array([position[step] == 0]), np.array([not robot[step]])
        online[step] = model.steps_lost(np.array([-steps_to_success[step] / model.max_episode_steps]))[0]
    np.testing.assert_allclose(stored, online, atol=1e-9)  # NaN where the other is NaN too
    assert np.isfinite(stored).sum() > buffer.n_steps // 4


def test_calibrated_progress_threshold_asks_at_the_target_rate():
    model = fast_model(intervention="requests", request_on="progress", target_request_rate=0.1, n_steps=800)
    model.learn(800)
    buffer = model.episode_buffer
    recent = model._recent_robot_steps()
    values, _, _ = model.critics.values(buffer.observations)
    lost = metrics.steps_lost_over_window(buffer, -values * model.max_episode_steps, recent, model.progress_window)
    asking = np.nan_to_num(lost[recent], nan=-np.inf) > model.steps_lost_threshold
    assert 0.0 < asking.mean() <= 0.1


class DryRunNotes(BaseCallback):
    """Every ``info["dry_run_reason"]`` of the rollouts, and whether the noting env's human was in control."""

    def __init__(self):
        super().__init__()
        self.reasons, self.noted_while_human = [], 0

    def _on_step(self) -> bool:
        for info in self.locals["infos"]:
            if info.get("dry_run_request"):
                self.reasons.append(info["dry_run_reason"])
                self.noted_while_human += bool(info["intervention"])
        return True


@pytest.fixture(scope="module")
def passive_run():
    """A plain passive RECAP+FPD run, the twin every dry run must reproduce (read only)."""
    plain = fast_model(intervention="passive", labeling="failure_point")
    plain.learn(1000)
    return plain


@pytest.mark.parametrize("request_on", ["novelty", "progress"])
@pytest.mark.xdist_group("test_recap_shared")
def test_dry_run_requests_note_where_the_robot_would_ask_and_change_nothing(request_on, passive_run):
    """The passive run's episodes, step for step; the thetas calibrated as in requests mode; notes, never requests."""
    plain = passive_run
    dry_run = fast_model(
        intervention="passive", labeling="failure_point", dry_run_requests=True, request_on=request_on, target_request_rate=0.1
    )
    notes = DryRunNotes()
    dry_run.learn(1000, callback=notes)
    for field in ("observations", "actions", "interventions", "attention", "paused", "episode_lengths", "successes"):
        np.testing.assert_array_equal(getattr(dry_run.episode_buffer, field), getattr(plain.episode_buffer, field), field)
    assert plain.episode_buffer.interventions.any()  # the passive human acted, in both
    assert np.isfinite(dry_run.steps_lost_threshold if request_on == "progress" else dry_run.uncertainty_threshold)
    assert not dry_run.episode_buffer.help_requested.any() and not dry_run.episode_buffer.paused.any()
    assert notes.reasons and notes.noted_while_human == 0
    signal = "no progress" if request_on == "progress" else "value ensemble disagrees"
    assert {reason.split(":")[0] for reason in notes.reasons} == {signal}


def test_dry_run_timing_reaches_the_study_record(tmp_path):
    from study.run import StudyCallback

    model = fast_model(intervention="passive", dry_run_requests=True, target_request_rate=0.1)
    callback = StudyCallback(str(tmp_path / "record.json"), n_final_episodes=2, eval_freq=10_000, n_eval_episodes=1)
    model.learn(1000, callback=callback)
    record = json.loads((tmp_path / "record.json").read_text())
    timing = np.array(record["dry_run_timing"])
    assert len(timing) == callback.robot_episodes and (timing[:, 1] >= 0).any()
    np.testing.assert_array_equal(timing[:, [0, 2, 3]], np.array(record["takeover_timing"])[:, [0, 2, 3]])


@pytest.mark.parametrize(("risk_threshold", "asks"), [(1.0, False), (0.0, True)])
def test_fixed_risk_threshold(risk_threshold, asks):
    """A failure probability never exceeds 1: theta 1 never asks; theta 0 asks wherever the value sees any risk."""
    model = fast_model(intervention="requests", request_on="risk", risk_threshold=risk_threshold)
    model.learn(600)
    assert model.failure_risk_threshold == risk_threshold
    assert model.episode_buffer.help_requested.any() == asks


def test_fixed_threshold_is_kept_and_infinite_means_no_requests():
    model = fast_model(intervention="requests", threshold=1e9)
    model.learn(600)
    assert model.uncertainty_threshold == 1e9
    assert not model.episode_buffer.help_requested.any()


@pytest.mark.parametrize(
    "kwargs, message",
    [
        ({"intervention": "requests", "expert": None}, "needs an expert"),
        ({"threshold": -1.0}, "threshold"),
        ({"threshold": "sometimes"}, "threshold"),
        ({"target_request_rate": 0.0}, "target_request_rate"),
        ({"target_request_rate": 1.0}, "target_request_rate"),
        ({"target_false_negative_rate": 1.5}, "target_false_negative_rate"),
        ({"threshold_calibration": "vibes"}, "threshold_calibration"),
        ({"request_on": "both"}, "request_on"),
        ({"risk_threshold": 1.5}, "risk_threshold"),
        ({"risk_threshold": -0.1}, "risk_threshold"),
        ({"risk_threshold": "often"}, "risk_threshold"),
        ({"risk_threshold": True}, "risk_threshold"),
        ({"progress_window": 0}, "progress_window"),
        ({"progress_window": 2.5}, "progress_window"),
        ({"progress_threshold": 0.0}, "progress_threshold"),
        ({"progress_threshold": -1.0}, "progress_threshold"),
        ({"progress_threshold": float("nan")}, "progress_threshold"),
        ({"progress_threshold": float("inf")}, "progress_threshold"),
        ({"progress_threshold": True}, "progress_threshold"),
        ({"progress_threshold": "4"}, "progress_threshold"),
        ({"request_on": "progress", "threshold_calibration": "false_negative_rate"}, "request rate only"),
        ({"dry_run_requests": "yes"}, "dry_run_requests must be a bool"),
        ({"dry_run_requests": True, "intervention": "requests"}, "dry_run_requests=True needs intervention='passive'"),
        ({"dry_run_requests": True, "intervention": "none"}, "dry_run_requests=True needs intervention='passive'"),
        ({"dry_run_requests": True, "expert": None}, "and an expert .* got intervention='passive' and expert=None"),
    ],
)
def test_bad_request_arguments(kwargs, message):
    with pytest.raises(ValueError, match=message):
        fast_model(**kwargs)


@pytest.mark.parametrize("request_on", ["novelty", "risk"])
def test_false_negative_calibration_meets_its_target(request_on):
    model = fast_model(
        intervention="requests",
        request_on=request_on,
        threshold_calibration="false_negative_rate",
        target_false_negative_rate=0.3,
        n_steps=800,
    )
    model.learn(800)  # the demonstrations and one iteration, whose failures the next calibration sees
    assert model.iteration == 1
    buffer = model.episode_buffer
    recent = model._recent_robot_steps()
    fails_soon = metrics.fails_within(buffer, model.failure_horizon)[recent]
    assert fails_soon.any()  # the short run has failures to calibrate on
    model._calibrate_false_negative_rate()
    if request_on == "novelty":
        theta, unused = model.uncertainty_threshold, model.failure_risk_threshold
        _, uncertainties, _ = model.values(buffer.observations[recent])
    else:
        theta, unused = model.failure_risk_threshold, model.uncertainty_threshold
        uncertainties = model.critics.failure_probability(buffer.observations[recent])
    assert unused == float("inf")  # the signal request_on does not use is never calibrated
    assert calibration.false_negative_rate(uncertainties, fails_soon, theta) <= 0.3
    # and it is the largest such theta: the next risky uncertainty above it would miss too many
    above = np.sort(uncertainties[fails_soon & (uncertainties > theta)])
    if len(above):
        assert calibration.false_negative_rate(uncertainties, fails_soon, above[0]) > 0.3


# -- the flow-matching actor and action chunks ------------------------------------------------------------------


def test_flow_policy_trains_saves_and_loads_identical_samples(tmp_path):
    model = fast_model(policy="FlowMlpPolicy", labeling="failure_point", intervention="requests")
    model.learn(600)
    assert isinstance(model.policy, FlowMatchingPolicy) and model.iteration >= 2
    observations = np.stack([gym.make("RecapReach-v0").reset(seed=seed)[0] for seed in range(8)])
    deterministic, _ = model.predict(observations, deterministic=True)
    th.manual_seed(5)
    stochastic, _ = model.predict(observations, deterministic=False)
    model.save(tmp_path / "flow")
    loaded = RECAP.load(tmp_path / "flow", expert=ReachExpert())
    assert isinstance(loaded.policy, FlowMatchingPolicy)
    np.testing.assert_array_equal(loaded.predict(observations, deterministic=True)[0], deterministic)
    th.manual_seed(5)
    np.testing.assert_array_equal(loaded.predict(observations, deterministic=False)[0], stochastic)
    assert np.ptp(stochastic, axis=0).max() > 0


def collect_recording_queries(model, monkeypatch, n_steps):
    """Collect n_steps env steps; return the env-step count at each time the actor was asked for chunks."""
    model.set_logger(configure(None, []))
    model._setup_learn(0)
    asked_at = []
    predict_chunk = model.policy.predict_chunk

    def recorded(observations, deterministic=False):
        asked_at.append(model.num_timesteps)
        return predict_chunk(observations, deterministic)

    monkeypatch.setattr(model.policy, "predict_chunk", recorded)
    model.collect_rollouts(model.env, model._init_callback(None), n_steps)
    return asked_at


@pytest.mark.parametrize("policy", ["MlpPolicy", "FlowMlpPolicy"])
@pytest.mark.parametrize("execution, calls_per_step", [("open_loop", 1 / 3), ("temporal_ensemble", 1.0)])
def test_chunks_are_executed_open_loop_or_ensembled(policy, execution, calls_per_step, monkeypatch):
    model = fast_model(policy=policy, action_chunk=3, chunk_execution=execution, expert=None, n_demo_episodes=0)
    queried = collect_recording_queries(model, monkeypatch, 300)
    buffer = model.episode_buffer
    finished_steps = buffer.n_steps + len(model._in_progress[0]["actions"])
    # a new episode replans at once, so open-loop asks at most once per 3 steps plus once per episode
    expected = finished_steps * calls_per_step
    assert expected <= len(queried) <= expected + buffer.n_episodes + 1, (len(queried), finished_steps)


def test_open_loop_chunk_actions_are_the_planned_ones():
    model = fast_model(action_chunk=4, expert=None, n_demo_episodes=0)
    obs = gym.make("RecapReach-v0").reset(seed=0)[0]
    with th.no_grad():
        plan = model.policy.predict_chunk(model.policy.obs_to_tensor(obs)[0], deterministic=True)[0].numpy()
    state, actions = None, []
    for step in range(5):
        action, state = model.predict(obs, state=state, episode_start=np.array([step == 0]), deterministic=True)
        actions.append(action)
    # the same observation each call: open-loop runs through the first plan, then plans again from the start
    np.testing.assert_allclose(np.stack(actions[:4]), np.clip(plan, -1, 1), atol=1e-6)
    np.testing.assert_allclose(actions[4], actions[0], atol=1e-6)
    restarted, _ = model.predict(obs, state=state, episode_start=np.array([True]), deterministic=True)
    np.testing.assert_allclose(restarted, actions[0], atol=1e-6)
    with pytest.raises(ValueError, match="state must be"):
        model.predict(np.stack([obs, obs]), state=state, deterministic=True)


@pytest.mark.parametrize("policy", ["MlpPolicy", "FlowMlpPolicy"])
def test_chunked_model_trains_saves_and_evaluates(policy, tmp_path):
    model = fast_model(policy=policy, action_chunk=3, chunk_execution="temporal_ensemble", intervention="requests")
    model.learn(600)
    mean_reward, _ = evaluate_policy(model, model.env, n_eval_episodes=2, deterministic=True)
    assert np.isfinite(mean_reward)
    model.save(tmp_path / "chunked")
    loaded = RECAP.load(tmp_path / "chunked")
    assert loaded.action_chunk == 3 and loaded.policy.action_chunk == 3 and loaded.chunk_execution == "temporal_ensemble"
    obs = np.stack([gym.make("RecapReach-v0").reset(seed=seed)[0] for seed in range(3)])
    np.testing.assert_array_equal(loaded.predict(obs, deterministic=True)[0], model.predict(obs, deterministic=True)[0])


@pytest.mark.parametrize(
    "kwargs, message",
    [
        ({"action_chunk": 0}, "action_chunk"),
        ({"action_chunk": 2.5}, "action_chunk"),
        ({"chunk_execution": "sometimes"}, "chunk_execution"),
        ({"temporal_ensemble_decay": -0.1}, "temporal_ensemble_decay"),
        ({"policy_kwargs": {"action_chunk": 2}}, "RECAP's acting_kwargs"),
        ({"policy": "FlowMlpPolicy", "policy_kwargs": {"n_integration_steps": 0}}, "n_integration_steps"),
        ({"policy": "DiffusionPolicy"}, "DiffusionPolicy"),
    ],
)
def test_bad_flow_and_chunk_arguments(kwargs, message):
    with pytest.raises(ValueError, match=message):
        fast_model(**kwargs)


def test_a_human_takeover_starts_a_new_plan(monkeypatch):
    model = fast_model(action_chunk=5, n_demo_episodes=0, intervention="passive")
    asked_at = collect_recording_queries(model, monkeypatch, 600)
    buffer = model.episode_buffer  # one env and no demonstrations: stored step i is env step i
    human = buffer.interventions | buffer.paused
    first_of_episode = np.zeros(buffer.n_steps, dtype=bool)
    first_of_episode[buffer.episode_starts] = True
    after_human = np.flatnonzero(~human[1:] & human[:-1] & ~first_of_episode[1:]) + 1
    assert len(after_human) > 0, "the passive human never handed back control; no takeover to test"
    assert set(after_human) <= set(asked_at)  # the robot replanned when it got control back
    assert set(np.flatnonzero(~human & first_of_episode)) <= set(asked_at)


@pytest.mark.parametrize("intervention", ["passive", "requests"])
@pytest.mark.parametrize("budget", [0, 60, 250])
def test_the_human_budget_holds_and_the_robot_goes_on_alone(intervention, budget):
    model = fast_model(intervention=intervention, max_human_steps=budget, target_request_rate=0.2)
    model.learn(1000)
    buffer = model.episode_buffer
    assert model.human_steps == budget and model.human_budget_spent  # one env: spent exactly, never past it
    assert int(buffer.interventions.sum()) <= model.human_steps  # a demonstration cut short is dropped, not stored
    assert model.num_timesteps >= 1000 and buffer.n_steps > model.human_steps
    if budget == 0:
        assert not buffer.interventions.any() and model.demonstrations_collected is False


@pytest.mark.parametrize("intervention", ["passive", "requests"])
def test_the_budgets_tested_are_binding(intervention):
    unlimited = fast_model(intervention=intervention, target_request_rate=0.2)
    unlimited.learn(1000)
    assert unlimited.human_steps > 250  # the largest budget of test_the_human_budget_holds_and_the_robot_goes_on_alone


def test_the_human_budget_is_checked():
    with pytest.raises(ValueError, match="max_human_steps"):
        fast_model(max_human_steps=-1)


@pytest.mark.parametrize("bad", [float("nan"), float("inf"), "0", True])
def test_min_advantage_is_checked(bad):
    with pytest.raises(ValueError, match="min_advantage"):
        fast_model(min_advantage=bad)


def test_min_advantage_leaves_no_failing_step_positive_where_the_value_expected_better():
    model = fast_model(intervention="none", advantage_n_steps=None, min_advantage=0.0)
    model.learn(600)
    values, _, _ = model.values(model.episode_buffer.observations)
    advantages, labels, _ = model.compute_labels(values, model.value_targets())
    robot = ~model.forced_positive_steps()
    assert np.all(advantages[robot & (labels == labeling.POSITIVE)] > 0)
    assert np.mean(labels[robot] == labeling.POSITIVE) <= model.positive_fraction + 1e-9


@pytest.mark.parametrize(
    ("failure_cost", "time_limit", "expected"), [("auto", 37, 37.0), ("auto", 25, 25.0), (12.5, 37, 12.5)]
)
def test_failure_cost_auto_is_the_time_limit(failure_cost, time_limit, expected):
    env = gym.wrappers.TimeLimit(gym.make("RecapReach-v0").unwrapped, max_episode_steps=time_limit)
    model = RECAP(
        "MlpPolicy", env, expert=ReachExpert(), seed=0, **group_arguments(RECAP, {**TINY_RECAP, "failure_cost": failure_cost})
    )
    assert model.failure_cost_value == expected
    model.learn(TINY_RECAP["n_steps"])
    failed = ~np.repeat(model.episode_buffer.successes, model.episode_buffer.episode_lengths)
    targets = model.value_targets()
    assert failed.any()
    if failure_cost == "auto":  # every failed step sits at the floor, however early in its episode
        np.testing.assert_array_equal(targets[failed], -1.0)
    else:
        assert (targets[failed] > -1.0).any()


def test_failure_cost_auto_needs_the_time_limit():
    model = RECAP("MlpPolicy", None, expert=None, _init_setup_model=False, labeling_kwargs=dict(failure_cost="auto"))
    model.max_episode_steps = None
    with pytest.raises(ValueError, match="failure_cost='auto'"):
        _ = model.failure_cost_value


def _episode_actions(model: RECAP) -> list[np.ndarray]:
    buffer = model.episode_buffer
    return [
        buffer.actions[start : start + length]
        for start, length in zip(buffer.episode_starts, buffer.episode_lengths, strict=True)
    ]


def test_a_run_continued_in_memory_at_an_iteration_end_is_the_uninterrupted_run():
    # final_policy_epochs lengthens the last fit of each learn(): a split run differs by design where it is set
    settings = {**TINY_RECAP, "final_policy_epochs": None, "seed": 0}
    whole = RECAP("MlpPolicy", "RecapReach-v0", expert=ReachExpert(), **group_arguments(RECAP, settings)).learn(1000)
    demonstration_steps = int(whole.episode_buffer.episode_lengths[whole.episode_buffer.sources == SOURCE_DEMONSTRATION].sum())
    split = demonstration_steps + 2 * TINY_RECAP["n_steps"]
    halves = RECAP("MlpPolicy", "RecapReach-v0", expert=ReachExpert(), **group_arguments(RECAP, settings)).learn(split)
    halves.learn(1000 - split, reset_num_timesteps=False)
    assert len(_episode_actions(whole)) == len(_episode_actions(halves))
    for one, other in zip(_episode_actions(whole), _episode_actions(halves), strict=True):
        np.testing.assert_array_equal(one, other)
    for one, other in zip(whole.policy.parameters(), halves.policy.parameters(), strict=True):
        th.testing.assert_close(one, other, rtol=0, atol=0)


@pytest.mark.slow
def test_a_loaded_run_continues_on_the_episodes_it_saved(tmp_path):
    settings = {**TINY_RECAP, "seed": 0}
    whole = RECAP("MlpPolicy", "RecapReach-v0", expert=ReachExpert(), **group_arguments(RECAP, settings)).learn(800)
    first = RECAP("MlpPolicy", "RecapReach-v0", expert=ReachExpert(), **group_arguments(RECAP, settings)).learn(400)
    first.save(tmp_path / "model")
    first.save_episode_buffer(tmp_path / "episodes")
    saved = _episode_actions(first)
    continued = RECAP.load(tmp_path / "model", env="RecapReach-v0", expert=ReachExpert())
    continued.load_episode_buffer(tmp_path / "episodes")
    continued.learn(400, reset_num_timesteps=False)
    assert continued.num_timesteps >= 800 and len(_episode_actions(continued)) > len(saved)
    for one, other, kept in zip(
        _episode_actions(whole)[: len(saved)], _episode_actions(continued)[: len(saved)], saved, strict=True
    ):
        np.testing.assert_array_equal(one, kept)  # the finished episodes are those of the uninterrupted run
        np.testing.assert_array_equal(other, kept)


class _CollectedActions(BaseCallback):
    """Each robot step's action beside the deployed actor's deterministic one for the same observation."""

    def __init__(self):
        super().__init__()
        self.pairs: list[tuple[np.ndarray, np.ndarray]] = []

    def _on_step(self) -> bool:
        if not self.locals.get("demonstration", True):
            observations = th.as_tensor(self.locals["observations"], dtype=th.float32)
            with th.no_grad():
                deterministic = self.model.policy.predict_chunk(observations, deterministic=True)[:, 0].numpy()
            low, high = self.model.action_space.low, self.model.action_space.high
            self.pairs.append((self.locals["actions"], np.clip(deterministic, low, high)))
        return True


@pytest.mark.parametrize("policy", ["MlpPolicy", "FlowMlpPolicy"])
@pytest.mark.parametrize("scale", [0.0, 0.5, 1.0])
def test_collection_noise_scale_narrows_the_robots_sampling_only(policy, scale):
    # collection_guidance=None: the robot collects with the deployed guidance, so the deterministic twin is comparable
    settings = {**TINY_RECAP, "seed": 0, "intervention": "none", "n_iterations": 1, "collection_guidance": None}
    model = RECAP(
        policy, "RecapReach-v0", expert=ReachExpert(), **group_arguments(RECAP, {**settings, "collection_noise_scale": scale})
    )
    probe = _CollectedActions()
    model.learn(10_000, callback=probe)
    gaps = np.array([np.abs(taken - deterministic).mean() for taken, deterministic in probe.pairs])
    assert len(gaps) == TINY_RECAP["n_steps"]
    if scale == 0.0:
        np.testing.assert_allclose(gaps, 0.0, atol=1e-6)
    else:
        assert gaps.mean() > 1e-3
    assert model.policy.noise_scale == 1.0  # predict() after learn samples as fitted


def test_a_narrower_collection_noise_gives_proportionally_closer_gaussian_actions():
    policy = RECAP("MlpPolicy", "RecapReach-v0", expert=ReachExpert(), seed=0, **group_arguments(RECAP, TINY_RECAP)).policy
    observations = th.zeros((64, *policy.observation_space.shape))
    deterministic = policy.predict_chunk(observations, deterministic=True)
    th.manual_seed(1)
    full = policy.predict_chunk(observations) - deterministic
    policy.noise_scale = 0.25
    th.manual_seed(1)
    narrow = policy.predict_chunk(observations) - deterministic
    th.testing.assert_close(narrow, 0.25 * full)


@pytest.mark.parametrize("scale", [-0.1, float("nan"), "0.5"])
def test_a_bad_collection_noise_scale_is_named(scale):
    with pytest.raises(ValueError, match="collection_noise_scale"):
        RECAP("MlpPolicy", "RecapReach-v0", expert=ReachExpert(), acting_kwargs=dict(collection_noise_scale=scale))


def test_every_collected_episode_keeps_the_observation_after_its_last_action():
    model = RECAP("MlpPolicy", "RecapReach-v0", expert=ReachExpert(), seed=0, **group_arguments(RECAP, TINY_RECAP)).learn(
        TINY_RECAP["n_steps"]
    )
    buffer = model.episode_buffer
    assert np.isfinite(buffer.final_observations).all() and len(buffer.final_observations) == buffer.n_episodes
    last_stored = buffer.observations[buffer.episode_starts + buffer.episode_lengths - 1]
    assert not np.array_equal(buffer.final_observations, last_stored)  # one step on, not a copy of the last one


def test_an_episode_the_time_limit_cuts_keeps_its_final_observation_too():
    model = RECAP(
        "MlpPolicy", DummyVecEnv([NeverEnds]), expert=None, **group_arguments(RECAP, {**NEVER_ENDS, "max_episode_steps": 10})
    )
    model.learn(40)
    assert model.episode_buffer.truncations.all() and np.isfinite(model.episode_buffer.final_observations).all()


@pytest.mark.slow  # three iterations end to end
def test_each_request_keeps_its_reason():
    settings = {**TINY_RECAP, "n_steps": 400, "seed": 0, "intervention": "requests", "n_critics": 2}
    model = RECAP("MlpPolicy", "RecapReach-v0", expert=ReachExpert(), **group_arguments(RECAP, settings)).learn(1200)
    buffer = model.episode_buffer
    assert buffer.help_requested.sum() > 0 and len(buffer.help_reasons) == buffer.help_requested.sum()
    assert all(reason.strip() for reason in buffer.help_reasons)  # the wrapper's text, e.g. "value ensemble disagrees: ..."


def test_unlikely_human_share_labels_the_human_steps_the_policy_finds_least_likely_negative(monkeypatch):
    model = fast_model(unlikely_human_share=0.25)
    model.learn(400)  # pre-training and one iteration
    buffer = model.episode_buffer
    human = buffer.interventions & ~buffer.paused
    log_likelihood = np.where(human, np.arange(buffer.n_steps, dtype=float), np.nan)  # the earliest human steps least likely
    monkeypatch.setattr(model, "human_action_log_likelihood", lambda _: log_likelihood)
    model.train()
    unlikely = human & (log_likelihood <= np.quantile(log_likelihood[human], 0.25))
    assert unlikely.sum() >= 0.25 * human.sum() - 1 and (model.last_labels[unlikely] == labeling.NEGATIVE).all()
    assert (model.last_labels[human & ~unlikely] != labeling.NEGATIVE).any()  # the others keep their own labels


def test_unlikely_human_share_needs_a_policy_with_a_likelihood():
    with pytest.raises(ValueError, match="unlikely_human_share needs a policy with a likelihood"):
        fast_model(policy="FlowMlpPolicy", unlikely_human_share=0.1)
    with pytest.raises(ValueError, match="unlikely_human_share"):
        fast_model(unlikely_human_share=1.5)
