"""GaussianActorPolicy and FlowMatchingPolicy (sb3_recap/common/policies.py): conditioning, guidance, acting, training,
save/load, and a bimodal toy only the flow can fit."""

import math

import numpy as np
import pytest
import torch as th
from gymnasium import spaces
from torch import nn

from sb3_recap.common.policies import (
    INDICATOR_DROPPED,
    INDICATOR_NEGATIVE,
    INDICATOR_POSITIVE,
    LOG_STD_MAX,
    LOG_STD_MIN,
    FlowMatchingPolicy,
    GaussianActorPolicy,
)

OBS_DIM, ACT_DIM = 5, 7
OBSERVATION_SPACE = spaces.Box(-np.inf, np.inf, shape=(OBS_DIM,), dtype=np.float32)
ACTION_SPACE = spaces.Box(-1.0, 1.0, shape=(ACT_DIM,), dtype=np.float32)


def constant_schedule(value):
    return lambda _: value


def make_policy(seed=0, action_space=ACTION_SPACE, learning_rate=1e-3, **kwargs):
    th.manual_seed(seed)
    kwargs = {"net_arch": [32, 32], **kwargs}
    return GaussianActorPolicy(OBSERVATION_SPACE, action_space, constant_schedule(learning_rate), **kwargs)


def observations(n, seed=0):
    return th.as_tensor(np.random.default_rng(seed).normal(size=(n, OBS_DIM)), dtype=th.float32)


def tokens(token, n):
    return th.full((n,), token, dtype=th.long)


def closed_form(mean_u, std_u, mean_c, std_c, beta, floor_ratio):
    """pi_u^(1-beta) * pi_c^beta for diagonal Gaussians, the precision floored at floor_ratio * prec_c."""
    precision_u, precision_c = std_u**-2, std_c**-2
    precision = (1 - beta) * precision_u + beta * precision_c
    precision = th.maximum(precision, floor_ratio * precision_c)
    mean = ((1 - beta) * precision_u * mean_u + beta * precision_c * mean_c) / precision
    return mean, precision**-0.5


def test_indicator_tokens_are_distinct():
    assert len({INDICATOR_NEGATIVE, INDICATOR_POSITIVE, INDICATOR_DROPPED}) == 3
    assert {INDICATOR_NEGATIVE, INDICATOR_POSITIVE, INDICATOR_DROPPED} == {0, 1, 2}


# -- conditioning and guidance ------------------------------------------------------------------------------------


def test_guidance_one_is_the_positive_conditional():
    policy = make_policy(guidance=1.0)
    obs = observations(6)
    with th.no_grad():
        mean, std = policy.guided_gaussian(obs)
        mean_pos, log_std_pos = policy.gaussian(obs, tokens(INDICATOR_POSITIVE, 6))
        mean_neg, _ = policy.gaussian(obs, tokens(INDICATOR_NEGATIVE, 6))
        mean_drop, _ = policy.gaussian(obs, tokens(INDICATOR_DROPPED, 6))
        deterministic = policy._predict(obs, deterministic=True)
    assert th.allclose(mean, mean_pos)
    assert th.allclose(std, log_std_pos.exp())
    assert th.allclose(deterministic, mean_pos)
    # the indicator matters: the other tokens give other means
    assert not th.allclose(mean_pos, mean_neg)
    assert not th.allclose(mean_pos, mean_drop)


def fixed_gaussians(mean_u, std_u, mean_c, std_c, calls):
    """A stand-in for policy.gaussian that returns fixed per-dimension Gaussians for the dropped / positive tokens."""

    def gaussian(obs, indicators):
        calls.append(set(indicators.tolist()))
        n = len(indicators)
        if th.all(indicators == INDICATOR_POSITIVE):
            return mean_c.expand(n, -1), std_c.log().expand(n, -1)
        if th.all(indicators == INDICATOR_DROPPED):
            return mean_u.expand(n, -1), std_u.log().expand(n, -1)
        raise AssertionError(f"guidance asked for indicator tokens {indicators.tolist()}")

    return gaussian


def test_guided_gaussian_hand_computed():
    # per dimension: (mu_u, std_u, mu_c, std_c)
    #   0: beta 2, prec_u 1/4, prec_c 1: precision -1/4 + 2 = 7/4, mean (0 + 2 * 1) / (7/4) = 8/7
    #   1: beta 2, prec_u 4, prec_c 1: precision -4 + 2 = -2, floored at 0.1 * 1; mean (0 + 2) / 0.1 = 20
    #   2: beta 2, prec_u 1, prec_c 4: precision -1 + 8 = 7, mean (-1 * 1 * -0.5 + 2 * 4 * 0.5) / 7 = 4.5 / 7
    mean_u = th.tensor([[0.0, 0.0, -0.5]])
    std_u = th.tensor([[2.0, 0.5, 1.0]])
    mean_c = th.tensor([[1.0, 1.0, 0.5]])
    std_c = th.tensor([[1.0, 1.0, 0.5]])
    policy = make_policy(action_space=spaces.Box(-1.0, 1.0, shape=(3,), dtype=np.float32), guidance=2.0)
    calls = []
    policy.gaussian = fixed_gaussians(mean_u, std_u, mean_c, std_c, calls)
    mean, std = policy.guided_gaussian(observations(4))
    assert mean.shape == std.shape == (4, 3)
    expected_mean = th.tensor([8 / 7, 20.0, 4.5 / 7]).expand(4, -1)
    expected_std = th.tensor([math.sqrt(4 / 7), math.sqrt(10.0), math.sqrt(1 / 7)]).expand(4, -1)
    assert th.allclose(mean, expected_mean, atol=1e-5)
    assert th.allclose(std, expected_std, atol=1e-5)
    assert {INDICATOR_POSITIVE} in calls and {INDICATOR_DROPPED} in calls


@pytest.mark.parametrize(
    ("beta", "floor_ratio", "expected_mean", "expected_std"),
    [
        # prec_u 1, prec_c 4, mu_u 0, mu_c 1: precision (1 - beta) + 4 beta = 1 + 3 beta, mean 4 beta / (1 + 3 beta)
        (1.5, 0.1, 6.0 / 5.5, 5.5**-0.5),
        (3.0, 0.1, 12.0 / 10.0, 10.0**-0.5),
        # a high floor takes over: 2 * prec_c = 8 > 1 + 3 * 1.5 = 5.5, so the mean is 6 / 8
        (1.5, 2.0, 6.0 / 8.0, 8.0**-0.5),
    ],
)
def test_guided_gaussian_hand_computed_betas(beta, floor_ratio, expected_mean, expected_std):
    policy = make_policy(
        action_space=spaces.Box(-1.0, 1.0, shape=(1,), dtype=np.float32), min_guided_precision_ratio=floor_ratio
    )
    policy.gaussian = fixed_gaussians(th.tensor([[0.0]]), th.tensor([[1.0]]), th.tensor([[1.0]]), th.tensor([[0.5]]), [])
    mean, std = policy.guided_gaussian(observations(2), guidance=beta)
    assert th.allclose(mean, th.full((2, 1), expected_mean), atol=1e-5)
    assert th.allclose(std, th.full((2, 1), expected_std), atol=1e-5)


@pytest.mark.parametrize("beta", [1.5, 2.0, 4.0])
@pytest.mark.parametrize("floor_ratio", [0.1, 0.5])
def test_guided_gaussian_matches_closed_form_on_the_network(beta, floor_ratio):
    policy = make_policy(seed=1, min_guided_precision_ratio=floor_ratio)
    # spread the log-stds so that some dimensions hit the floor and others do not
    with th.no_grad():
        policy.log_std_head.weight.mul_(5.0)
    obs = observations(16, seed=1)
    with th.no_grad():
        mean_c, log_std_c = policy.gaussian(obs, tokens(INDICATOR_POSITIVE, 16))
        mean_u, log_std_u = policy.gaussian(obs, tokens(INDICATOR_DROPPED, 16))
        expected_mean, expected_std = closed_form(mean_u, log_std_u.exp(), mean_c, log_std_c.exp(), beta, floor_ratio)
        by_argument = policy.guided_gaussian(obs, guidance=beta)  # the argument overrides policy.guidance (1)
        policy.guidance = beta
        by_attribute = policy.guided_gaussian(obs)
    unfloored = (1 - beta) * th.exp(-2 * log_std_u) + beta * th.exp(-2 * log_std_c)
    floored = unfloored < floor_ratio * th.exp(-2 * log_std_c)
    assert floored.any() and not floored.all()
    for mean, std in (by_argument, by_attribute):
        assert th.allclose(mean, expected_mean, rtol=1e-4, atol=1e-5)
        assert th.allclose(std, expected_std, rtol=1e-4, atol=1e-6)
        assert not th.allclose(mean, mean_c)  # guidance changed something


@pytest.mark.parametrize("guidance", [0.99, 0.5, 0.0, -2.0, float("nan")])
def test_guidance_below_one_is_refused(guidance):
    with pytest.raises(ValueError):
        make_policy(guidance=guidance)
    policy = make_policy(guidance=1.5)
    with pytest.raises(ValueError):
        policy.guidance = guidance
    assert policy.guidance == 1.5


# -- acting -------------------------------------------------------------------------------------------------------


BOUNDED = spaces.Box(np.full(ACT_DIM, -0.2, dtype=np.float32), np.full(ACT_DIM, 0.3, dtype=np.float32), dtype=np.float32)


@pytest.mark.parametrize("deterministic", [True, False])
def test_predict_shapes_and_bounds(deterministic):
    policy = make_policy(action_space=BOUNDED, guidance=2.0)
    single = np.random.default_rng(0).normal(size=OBS_DIM).astype(np.float32)
    action, state = policy.predict(single, deterministic=deterministic)
    assert action.shape == (ACT_DIM,) and state is None
    batch = np.random.default_rng(1).normal(size=(9, OBS_DIM)).astype(np.float32)
    actions, _ = policy.predict(batch, deterministic=deterministic)
    assert actions.shape == (9, ACT_DIM)
    assert np.all(actions >= BOUNDED.low) and np.all(actions <= BOUNDED.high)
    assert np.all(action >= BOUNDED.low) and np.all(action <= BOUNDED.high)


def test_deterministic_predict_is_the_clipped_guided_mean():
    policy = make_policy(action_space=BOUNDED, guidance=2.0)
    batch = np.random.default_rng(2).normal(size=(9, OBS_DIM)).astype(np.float32) * 3
    with th.no_grad():
        mean, _ = policy.guided_gaussian(th.as_tensor(batch))
    actions, _ = policy.predict(batch, deterministic=True)
    np.testing.assert_allclose(actions, np.clip(mean.numpy(), BOUNDED.low, BOUNDED.high), atol=1e-6)
    assert np.any(actions == BOUNDED.low) or np.any(actions == BOUNDED.high)  # the clip did something


def test_stochastic_predict_samples_the_guided_gaussian():
    wide = spaces.Box(-1e3, 1e3, shape=(ACT_DIM,), dtype=np.float32)
    policy = make_policy(action_space=wide, guidance=2.0)
    obs = np.repeat(np.random.default_rng(3).normal(size=(1, OBS_DIM)).astype(np.float32), 4000, axis=0)
    with th.no_grad():
        mean, std = policy.guided_gaussian(th.as_tensor(obs[:1]))
    th.manual_seed(0)
    samples, _ = policy.predict(obs, deterministic=False)
    standard_error = std[0].numpy() / np.sqrt(len(obs))
    assert np.all(np.abs(samples.mean(0) - mean[0].numpy()) < 4 * standard_error + 1e-4)
    np.testing.assert_allclose(samples.std(0), std[0].numpy(), rtol=0.06)


# -- likelihood and training --------------------------------------------------------------------------------------


def test_log_prob_is_the_diagonal_gaussian_log_density():
    policy = make_policy(censored_likelihood=False)
    obs = observations(5)
    indicators = th.tensor([0, 1, 2, 1, 0])
    actions = th.randn(5, ACT_DIM)
    with th.no_grad():
        mean, log_std = policy.gaussian(obs, indicators)
        expected = (-0.5 * ((actions - mean) / log_std.exp()) ** 2 - log_std - 0.5 * math.log(2 * math.pi)).sum(-1)
        got = policy.log_prob(obs, actions, indicators)
    assert got.shape == (5,)
    assert th.allclose(got, expected, atol=1e-5)


@pytest.mark.parametrize("action_space", [ACTION_SPACE, BOUNDED])
def test_censored_log_prob_uses_the_mass_beyond_a_bound(action_space):
    policy = make_policy(action_space=action_space)
    assert policy.censored_likelihood  # the default
    low, high = th.as_tensor(action_space.low), th.as_tensor(action_space.high)
    obs = observations(6, seed=1)
    indicators = th.tensor([0, 1, 2, 1, 0, 2])
    inside = low + (high - low) * th.rand(6, ACT_DIM)
    at_bound = th.rand(6, ACT_DIM) < 0.5
    actions = th.where(at_bound, th.where(th.rand(6, ACT_DIM) < 0.5, low, high), inside)
    with th.no_grad():
        mean, log_std = policy.gaussian(obs, indicators)
        normal = th.distributions.Normal(mean.double(), log_std.exp().double())
        density = normal.log_prob(actions.double())
        below = th.log(normal.cdf(low.double()))  # P(a <= low)
        above = th.log(1 - normal.cdf(high.double()))  # P(a >= high)
        expected = th.where(actions == low, below, th.where(actions == high, above, density)).sum(-1)
        got = policy.log_prob(obs, actions, indicators)
    assert at_bound.any() and (~at_bound).any()
    assert th.allclose(got.double(), expected, atol=1e-4)


@pytest.mark.parametrize("censored_likelihood", [True, False])
def test_fit_on_clipped_noisy_actions(censored_likelihood):
    """
    An expert's action 0.6 plus N(0, 1) noise, clipped to [-1, 1] as the env does: about a third of the
    components sit at a bound. The censored fit recovers the expert's 0.6; the plain density fits the clipped
    actions' own mean, which clipping pulls towards zero (a slow policy).
    """
    policy = make_policy(seed=0, learning_rate=1e-2, censored_likelihood=censored_likelihood)
    rng = np.random.default_rng(0)
    n, expert_action = 4096, 0.6
    clipped = np.clip(expert_action + rng.normal(size=(n, ACT_DIM)), -1.0, 1.0).astype(np.float32)
    obs, actions, indicators = th.zeros(n, OBS_DIM), th.as_tensor(clipped), tokens(INDICATOR_POSITIVE, n)
    for _ in range(400):
        loss = -policy.log_prob(obs, actions, indicators).mean()
        policy.optimizer.zero_grad()
        loss.backward()
        policy.optimizer.step()
    with th.no_grad():
        mean, log_std = policy.gaussian(obs[:1], indicators[:1])
    if censored_likelihood:
        np.testing.assert_allclose(mean.numpy(), expert_action, atol=0.1)
        np.testing.assert_allclose(log_std.exp().numpy(), 1.0, atol=0.15)
    else:
        np.testing.assert_allclose(mean.numpy()[0], clipped.mean(axis=0), atol=0.05)
        assert clipped.mean() < expert_action - 0.15  # the bias the censored fit removes


@pytest.mark.parametrize(("bias", "expected"), [(10.0, LOG_STD_MAX), (-10.0, LOG_STD_MIN)])
def test_log_std_is_clamped(bias, expected):
    policy = make_policy()
    with th.no_grad():
        policy.log_std_head.weight.zero_()
        policy.log_std_head.bias.fill_(bias)
        _, log_std = policy.gaussian(observations(3), tokens(INDICATOR_POSITIVE, 3))
    assert th.allclose(log_std, th.full_like(log_std, expected))


def test_training_separates_positive_and_negative_actions():
    policy = make_policy(seed=2, learning_rate=3e-3, net_arch=[64, 64])
    n = 256
    obs = observations(n, seed=4)
    indicators = th.tensor([INDICATOR_POSITIVE, INDICATOR_NEGATIVE]).repeat(n // 2)
    positive_action = th.tensor([0.5, -0.3, 0.2, 0.6, -0.5, 0.1, 0.4])
    negative_action = -positive_action
    actions = th.where((indicators == INDICATOR_POSITIVE)[:, None], positive_action, negative_action)

    def errors():
        with th.no_grad():
            mean_pos, _ = policy.gaussian(obs, tokens(INDICATOR_POSITIVE, n))
            mean_neg, _ = policy.gaussian(obs, tokens(INDICATOR_NEGATIVE, n))
        return (mean_pos - positive_action).abs().mean().item(), (mean_neg - negative_action).abs().mean().item()

    before = errors()
    for _ in range(250):
        loss = -policy.log_prob(obs, actions, indicators).mean()
        policy.optimizer.zero_grad()
        loss.backward()
        policy.optimizer.step()
    after = errors()
    assert min(before) > 0.2
    assert max(after) < 0.08
    assert after[0] < 0.2 * before[0] and after[1] < 0.2 * before[1]
    actions_taken, _ = policy.predict(obs.numpy(), deterministic=True)
    np.testing.assert_allclose(actions_taken, np.broadcast_to(positive_action.numpy(), actions_taken.shape), atol=0.1)


# -- architecture and save/load -----------------------------------------------------------------------------------


def linear_shapes(module):
    return [(layer.in_features, layer.out_features) for layer in module.modules() if isinstance(layer, nn.Linear)]


@pytest.mark.parametrize(
    ("net_arch", "activation_fn", "embedding_dim"), [([32, 16], nn.Tanh, 8), ([24], nn.ELU, 4), ([], nn.ReLU, 16)]
)
def test_architecture_follows_the_constructor(net_arch, activation_fn, embedding_dim):
    policy = make_policy(net_arch=net_arch, activation_fn=activation_fn, indicator_embedding_dim=embedding_dim)
    sizes = [OBS_DIM + embedding_dim, *net_arch]
    assert linear_shapes(policy.trunk) == list(zip(sizes[:-1], sizes[1:], strict=True))
    activations = [layer for layer in policy.trunk if not isinstance(layer, nn.Linear)]
    assert len(activations) == len(net_arch) and all(type(layer) is activation_fn for layer in activations)
    assert (policy.mean_head.in_features, policy.mean_head.out_features) == (sizes[-1], ACT_DIM)
    assert (policy.log_std_head.in_features, policy.log_std_head.out_features) == (sizes[-1], ACT_DIM)
    assert policy.indicator_embedding.weight.shape == (3, embedding_dim)


def test_default_architecture():
    th.manual_seed(0)
    policy = GaussianActorPolicy(OBSERVATION_SPACE, ACTION_SPACE, constant_schedule(1e-3))
    assert policy.net_arch == [256, 256]
    assert linear_shapes(policy.trunk) == [(OBS_DIM + 16, 256), (256, 256)]
    assert policy.guidance == 1.0


def test_optimizer_uses_the_schedule():
    policy = make_policy(learning_rate=7e-4)
    assert policy.optimizer.param_groups[0]["lr"] == pytest.approx(7e-4)
    optimised = {id(p) for group in policy.optimizer.param_groups for p in group["params"]}
    assert optimised == {id(p) for p in policy.parameters()}


def test_save_load_round_trip(tmp_path):
    policy = make_policy(
        seed=3,
        net_arch=[32, 16],
        activation_fn=nn.Tanh,
        indicator_embedding_dim=8,
        guidance=2.5,
        min_guided_precision_ratio=0.3,
        censored_likelihood=False,
    )
    with th.no_grad():  # weights that differ from any fresh initialisation
        for parameter in policy.parameters():
            parameter.add_(0.1)
    path = tmp_path / "policy.pt"
    policy.save(str(path))
    th.manual_seed(123)  # a fresh init would differ from the saved weights
    loaded = GaussianActorPolicy.load(str(path))
    assert isinstance(loaded, GaussianActorPolicy)
    assert loaded.net_arch == [32, 16]
    assert loaded.activation_fn is nn.Tanh
    assert loaded.indicator_embedding_dim == 8
    assert loaded.guidance == 2.5
    assert loaded.min_guided_precision_ratio == 0.3
    assert loaded.censored_likelihood is False
    assert linear_shapes(loaded.trunk) == linear_shapes(policy.trunk) == [(OBS_DIM + 8, 32), (32, 16)]
    assert [type(layer) for layer in loaded.trunk] == [type(layer) for layer in policy.trunk]
    batch = np.random.default_rng(5).normal(size=(6, OBS_DIM)).astype(np.float32)
    np.testing.assert_array_equal(loaded.predict(batch, deterministic=True)[0], policy.predict(batch, deterministic=True)[0])
    obs = th.as_tensor(batch)
    with th.no_grad():
        for token in (INDICATOR_NEGATIVE, INDICATOR_POSITIVE, INDICATOR_DROPPED):
            for a, b in zip(loaded.gaussian(obs, tokens(token, 6)), policy.gaussian(obs, tokens(token, 6)), strict=True):
                assert th.equal(a, b)
        for a, b in zip(loaded.guided_gaussian(obs), policy.guided_gaussian(obs), strict=True):
            assert th.equal(a, b)


@pytest.mark.parametrize("action_space", [spaces.Discrete(4), spaces.MultiDiscrete([2, 3]), spaces.MultiBinary(3)])
def test_non_box_action_space_is_refused(action_space):
    with pytest.raises(ValueError):
        GaussianActorPolicy(OBSERVATION_SPACE, action_space, constant_schedule(1e-3))


# == FlowMatchingPolicy ===========================================================================================


def make_flow(seed=0, action_space=ACTION_SPACE, learning_rate=1e-3, observation_space=OBSERVATION_SPACE, **kwargs):
    th.manual_seed(seed)
    kwargs = {"net_arch": [32, 32], **kwargs}
    return FlowMatchingPolicy(observation_space, action_space, constant_schedule(learning_rate), **kwargs)


def euler_by_hand(policy, obs, noise, n_steps, beta=None):
    """Integrate by hand: plain "positive" velocity (beta None), or v_u + beta (v_c - v_u) with separate net calls."""
    batch = len(noise)
    features = obs  # the flatten extractor leaves flat Box observations as they are
    chunks = noise
    for k in range(n_steps):
        tau = th.full((batch,), k / n_steps)
        v_c = policy.velocity(features, tokens(INDICATOR_POSITIVE, batch), chunks, tau)
        if beta is None:
            velocity = v_c
        else:
            v_u = policy.velocity(features, tokens(INDICATOR_DROPPED, batch), chunks, tau)
            velocity = v_u + beta * (v_c - v_u)
        chunks = chunks + velocity * (1.0 / n_steps)
    return chunks


def count_net_evaluations(policy, calls):
    """Record the batch size of every evaluation of the velocity net (its last layer's forward)."""
    policy.velocity_net[-1].register_forward_hook(lambda _module, _inputs, output: calls.append(len(output)))


# -- guidance -----------------------------------------------------------------------------------------------------


@pytest.mark.parametrize("n_steps", [1, 3, 10])
def test_flow_guidance_one_integrates_the_positive_velocity(n_steps):
    policy = make_flow(seed=4, action_chunk=2, n_integration_steps=n_steps)
    obs, noise = observations(5, seed=2), th.randn(5, 2 * ACT_DIM, generator=th.Generator().manual_seed(3))
    calls = []
    with th.no_grad():
        expected = euler_by_hand(policy, obs, noise, n_steps)
        negative = policy.velocity(obs, tokens(INDICATOR_NEGATIVE, 5), noise, th.zeros(5))
        positive = policy.velocity(obs, tokens(INDICATOR_POSITIVE, 5), noise, th.zeros(5))
        count_net_evaluations(policy, calls)
        got = policy.sample(obs, noise, guidance=1.0)
    assert got.shape == (5, 2 * ACT_DIM)
    assert th.allclose(got, expected, atol=1e-6)
    assert not th.allclose(got, noise, atol=1e-3)  # the integration moved the points
    assert not th.allclose(negative, positive, atol=1e-4)  # the indicator matters
    # plain conditioning: one net evaluation per Euler step, of the five observations only (no unconditional half)
    assert calls == [5] * n_steps


@pytest.mark.parametrize("beta", [1.5, 3.0])
@pytest.mark.parametrize("n_steps", [1, 4])
def test_flow_guidance_combines_the_velocities(beta, n_steps):
    policy = make_flow(seed=5)
    with th.no_grad():  # separate the conditional and the unconditional embeddings clearly
        policy.indicator_embedding.weight.mul_(3.0)
    obs, noise = observations(6, seed=3), th.randn(6, ACT_DIM, generator=th.Generator().manual_seed(4))
    with th.no_grad():
        expected = euler_by_hand(policy, obs, noise, n_steps, beta=beta)
        plain = euler_by_hand(policy, obs, noise, n_steps)
        calls = []
        count_net_evaluations(policy, calls)
        by_argument = policy.sample(obs, noise, guidance=beta, n_integration_steps=n_steps)
        assert calls == [12] * n_steps  # the conditional and unconditional halves batched: one evaluation a step
        policy.guidance, policy.n_integration_steps = beta, n_steps
        by_attribute = policy.sample(obs, noise)
    for got in (by_argument, by_attribute):
        assert th.allclose(got, expected, atol=1e-5)
        assert not th.allclose(got, plain, atol=1e-3)  # guidance changed the result


@pytest.mark.parametrize("n_steps", [0, -2, 2.5])
def test_flow_sample_rejects_bad_integration_steps(n_steps):
    with pytest.raises(ValueError, match="n_integration_steps"):
        make_flow().sample(observations(2), th.zeros(2, ACT_DIM), n_integration_steps=n_steps)


def test_flow_sample_uses_the_policy_guidance_by_default():
    policy = make_flow(seed=6, guidance=2.0, n_integration_steps=3)
    obs, noise = observations(4, seed=5), th.randn(4, ACT_DIM, generator=th.Generator().manual_seed(5))
    with th.no_grad():
        expected = euler_by_hand(policy, obs, noise, 3, beta=2.0)
        assert th.allclose(policy.sample(obs, noise), expected, atol=1e-5)
        deterministic = policy.predict_chunk(obs, deterministic=True)
        fixed = euler_by_hand(policy, obs, policy.fixed_noise.expand(4, -1), 3, beta=2.0)
    assert deterministic.shape == (4, 1, ACT_DIM)
    assert th.allclose(deterministic[:, 0], fixed, atol=1e-5)


# -- acting -------------------------------------------------------------------------------------------------------


def test_flow_deterministic_predict_is_repeatable():
    policy = make_flow(seed=7, guidance=1.5, action_chunk=3)
    batch = np.random.default_rng(6).normal(size=(8, OBS_DIM)).astype(np.float32)
    th.manual_seed(0)
    first, _ = policy.predict(batch, deterministic=True)
    th.manual_seed(99)  # the global RNG plays no part
    second, _ = policy.predict(batch, deterministic=True)
    np.testing.assert_array_equal(first, second)
    # a row's action does not depend on where it stands in the batch, nor on the other rows
    shuffled = np.random.default_rng(7).permutation(8)
    np.testing.assert_allclose(policy.predict(batch[shuffled], deterministic=True)[0], first[shuffled], atol=1e-6)
    for row in (0, 5):
        np.testing.assert_allclose(policy.predict(batch[row], deterministic=True)[0], first[row], atol=1e-6)
    repeated = np.repeat(batch[:1], 4, axis=0)
    np.testing.assert_allclose(policy.predict(repeated, deterministic=True)[0], np.repeat(first[:1], 4, axis=0), atol=1e-6)
    # predict returns the chunk's first action, clipped to the action space
    with th.no_grad():
        chunk = policy.predict_chunk(th.as_tensor(batch), deterministic=True)
    assert chunk.shape == (8, 3, ACT_DIM)
    np.testing.assert_allclose(first, np.clip(chunk[:, 0].numpy(), -1.0, 1.0), atol=1e-6)


def test_flow_deterministic_acting_starts_from_zero_by_default():
    policy = make_flow(seed=8)
    obs = observations(3)
    assert th.equal(policy.fixed_noise, th.zeros(ACT_DIM))
    with th.no_grad():
        np.testing.assert_array_equal(
            policy.predict_chunk(obs, deterministic=True)[:, 0].numpy(), policy.sample(obs, th.zeros(3, ACT_DIM)).numpy()
        )


@pytest.mark.parametrize("noise_seed", [1.5, "0", True])
def test_flow_rejects_a_bad_noise_seed(noise_seed):
    with pytest.raises(ValueError, match="noise_seed"):
        make_flow(noise_seed=noise_seed)


def test_flow_noise_seed_changes_the_deterministic_action():
    policy = make_flow(seed=8, noise_seed=0)
    other = make_flow(seed=8, noise_seed=1)
    other.load_state_dict(policy.state_dict())  # the same weights; only the fixed noise differs
    batch = np.random.default_rng(8).normal(size=(6, OBS_DIM)).astype(np.float32)
    assert not th.equal(policy.fixed_noise, other.fixed_noise)
    same = make_flow(seed=123, noise_seed=0)
    assert th.equal(policy.fixed_noise, same.fixed_noise)  # the fixed noise follows noise_seed, not the torch seed
    actions, _ = policy.predict(batch, deterministic=True)
    other_actions, _ = other.predict(batch, deterministic=True)
    assert np.abs(actions - other_actions).max() > 1e-3


def test_flow_stochastic_predict_varies():
    wide = spaces.Box(-1e3, 1e3, shape=(ACT_DIM,), dtype=np.float32)
    policy = make_flow(seed=9, action_space=wide)
    obs = np.repeat(np.random.default_rng(9).normal(size=(1, OBS_DIM)).astype(np.float32), 64, axis=0)
    first, _ = policy.predict(obs, deterministic=False)
    second, _ = policy.predict(obs, deterministic=False)
    assert np.abs(first - second).min(axis=1).min() > 0  # every row changed between calls
    assert first.std(axis=0).min() > 1e-2  # identical observations, different samples
    deterministic, _ = policy.predict(obs, deterministic=True)
    assert np.abs(deterministic - deterministic[:1]).max() < 1e-5


@pytest.mark.parametrize("deterministic", [True, False])
def test_flow_predict_shapes_and_bounds(deterministic):
    policy = make_flow(action_space=BOUNDED, guidance=2.0, action_chunk=2)
    single = np.random.default_rng(0).normal(size=OBS_DIM).astype(np.float32) * 5
    action, state = policy.predict(single, deterministic=deterministic)
    assert action.shape == (ACT_DIM,) and state is None
    batch = np.random.default_rng(1).normal(size=(9, OBS_DIM)).astype(np.float32) * 5
    actions, _ = policy.predict(batch, deterministic=deterministic)
    assert actions.shape == (9, ACT_DIM)
    assert np.all(actions >= BOUNDED.low) and np.all(actions <= BOUNDED.high)


# -- save/load ----------------------------------------------------------------------------------------------------

FLOW_KWARGS = dict(
    net_arch=[24, 16],
    activation_fn=nn.Tanh,
    indicator_embedding_dim=8,
    guidance=2.0,
    action_chunk=3,
    n_integration_steps=4,
    time_embedding_dim=6,
    noise_seed=11,
)


def trained_looking_flow():
    policy = make_flow(seed=10, **FLOW_KWARGS)
    with th.no_grad():  # weights that differ from any fresh initialisation
        for parameter in policy.parameters():
            parameter.add_(0.1)
    return policy


def assert_same_samples(policy, loaded):
    batch = np.random.default_rng(10).normal(size=(7, OBS_DIM)).astype(np.float32)
    obs = th.as_tensor(batch)
    np.testing.assert_array_equal(loaded.predict(batch, deterministic=True)[0], policy.predict(batch, deterministic=True)[0])
    with th.no_grad():
        assert th.equal(loaded.predict_chunk(obs, deterministic=True), policy.predict_chunk(obs, deterministic=True))
        th.manual_seed(5)
        stochastic = policy.predict_chunk(obs, deterministic=False)
        th.manual_seed(5)
        stochastic_loaded = loaded.predict_chunk(obs, deterministic=False)
    assert th.equal(stochastic, stochastic_loaded)
    th.manual_seed(6)
    actions = policy.predict(batch, deterministic=False)[0]
    th.manual_seed(6)
    np.testing.assert_array_equal(loaded.predict(batch, deterministic=False)[0], actions)


def test_flow_state_dict_round_trip():
    policy = trained_looking_flow()
    fresh = make_flow(seed=321, **FLOW_KWARGS)
    batch = th.as_tensor(np.random.default_rng(11).normal(size=(3, OBS_DIM)).astype(np.float32))
    with th.no_grad():
        assert not th.allclose(fresh.predict_chunk(batch, True), policy.predict_chunk(batch, True))
    fresh.load_state_dict(policy.state_dict())
    assert_same_samples(policy, fresh)


def test_flow_save_load_round_trip(tmp_path):
    policy = trained_looking_flow()
    path = tmp_path / "flow.pt"
    policy.save(str(path))
    th.manual_seed(123)  # a fresh init would differ from the saved weights
    loaded = FlowMatchingPolicy.load(str(path))
    assert isinstance(loaded, FlowMatchingPolicy)
    for name, value in FLOW_KWARGS.items():
        got = getattr(loaded, name)
        assert (got is value) if name == "activation_fn" else (got == value), name
    assert th.equal(loaded.fixed_noise, policy.fixed_noise)
    assert [type(layer) for layer in loaded.velocity_net] == [type(layer) for layer in policy.velocity_net]
    assert linear_shapes(loaded.velocity_net) == [(OBS_DIM + 8 + 3 * ACT_DIM + 6, 24), (24, 16), (16, 3 * ACT_DIM)]
    assert_same_samples(policy, loaded)


# -- training loss ------------------------------------------------------------------------------------------------


def chunk_batch(batch=6, horizon=4, seed=0):
    rng = np.random.default_rng(seed)
    chunks = th.as_tensor(rng.uniform(-1, 1, size=(batch, horizon, ACT_DIM)), dtype=th.float32)
    valid = th.ones(batch, horizon, dtype=th.bool)
    valid[1, 2:] = False
    valid[3, 1:] = False
    valid[4, 3:] = False
    return chunks, valid, th.tensor([0, 1, 2, 1, 0, 2][:batch])


def test_flow_imitation_loss_is_the_masked_velocity_error():
    policy = make_flow(seed=12, action_chunk=4)
    obs = observations(6, seed=12)
    chunks, valid, indicators = chunk_batch()
    th.manual_seed(7)
    loss = policy.imitation_loss(obs, chunks, valid, indicators)
    assert loss.shape == (6,)
    # redo it by hand from the same random draws (noise first, then tau)
    th.manual_seed(7)
    targets = chunks.reshape(6, -1)
    noise, tau = th.randn_like(targets), th.rand(6)
    with th.no_grad():
        velocity = policy.velocity(obs, indicators, (1 - tau[:, None]) * noise + tau[:, None] * targets, tau)
    error = ((velocity - (targets - noise)) ** 2).reshape(6, 4, ACT_DIM).sum(-1)
    for row in range(6):
        steps = [error[row, j] for j in range(4) if valid[row, j]]
        assert loss[row].item() == pytest.approx((sum(steps) / len(steps)).item(), rel=1e-5)
    # the padded steps' errors did not count
    assert not th.allclose(loss, error.mean(dim=1), rtol=1e-3)


def test_flow_imitation_loss_ignores_padded_targets():
    # The net sees the whole noisy chunk, so a padded target still moves the net's input. With a velocity field that
    # treats every entry on its own, only the error term remains: padded targets must not change the loss.
    policy = make_flow(seed=13, action_chunk=4)
    policy.velocity = lambda features, indicators, noisy_chunks, tau: 0.3 * noisy_chunks + tau[:, None]
    obs = observations(6, seed=13)
    chunks, valid, indicators = chunk_batch()
    th.manual_seed(8)
    loss = policy.imitation_loss(obs, chunks, valid, indicators)
    padded = chunks.clone()
    padded[~valid] += 5.0
    th.manual_seed(8)
    assert th.equal(policy.imitation_loss(obs, padded, valid, indicators), loss)
    changed = chunks.clone()
    changed[1, 1] += 5.0  # a real entry of row 1
    th.manual_seed(8)
    moved = policy.imitation_loss(obs, changed, valid, indicators)
    assert moved[1] != loss[1]
    assert th.equal(th.cat([moved[:1], moved[2:]]), th.cat([loss[:1], loss[2:]]))


def test_flow_imitation_loss_with_blind_padded_inputs_ignores_padded_targets():
    # the real net, made blind to the padded entries of the noisy chunk: the loss must not see them either
    policy = make_flow(seed=14, action_chunk=4)
    obs = observations(6, seed=14)
    chunks, valid, indicators = chunk_batch()
    valid[:] = True
    valid[:, 3] = False  # the last step of every chunk is padding
    first = policy.velocity_net[0]
    start = OBS_DIM + policy.indicator_embedding_dim + 3 * ACT_DIM  # the noisy chunk's last step in the input
    with th.no_grad():
        first.weight[:, start : start + ACT_DIM] = 0.0
    th.manual_seed(9)
    loss = policy.imitation_loss(obs, chunks, valid, indicators)
    padded = chunks.clone()
    padded[:, 3] -= 3.0
    th.manual_seed(9)
    assert th.allclose(policy.imitation_loss(obs, padded, valid, indicators), loss, rtol=1e-6, atol=1e-6)
    valid[:, 3] = True  # the same change counts once the entries are real
    th.manual_seed(9)
    with_last = policy.imitation_loss(obs, chunks, valid, indicators)
    th.manual_seed(9)
    assert not th.allclose(policy.imitation_loss(obs, padded, valid, indicators), with_last, rtol=1e-3)


def test_flow_imitation_loss_gradients_flow():
    policy = make_flow(seed=15, action_chunk=4)
    chunks, valid, indicators = chunk_batch()
    loss = policy.imitation_loss(observations(6, seed=15), chunks, valid, indicators).mean()
    policy.optimizer.zero_grad()
    loss.backward()
    for name, parameter in policy.velocity_net.named_parameters():
        assert parameter.grad is not None and parameter.grad.abs().sum() > 0, name
    used = policy.indicator_embedding.weight.grad.abs().sum(dim=1)
    assert (used > 0).all()  # all three tokens appear in the batch
    before = [p.detach().clone() for p in policy.parameters()]
    policy.optimizer.step()
    assert any(not th.equal(a, b) for a, b in zip(before, policy.parameters(), strict=True))


def test_flow_training_lowers_the_loss():
    policy = make_flow(seed=16, learning_rate=3e-3, net_arch=[64, 64])
    obs = observations(128, seed=16)
    targets = th.tanh(obs.sum(dim=1, keepdim=True)) * th.linspace(-0.8, 0.8, ACT_DIM)  # a deterministic a(s)
    chunks, valid = targets[:, None, :], th.ones(128, 1, dtype=th.bool)
    indicators = tokens(INDICATOR_POSITIVE, 128)

    def fixed_draw_loss():
        th.manual_seed(0)
        with th.no_grad():
            return policy.imitation_loss(obs, chunks, valid, indicators).mean().item()

    before = fixed_draw_loss()
    for _ in range(300):
        loss = policy.imitation_loss(obs, chunks, valid, indicators).mean()
        policy.optimizer.zero_grad()
        loss.backward()
        policy.optimizer.step()
    assert fixed_draw_loss() < 0.5 * before


# -- bad arguments ------------------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "kwargs",
    [
        dict(n_integration_steps=0),
        dict(n_integration_steps=-3),
        dict(n_integration_steps=2.5),
        dict(time_embedding_dim=7),
        dict(time_embedding_dim=0),
        dict(action_chunk=0),
        dict(action_chunk=True),
        dict(guidance=0.5),
        dict(guidance=float("nan")),
    ],
)
def test_flow_bad_arguments_are_refused(kwargs):
    with pytest.raises(ValueError):
        make_flow(**kwargs)


@pytest.mark.parametrize("action_space", [spaces.Discrete(4), spaces.MultiDiscrete([2, 3])])
def test_flow_non_box_action_space_is_refused(action_space):
    with pytest.raises(ValueError):
        make_flow(action_space=action_space)


def test_flow_guidance_below_one_is_refused_when_acting():
    policy = make_flow(guidance=1.5)
    with pytest.raises(ValueError):
        policy.guidance = 0.5
    assert policy.guidance == 1.5
    with pytest.raises(ValueError):
        policy.sample(observations(2), th.zeros(2, ACT_DIM), guidance=0.5)


# -- the bimodal toy ----------------------------------------------------------------------------------------------

BIMODAL_MODES = (-0.5, 0.5)
BIMODAL_OBSERVATION_SPACE = spaces.Box(-np.inf, np.inf, shape=(1,), dtype=np.float32)
BIMODAL_ACTION_SPACE = spaces.Box(-1.0, 1.0, shape=(1,), dtype=np.float32)


def train_on_the_bimodal_toy(policy_class, seed, n_steps=2000, batch=256, dropout=0.3):
    th.manual_seed(seed)
    policy = policy_class(BIMODAL_OBSERVATION_SPACE, BIMODAL_ACTION_SPACE, constant_schedule(3e-3), net_arch=[64, 64])
    data = th.Generator().manual_seed(seed)
    obs, valid = th.zeros(batch, 1), th.ones(batch, 1, dtype=th.bool)
    for _ in range(n_steps):
        actions = th.where(th.rand(batch, generator=data) < 0.5, BIMODAL_MODES[0], BIMODAL_MODES[1])
        dropped = th.rand(batch, generator=data) < dropout
        indicators = th.where(dropped, INDICATOR_DROPPED, INDICATOR_POSITIVE)
        loss = policy.imitation_loss(obs, actions[:, None, None], valid, indicators).mean()
        policy.optimizer.zero_grad()
        loss.backward()
        policy.optimizer.step()
    return policy


def bimodal_measures(policy, n_samples=2000, seed=1):
    th.manual_seed(seed)
    actions = policy.predict(np.zeros((n_samples, 1), dtype=np.float32), deterministic=False)[0][:, 0]
    low, high = np.abs(actions - BIMODAL_MODES[0]) < 0.15, np.abs(actions - BIMODAL_MODES[1]) < 0.15
    near = low | high
    return {
        "near_modes": near.mean(),
        "middle": (np.abs(actions) < 0.2).mean(),
        "low_share": low.sum() / max(near.sum(), 1),
        "high_share": high.sum() / max(near.sum(), 1),
    }


@pytest.mark.slow
def test_flow_learns_a_bimodal_action_distribution_the_gaussian_cannot():
    """
    One observation (zeros), its labelled actions -0.5 or +0.5 with equal probability, indicator positive (30 %
    dropped). Both actors: net_arch [64, 64], Adam at 3e-3, 2000 steps of batch 256; 2000 stochastic samples (plain
    conditioning). The thresholds are what "bimodal" means, not fitted to the run: most mass within 0.15 of a mode,
    each mode a substantial share, little in the middle, and the Gaussian clearly more in the middle.

    Measured (torch 1 thread), seed 0: flow near_modes 0.926, middle 0.040, mode shares 0.47 / 0.53; Gaussian
    near_modes 0.289, middle 0.301 (a fitted N(0, 0.5) has 0.31 in |a| < 0.2). Seeds 1-4: flow near_modes
    0.89-0.91, middle 0.05-0.06, shares 0.47-0.53; Gaussian middle 0.29-0.30. The budget, not the thresholds, was
    tuned: seed 0 after 1000 steps gave near_modes 0.84, and trial runs at Adam 1e-3 for 1500 steps had not yet
    separated the modes (near_modes ~0.31).
    """
    flow = bimodal_measures(train_on_the_bimodal_toy(FlowMatchingPolicy, seed=0))
    gaussian = bimodal_measures(train_on_the_bimodal_toy(GaussianActorPolicy, seed=0))
    print("\nbimodal toy, seed 0:")
    for name, measures in (("flow", flow), ("gaussian", gaussian)):
        print(f"  {name:8s} " + "  ".join(f"{key} {value:.3f}" for key, value in measures.items()))
    assert flow["near_modes"] > 0.7
    assert min(flow["low_share"], flow["high_share"]) > 0.3
    assert flow["middle"] < 0.15
    assert gaussian["middle"] > 0.2
    assert gaussian["middle"] > flow["middle"] + 0.1 and gaussian["middle"] > 2 * flow["middle"]
