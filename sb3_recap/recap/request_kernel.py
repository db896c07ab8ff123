"""
The request signals of a few observations in one compiled call: the collection step's hot path.

Each collection step asks the value ensemble about one observation per env. In numpy that forward was some fifteen
array operations, each a few microseconds once the env and the policy have pushed numpy's code and data out of the
caches: most of the cost of asking (README, "Speed"). Compiled with numba, the same arithmetic is one call. It runs
in float32, as the numpy and torch forwards do; its dot products are summed in another order, so the scores agree
with theirs to float32 rounding.
"""

from __future__ import annotations

import numba
import numpy as np


# reassociation lets LLVM split each dot product over SIMD lanes (as BLAS does); NaN and infinity keep their meaning
@numba.njit(nogil=True, cache=True, fastmath={"reassoc", "contract"})
def _dense(inputs: np.ndarray, weight_t: np.ndarray, bias: np.ndarray, relu: bool) -> np.ndarray:
    """
    ``inputs @ weight_t.T + bias``, then ReLU if ``relu``. Four output units at a time share each load of an input:
    one pass over the inputs feeds four dot products, 1.3-1.9 times the speed of one at a time on a 128 x 201 layer
    here (a tight loop, one core). The four weight rows are then used for every input while they are in the L1 cache:
    with eight inputs the scores took 135 us instead of 160 (a tight loop), with the same sums.

    :param inputs: shape (n, in).
    :param weight_t: the transposed weights, shape (out, in), C-contiguous.
    :param bias: shape (out,).
    """
    n, n_out = inputs.shape[0], weight_t.shape[0]
    out = np.empty((n, n_out), dtype=np.float32)
    blocked = n_out - n_out % 4
    for j in range(0, blocked, 4):
        w0, w1, w2, w3 = weight_t[j], weight_t[j + 1], weight_t[j + 2], weight_t[j + 3]
        for i in range(n):
            x = inputs[i]
            s0 = s1 = s2 = s3 = np.float32(0.0)
            for k in range(x.shape[0]):
                s0 += x[k] * w0[k]
                s1 += x[k] * w1[k]
                s2 += x[k] * w2[k]
                s3 += x[k] * w3[k]
            out[i, j], out[i, j + 1], out[i, j + 2], out[i, j + 3] = s0, s1, s2, s3
    for j in range(blocked, n_out):
        w0 = weight_t[j]
        for i in range(n):
            x = inputs[i]
            s0 = np.float32(0.0)
            for k in range(x.shape[0]):
                s0 += x[k] * w0[k]
            out[i, j] = s0
    for i in range(n):
        for j in range(n_out):
            out[i, j] += bias[j]
            if relu and out[i, j] < 0.0:
                out[i, j] = 0.0
    return out


def request_scores(
    observations: np.ndarray, weights: tuple, biases: tuple, bin_values: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """
    The value ensemble's request signals, ReLU between layers.

    :param observations: float32 or float64 (an env's, rounded to float32 inside the call), shape (n, observation_dim).
    :param weights: each layer's stacked, transposed weights, float32 (M, out, in), C-contiguous; the last layer's
        ``out`` are the bins.
    :param biases: each layer's stacked biases, float32 (M, 1, out).
    :param bin_values: float32 (n_bins,), the bins' normalised returns; bin 0 is the failure bin.
    :return: ``(novelty, risk, value)``, float32 (n,) each: the members' variance of their expected value, their mean
        probability of the failure bin, and their mean expected value.
    """
    # the compiled call fills an array made here and returns nothing: boxing the arrays it made would run Python code
    # inside the call (numba unpickles the array type), where a signal's handler (SIGTERM as KeyboardInterrupt) raises
    # unseen, and the call then fails with a SystemError instead of the KeyboardInterrupt that saves the run
    scores = np.empty((3, observations.shape[0]), dtype=np.float32)
    _request_scores_into(observations, weights, biases, bin_values, scores)
    return scores[0], scores[1], scores[2]


@numba.njit(nogil=True, cache=True)
def _request_scores_into(
    observations: np.ndarray, weights: tuple, biases: tuple, bin_values: np.ndarray, scores: np.ndarray
) -> None:
    """:func:`request_scores` into ``scores``, float32 (3, n): the rows are novelty, risk and value."""
    n_members, n = weights[0].shape[0], observations.shape[0]
    # here rather than before the call: numpy's conversion is microseconds on a cold cache, this a few nanoseconds
    inputs = observations.astype(np.float32)
    member_values = np.empty((n_members, n), dtype=np.float32)
    novelty, risk, value = scores[0], scores[1], scores[2]
    risk[:] = 0.0
    for member in range(n_members):
        hidden = inputs
        for layer in range(len(weights)):
            hidden = _dense(hidden, weights[layer][member], biases[layer][member, 0], layer < len(weights) - 1)
        for i in range(n):
            logits = hidden[i]
            largest = logits.max()
            failure = np.exp(logits[0] - largest)  # the failure bin's, read once for the sums and for the risk
            total, weighed = failure, failure * bin_values[0]
            for j in range(1, logits.shape[0]):
                exponential = np.exp(logits[j] - largest)
                total += exponential
                weighed += exponential * bin_values[j]
            member_values[member, i] = weighed / total
            risk[i] += failure / total
    for i in range(n):
        risk[i] /= n_members
        mean = np.float32(0.0)
        for member in range(n_members):
            mean += member_values[member, i]
        mean /= n_members
        spread = np.float32(0.0)
        for member in range(n_members):
            spread += (member_values[member, i] - mean) ** 2
        value[i] = mean
        novelty[i] = spread / n_members
