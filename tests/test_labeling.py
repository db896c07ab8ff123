"""Labelling (sb3_recap/labeling.py): returns, advantages, the binary indicator and the episode labels."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from sb3_recap.labeling import (
    DISCARDED,
    NEGATIVE,
    POSITIVE,
    binarize_advantages,
    episode_targets,
    failure_point,
    label_steps,
    monte_carlo_advantages,
    monte_carlo_returns,
    n_step_advantages,
    normalise_returns,
    step_count_rewards,
)

PROPERTY_SETTINGS = settings(max_examples=150, deadline=None)


def test_label_constants():
    assert (POSITIVE, NEGATIVE, DISCARDED) == (1, 0, -1)


# -- rewards, returns, targets ------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("length", "success", "failure_cost", "expected"),
    [
        (4, True, 5.0, [-1, -1, -1, 0]),
        (4, False, 5.0, [-1, -1, -1, -5]),
        (4, False, 0.0, [-1, -1, -1, 0]),
        (1, True, 3.0, [0]),
        (1, False, 2.5, [-2.5]),
        (3, False, 1.0, [-1, -1, -1]),
    ],
)
def test_step_count_rewards(length, success, failure_cost, expected):
    rewards = step_count_rewards(length, success, failure_cost)
    assert rewards.shape == (length,)
    np.testing.assert_array_equal(rewards, np.array(expected, dtype=np.float64))


@pytest.mark.parametrize(
    ("length", "failure_cost"), [(0, 1.0), (-3, 1.0), (3, -1.0), (3, -1e-9), (3, float("nan")), (3, float("inf"))]
)
def test_step_count_rewards_rejects_bad_input(length, failure_cost):
    with pytest.raises(ValueError):
        step_count_rewards(length, False, failure_cost)


@pytest.mark.parametrize(
    ("rewards", "expected"),
    [
        ([-1, -1, -1, 0], [-3, -2, -1, 0]),
        ([-1, -1, -1, -5], [-8, -7, -6, -5]),
        ([0], [0]),
        ([2, -1, 3], [4, 2, 3]),
    ],
)
def test_monte_carlo_returns(rewards, expected):
    returns = monte_carlo_returns(np.array(rewards))
    np.testing.assert_allclose(returns, expected)
    # a fresh array, not a view that writes back into the rewards
    rewards_array = np.array(rewards, dtype=np.float64)
    out = monte_carlo_returns(rewards_array)
    out[:] = 123.0
    np.testing.assert_array_equal(rewards_array, rewards)


@pytest.mark.parametrize(
    ("returns", "max_episode_steps", "expected"),
    [
        ([-3, -2, -1, 0], 10, [-0.3, -0.2, -0.1, 0.0]),
        ([-8, -7, -6, -5], 10, [-0.8, -0.7, -0.6, -0.5]),
        ([-11, -10, -9, -8], 10, [-1.0, -1.0, -0.9, -0.8]),
        ([-23, -22, -21, -20], 10, [-1.0, -1.0, -1.0, -1.0]),
        ([3, 0, -4], 4, [0.0, 0.0, -1.0]),
    ],
)
def test_normalise_returns(returns, max_episode_steps, expected):
    np.testing.assert_allclose(normalise_returns(np.array(returns), max_episode_steps), expected, atol=1e-12)


@pytest.mark.parametrize("max_episode_steps", [0, -1])
def test_normalise_returns_rejects_bad_time_limit(max_episode_steps):
    with pytest.raises(ValueError):
        normalise_returns(np.array([-1.0]), max_episode_steps)


@pytest.mark.parametrize(
    ("length", "success", "failure_cost", "max_episode_steps", "expected"),
    [
        (4, True, 5.0, 10, [-0.3, -0.2, -0.1, 0.0]),
        (4, False, 5.0, 10, [-0.8, -0.7, -0.6, -0.5]),
        (4, False, 8.0, 10, [-1.0, -1.0, -0.9, -0.8]),  # the failure cost pushes the early steps past -1: clipped
        (4, False, 20.0, 10, [-1.0, -1.0, -1.0, -1.0]),
        (1, True, 5.0, 10, [0.0]),
    ],
)
def test_episode_targets(length, success, failure_cost, max_episode_steps, expected):
    targets = episode_targets(length, success, failure_cost, max_episode_steps)
    np.testing.assert_allclose(targets, expected, atol=1e-12)
    assert np.all((targets >= -1.0) & (targets <= 0.0))


@pytest.mark.parametrize(("length", "failure_cost", "max_episode_steps"), [(0, 1.0, 10), (3, -1.0, 10), (3, 1.0, 0)])
def test_episode_targets_rejects_bad_input(length, failure_cost, max_episode_steps):
    with pytest.raises(ValueError):
        episode_targets(length, False, failure_cost, max_episode_steps)


# -- advantages ---------------------------------------------------------------------------------------------------


def test_monte_carlo_advantages():
    returns = np.array([-0.3, -0.2, -0.1, 0.0])
    values = np.array([-0.5, -0.1, -0.1, -0.2])
    np.testing.assert_allclose(monte_carlo_advantages(returns, values), [0.2, -0.1, 0.0, 0.2], atol=1e-12)


def test_monte_carlo_advantages_rejects_shape_mismatch():
    with pytest.raises(ValueError):
        monte_carlo_advantages(np.zeros(4), np.zeros(3))


def reference_n_step_advantages(rewards, values, n_steps, max_episode_steps, terminal_value=0.0):
    """A direct loop over the definition: sum of N normalised rewards plus V(s_{t+N}), clipped, minus V(s_t)."""
    length = len(rewards)
    advantages = []
    for t in range(length):
        end = min(t + n_steps, length)
        target = sum(rewards[k] / max_episode_steps for k in range(t, end))
        target += values[end] if end < length else terminal_value
        target = min(max(target, -1.0), 0.0)
        advantages.append(target - values[t])
    return np.array(advantages)


@pytest.mark.parametrize(
    ("rewards", "values", "n_steps", "max_episode_steps", "terminal_value", "expected"),
    [
        # success: t0: -0.2 + V2 = -0.35, t1: -0.2 + V3 = -0.25, t2: -0.1 + 0, t3: 0 + 0
        ([-1, -1, -1, 0], [-0.5, -0.2, -0.15, -0.05], 2, 10, 0.0, [0.15, -0.05, 0.05, 0.05]),
        # a large failure cost: every bootstrapped target falls below -1 and is clipped
        ([-1, -1, -10], [-0.9, -0.95, -0.99], 1, 5, 0.0, [-0.1, -0.05, -0.01]),
        # a truncated episode bootstraps from the value after its last step:
        # t0: -0.2 + V2 = -0.55, t1: -0.2 + (-0.3) = -0.5, t2: -0.1 + (-0.3) = -0.4
        ([-1, -1, -1], [-0.5, -0.4, -0.35], 2, 10, -0.3, [-0.05, -0.1, -0.05]),
    ],
)
def test_n_step_advantages_hand_computed(rewards, values, n_steps, max_episode_steps, terminal_value, expected):
    advantages = n_step_advantages(np.array(rewards), np.array(values), n_steps, max_episode_steps, terminal_value)
    np.testing.assert_allclose(advantages, expected, atol=1e-12)


@pytest.mark.parametrize("seed", range(4))
@pytest.mark.parametrize("n_steps", [1, 2, 3, 7])
@pytest.mark.parametrize("success", [True, False])
def test_n_step_advantages_match_direct_loop(seed, n_steps, success):
    rng = np.random.default_rng(seed)
    length = int(rng.integers(1, 12))
    max_episode_steps = int(rng.integers(length, 20))
    rewards = step_count_rewards(length, success, failure_cost=float(rng.uniform(0, 15)))
    values = rng.uniform(-1, 0, size=length)
    terminal_value = 0.0 if success else float(rng.uniform(-1, 0))
    expected = reference_n_step_advantages(rewards, values, n_steps, max_episode_steps, terminal_value)
    got = n_step_advantages(rewards, values, n_steps, max_episode_steps, terminal_value)
    np.testing.assert_allclose(got, expected, atol=1e-12)


@pytest.mark.parametrize("seed", range(3))
@pytest.mark.parametrize("extra_steps", [0, 1, 50])
@pytest.mark.parametrize(("success", "failure_cost"), [(True, 0.0), (False, 3.0), (False, 40.0)])
def test_n_step_with_horizon_past_the_episode_is_monte_carlo(seed, extra_steps, success, failure_cost):
    rng = np.random.default_rng(seed)
    length = int(rng.integers(1, 15))
    max_episode_steps = 20
    rewards = step_count_rewards(length, success, failure_cost)
    values = rng.uniform(-1, 0, size=length)
    monte_carlo = monte_carlo_advantages(normalise_returns(monte_carlo_returns(rewards), max_episode_steps), values)
    n_step = n_step_advantages(rewards, values, length + extra_steps, max_episode_steps)
    np.testing.assert_allclose(n_step, monte_carlo, atol=1e-12)


@pytest.mark.parametrize(
    ("rewards", "values", "n_steps"),
    [
        (np.zeros(3), np.zeros(3), 0),
        (np.zeros(3), np.zeros(3), -1),
        (np.zeros(3), np.zeros(4), 1),
        (np.zeros((2, 3)), np.zeros((2, 3)), 1),
    ],
)
def test_n_step_advantages_rejects_bad_input(rewards, values, n_steps):
    with pytest.raises(ValueError):
        n_step_advantages(rewards, values, n_steps, max_episode_steps=10)


# -- the binary indicator -----------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("advantages", "positive_fraction", "eligible", "expected", "epsilon"),
    [
        ([0.3, -0.1, 0.5, 0.0, 0.2], 0.4, None, [1, 0, 1, 0, 0], 0.2),
        ([0.3, -0.1, 0.5, 0.0, 0.2], 0.5, [1, 1, 0, 1, 1], [1, 0, 0, 0, 1], 0.0),
        ([0.0, 0.0, 0.0, 0.0], 0.5, None, [1, 1, 0, 0], 0.0),  # ties go to the earlier steps
        ([0.1, 0.2], 0.9, None, [1, 1], -math.inf),  # round(1.8) = 2: nothing left negative
        ([0.1, 0.2, 0.3], 0.1, None, [0, 0, 0], 0.3),  # round(0.3) = 0: nothing positive
        ([0.1, 0.2, 0.3], 0.5, [0, 0, 0], [0, 0, 0], math.inf),  # no eligible step
    ],
)
def test_binarize_advantages_hand_made(advantages, positive_fraction, eligible, expected, epsilon):
    eligible = None if eligible is None else np.array(eligible, dtype=bool)
    indicator, threshold = binarize_advantages(np.array(advantages), positive_fraction, eligible)
    assert indicator.dtype == bool
    np.testing.assert_array_equal(indicator, np.array(expected, dtype=bool))
    assert threshold == epsilon


@pytest.mark.parametrize("positive_fraction", [0.0, 1.0, 1.5, -0.2, float("nan"), float("inf")])
def test_binarize_advantages_rejects_bad_fraction(positive_fraction):
    with pytest.raises(ValueError):
        binarize_advantages(np.array([0.1, 0.2, 0.3]), positive_fraction)


@pytest.mark.parametrize("bad", [float("nan"), float("inf"), -float("inf")])
def test_binarize_advantages_rejects_non_finite_advantages(bad):
    with pytest.raises(ValueError):
        binarize_advantages(np.array([0.1, bad, 0.3]), 0.5)


@st.composite
def advantages_and_mask(draw):
    n = draw(st.integers(0, 40))
    # few distinct values, so that ties are common
    values = st.sampled_from([-1.0, -0.25, 0.0, 0.1, 0.5]) | st.floats(-2, 2, allow_nan=False)
    advantages = np.array(draw(st.lists(values, min_size=n, max_size=n)), dtype=np.float64)
    eligible = np.array(draw(st.lists(st.booleans(), min_size=n, max_size=n)), dtype=bool)
    fraction = draw(st.floats(0.0, 1.0, exclude_min=True, exclude_max=True))
    return advantages, eligible, fraction


@PROPERTY_SETTINGS
@given(advantages_and_mask())
def test_binarize_advantages_properties(case):
    advantages, eligible, positive_fraction = case
    indicator, threshold = binarize_advantages(advantages, positive_fraction, eligible)
    n_eligible = int(eligible.sum())
    n_positive = int(indicator.sum())
    # the share is exact up to rounding: within half a step of positive_fraction * n
    assert n_positive == round(positive_fraction * n_eligible)
    assert abs(n_positive - positive_fraction * n_eligible) <= 0.5
    # ineligible steps are never positive
    assert not np.any(indicator & ~eligible)
    positives = advantages[indicator]
    negatives = advantages[eligible & ~indicator]
    if len(positives) and len(negatives):
        assert positives.min() >= negatives.max()
    # epsilon: the largest advantage left negative
    if n_eligible == 0:
        assert threshold == math.inf
    elif len(negatives) == 0:
        assert threshold == -math.inf
    else:
        assert threshold == negatives.max()
        assert np.all(positives >= threshold)
    # ties broken by position: no eligible negative step comes before a positive step of equal advantage
    for i in np.flatnonzero(indicator):
        earlier = np.arange(len(advantages)) < i
        assert not np.any(earlier & eligible & ~indicator & (advantages == advantages[i]))


# -- failure point ------------------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("values", "expected"),
    [
        ([-0.5, -0.2, -0.2, -0.7], 1),  # tie: the earliest maximum
        ([-0.9], 0),
        ([-0.3, -0.3, -0.3], 0),
        ([-0.9, -0.8, -0.7, -0.1], 3),
        ([-0.4, -0.6, -0.1, -0.5, -0.1], 2),
    ],
)
def test_failure_point(values, expected):
    assert failure_point(np.array(values)) == expected


@pytest.mark.parametrize(
    "values", [np.array([]), np.array([-0.5, np.nan, -0.2]), np.array([np.inf, -0.3]), np.zeros((2, 2)), np.float64(-0.4)]
)
def test_failure_point_rejects_bad_input(values):
    with pytest.raises(ValueError):
        failure_point(values)


# -- labels -------------------------------------------------------------------------------------------------------


def hand_made_two_episodes():
    # episode 0: success, 3 steps; episode 1: failure, 4 steps with the value peaking at step 1 (K = 1)
    return {
        "indicator": np.array([1, 0, 1, 1, 1, 0, 0], dtype=bool),
        "interventions": np.array([0, 0, 0, 0, 0, 0, 1], dtype=bool),
        "episode_starts": np.array([0, 3]),
        "episode_lengths": np.array([3, 4]),
        "successes": np.array([True, False]),
        "values": np.array([-0.5, -0.4, -0.1, -0.6, -0.3, -0.4, -0.3]),
    }


@pytest.mark.parametrize(
    ("labeling", "success_labels", "expected"),
    [
        ("trajectory", "advantage", [1, 0, 1, 1, 1, 0, 1]),
        ("trajectory", "all_positive", [1, 0, 1, 1, 1, 0, 1]),  # success_labels only matters with failure points
        ("failure_point", "advantage", [1, 0, 1, -1, 0, 0, 1]),
        ("failure_point", "all_positive", [1, 1, 1, -1, 0, 0, 1]),
    ],
)
def test_label_steps_hand_made(labeling, success_labels, expected):
    labels = label_steps(**hand_made_two_episodes(), labeling=labeling, success_labels=success_labels)
    assert labels.dtype == np.int8
    np.testing.assert_array_equal(labels, expected)


@pytest.mark.parametrize(
    ("labeling", "success_labels"), [("failure-point", "advantage"), ("", "advantage"), ("trajectory", "x")]
)
def test_label_steps_rejects_unknown_modes(labeling, success_labels):
    with pytest.raises(ValueError):
        label_steps(**hand_made_two_episodes(), labeling=labeling, success_labels=success_labels)


@st.composite
def labelled_episodes(draw):
    lengths = draw(st.lists(st.integers(1, 8), min_size=1, max_size=6))
    n = sum(lengths)
    value = st.sampled_from([-1.0, -0.5, -0.2, 0.0]) | st.floats(-1, 0)
    return {
        "indicator": np.array(draw(st.lists(st.booleans(), min_size=n, max_size=n)), dtype=bool),
        "interventions": np.array(draw(st.lists(st.booleans(), min_size=n, max_size=n)), dtype=bool),
        "episode_starts": np.concatenate([[0], np.cumsum(lengths)[:-1]]).astype(np.int64),
        "episode_lengths": np.array(lengths, dtype=np.int64),
        "successes": np.array(draw(st.lists(st.booleans(), min_size=len(lengths), max_size=len(lengths))), dtype=bool),
        "values": np.array(draw(st.lists(value, min_size=n, max_size=n)), dtype=np.float64),
    }


@PROPERTY_SETTINGS
@given(labelled_episodes(), st.sampled_from(["advantage", "all_positive"]))
def test_label_steps_trajectory_properties(case, success_labels):
    labels = label_steps(**case, labeling="trajectory", success_labels=success_labels)
    assert labels.shape == case["indicator"].shape
    assert np.all(labels[case["interventions"]] == POSITIVE)
    assert not np.any(labels == DISCARDED)
    expected = np.where(case["indicator"] | case["interventions"], POSITIVE, NEGATIVE)
    np.testing.assert_array_equal(labels, expected)


@PROPERTY_SETTINGS
@given(labelled_episodes(), st.sampled_from(["advantage", "all_positive"]))
def test_label_steps_failure_point_properties(case, success_labels):
    labels = label_steps(**case, labeling="failure_point", success_labels=success_labels)
    interventions = case["interventions"]
    assert np.all(labels[interventions] == POSITIVE)
    for start, length, success in zip(case["episode_starts"], case["episode_lengths"], case["successes"], strict=True):
        episode = slice(start, start + length)
        got, human, indicator = labels[episode], interventions[episode], case["indicator"][episode]
        if success:
            robot_label = POSITIVE if success_labels == "all_positive" else np.where(indicator, POSITIVE, NEGATIVE)
            np.testing.assert_array_equal(got, np.where(human, POSITIVE, robot_label))
            continue
        values = list(case["values"][episode])
        k = values.index(max(values))  # the earliest maximum, computed independently of failure_point
        before, after = np.arange(length) < k, np.arange(length) >= k
        assert np.all(got[before & ~human] == DISCARDED)
        assert np.all(got[after & ~human] == NEGATIVE)
        assert np.all(got[human] == POSITIVE)
