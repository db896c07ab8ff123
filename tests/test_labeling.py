"""Labelling (sb3_recap/recap/labeling.py): returns, advantages, the binary indicator and the episode labels."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from sb3_recap.recap.labeling import (
    DISCARDED,
    NEGATIVE,
    POSITIVE,
    binarize_advantages,
    episode_layout,
    episode_targets,
    failure_point,
    failure_points,
    label_steps,
    least_likely,
    monte_carlo_advantages,
    monte_carlo_returns,
    n_step_advantages,
    normalise_returns,
    smooth_values,
    soft_negative_weights,
    step_count_rewards,
    step_count_targets,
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


@pytest.mark.parametrize(
    ("advantages", "min_advantage", "expected", "epsilon"),
    [
        ([0.3, -0.1, 0.5, 0.0, 0.2], None, [1, 0, 1, 0, 1], 0.0),  # the share alone: 3 of 5
        ([0.3, -0.1, 0.5, 0.0, 0.2], 0.25, [1, 0, 1, 0, 0], 0.2),  # only 2 above the floor: fewer positives
        ([-0.3, -0.1, -0.5, -0.2, -0.4], 0.0, [0, 0, 0, 0, 0], -0.1),  # all failing worse than expected: none
        ([0.3, 0.4, 0.5, 0.6, 0.2], 0.0, [0, 1, 1, 1, 0], 0.3),  # the floor does not add positives
    ],
)
def test_min_advantage_caps_the_positive_share(advantages, min_advantage, expected, epsilon):
    indicator, threshold = binarize_advantages(np.array(advantages), 0.6, min_advantage=min_advantage)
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


# -- episode layout -----------------------------------------------------------------------------------------------


def starts_of(lengths):
    return np.concatenate([[0], np.cumsum(lengths)[:-1]]).astype(np.int64) if len(lengths) else np.zeros(0, np.int64)


@pytest.mark.parametrize(
    ("lengths", "episode_of_step", "position"),
    [
        ([3, 2], [0, 0, 0, 1, 1], [0, 1, 2, 0, 1]),
        ([1, 1, 1], [0, 1, 2], [0, 0, 0]),
        ([4], [0, 0, 0, 0], [0, 1, 2, 3]),
        ([2, 1, 3], [0, 0, 1, 2, 2, 2], [0, 1, 0, 0, 1, 2]),
        ([], [], []),
    ],
)
def test_episode_layout_hand_made(lengths, episode_of_step, position):
    got_episode, got_position, got_starts = episode_layout(starts_of(lengths), np.array(lengths, dtype=np.int64))
    np.testing.assert_array_equal(got_episode, episode_of_step)
    np.testing.assert_array_equal(got_position, position)
    np.testing.assert_array_equal(got_starts, starts_of(lengths))
    assert got_starts.dtype == np.int64


@pytest.mark.parametrize("lengths", [[3, 0, 2], [0], [2, -1]])
def test_episode_layout_rejects_empty_episodes(lengths):
    lengths = np.array(lengths)
    with pytest.raises(ValueError):
        episode_layout(np.concatenate([[0], np.cumsum(lengths)[:-1]]), lengths)


episode_lengths_strategy = st.lists(st.integers(1, 10), min_size=0, max_size=6)


@PROPERTY_SETTINGS
@given(episode_lengths_strategy)
def test_episode_layout_matches_loop(lengths):
    episode_of_step, position, _ = episode_layout(starts_of(lengths), np.array(lengths, dtype=np.int64))
    expected_episode = [i for i, length in enumerate(lengths) for _ in range(length)]
    expected_position = [t for length in lengths for t in range(length)]
    np.testing.assert_array_equal(episode_of_step, expected_episode)
    np.testing.assert_array_equal(position, expected_position)


# -- smoothing ----------------------------------------------------------------------------------------------------


def reference_smooth(values, lengths, window):
    """Per-episode loop: the mean over [t - window // 2, t + window // 2], cut at the episode's edges."""
    out = np.array(values, dtype=np.float64)
    start = 0
    for length in lengths:
        episode = values[start : start + length]
        for t in range(length):
            low, high = max(0, t - window // 2), min(length, t + window // 2 + 1)
            out[start + t] = np.mean(episode[low:high])
        start += length
    return out


@pytest.mark.parametrize("window", [None, 0, 1])
def test_smooth_values_off(window):
    values = np.array([-0.5, -0.1, -0.9, -0.3, -0.2])
    np.testing.assert_array_equal(smooth_values(values, np.array([0, 2]), np.array([2, 3]), window), values)


def test_smooth_values_hand_made():
    # two episodes, window 3: the window shrinks at each episode's edges and never reaches into the other episode
    values = np.array([-0.2, -0.4, -0.6, -1.0, 0.0, -0.5])
    expected = [-0.3, -0.4, -0.5, -0.5, -0.5, -0.25]
    np.testing.assert_allclose(smooth_values(values, np.array([0, 3]), np.array([3, 3]), 3), expected, atol=1e-12)


@PROPERTY_SETTINGS
@given(
    st.lists(st.integers(1, 10), min_size=1, max_size=6).flatmap(
        lambda lengths: st.tuples(st.just(lengths), st.lists(st.floats(-1, 0), min_size=sum(lengths), max_size=sum(lengths)))
    ),
    st.sampled_from([3, 5, 7, 21]),
)
def test_smooth_values_matches_per_episode_loop(case, window):
    lengths, values = case
    values = np.array(values, dtype=np.float64)
    got = smooth_values(values, starts_of(lengths), np.array(lengths), window)
    np.testing.assert_allclose(got, reference_smooth(values, lengths, window), rtol=0, atol=1e-12)


# -- failure points of many episodes ------------------------------------------------------------------------------

tie_prone_value = st.sampled_from([-1.0, -0.5, 0.0])


@st.composite
def layout_and_values(draw, value=tie_prone_value, min_episodes=0):
    lengths = draw(st.lists(st.integers(1, 10), min_size=min_episodes, max_size=6))
    values = np.array(draw(st.lists(value, min_size=sum(lengths), max_size=sum(lengths))), dtype=np.float64)
    return lengths, values


@PROPERTY_SETTINGS
@given(st.one_of(layout_and_values(), layout_and_values(tie_prone_value | st.floats(-1, 0))))
def test_failure_points_match_per_episode_failure_point(case):
    lengths, values = case
    got = failure_points(values, starts_of(lengths), np.array(lengths, dtype=np.int64))
    expected = [
        failure_point(values[start : start + length]) for start, length in zip(starts_of(lengths), lengths, strict=True)
    ]
    assert got.shape == (len(lengths),)
    np.testing.assert_array_equal(got, expected)


@PROPERTY_SETTINGS
@given(layout_and_values(), st.sampled_from([3, 5]))
def test_smoothed_failure_points_match_per_episode_loop(case, window):
    # values in {-1, -0.5, 0}: the sums are exact, so ties in the smoothed values are exact ties too
    lengths, values = case
    got = failure_points(values, starts_of(lengths), np.array(lengths, dtype=np.int64), smoothing=window)
    smoothed = reference_smooth(values, lengths, window)
    expected = [
        failure_point(smoothed[start : start + length]) for start, length in zip(starts_of(lengths), lengths, strict=True)
    ]
    np.testing.assert_array_equal(got, expected)


@pytest.mark.parametrize("window", [3, 5])
@pytest.mark.parametrize("plateau", [-0.7, -0.3, -0.1])
def test_smoothed_flat_curve_keeps_the_earliest_failure_point(window, plateau):
    # a flat value curve smooths to a flat curve: every step ties and the earliest (0) must win, as without smoothing
    values = np.full(9, plateau)
    assert failure_points(values, np.array([0]), np.array([9]), smoothing=None)[0] == 0
    assert failure_points(values, np.array([0]), np.array([9]), smoothing=window)[0] == 0


@pytest.mark.parametrize("bad", [np.nan, np.inf])
def test_failure_points_reject_non_finite_values(bad):
    with pytest.raises(ValueError):
        failure_points(np.array([-0.5, bad, -0.2]), np.array([0]), np.array([3]))


# -- failure-point labels -----------------------------------------------------------------------------------------

RISE_THEN_FALL = [-0.6, -0.4, -0.2, -0.5, -0.8]  # peak at step 2
DRIFT_AWAY = [-0.2, -0.3, -0.5, -0.9]  # peak at step 0


def one_episode(values, success, indicator=None, interventions=None):
    n = len(values)
    return {
        "indicator": np.ones(n, dtype=bool) if indicator is None else np.array(indicator, dtype=bool),
        "interventions": np.zeros(n, dtype=bool) if interventions is None else np.array(interventions, dtype=bool),
        "episode_starts": np.array([0]),
        "episode_lengths": np.array([n]),
        "successes": np.array([success]),
        "values": np.array(values, dtype=np.float64),
    }


@pytest.mark.parametrize("success_labels", ["advantage", "all_positive"])
@pytest.mark.parametrize("indicator", [[1, 1, 1, 1, 1], [0, 0, 0, 0, 0], [1, 0, 1, 1, 0]])
def test_failure_point_rise_then_fall(success_labels, indicator):
    case = one_episode(RISE_THEN_FALL, success=False, indicator=indicator)
    assert failure_points(case["values"], case["episode_starts"], case["episode_lengths"])[0] == 2
    labels = label_steps(**case, labeling="failure_point", success_labels=success_labels)
    np.testing.assert_array_equal(labels, [DISCARDED, DISCARDED, NEGATIVE, NEGATIVE, NEGATIVE])


@pytest.mark.parametrize("success_labels", ["advantage", "all_positive"])
@pytest.mark.parametrize("smoothing", [None, 3])
def test_failure_point_drift_away_is_all_negative(success_labels, smoothing):
    case = one_episode(DRIFT_AWAY, success=False)
    labels = label_steps(**case, labeling="failure_point", success_labels=success_labels, failure_point_smoothing=smoothing)
    np.testing.assert_array_equal(labels, [NEGATIVE] * 4)
    assert not np.any(labels == DISCARDED)


@pytest.mark.parametrize(
    ("success_labels", "expected"),
    [("advantage", [1, 0, 1, 1, 0]), ("all_positive", [1, 1, 1, 1, 1])],
)
def test_failure_point_leaves_successes_alone(success_labels, expected):
    case = one_episode(RISE_THEN_FALL, success=True, indicator=[1, 0, 1, 1, 0])
    labels = label_steps(**case, labeling="failure_point", success_labels=success_labels)
    np.testing.assert_array_equal(labels, expected)
    np.testing.assert_array_equal(label_steps(**case, labeling="trajectory"), [1, 0, 1, 1, 0])


@pytest.mark.parametrize("labeling", ["trajectory", "failure_point"])
@pytest.mark.parametrize("success_labels", ["advantage", "all_positive"])
@pytest.mark.parametrize("success", [True, False])
def test_interventions_are_positive_in_every_mode(labeling, success_labels, success):
    # an intervention before K (would be discarded) and one after K (would be negative), indicator all False
    case = one_episode(RISE_THEN_FALL, success=success, indicator=[0] * 5, interventions=[0, 1, 0, 1, 0])
    labels = label_steps(**case, labeling=labeling, success_labels=success_labels)
    assert labels[1] == POSITIVE and labels[3] == POSITIVE


def test_failure_point_labels_of_several_episodes():
    # success (rise then fall), failure drifting away, failure rising then falling: K is relative to each start
    values = np.array([*RISE_THEN_FALL, *DRIFT_AWAY, *RISE_THEN_FALL])
    indicator = np.array([1, 0, 1, 0, 1] + [1, 1, 0, 0] + [1, 1, 1, 0, 0], dtype=bool)
    interventions = np.zeros(len(values), dtype=bool)
    interventions[[1, 10]] = True
    labels = label_steps(
        indicator,
        interventions,
        episode_starts=np.array([0, 5, 9]),
        episode_lengths=np.array([5, 4, 5]),
        successes=np.array([True, False, False]),
        values=values,
        labeling="failure_point",
        success_labels="advantage",
    )
    expected = [1, 1, 1, 0, 1] + [0, 0, 0, 0] + [-1, 1, 0, 0, 0]
    np.testing.assert_array_equal(labels, expected)


# rises to a peak at step 6, with a one-step spike at step 1 that stands above the peak
SPIKED = [-0.8, -0.1, -0.8, -0.7, -0.6, -0.4, -0.2, -0.4, -0.6, -0.7, -0.8, -0.9]


@pytest.mark.parametrize(("smoothing", "k"), [(None, 1), (1, 1), (5, 6)])
def test_failure_point_smoothing_ignores_a_spike(smoothing, k):
    case = one_episode(SPIKED, success=False)
    assert failure_points(case["values"], case["episode_starts"], case["episode_lengths"], smoothing)[0] == k
    labels = label_steps(**case, labeling="failure_point", failure_point_smoothing=smoothing)
    np.testing.assert_array_equal(labels, [DISCARDED] * k + [NEGATIVE] * (len(SPIKED) - k))


def test_failure_point_smoothing_stays_inside_episodes():
    # a very high episode right before the spiked one must not leak into its smoothed values
    values = np.array([0.0, 0.0, 0.0, *SPIKED])
    case = {
        "indicator": np.ones(len(values), dtype=bool),
        "interventions": np.zeros(len(values), dtype=bool),
        "episode_starts": np.array([0, 3]),
        "episode_lengths": np.array([3, len(SPIKED)]),
        "successes": np.array([True, False]),
        "values": values,
    }
    labels = label_steps(**case, labeling="failure_point", failure_point_smoothing=5)
    np.testing.assert_array_equal(labels, [POSITIVE] * 3 + [DISCARDED] * 6 + [NEGATIVE] * 6)


# -- soft negative weights ----------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("values", "k", "expected_weights", "expected_margin"),
    [
        # falls from K = 3: 0.125, 0.375, 0.125, 0.125 (last step: -0.875 against -1); margin 2 steps before K
        (
            [-0.625, -0.5, -0.375, -0.25, -0.375, -0.75, -0.875],
            3,
            [0.0, 0.25, 0.5, 0.4, 1.0, 0.4, 0.4],
            [0, 1, 1, 0, 0, 0, 0],
        ),
        # falls from K = 0: 0.5, 0 (the value rises), 0.375, 0.125 -> floor where it rises
        ([-0.25, -0.75, -0.5, -0.875], 0, [1.0, 0.1, 0.1 + 0.9 * 0.75, 0.1 + 0.9 * 0.25], [0, 0, 0, 0]),
        # the steepest fall (0.625 at step 0) comes before K = 2: the scale is the steepest fall from K on (0.5)
        ([-0.25, -0.875, -0.125, -0.375, -0.5], 2, [0.25, 0.5, 0.55, 0.325, 1.0], [1, 1, 0, 0, 0]),
        # K at the last step: its own fall (-0.5 against -1) is the steepest
        ([-0.75, -0.625, -0.5], 2, [0.25, 0.5, 1.0], [1, 1, 0]),
    ],
)
def test_soft_negative_weights_hand_made(values, k, expected_weights, expected_margin):
    # a successful episode first: weight 1, never in the margin
    all_values = np.array([-0.5, -0.25, -0.875, *values])
    weights, in_margin = soft_negative_weights(
        all_values,
        episode_starts=np.array([0, 3]),
        episode_lengths=np.array([3, len(values)]),
        successes=np.array([True, False]),
        failure_point_steps=np.array([0, k]),
        margin_steps=2,
        margin_decay=0.5,
        floor=0.1,
    )
    np.testing.assert_allclose(weights, [1.0, 1.0, 1.0, *expected_weights], rtol=0, atol=1e-12)
    np.testing.assert_array_equal(in_margin, np.array([0, 0, 0, *expected_margin], dtype=bool))
    assert weights[3 + int(np.argmax(expected_weights))] == 1.0  # exactly 1 at the steepest fall


@pytest.mark.parametrize("margin_steps", [0, 1, 3, 10])
def test_soft_negative_weights_margin_length(margin_steps):
    values = np.linspace(-0.9, -0.1, 8).tolist() + [-0.5, -0.7]  # K = 7
    weights, in_margin = soft_negative_weights(
        np.array(values), np.array([0]), np.array([10]), np.array([False]), np.array([7]), margin_steps, 0.5, 0.1
    )
    t = np.arange(7)
    expected = np.where(7 - t <= margin_steps, 0.5 ** (7 - t), 0.0)
    np.testing.assert_allclose(weights[:7], expected, rtol=0, atol=1e-15)
    np.testing.assert_array_equal(in_margin[:7], 7 - t <= margin_steps)
    assert not in_margin[7:].any()


@st.composite
def soft_weight_cases(draw):
    lengths = draw(st.lists(st.integers(1, 10), min_size=1, max_size=5))
    n = sum(lengths)
    value = st.sampled_from([-1.0, -0.5, -0.25, 0.0]) | st.floats(-1, 0)
    values = np.array(draw(st.lists(value, min_size=n, max_size=n)), dtype=np.float64)
    successes = np.array(draw(st.lists(st.booleans(), min_size=len(lengths), max_size=len(lengths))), dtype=bool)
    if draw(st.booleans()):
        k = failure_points(values, starts_of(lengths), np.array(lengths))
    else:
        k = np.array([draw(st.integers(0, length - 1)) for length in lengths], dtype=np.int64)
    margin_steps = draw(st.integers(0, 4))
    margin_decay = draw(st.sampled_from([0.5, 0.9]) | st.floats(0, 1, exclude_min=True, exclude_max=True))
    floor = draw(st.sampled_from([0.0, 0.1, 1.0]) | st.floats(0, 1))
    return lengths, values, successes, k, margin_steps, margin_decay, floor


@PROPERTY_SETTINGS
@given(soft_weight_cases())
def test_soft_negative_weights_properties(case):
    lengths, values, successes, k, margin_steps, margin_decay, floor = case
    weights, in_margin = soft_negative_weights(
        values, starts_of(lengths), np.array(lengths), successes, k, margin_steps, margin_decay, floor
    )
    assert weights.shape == values.shape and in_margin.shape == values.shape
    assert np.all((weights >= 0.0) & (weights <= 1.0))
    for start, length, success, k_episode in zip(starts_of(lengths), lengths, successes, k, strict=True):
        w, margin, v = weights[start : start + length], in_margin[start : start + length], values[start : start + length]
        if success:
            np.testing.assert_array_equal(w, 1.0)
            assert not margin.any()
            continue
        for t in range(k_episode):
            if k_episode - t <= margin_steps:
                assert margin[t]
                assert w[t] == pytest.approx(margin_decay ** (k_episode - t), rel=1e-12, abs=0)
            else:
                assert not margin[t]
                assert w[t] == 0.0
        assert not margin[k_episode:].any()
        fall = [max(0.0, v[t] - (v[t + 1] if t + 1 < length else -1.0)) for t in range(k_episode, length)]
        after = w[k_episode:]
        assert np.all(after >= floor - 1e-12)
        for i in range(len(fall)):
            for j in range(len(fall)):
                if fall[i] > fall[j]:
                    assert after[i] >= after[j]
        if max(fall) > 0:
            assert after[int(np.argmax(fall))] == 1.0


@pytest.mark.parametrize(
    ("margin_steps", "margin_decay", "floor"),
    [(5, 0.5, 1.5), (5, 0.5, -0.1), (5, 0.5, float("nan")), (5, 0.0, 0.1), (5, 1.0, 0.1), (5, 1.5, 0.1), (-1, 0.5, 0.1)],
)
def test_soft_negative_weights_reject_bad_arguments(margin_steps, margin_decay, floor):
    with pytest.raises(ValueError):
        soft_negative_weights(
            np.array([-0.5, -0.2, -0.6]),
            np.array([0]),
            np.array([3]),
            np.array([False]),
            np.array([1]),
            margin_steps=margin_steps,
            margin_decay=margin_decay,
            floor=floor,
        )


@given(
    st.lists(st.tuples(st.integers(1, 30), st.booleans()), min_size=1, max_size=12),
    st.floats(0, 200),
    st.integers(1, 150),
)
def test_vectorised_step_count_targets_equal_per_episode_targets(episodes, failure_cost, max_episode_steps):
    """RECAP fits its critics on step_count_targets: it must equal episode_targets episode by episode."""
    lengths = np.array([length for length, _ in episodes], dtype=np.int64)
    successes = np.array([success for _, success in episodes])
    starts = np.concatenate([[0], np.cumsum(lengths)[:-1]])
    expected = np.concatenate(
        [episode_targets(int(length), bool(success), failure_cost, max_episode_steps) for length, success in episodes]
    )
    np.testing.assert_allclose(step_count_targets(starts, lengths, successes, failure_cost, max_episode_steps), expected)


@pytest.mark.parametrize(("share", "n_chosen"), [(0.1, 1), (0.25, 2), (0.5, 4)])
def test_least_likely_takes_the_lowest_share_of_the_ranked_steps_and_never_an_unranked_one(share, n_chosen):
    log_likelihood = np.array([np.nan, -5.0, -1.0, np.nan, -3.0, -2.0, -4.0, -0.5, -6.0, np.nan])
    chosen = least_likely(log_likelihood, share)
    # numpy's linear quantile of the 7 ranked values: at or below it lie floor(share * 6) + 1 of them
    np.testing.assert_array_equal(
        np.sort(log_likelihood[chosen]), np.sort(log_likelihood[np.isfinite(log_likelihood)])[:n_chosen]
    )
    assert not least_likely(np.full(4, np.nan), share).any()
