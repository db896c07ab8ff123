"""AdvantageConditionedPolicy (sb3_recap/policies.py): conditioning, guidance, acting, training, save/load."""

import math

import numpy as np
import pytest
import torch as th
from gymnasium import spaces
from torch import nn

from sb3_recap.policies import (
    INDICATOR_DROPPED,
    INDICATOR_NEGATIVE,
    INDICATOR_POSITIVE,
    LOG_STD_MAX,
    LOG_STD_MIN,
    AdvantageConditionedPolicy,
)

OBS_DIM, ACT_DIM = 5, 7
OBSERVATION_SPACE = spaces.Box(-np.inf, np.inf, shape=(OBS_DIM,), dtype=np.float32)
ACTION_SPACE = spaces.Box(-1.0, 1.0, shape=(ACT_DIM,), dtype=np.float32)


def constant_schedule(value):
    return lambda _: value


def make_policy(seed=0, action_space=ACTION_SPACE, learning_rate=1e-3, **kwargs):
    th.manual_seed(seed)
    kwargs = {"net_arch": [32, 32], **kwargs}
    return AdvantageConditionedPolicy(OBSERVATION_SPACE, action_space, constant_schedule(learning_rate), **kwargs)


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
    policy = make_policy()
    obs = observations(5)
    indicators = th.tensor([0, 1, 2, 1, 0])
    actions = th.randn(5, ACT_DIM)
    with th.no_grad():
        mean, log_std = policy.gaussian(obs, indicators)
        expected = (-0.5 * ((actions - mean) / log_std.exp()) ** 2 - log_std - 0.5 * math.log(2 * math.pi)).sum(-1)
        got = policy.log_prob(obs, actions, indicators)
    assert got.shape == (5,)
    assert th.allclose(got, expected, atol=1e-5)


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
    policy = AdvantageConditionedPolicy(OBSERVATION_SPACE, ACTION_SPACE, constant_schedule(1e-3))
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
    )
    with th.no_grad():  # weights that differ from any fresh initialisation
        for parameter in policy.parameters():
            parameter.add_(0.1)
    path = tmp_path / "policy.pt"
    policy.save(str(path))
    th.manual_seed(123)  # a fresh init would differ from the saved weights
    loaded = AdvantageConditionedPolicy.load(str(path))
    assert isinstance(loaded, AdvantageConditionedPolicy)
    assert loaded.net_arch == [32, 16]
    assert loaded.activation_fn is nn.Tanh
    assert loaded.indicator_embedding_dim == 8
    assert loaded.guidance == 2.5
    assert loaded.min_guided_precision_ratio == 0.3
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
        AdvantageConditionedPolicy(OBSERVATION_SPACE, action_space, constant_schedule(1e-3))
