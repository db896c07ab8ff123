"""ValueEnsemble (sb3_recap/recap/critics.py): batched members, two-hot targets, values and fitting."""

import numpy as np
import pytest
import torch as th
from torch import nn

from sb3_recap.recap.critics import ValueEnsemble

OBS_DIM = 4


def make_ensemble(seed=0, **kwargs):
    th.manual_seed(seed)
    kwargs = {"n_critics": 3, "n_bins": 21, "net_arch": (16, 8), **kwargs}
    return ValueEnsemble(OBS_DIM, **kwargs)


def reference_forward(ensemble, observations, activation=th.relu):
    """Each member on its own, from slices of the stacked weights: x @ W_m + b_m per layer."""
    outputs = []
    n_layers = len(ensemble.weights)
    for member in range(ensemble.n_critics):
        hidden = observations
        for layer in range(n_layers):
            hidden = hidden @ ensemble.weights[layer][member] + ensemble.biases[layer][member, 0]
            if layer < n_layers - 1:
                hidden = activation(hidden)
        outputs.append(hidden)
    return th.stack(outputs)


@pytest.mark.parametrize(
    ("n_critics", "n_bins", "net_arch", "batch"), [(3, 21, (16, 8), 5), (1, 2, (), 1), (5, 201, (32,), 7)]
)
def test_forward_shape(n_critics, n_bins, net_arch, batch):
    ensemble = make_ensemble(n_critics=n_critics, n_bins=n_bins, net_arch=net_arch)
    logits = ensemble(th.randn(batch, OBS_DIM))
    assert logits.shape == (n_critics, batch, n_bins)
    assert len(ensemble.weights) == len(net_arch) + 1
    sizes = [OBS_DIM, *net_arch, n_bins]
    for layer, weight in enumerate(ensemble.weights):
        assert weight.shape == (n_critics, sizes[layer], sizes[layer + 1])
        assert ensemble.biases[layer].shape == (n_critics, 1, sizes[layer + 1])


def test_members_differ_at_initialisation():
    ensemble = make_ensemble(n_critics=4)
    for weight, bias in zip(ensemble.weights, ensemble.biases, strict=True):
        for a in range(4):
            for b in range(a + 1, 4):
                assert not th.allclose(weight[a], weight[b])
                assert not th.allclose(bias[a], bias[b])
    _, _, members = ensemble.values(np.random.default_rng(0).normal(size=(8, OBS_DIM)))
    assert np.all(members.std(axis=0) > 0)


def test_initialisation_scale_is_that_of_nn_linear():
    ensemble = make_ensemble(n_critics=3, net_arch=(64,))
    for weight, bias in zip(ensemble.weights, ensemble.biases, strict=True):
        bound = 1.0 / np.sqrt(weight.shape[1])
        assert weight.abs().max() <= bound + 1e-6
        assert bias.abs().max() <= bound + 1e-6
        assert weight.abs().max() > 0.8 * bound  # uniform on the full range, not a tiny slice of it


@pytest.mark.parametrize(
    ("net_arch", "activation_fn", "activation"), [((16, 8), nn.ReLU, th.relu), ((12,), nn.Tanh, th.tanh), ((), nn.ReLU, None)]
)
def test_batched_forward_equals_member_loop(net_arch, activation_fn, activation):
    ensemble = make_ensemble(n_critics=4, net_arch=net_arch, activation_fn=activation_fn)
    # move the weights away from their initialisation so that every slice matters
    with th.no_grad():
        for parameter in ensemble.parameters():
            parameter.add_(0.3 * th.randn_like(parameter))
    observations = th.randn(9, OBS_DIM)
    expected = reference_forward(ensemble, observations, activation)
    assert th.allclose(ensemble(observations), expected, atol=1e-5)


@pytest.mark.parametrize("n_bins", [2, 11, 201])
def test_two_hot(n_bins):
    ensemble = make_ensemble(n_bins=n_bins)
    targets = th.tensor([-1.0, 0.0, -0.5, -0.123, -0.999, -1e-4, -0.77])
    distribution = ensemble.two_hot(targets)
    assert distribution.shape == (len(targets), n_bins)
    assert th.all(distribution >= 0)
    assert th.allclose(distribution.sum(1), th.ones(len(targets)), atol=1e-6)
    assert th.allclose(distribution @ ensemble.bin_values, targets, atol=1e-5)
    spacing = 1.0 / (n_bins - 1)
    for row, target in zip(distribution, targets, strict=True):
        support = th.nonzero(row > 1e-7).flatten()
        assert len(support) <= 2
        # only the bins that bracket the target carry mass
        assert th.all((ensemble.bin_values[support] - target).abs() <= spacing + 1e-6)
        if len(support) == 2:
            assert support[1] - support[0] == 1


def test_two_hot_endpoints_and_exact_bins():
    ensemble = make_ensemble(n_bins=11)
    distribution = ensemble.two_hot(th.tensor([-1.0, 0.0, -0.3]))
    expected = th.zeros(3, 11)
    expected[0, 0] = 1.0
    expected[1, 10] = 1.0
    expected[2, 7] = 1.0
    assert th.allclose(distribution, expected, atol=1e-5)
    # halfway between bins 2 (-0.8) and 3 (-0.7)
    assert th.allclose(ensemble.two_hot(th.tensor([-0.75]))[0, 2:4], th.tensor([0.5, 0.5]), atol=1e-5)


def test_two_hot_clamps_targets_outside_the_range():
    ensemble = make_ensemble(n_bins=11)
    assert th.allclose(ensemble.two_hot(th.tensor([-1.7, 0.4])), ensemble.two_hot(th.tensor([-1.0, 0.0])))


def test_values():
    ensemble = make_ensemble(n_critics=4)
    observations = np.random.default_rng(0).normal(size=(6, OBS_DIM)).astype(np.float32)
    mean, variance, members = ensemble.values(observations)
    assert mean.shape == (6,) and variance.shape == (6,) and members.shape == (4, 6)
    np.testing.assert_allclose(mean, members.mean(0), rtol=1e-6)
    np.testing.assert_allclose(variance, members.var(0), rtol=1e-5, atol=1e-10)
    with th.no_grad():
        logits = reference_forward(ensemble, th.as_tensor(observations))
    expected_members = (th.softmax(logits, -1) @ ensemble.bin_values).numpy()
    np.testing.assert_allclose(members, expected_members, atol=1e-6)
    assert np.all((members >= -1.0) & (members <= 0.0))


def test_values_of_one_observation_and_in_chunks():
    ensemble = make_ensemble()
    observations = np.random.default_rng(1).normal(size=(7, OBS_DIM))
    mean, variance, members = ensemble.values(observations)
    chunked = ensemble.values(observations, batch_size=3)
    for whole, part in zip((mean, variance, members), chunked, strict=True):
        np.testing.assert_allclose(whole, part, atol=1e-6)
    single_mean, _, single_members = ensemble.values(observations[2])
    assert single_mean.shape == (1,) and single_members.shape == (3, 1)
    np.testing.assert_allclose(single_mean[0], mean[2], atol=1e-6)


def test_values_take_no_gradient():
    ensemble = make_ensemble()
    observations = th.randn(3, OBS_DIM, requires_grad=True)
    mean, _, _ = ensemble.values(observations)
    assert isinstance(mean, np.ndarray)


@pytest.mark.parametrize("shape", [(5, OBS_DIM + 1), (OBS_DIM - 1,), (2, 3, OBS_DIM)])
def test_wrong_observation_dimension(shape):
    ensemble = make_ensemble()
    with pytest.raises(ValueError, match=rf"\(n, {OBS_DIM}\)"):
        ensemble.values(np.zeros(shape))
    with pytest.raises(ValueError, match=rf"\(n, {OBS_DIM}\)"):
        ensemble.fit(np.zeros(shape), np.zeros(shape[0]), 1, 2, np.random.default_rng(0))


@pytest.mark.parametrize(("n_critics", "n_bins"), [(0, 21), (-1, 21), (2.5, 21), (3, 1), (3, 0), (3, 10.0)])
def test_bad_sizes(n_critics, n_bins):
    with pytest.raises(ValueError):
        ValueEnsemble(OBS_DIM, n_critics=n_critics, n_bins=n_bins)


def synthetic_regression(n, seed):
    rng = np.random.default_rng(seed)
    observations = rng.uniform(-0.5, 1.5, size=(n, OBS_DIM)).astype(np.float32)
    targets = -observations[:, 0].clip(0, 1)
    return observations, targets


def test_fit_learns_a_simple_regression():
    ensemble = make_ensemble(n_critics=3, n_bins=51, net_arch=(64, 64), learning_rate=3e-3)
    observations, targets = synthetic_regression(2048, seed=0)
    held_out, held_out_targets = synthetic_regression(512, seed=1)
    error_before = np.abs(ensemble.values(held_out)[0] - held_out_targets).mean()
    first_loss = ensemble.fit(observations, targets, gradient_steps=20, batch_size=128, generator=np.random.default_rng(0))
    later_loss = ensemble.fit(observations, targets, gradient_steps=300, batch_size=128, generator=np.random.default_rng(1))
    mean, _, members = ensemble.values(held_out)
    error_after = np.abs(mean - held_out_targets).mean()
    assert later_loss < first_loss
    assert error_before > 0.1
    assert error_after < 0.05
    assert error_after < 0.2 * error_before
    # every member learns, not only the mean
    assert np.all(np.abs(members - held_out_targets).mean(axis=1) < 0.08)
    assert not ensemble.training  # fit leaves the ensemble in eval mode


def test_fit_returns_loss_per_member():
    ensemble = make_ensemble(n_critics=3)
    observations, targets = synthetic_regression(64, seed=2)
    # with a fixed batch and lr 0 the loss stays what loss() says, divided by the number of members
    for group in ensemble.optimizer.param_groups:
        group["lr"] = 0.0
    loss = ensemble.fit(observations, targets, gradient_steps=2, batch_size=16, generator=np.random.default_rng(0))
    batch = np.random.default_rng(0).integers(0, 64, size=16)
    with th.no_grad():
        expected = ensemble.loss(th.as_tensor(observations[batch]), th.as_tensor(targets[batch])).item() / 3
    batch2 = np.random.default_rng(0)
    batch2.integers(0, 64, size=16)
    second = batch2.integers(0, 64, size=16)
    with th.no_grad():
        expected2 = ensemble.loss(th.as_tensor(observations[second]), th.as_tensor(targets[second])).item() / 3
    assert loss == pytest.approx((expected + expected2) / 2, rel=1e-5)


def test_fit_on_empty_data():
    ensemble = make_ensemble()
    with pytest.raises(ValueError):
        ensemble.fit(np.zeros((0, OBS_DIM)), np.zeros(0), gradient_steps=5, batch_size=4, generator=np.random.default_rng(0))


def test_failure_probability_is_the_members_mean_lowest_bin_mass():
    ensemble = ValueEnsemble(6, n_critics=3, n_bins=11, net_arch=[16])
    observations = np.random.default_rng(0).normal(size=(7, 6)).astype(np.float32)
    with th.no_grad():
        expected = th.softmax(ensemble(th.as_tensor(observations)), dim=-1)[..., 0].mean(dim=0).numpy()
    risk = ensemble.failure_probability(observations)
    np.testing.assert_allclose(risk, expected, rtol=1e-6)
    assert risk.shape == (7,) and np.all((risk >= 0) & (risk <= 1))
    # fitted on failures only (target -1, the lowest bin), the risk approaches 1; on successes (0), it approaches 0
    for target, check in ((-1.0, lambda r: r > 0.9), (0.0, lambda r: r < 0.1)):
        fitted = ValueEnsemble(6, n_critics=3, n_bins=11, net_arch=[16], learning_rate=1e-2)
        fitted.fit(observations, np.full(7, target), gradient_steps=300, batch_size=7, generator=np.random.default_rng(1))
        assert np.all(check(fitted.failure_probability(observations))), target


@pytest.mark.parametrize("net_arch", [[16, 16], [16], []])  # the first layer's product is the last one with no hidden layer
@pytest.mark.parametrize("n_observations", [1, 9])
@pytest.mark.parametrize("n_critics", [1, 4])
def test_numpy_request_scores_match_the_torch_ones(net_arch, n_observations, n_critics):
    ensemble = ValueEnsemble(6, n_critics=n_critics, net_arch=net_arch)
    observations = np.random.default_rng(0).normal(size=(n_observations, 6)).astype(np.float32)
    novelty, risk, value = ensemble.request_scores_numpy(observations)
    np.testing.assert_allclose(novelty, ensemble.values(observations)[1], rtol=1e-4, atol=1e-9)
    np.testing.assert_allclose(value, ensemble.values(observations)[0], rtol=1e-5, atol=1e-7)
    np.testing.assert_allclose(risk, ensemble.failure_probability(observations), rtol=1e-5, atol=1e-9)


def identical_members(**kwargs):
    """An ensemble whose members all start from member 0's weights (and priors): only the fit can tell them apart."""
    ensemble = ValueEnsemble(6, n_critics=3, n_bins=11, net_arch=[16], learning_rate=1e-2, **kwargs)
    with th.no_grad():
        for tensor in [*ensemble.parameters(), *(b for name, b in ensemble.named_buffers() if name.startswith("prior"))]:
            tensor.copy_(tensor[:1].expand_as(tensor))
    return ensemble


@pytest.mark.parametrize("bootstrap", [False, True])
def test_bootstrap_makes_members_differ_beyond_their_initialisation(bootstrap):
    rng = np.random.default_rng(0)
    observations, targets = rng.normal(size=(64, 6)).astype(np.float32), -rng.random(64)
    ensemble = identical_members(bootstrap=bootstrap)
    ensemble.fit(observations, targets, gradient_steps=50, batch_size=16, generator=np.random.default_rng(1))
    _, variance, _ = ensemble.values(observations)
    if bootstrap:
        assert variance.mean() > 1e-6  # each member weighed the samples its own way
    else:
        np.testing.assert_allclose(variance, 0.0, atol=1e-10)  # same start, same minibatches: the same member


def test_each_bootstrapped_member_fits_the_episodes_as_it_weighs_them():
    """
    One observation, two episodes that disagree about its value. A member fits the mixture its own fixed weights of
    the two episodes make; weights drawn afresh every minibatch would average out to the same mixture for all.
    """
    th.manual_seed(3)
    ensemble = ValueEnsemble(2, n_critics=8, n_bins=11, net_arch=[8], learning_rate=1e-2, bootstrap=True)
    observations = np.zeros((40, 2), dtype=np.float32)
    episodes = np.repeat([0, 1], 20)
    targets = np.where(episodes == 0, -0.2, -0.8)
    weights = ensemble.bootstrap_weights(np.array([0, 1]))  # (member, episode)
    informative = weights.sum(axis=1) > 0
    assert len({tuple(pair) for pair in weights[informative]}) >= 3  # the draws differ between members
    ensemble.fit(observations, targets, 600, batch_size=40, generator=np.random.default_rng(0), episodes=episodes)
    members = ensemble.values(observations[:1])[2][:, 0]
    mixture = (weights[:, 0] * -0.2 + weights[:, 1] * -0.8) / np.maximum(weights.sum(axis=1), 1)
    np.testing.assert_allclose(members[informative], mixture[informative], atol=0.05)
    assert np.ptp(members[informative]) > 0.2


def test_bootstrap_weights_are_fixed_per_episode_as_the_data_grows_and_saved():
    th.manual_seed(0)
    ensemble = ValueEnsemble(6, n_critics=4, bootstrap=True)
    few = ensemble.bootstrap_weights(np.arange(10))
    assert few.shape == (4, 10) and set(np.unique(few)) <= set(range(20))
    np.testing.assert_array_equal(ensemble.bootstrap_weights(np.arange(5000))[:, :10], few)  # grown: same draws
    np.testing.assert_array_equal(ensemble.bootstrap_weights(np.array([7, 7, 2])), few[:, [7, 7, 2]])
    copy = ValueEnsemble(6, n_critics=4, bootstrap=True)  # another seed from torch's generator
    assert not np.array_equal(copy.bootstrap_weights(np.arange(10)), few)
    copy.load_state_dict(ensemble.state_dict())
    np.testing.assert_array_equal(copy.bootstrap_weights(np.arange(10)), few)
    with pytest.raises(ValueError, match="bootstrap=True"):
        ValueEnsemble(6).bootstrap_weights(np.arange(3))


@pytest.mark.parametrize(
    "episodes",
    [np.zeros(4, dtype=int), np.zeros((5, 1), dtype=int), np.zeros(5), np.array([0, 1, 2, -1, 3])],
    ids=["too short", "two-dimensional", "floats", "negative"],
)
@pytest.mark.parametrize("bootstrap", [False, True])
def test_bad_episodes(episodes, bootstrap):
    ensemble = ValueEnsemble(6, n_critics=2, bootstrap=bootstrap)
    with pytest.raises(ValueError, match=r"episodes must be one integer id >= 0 per observation, shape \(5,\)"):
        ensemble.fit(np.zeros((5, 6)), -np.ones(5), 1, 5, np.random.default_rng(0), episodes=episodes)


def test_episodes_change_nothing_without_bootstrap():
    rng = np.random.default_rng(0)
    observations, targets = rng.normal(size=(30, 6)).astype(np.float32), -rng.random(30)
    fits = []
    for episodes in (None, np.repeat(np.arange(3), 10)):
        th.manual_seed(0)
        ensemble = ValueEnsemble(6, n_critics=3, net_arch=[16])
        ensemble.fit(observations, targets, 20, 8, np.random.default_rng(1), episodes=episodes)
        fits.append(ensemble.values(observations)[2])
    np.testing.assert_array_equal(*fits)


def test_randomized_priors_are_fixed_saved_and_shift_the_logits():
    ensemble = ValueEnsemble(6, n_critics=3, n_bins=11, net_arch=[16], prior_scale=2.0)
    priors = {name: buffer.clone() for name, buffer in ensemble.named_buffers() if name.startswith("prior")}
    assert len(priors) == 4  # a weight and a bias per layer
    assert not any(name.startswith("prior") for name, _ in ensemble.named_parameters())  # never trained
    observations = th.as_tensor(np.random.default_rng(0).normal(size=(5, 6)), dtype=th.float32)
    with th.no_grad():
        prior_logits = ensemble._members_forward(
            observations, [(priors[f"prior_weight_{i}"], priors[f"prior_bias_{i}"]) for i in range(2)]
        )
        trained_logits = ensemble._members_forward(observations, list(zip(ensemble.weights, ensemble.biases, strict=True)))
        th.testing.assert_close(ensemble(observations), trained_logits + 2.0 * prior_logits)
    ensemble.fit(observations.numpy(), -np.ones(5), gradient_steps=20, batch_size=5, generator=np.random.default_rng(0))
    for name, buffer in ensemble.named_buffers():
        if name.startswith("prior"):
            assert th.equal(buffer, priors[name])
    copy = ValueEnsemble(6, n_critics=3, n_bins=11, net_arch=[16], prior_scale=2.0)
    copy.load_state_dict(ensemble.state_dict())
    np.testing.assert_array_equal(copy.values(observations)[2], ensemble.values(observations)[2])
    # the numpy hot path takes the torch one with priors
    np.testing.assert_allclose(
        ensemble.request_scores_numpy(observations.numpy())[0], ensemble.values(observations)[1], rtol=1e-6
    )


@pytest.mark.parametrize("prior_scale", [-1.0, float("inf"), float("nan"), True, "1"])
def test_bad_prior_scale(prior_scale):
    with pytest.raises(ValueError, match="prior_scale"):
        ValueEnsemble(6, prior_scale=prior_scale)


def test_numpy_variance_matches_and_follows_weight_changes():
    """The collection hot path's numpy u(s) equals the torch ensemble's, also after fit() and load_state_dict()."""
    ensemble = ValueEnsemble(6, n_critics=4, net_arch=[16, 16])
    observations = np.random.default_rng(0).normal(size=(9, 6)).astype(np.float32)
    np.testing.assert_allclose(ensemble.variance_numpy(observations), ensemble.values(observations)[1], rtol=1e-4, atol=1e-9)
    before = ensemble.variance_numpy(observations)
    targets = -np.random.default_rng(1).random(9)
    ensemble.fit(observations, targets, gradient_steps=20, batch_size=9, generator=np.random.default_rng(2))
    after = ensemble.variance_numpy(observations)
    assert not np.allclose(before, after)
    np.testing.assert_allclose(after, ensemble.values(observations)[1], rtol=1e-4, atol=1e-9)
    other = ValueEnsemble(6, n_critics=4, net_arch=[16, 16])
    other.variance_numpy(observations)  # fills its cache with its own weights
    other.load_state_dict(ensemble.state_dict())
    np.testing.assert_allclose(other.variance_numpy(observations), after, rtol=1e-5, atol=1e-10)
