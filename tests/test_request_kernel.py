"""The compiled request-signal forward: the same numbers as the torch ensemble, for every shape it is given."""

import os
import signal
import threading

import numpy as np
import pytest
import torch as th

from sb3_recap.common.utils import sigterm_as_keyboard_interrupt
from sb3_recap.recap import request_kernel
from sb3_recap.recap.critics import ValueEnsemble


def torch_scores(ensemble: ValueEnsemble, observations: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    mean, variance, _, risk = ensemble.values_and_risk(observations)
    return variance, risk, mean


# layer widths and bin counts on either side of the kernel's blocks of four output units
@pytest.mark.parametrize("net_arch, n_bins", [((16, 16), 201), ((7, 5), 11), ((3,), 6), ((), 4), ((9, 2, 13), 2)])
@pytest.mark.parametrize("n_observations", [1, 3, 8])
def test_kernel_matches_the_torch_forward(net_arch, n_bins, n_observations):
    th.manual_seed(n_observations)
    ensemble = ValueEnsemble(5, n_critics=3, n_bins=n_bins, net_arch=net_arch)
    with th.no_grad():  # logits far apart, so that the softmax is not near uniform and a wrong bin would show
        for weight in ensemble.weights:
            weight.mul_(4.0)
    observations = np.random.default_rng(0).normal(size=(n_observations, 5)).astype(np.float32)
    kernel = request_kernel.request_scores(observations, *ensemble._numpy_layers())
    for computed, expected in zip(kernel, torch_scores(ensemble, observations), strict=True):
        assert computed.dtype == np.float32 and computed.shape == (n_observations,)
        np.testing.assert_allclose(computed, expected, rtol=1e-4, atol=1e-7)


def test_kernel_reads_each_member_and_the_failure_bin():
    """Members made to differ by hand: the novelty is their variance and the risk their mean failure-bin mass."""
    ensemble = ValueEnsemble(2, n_critics=2, n_bins=3, net_arch=())
    with th.no_grad():
        ensemble.weights[0].zero_()
        # member 0 all in bin 0, member 1 all in bin 2
        ensemble.biases[0].copy_(th.tensor([[[50.0, 0.0, 0.0]], [[0.0, 0.0, 50.0]]]))
    novelty, risk, value = ensemble.request_scores_numpy(np.zeros((1, 2), dtype=np.float32))
    np.testing.assert_allclose(value, [-0.5], atol=1e-6)  # bins -1, -0.5, 0: the members' values -1 and 0
    np.testing.assert_allclose(novelty, [0.25], atol=1e-6)
    np.testing.assert_allclose(risk, [0.5], atol=1e-6)


def test_a_non_finite_observation_gives_non_finite_scores():
    """NaN in, NaN out: the kernel is not compiled with fastmath's no-NaN assumption, so nothing reads as a number."""
    ensemble = ValueEnsemble(4, n_critics=2)
    observations = np.zeros((2, 4), dtype=np.float32)
    observations[1, 2] = np.nan
    for score in ensemble.request_scores_numpy(observations):
        assert np.isfinite(score[0]) and np.isnan(score[1])


def test_float64_observations_score_as_their_float32_rounding():
    """An env's float64 observations go into the kernel as they are; it rounds them, as numpy and torch would."""
    th.manual_seed(0)
    ensemble = ValueEnsemble(6, n_critics=3, net_arch=(16, 16))
    # values with more digits than float32 keeps, so that a forward in float64 would give other scores
    observations = np.random.default_rng(0).normal(size=(5, 6)) * 3.0
    for from_float64, from_float32 in zip(
        ensemble.request_scores_numpy(observations),
        ensemble.request_scores_numpy(observations.astype(np.float32)),
        strict=True,
    ):
        assert from_float64.dtype == np.float32
        np.testing.assert_array_equal(from_float64, from_float32)


@pytest.mark.parametrize("shape", [(4,), (1, 3), (2, 5), (1, 4, 1)])
def test_wrong_shaped_observations_are_refused(shape):
    ensemble = ValueEnsemble(4, n_critics=2)
    with pytest.raises(ValueError, match=r"shape \(n, 4\)"):
        ensemble.request_scores_numpy(np.zeros(shape, dtype=np.float32))


def test_the_kernel_reads_a_copy_of_the_weights():
    """The snapshot is a copy: a change to the weights outside fit() and load_state_dict() is not half-seen."""
    ensemble = ValueEnsemble(4, n_critics=2, net_arch=(8,))
    observations = np.random.default_rng(0).normal(size=(3, 4)).astype(np.float32)
    before = ensemble.request_scores_numpy(observations)
    weights, biases, bin_values = ensemble._numpy_weights
    tensors = [*ensemble.weights, *ensemble.biases, ensemble.bin_values]
    with th.no_grad():  # weights, biases and bins alike: any of them left shared would change the scores below
        for tensor in tensors:
            tensor.add_(1.0)
    for array in (*weights, *biases, bin_values):
        assert not any(np.shares_memory(array, tensor.detach().numpy()) for tensor in tensors)
    for score, score_before in zip(ensemble.request_scores_numpy(observations), before, strict=True):
        np.testing.assert_array_equal(score, score_before)


def test_a_signal_during_the_call_raises_its_own_exception():
    """
    SIGTERM while learning raises KeyboardInterrupt (``sigterm_as_keyboard_interrupt``), and one sent during calls in
    a loop surfaces as that: a call that ran Python code inside would turn it into a SystemError, and the run would not
    save.
    """
    ensemble = ValueEnsemble(23)
    observations = np.random.default_rng(0).normal(size=(1, 23))  # float64, as an env's
    ensemble.request_scores_numpy(observations)  # compiled (or loaded from the cache) before the first signal
    with sigterm_as_keyboard_interrupt():
        assert signal.getsignal(signal.SIGTERM) is not signal.SIG_DFL  # else SIGTERM would end the test process
        for delay in np.linspace(1e-4, 5e-3, 20):  # the loop is almost all kernel, so the signal lands in a call
            timer = threading.Timer(delay, os.kill, (os.getpid(), signal.SIGTERM))
            with pytest.raises(KeyboardInterrupt, match="signal"):
                timer.start()
                while True:
                    ensemble.request_scores_numpy(observations)
            timer.join()
