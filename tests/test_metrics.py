"""Label metrics against the oracle (sb3_recap/recap/metrics.py), on hand-made episode buffers."""

import math

import numpy as np
import pytest
from helpers import robot_episode

from sb3_recap.common.buffers import Episode, EpisodeBuffer
from sb3_recap.recap.labeling import DISCARDED, NEGATIVE, POSITIVE
from sb3_recap.recap.metrics import (
    closest_approach_steps,
    distances_before,
    label_accuracy,
    lapse_label_accuracy,
    steps_until_watching_human,
    truly_bad_actions,
)

D, N, P = DISCARDED, NEGATIVE, POSITIVE


def make_episode(distances, initial_distance, success=False, interventions=None):
    length = len(distances)
    return Episode(
        observations=np.zeros((length, 2)),
        actions=np.zeros((length, 1)),
        rewards=-np.ones(length),
        interventions=np.zeros(length, dtype=bool) if interventions is None else np.array(interventions, dtype=bool),
        attention=np.zeros(length, dtype=bool),
        help_requested=np.zeros(length, dtype=bool),
        distances=np.array(distances, dtype=np.float64),
        success=success,
        truncated=not success,
        initial_distance=initial_distance,
    )


def make_buffer(*episodes):
    buffer = EpisodeBuffer(observation_dim=2, action_dim=1)
    for episode in episodes:
        buffer.add(episode)
    return buffer


# The brief's example: closer, closer, farther, farther. Distances before each action: 1.0, 0.8, 0.6, 0.7.
BASE_DISTANCES, BASE_INITIAL = [0.8, 0.6, 0.7, 0.9], 1.0
BASE_VALUES = np.array([-0.5, -0.2, -0.3, -0.6])  # argmax at step 1, K* = 2


def base_episode(**kwargs):
    return make_episode(BASE_DISTANCES, BASE_INITIAL, **kwargs)


def assert_figures(got, expected):
    for name, value in expected.items():
        if isinstance(value, float) and math.isnan(value):
            assert math.isnan(got[name]), name
        else:
            assert got[name] == pytest.approx(value, abs=1e-12), name


# -- oracle per step ----------------------------------------------------------------------------------------------


def test_oracle_of_one_failed_episode():
    buffer = make_buffer(base_episode())
    np.testing.assert_allclose(distances_before(buffer), [1.0, 0.8, 0.6, 0.7])
    np.testing.assert_array_equal(truly_bad_actions(buffer), [False, False, True, True])
    np.testing.assert_array_equal(closest_approach_steps(buffer), [2])


def test_oracle_restarts_at_each_reset():
    # the second episode starts from its own reset distance, not from the first episode's last distance
    buffer = make_buffer(base_episode(), make_episode([0.4, 0.5, 0.3], 0.3), make_episode([2.0], 1.5, success=True))
    np.testing.assert_allclose(distances_before(buffer), [1.0, 0.8, 0.6, 0.7, 0.3, 0.4, 0.5, 1.5])
    np.testing.assert_array_equal(truly_bad_actions(buffer), [False, False, True, True, True, True, False, True])
    np.testing.assert_array_equal(closest_approach_steps(buffer), [2, 0, 0])  # K* relative to each episode's start


def test_closest_approach_ties_go_to_the_earliest_step():
    buffer = make_buffer(make_episode([0.5, 0.7, 0.5, 0.9], 0.8))  # before: 0.8, 0.5, 0.7, 0.5
    np.testing.assert_array_equal(closest_approach_steps(buffer), [1])


@pytest.mark.parametrize(
    ("after", "tolerance", "bad"),
    [
        (0.9995, 0.001, True),  # 0.5 mm closer is not enough with a 1 mm tolerance
        (0.9995, 0.0, False),
        (0.998, 0.001, False),
        (1.0, 0.0, True),  # standing still is not getting closer
        (1.2, 0.0, True),
    ],
)
def test_tolerance(after, tolerance, bad):
    buffer = make_buffer(make_episode([after], 1.0))
    np.testing.assert_array_equal(truly_bad_actions(buffer, tolerance), [bad])
    figures = label_accuracy(buffer, np.array([N]), np.array([-0.5]), tolerance=tolerance)
    assert figures["bad_fraction"] == float(bad)
    if bad:
        assert figures["negative_precision"] == 1.0 and figures["negative_recall"] == 1.0
        assert math.isnan(figures["good_labelled_negative"])  # no good action to mislabel
    else:
        assert figures["negative_precision"] == 0.0 and figures["good_labelled_negative"] == 1.0
        assert math.isnan(figures["negative_recall"])  # no bad action to find


# -- label accuracy -----------------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("labels", "expected"),
    [
        (
            [D, D, N, N],
            {
                "negative_precision": 1.0,
                "negative_recall": 1.0,
                "negative_precision_after_closest": 1.0,
                "good_labelled_negative": 0.0,
                "discarded_fraction": 0.5,
            },
        ),
        (  # trajectory-like: everything negative
            [N, N, N, N],
            {
                "negative_precision": 0.5,
                "negative_recall": 1.0,
                "negative_precision_after_closest": 0.5,
                "good_labelled_negative": 1.0,
                "discarded_fraction": 0.0,
            },
        ),
        (  # exactly wrong
            [N, N, D, D],
            {
                "negative_precision": 0.0,
                "negative_recall": 0.0,
                "negative_precision_after_closest": 0.0,
                "good_labelled_negative": 1.0,
                "discarded_fraction": 0.5,
            },
        ),
        (  # no negatives at all: precision undefined
            [P, P, P, D],
            {
                "negative_precision": float("nan"),
                "negative_recall": 0.0,
                "negative_precision_after_closest": float("nan"),
                "good_labelled_negative": 0.0,
                "discarded_fraction": 0.25,
            },
        ),
    ],
)
def test_label_accuracy_one_failed_episode(labels, expected):
    figures = label_accuracy(make_buffer(base_episode()), np.array(labels), BASE_VALUES)
    assert_figures(figures, {**expected, "bad_fraction": 0.5, "failure_point_error": 1.0, "n_failed_episodes": 1})


@pytest.mark.parametrize(("argmax", "error"), [(0, 2.0), (1, 1.0), (2, 0.0), (3, 1.0)])
def test_failure_point_error(argmax, error):
    values = np.full(4, -0.8)
    values[argmax] = -0.1
    figures = label_accuracy(make_buffer(base_episode()), np.array([N] * 4), values)
    assert figures["failure_point_error"] == error


# rises to a peak at step 6 with a spike at step 1; the oracle is closest at step 6
SPIKED_VALUES = np.array([-0.8, -0.1, -0.8, -0.7, -0.6, -0.4, -0.2, -0.4, -0.6, -0.7, -0.8, -0.9])
V_DISTANCES_BEFORE = [1.0, 0.9, 0.8, 0.7, 0.6, 0.5, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9]


@pytest.mark.parametrize(("smoothing", "error"), [(None, 5.0), (5, 0.0)])
def test_failure_point_error_with_smoothing(smoothing, error):
    buffer = make_buffer(make_episode([*V_DISTANCES_BEFORE[1:], 1.0], V_DISTANCES_BEFORE[0]))
    np.testing.assert_array_equal(closest_approach_steps(buffer), [6])
    figures = label_accuracy(buffer, np.full(12, N), SPIKED_VALUES, smoothing=smoothing)
    assert figures["failure_point_error"] == error


@pytest.mark.parametrize(
    ("labels", "precision", "after_closest"),
    [
        # before: 1.0, 1.1, 0.7, 0.6, 0.8 -> bad = [T, F, F, T, T], K* = 3
        ([N, N, N, N, N], 3 / 5, 2 / 5),
        ([N, D, D, N, N], 1.0, 2 / 3),
        ([D, D, D, N, N], 1.0, 1.0),
        ([D, N, N, D, D], 0.0, 0.0),
        ([N, D, D, D, D], 1.0, 0.0),  # a truly bad action, but before the closest approach
    ],
)
def test_negative_precision_after_closest(labels, precision, after_closest):
    buffer = make_buffer(make_episode([1.1, 0.7, 0.6, 0.8, 0.9], 1.0))
    np.testing.assert_array_equal(truly_bad_actions(buffer), [True, False, False, True, True])
    np.testing.assert_array_equal(closest_approach_steps(buffer), [3])
    figures = label_accuracy(buffer, np.array(labels), np.full(5, -0.5))
    assert figures["negative_precision"] == pytest.approx(precision)
    assert figures["negative_precision_after_closest"] == pytest.approx(after_closest)


def test_successful_episodes_are_left_out():
    # a successful episode full of truly bad actions labelled negative, placed before and after the failed one
    success = make_episode([1.2, 1.4, 0.0], 1.0, success=True)
    buffer = make_buffer(success, base_episode(), success)
    labels = np.array([N, N, N] + [N, N, N, N] + [N, N, N])
    values = np.concatenate([[-0.1, -0.9, -0.9], BASE_VALUES, [-0.1, -0.9, -0.9]])  # success K = 0, K* = 0: error 0
    figures = label_accuracy(buffer, labels, values)
    expected = label_accuracy(make_buffer(base_episode()), np.array([N] * 4), BASE_VALUES)
    assert_figures(figures, expected)
    assert_figures(
        figures,
        {
            "negative_precision": 0.5,
            "negative_recall": 1.0,
            "good_labelled_negative": 1.0,
            "bad_fraction": 0.5,
            "failure_point_error": 1.0,
            "n_failed_episodes": 1,
        },
    )


def test_intervention_steps_are_left_out():
    # step 3 (bad, labelled negative) was the expert's: only steps 0, 1, 2 count
    buffer = make_buffer(base_episode(interventions=[0, 0, 0, 1]))
    figures = label_accuracy(buffer, np.array([N, N, N, N]), BASE_VALUES)
    assert_figures(
        figures,
        {
            "negative_precision": 1 / 3,
            "negative_recall": 1.0,
            "good_labelled_negative": 1.0,
            "discarded_fraction": 0.0,
            "bad_fraction": 1 / 3,
            "negative_precision_after_closest": 1 / 3,
        },
    )
    # an expert step that is discarded does not count as discarded either
    figures = label_accuracy(make_buffer(base_episode(interventions=[1, 0, 0, 0])), np.array([D, D, N, N]), BASE_VALUES)
    assert figures["discarded_fraction"] == pytest.approx(1 / 3)


def test_precision_is_pooled_over_failed_episodes():
    # A: before 1.0, 0.9, 0.8, 0.7 -> bad [F, F, F, T], K* = 3; all four negative (precision 1/4 on its own)
    # B: before 1.0, 1.1 -> bad [T, F], K* = 0; labels [N, D] (precision 1 on its own)
    # pooled: 2 of 5 negatives are bad (0.4), not the mean of the per-episode precisions (0.625)
    buffer = make_buffer(make_episode([0.9, 0.8, 0.7, 0.8], 1.0), make_episode([1.1, 0.9], 1.0))
    labels = np.array([N, N, N, N, N, D])
    values = np.array([-0.5, -0.1, -0.6, -0.7, -0.9, -0.2])  # K: A 1 (error 2), B 1 (error 1)
    figures = label_accuracy(buffer, labels, values)
    assert_figures(
        figures,
        {
            "negative_precision": 0.4,
            "negative_recall": 1.0,
            "negative_precision_after_closest": 0.4,
            "good_labelled_negative": 3 / 4,
            "discarded_fraction": 1 / 6,
            "bad_fraction": 2 / 6,
            "failure_point_error": 1.5,
            "n_failed_episodes": 2,
        },
    )


@pytest.mark.parametrize(
    ("distances", "initial_distance"),
    [
        ([np.nan] * 3, np.nan),  # an env that gives no oracle at all (the Episode default)
        ([np.nan] * 3, 0.5),  # a reset distance, but none after the steps
    ],
)
def test_episodes_without_oracle_distances_are_left_out(distances, initial_distance):
    without_oracle = make_episode(distances, initial_distance)
    buffer = make_buffer(without_oracle, base_episode(), without_oracle)
    labels = np.array([N, N, N] + [D, D, N, N] + [N, N, N])
    # their K (2) is far from any K* they could be given (0): counted, they would move failure_point_error off 1
    values = np.concatenate([[-0.9, -0.9, -0.1], BASE_VALUES, [-0.9, -0.9, -0.1]])
    figures = label_accuracy(buffer, labels, values)
    assert_figures(
        figures,
        {
            "negative_precision": 1.0,
            "negative_recall": 1.0,
            "negative_precision_after_closest": 1.0,
            "good_labelled_negative": 0.0,
            "discarded_fraction": 0.5,
            "bad_fraction": 0.5,
            "failure_point_error": 1.0,
        },
    )


def test_only_successes_give_undefined_figures():
    buffer = make_buffer(make_episode([0.5, 0.0], 1.0, success=True))
    figures = label_accuracy(buffer, np.array([P, P]), np.array([-0.2, -0.1]))
    assert figures["n_failed_episodes"] == 0
    for name in ("negative_precision", "negative_recall", "discarded_fraction", "failure_point_error", "bad_fraction"):
        assert math.isnan(figures[name]), name


@pytest.mark.parametrize(
    ("labels", "values"),
    [
        (np.array([N, N, N]), BASE_VALUES),
        (np.array([N, N, N, N, N]), BASE_VALUES),
        (np.array([N, N, N, N]), BASE_VALUES[:3]),
        (np.array([[N, N, N, N]]), BASE_VALUES),
        (np.array([N, N, N, N]), BASE_VALUES[None, :]),
    ],
)
def test_label_accuracy_rejects_shape_mismatch(labels, values):
    with pytest.raises(ValueError):
        label_accuracy(make_buffer(base_episode()), labels, values)


def test_missing_reset_distance_leaves_out_only_the_first_step():
    # before: NaN, 0.8, 0.6, 0.7 -> steps 1, 2, 3 count: bad [F, T, T], and a missing distance is never the closest
    buffer = make_buffer(make_episode(BASE_DISTANCES, np.nan))
    np.testing.assert_array_equal(closest_approach_steps(buffer), [2])
    figures = label_accuracy(buffer, np.array([D, N, N, N]), BASE_VALUES)
    assert_figures(
        figures,
        {
            "negative_precision": 2 / 3,
            "negative_recall": 1.0,
            "good_labelled_negative": 1.0,
            "discarded_fraction": 0.0,
            "bad_fraction": 2 / 3,
        },
    )


def test_watching_human_replay_of_constant_distances():
    """A robot that never gets closer is judged at its patience-th step, and afresh after a firing and a human step."""
    human = np.zeros(30, dtype=bool)
    human[22] = True
    episode = Episode(
        observations=np.zeros((30, 2)),
        actions=np.zeros((30, 1)),
        rewards=np.zeros(30),
        interventions=human,
        attention=human,
        help_requested=np.zeros(30, dtype=bool),
        distances=np.full(30, 0.5),
        success=False,
        truncated=True,
        initial_distance=0.5,
    )
    buffer = EpisodeBuffer(2, 1)
    buffer.add(episode)
    until = steps_until_watching_human(buffer, patience=4)
    # fires after steps 3, 7, 11, 15, 19; the count restarts at the human's step 22: 23..26 fire after 26
    np.testing.assert_array_equal(np.flatnonzero(until == 0), [3, 7, 11, 15, 19, 26])
    np.testing.assert_array_equal(until[:4], [3, 2, 1, 0])
    assert until[20] > 10**6 and until[21] > 10**6 and until[22] > 10**6  # no firing before the human came; the human


def test_watching_human_replay_matches_the_live_judgement():
    """Replayed on the stored distances, the patience rule fires exactly where the wrapper's unseen judge did."""
    import gymnasium as gym

    import sb3_recap  # noqa: F401  (registers RecapReach-v0)
    from sb3_recap.common.wrappers import InterventionWrapper
    from sb3_recap.envs import ReachExpert

    expert = ReachExpert()
    env = InterventionWrapper(gym.make("RecapReach-v0", disturbance_probability=0.0), expert=expert, trigger="requests")
    generator = np.random.default_rng(0)
    buffer, live = EpisodeBuffer(env.observation_space.shape[0], env.action_space.shape[0]), []
    for episode in range(30):
        observation, info = env.reset(seed=episode)
        initial_distance, steps, done = info["distance"], [], False
        while not done:
            if generator.random() < 0.02:
                env.request_help("test")
            stalls = generator.random() < 0.85
            action = generator.uniform(-0.3, 0.3, 7).astype(np.float32) if stalls else expert.predict(observation)[0]
            observation, _, terminated, truncated, info = env.step(action)
            steps.append((info["distance"], info["intervention"], info["paused"]))
            live.append(info["passive_would_take_over"])
            done = terminated or truncated
        distances, interventions, paused = (np.array(column) for column in zip(*steps, strict=True))
        n = len(steps)
        buffer.add(
            Episode(
                observations=np.zeros((n, buffer.observation_dim)),
                actions=np.zeros((n, buffer.action_dim)),
                rewards=np.zeros(n),
                interventions=interventions,
                attention=interventions | paused,
                help_requested=np.zeros(n, dtype=bool),
                distances=distances,
                success=bool(terminated),
                truncated=bool(truncated),
                initial_distance=initial_distance,
                paused=paused,
            )
        )
    live = np.array(live)
    assert live.sum() >= 10 and (buffer.interventions | buffer.paused).sum() >= 100  # both rules are exercised
    np.testing.assert_array_equal(steps_until_watching_human(buffer) == 0, live)


def constant_distance_buffer(distances, initial_distance):
    buffer = EpisodeBuffer(2, 1)
    buffer.add(make_episode(np.asarray(distances, dtype=float), initial_distance))
    return buffer


@pytest.mark.parametrize(
    "distances, initial_distance, fires_after",
    [
        ([0.5] * 6, 0.5, [2, 5]),  # no progress from the reset on: judged after 3 steps, then afresh
        ([0.5] * 6, np.nan, [3]),  # an unknown reset distance is infinitely far: the first step is progress
        ([0.5, 0.5, np.nan, 0.5, 0.5, 0.5], 0.5, []),  # a distance the human cannot see: no judgement in the episode
    ],
)
def test_watching_human_replay_of_unknown_distances(distances, initial_distance, fires_after):
    until = steps_until_watching_human(constant_distance_buffer(distances, initial_distance), patience=3)
    np.testing.assert_array_equal(np.flatnonzero(until == 0), fires_after)


@pytest.mark.parametrize(
    "kwargs, message",
    [({"patience": 0}, "patience must be an integer >= 1"), ({"progress_tolerance": -0.1}, "progress_tolerance")],
)
def test_watching_human_replay_rejects_bad_arguments(kwargs, message):
    with pytest.raises(ValueError, match=message):
        steps_until_watching_human(constant_distance_buffer([0.5] * 3, 0.5), **kwargs)


def lapse_episode(length, lapse_at, success):
    lapses = np.zeros(length, dtype=bool)
    if lapse_at is not None:
        lapses[lapse_at : lapse_at + 2] = True
    return robot_episode(np.zeros((length, 2)), success, action_dim=1, lapses=lapses)


@pytest.mark.parametrize(
    "labelling, expected",
    [
        # original RECAP: the whole failed episode negative
        ("trajectory", dict(lapse_negative_precision=6 / 10, lapse_negative_recall=1.0, lapse_negative_before=1.0)),
        # a failure point on the lapse: only what follows negative, what comes before discarded
        ("at_the_lapse", dict(lapse_negative_precision=1.0, lapse_negative_recall=1.0, lapse_discarded_before=1.0)),
        # a failure point 2 steps late: precise, but it misses the lapse itself
        ("late", dict(lapse_negative_precision=1.0, lapse_negative_recall=4 / 6, lapse_negative_before=0.0)),
    ],
)
def test_lapse_label_accuracy(labelling, expected):
    buffer = EpisodeBuffer(2, 1)
    # counted: a failure with a lapse at step 4; not counted: a success with a lapse, a failure without one
    for episode in (lapse_episode(10, 4, False), lapse_episode(6, 1, True), lapse_episode(5, None, False)):
        buffer.add(episode)
    labels = np.full(buffer.n_steps, POSITIVE)
    first = np.arange(10)
    labels[:10] = {
        "trajectory": np.full(10, NEGATIVE),
        "at_the_lapse": np.where(first >= 4, NEGATIVE, DISCARDED),
        "late": np.where(first >= 6, NEGATIVE, DISCARDED),
    }[labelling]
    labels[16:] = NEGATIVE  # the failure without a lapse has no oracle: its labels do not count
    figures = lapse_label_accuracy(buffer, labels)
    assert figures["n_lapsed_failures"] == 1
    for name, value in expected.items():
        assert figures[name] == pytest.approx(value), name


def test_lapse_label_accuracy_checks_the_labels():
    buffer = EpisodeBuffer(2, 1)
    buffer.add(lapse_episode(3, 0, False))
    with pytest.raises(ValueError, match="one entry per stored step"):
        lapse_label_accuracy(buffer, np.zeros(2))
