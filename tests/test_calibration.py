"""Uncertainty thresholds for active intervention requests (sb3_recap/common/calibration.py)."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from sb3_recap.common.calibration import false_negative_rate, threshold_for_false_negative_rate, threshold_for_request_rate

SAMPLERS = {
    "exponential": lambda rng, n: rng.exponential(0.3, n),
    "uniform": lambda rng, n: rng.uniform(0.0, 2.0, n),
    "lognormal": lambda rng, n: rng.lognormal(-1.0, 1.5, n),
}


def share_above(uncertainties, theta):
    return float(np.mean(np.asarray(uncertainties) > theta))


# -- request rate --------------------------------------------------------------------------------------------------


@pytest.mark.parametrize("distribution", sorted(SAMPLERS))
@pytest.mark.parametrize("target", [0.01, 0.05, 0.2, 0.5])
@pytest.mark.parametrize("n", [1000, 10000])
def test_request_rate_lands_on_target(distribution, target, n):
    rng = np.random.default_rng(n + int(target * 1000))
    uncertainties = SAMPLERS[distribution](rng, n)
    theta = threshold_for_request_rate(uncertainties, target)
    assert abs(share_above(uncertainties, theta) - target) <= 0.02
    # the threshold is calibrated on these states: fresh states from the same distribution ask at about the same rate
    fresh = SAMPLERS[distribution](rng, 20000)
    assert abs(share_above(fresh, theta) - target) <= 0.02 + 3 * math.sqrt(target * (1 - target) / n)


def test_request_rate_small_hand_computed():
    uncertainties = np.arange(1.0, 11.0)  # 1..10
    # 20 % of 10 states ask: u > 8 (9 and 10)
    assert share_above(uncertainties, threshold_for_request_rate(uncertainties, 0.2)) == 0.2
    assert share_above(uncertainties, threshold_for_request_rate(uncertainties, 0.5)) == 0.5


# tied values (few distinct ones) and arbitrary scales
uncertainty_lists = st.one_of(
    st.lists(st.integers(0, 5).map(float), min_size=1, max_size=200),
    st.lists(st.floats(0.0, 1e6, allow_nan=False, allow_infinity=False), min_size=1, max_size=200),
)
targets = st.floats(0.001, 0.999, allow_nan=False)


@settings(max_examples=300, deadline=None)
@given(uncertainty_lists, targets)
def test_request_rate_share_never_above_target(uncertainties, target):
    theta = threshold_for_request_rate(np.array(uncertainties), target)
    assert share_above(uncertainties, theta) <= target + 1.0 / len(uncertainties)


@settings(max_examples=300, deadline=None)
@given(uncertainty_lists, targets)
def test_request_rate_share_at_most_target(uncertainties, target):
    # the stricter promise of the implementation ('higher' keeps the share at or below the target, even with ties)
    theta = threshold_for_request_rate(np.array(uncertainties), target)
    assert share_above(uncertainties, theta) <= target


@settings(max_examples=300, deadline=None)
@given(st.lists(st.floats(0.0, 1e6, allow_nan=False), min_size=1, max_size=200, unique=True), targets)
def test_request_rate_share_not_far_below_target_with_distinct_values(uncertainties, target):
    # without ties the quantile can be off by at most about one state below the target
    theta = threshold_for_request_rate(np.array(uncertainties), target)
    assert share_above(uncertainties, theta) >= target - 2.0 / len(uncertainties)


def test_request_rate_without_states_is_inf():
    assert threshold_for_request_rate(np.zeros(0), 0.05) == math.inf


@pytest.mark.parametrize("target", [0.0, 1.0, math.nan, 1.5, -0.1, math.inf])
def test_request_rate_invalid_target(target):
    # the message names the RECAP argument the target comes from
    with pytest.raises(ValueError, match="target_request_rate"):
        threshold_for_request_rate(np.ones(10), target)


@pytest.mark.parametrize("bad", [math.nan, math.inf])
def test_request_rate_non_finite_uncertainties(bad):
    with pytest.raises(ValueError, match="uncertainties"):
        threshold_for_request_rate(np.array([0.1, bad, 0.3]), 0.1)


def test_request_rate_two_dimensional_uncertainties():
    with pytest.raises(ValueError, match="one-dimensional"):
        threshold_for_request_rate(np.ones((4, 2)), 0.1)


# -- false-negative rate -------------------------------------------------------------------------------------------


def check_largest_threshold(uncertainties, fails_soon, target):
    uncertainties, fails_soon = np.asarray(uncertainties, dtype=np.float64), np.asarray(fails_soon, dtype=bool)
    theta = threshold_for_false_negative_rate(uncertainties, fails_soon, target)
    assert false_negative_rate(uncertainties, fails_soon, theta) <= target
    # the largest such theta: the next risky value above it would miss too many
    above = uncertainties[fails_soon & (uncertainties > theta)]
    assert len(above), "theta lies above every risky state: all of them missed"
    assert false_negative_rate(uncertainties, fails_soon, above.min()) > target
    return theta


def test_false_negative_rate_hand_computed():
    uncertainties = np.array([0.1, 0.2, 0.3, 0.4, 0.5, 0.9, 0.05])
    fails_soon = np.array([True, True, True, True, True, False, False])
    # 5 risky states, 40 % may be missed (2 of them): theta just below 0.3
    theta = check_largest_threshold(uncertainties, fails_soon, 0.4)
    assert 0.2 <= theta < 0.3
    assert false_negative_rate(uncertainties, fails_soon, theta) == 0.4
    # 10 %: not one of 5 may be missed: theta below the smallest risky value
    assert threshold_for_false_negative_rate(uncertainties, fails_soon, 0.1) < 0.1


@pytest.mark.parametrize("target", [0.1, 0.2, 0.29, 0.3, 0.57, 0.58])
def test_false_negative_rate_exact_multiples(target):
    # 100 risky states 0..99: a target of k/100 allows exactly k misses, so theta lies in [k - 1, k)
    uncertainties = np.arange(100.0)
    fails_soon = np.ones(100, dtype=bool)
    theta = check_largest_threshold(uncertainties, fails_soon, target)
    misses = round(target * 100)
    assert misses - 1 <= theta < misses


@settings(max_examples=300, deadline=None)
@given(
    st.lists(
        st.tuples(st.one_of(st.integers(0, 6).map(float), st.floats(0.0, 100.0, allow_nan=False)), st.booleans()),
        min_size=1,
        max_size=150,
    ).filter(lambda pairs: any(fails for _, fails in pairs)),
    targets,
)
def test_false_negative_threshold_is_the_largest_within_target(pairs, target):
    uncertainties = np.array([u for u, _ in pairs])
    fails_soon = np.array([fails for _, fails in pairs])
    check_largest_threshold(uncertainties, fails_soon, target)


def test_false_negative_rate_of_a_threshold():
    uncertainties = np.array([0.1, 0.2, 0.3, 0.4, 0.9])
    fails_soon = np.array([True, False, True, True, False])
    assert false_negative_rate(uncertainties, fails_soon, 0.3) == pytest.approx(2 / 3)  # 0.1, 0.3 missed; 0.4 caught
    assert false_negative_rate(uncertainties, fails_soon, 0.05) == 0.0
    assert false_negative_rate(uncertainties, fails_soon, 1.0) == 1.0
    assert math.isnan(false_negative_rate(uncertainties, np.zeros(5, dtype=bool), 0.3))


def test_false_negative_threshold_without_risky_states_is_inf():
    uncertainties = np.array([0.1, 0.5, 2.0])
    assert threshold_for_false_negative_rate(uncertainties, np.zeros(3, dtype=bool), 0.2) == math.inf
    assert threshold_for_false_negative_rate(np.zeros(0), np.zeros(0, dtype=bool), 0.2) == math.inf


@pytest.mark.parametrize("target", [0.0, 1.0, math.nan, 1.5, -0.1, math.inf])
def test_false_negative_threshold_invalid_target(target):
    with pytest.raises(ValueError, match="target_false_negative_rate"):
        threshold_for_false_negative_rate(np.ones(4), np.ones(4, dtype=bool), target)


def test_false_negative_threshold_bad_inputs():
    with pytest.raises(ValueError, match="uncertainties"):
        threshold_for_false_negative_rate(np.array([0.1, math.nan]), np.array([True, True]), 0.2)
    with pytest.raises(ValueError, match="fails_soon"):
        threshold_for_false_negative_rate(np.ones(4), np.ones(3, dtype=bool), 0.2)
