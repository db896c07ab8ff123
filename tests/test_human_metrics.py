"""Human effort (sb3_recap/common/effort.py) and request-quality metrics (sb3_recap/recap/metrics.py), on hand-made buffers."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from sb3_recap.common.buffers import SOURCE_DEMONSTRATION, SOURCE_ROLLOUT, Episode, EpisodeBuffer
from sb3_recap.recap.metrics import auroc, fails_within, human_effort, uncertainty_auroc


def bools(values, length):
    return np.zeros(length, dtype=bool) if values is None else np.array(values, dtype=bool)


def make_episode(
    length, interventions=None, attention=None, help_requested=None, paused=None, success=False, source=SOURCE_ROLLOUT
):
    return Episode(
        observations=np.zeros((length, 2)),
        actions=np.zeros((length, 1)),
        rewards=-np.ones(length),
        interventions=bools(interventions, length),
        attention=bools(attention, length),
        help_requested=bools(help_requested, length),
        distances=np.linspace(1.0, 0.5, length),
        success=success,
        truncated=not success,
        source=source,
        initial_distance=1.0,
        paused=None if paused is None else np.array(paused, dtype=bool),
    )


def make_buffer(*episodes):
    buffer = EpisodeBuffer(observation_dim=2, action_dim=1)
    for episode in episodes:
        buffer.add(episode)
    return buffer


T, F = True, False


@pytest.fixture
def effort_buffer():
    # A: a request, two paused steps, an expert segment, a robot step, an expert step that ends the episode
    a = make_episode(
        6,
        interventions=[F, F, T, T, F, T],
        attention=[T, T, T, T, F, T],
        help_requested=[T, F, F, F, F, F],
        paused=[T, T, F, F, F, F],
    )
    # B: starts under expert control right after A's final expert step (a new segment); paused left at None
    b = make_episode(4, interventions=[T, T, F, F], attention=[T, T, F, F])
    # C: a demonstration, all expert
    c = make_episode(
        5,
        interventions=[T] * 5,
        attention=[T] * 5,
        help_requested=[T, F, F, F, F],
        paused=[T, F, F, F, F],
        source=SOURCE_DEMONSTRATION,
    )
    d = make_episode(3)  # the robot alone
    return make_buffer(a, b, c, d)


def test_human_effort_excludes_demonstrations_by_default(effort_buffer):
    effort = human_effort(effort_buffer)
    # rollouts A, B, D (13 steps): segments A [2, 3], A [5], B [0, 1] -> 3 (A's last and B's first never merge)
    assert effort["interventions_per_episode"] == pytest.approx(3 / 3)
    assert effort["expert_steps"] == 5
    assert effort["expert_steps_per_episode"] == pytest.approx(5 / 3)
    assert effort["attention_steps"] == 7
    assert effort["attention_fraction"] == pytest.approx(7 / 13)
    assert effort["requests_per_episode"] == pytest.approx(1 / 3)
    assert effort["paused_steps"] == 2


def test_human_effort_with_all_episodes(effort_buffer):
    effort = human_effort(effort_buffer, episodes=np.ones(4, dtype=bool))
    # + C: one more segment (B ends with the robot), 5 expert, 5 attended, 1 request, 1 paused; 18 steps
    assert effort["interventions_per_episode"] == pytest.approx(4 / 4)
    assert effort["expert_steps"] == 10
    assert effort["expert_steps_per_episode"] == pytest.approx(10 / 4)
    assert effort["attention_steps"] == 12
    assert effort["attention_fraction"] == pytest.approx(12 / 18)
    assert effort["requests_per_episode"] == pytest.approx(2 / 4)
    assert effort["paused_steps"] == 3


def test_human_effort_of_selected_episodes(effort_buffer):
    effort = human_effort(effort_buffer, episodes=np.array([F, T, F, F]))  # B only
    assert effort["interventions_per_episode"] == 1.0
    assert effort["expert_steps"] == 2
    assert effort["attention_fraction"] == pytest.approx(2 / 4)
    assert effort["requests_per_episode"] == 0.0 and effort["paused_steps"] == 0


def test_expert_segments_do_not_merge_across_episodes():
    # three one-step episodes, all expert: three interventions, not one
    buffer = make_buffer(*(make_episode(1, interventions=[T], attention=[T]) for _ in range(3)))
    assert human_effort(buffer)["interventions_per_episode"] == 1.0
    # a long segment inside one episode is one intervention
    buffer = make_buffer(make_episode(5, interventions=[F, T, T, T, F]), make_episode(5))
    assert human_effort(buffer)["interventions_per_episode"] == pytest.approx(1 / 2)


def test_human_effort_of_an_empty_buffer():
    effort = human_effort(EpisodeBuffer(2, 1))
    assert effort["expert_steps"] == 0 and effort["attention_steps"] == 0 and effort["paused_steps"] == 0
    assert effort["interventions_per_episode"] == 0.0 and effort["requests_per_episode"] == 0.0
    assert math.isnan(effort["attention_fraction"])


# -- fails_within --------------------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "k, expected",
    [
        (0, [F] * 5 + [F] * 3 + [F] * 2),
        (1, [F, F, F, F, T] + [F] * 3 + [F, T]),
        (2, [F, F, F, T, T] + [F] * 3 + [T, T]),
        (10, [T] * 5 + [F] * 3 + [T, T]),
    ],
)
def test_fails_within_marks_the_last_k_steps_of_failed_episodes(k, expected):
    buffer = make_buffer(make_episode(5), make_episode(3, success=True), make_episode(2))
    np.testing.assert_array_equal(fails_within(buffer, k), expected)


# -- AUROC ---------------------------------------------------------------------------------------------------------


def brute_force_auroc(scores, positives):
    positive = [s for s, p in zip(scores, positives, strict=True) if p]
    negative = [s for s, p in zip(scores, positives, strict=True) if not p]
    wins = sum(1.0 if p > n else 0.5 if p == n else 0.0 for p in positive for n in negative)
    return wins / (len(positive) * len(negative))


@settings(max_examples=300, deadline=None)
@given(
    st.lists(
        st.tuples(st.one_of(st.integers(-3, 3).map(float), st.floats(-1e3, 1e3, allow_nan=False)), st.booleans()),
        min_size=2,
        max_size=60,
    ).filter(lambda pairs: len({p for _, p in pairs}) == 2)
)
def test_auroc_matches_pairwise_count(pairs):
    scores = [s for s, _ in pairs]
    positives = [p for _, p in pairs]
    assert auroc(np.array(scores), np.array(positives)) == pytest.approx(brute_force_auroc(scores, positives), abs=1e-12)


def test_auroc_special_cases():
    positives = np.array([F, F, F, T, T])
    assert auroc(np.array([0.1, 0.2, 0.3, 0.8, 0.9]), positives) == 1.0
    assert auroc(np.array([0.9, 0.8, 0.7, 0.2, 0.1]), positives) == 0.0
    assert auroc(np.full(5, 0.4), positives) == 0.5
    # hand-computed with a tie: positive 0.5 beats 0.1, 0.3, loses to 0.6 (2); positive 0.3 beats 0.1, ties 0.3 (1.5)
    assert auroc(np.array([0.5, 0.3, 0.1, 0.3, 0.6]), np.array([T, T, F, F, F])) == pytest.approx(3.5 / 6)
    assert math.isnan(auroc(np.array([0.1, 0.2]), np.array([T, T])))
    assert math.isnan(auroc(np.array([0.1, 0.2]), np.array([F, F])))
    assert math.isnan(auroc(np.zeros(0), np.zeros(0, dtype=bool)))


def test_uncertainty_auroc_ignores_expert_and_paused_steps():
    failed = make_episode(5, interventions=[F, F, F, F, T], paused=[T, F, F, F, F])
    succeeded = make_episode(3, paused=[F, F, T], success=True)
    buffer = make_buffer(failed, succeeded)
    uncertainties = np.array([0.0, 0.1, 0.2, 0.9, 0.05] + [0.3, 0.95, 0.99])
    # k = 2: the failed episode's last two steps fail soon; the robot's own steps are
    # failed[1:4] (0.1, 0.2 negative; 0.9 positive) and succeeded[0:2] (0.3, 0.95 negative): 3 of 4 pairs won
    assert uncertainty_auroc(buffer, uncertainties, k=2) == pytest.approx(0.75)
    # counting every step would give another figure (the expert's 0.05 is a positive, the paused 0.99 a negative)
    assert auroc(uncertainties, fails_within(buffer, 2)) != pytest.approx(0.75)


def test_uncertainty_auroc_without_failures_is_nan():
    buffer = make_buffer(make_episode(4, success=True), make_episode(3, success=True))
    assert math.isnan(uncertainty_auroc(buffer, np.linspace(0.0, 1.0, 7), k=2))
