"""
Pure functions that score labels against the oracle, over an EpisodeBuffer and its labels.

The oracle (never a feature): an action is truly bad when it does not bring the hand closer,
``distance[t+1] >= distance[t] - tolerance``; ``K* = argmin_t distance[t]`` is the true closest approach.
"""

from __future__ import annotations

import numpy as np

from sb3_recap.common.buffers import EpisodeBuffer
from sb3_recap.common.effort import human_effort  # noqa: F401 (its old home: sb3_recap.metrics.human_effort)
from sb3_recap.common.utils import check_int
from sb3_recap.common.wrappers import progress_judgement
from sb3_recap.recap.labeling import DISCARDED, NEGATIVE, episode_layout, failure_points


def distances_before(buffer: EpisodeBuffer) -> np.ndarray:
    """Oracle distance at the state each action was taken in: the reset distance, then the previous step's."""
    after = buffer.distances
    before = np.empty_like(after)
    if len(after):
        before[1:] = after[:-1]
        before[buffer.episode_starts] = buffer.initial_distances
    return before


def truly_bad_actions(buffer: EpisodeBuffer, tolerance: float = 0.0) -> np.ndarray:
    """Per step: the action did not bring the hand closer by more than ``tolerance`` metres."""
    return buffer.distances >= distances_before(buffer) - tolerance


def closest_approach_steps(buffer: EpisodeBuffer) -> np.ndarray:
    """K* of each episode: the step (state an action is taken in) of the smallest oracle distance, earliest on ties."""
    before = distances_before(buffer)
    known = np.where(np.isfinite(before), before, np.finfo(np.float64).max)  # a missing distance is never the closest
    return failure_points(-known, buffer.episode_starts, buffer.episode_lengths)


def _ratio(numerator: int, denominator: int) -> float:
    return float(numerator) / denominator if denominator else float("nan")


def label_accuracy(
    buffer: EpisodeBuffer,
    labels: np.ndarray,
    values: np.ndarray,
    tolerance: float = 0.0,
    smoothing: int | None = None,
) -> dict[str, float]:
    """
    How well the labels of failed episodes match the oracle.

    Counted on the robot's steps (not the expert's) of failed episodes that carry oracle distances:

    - ``negative_precision``: share of negative labels on truly bad actions;
    - ``negative_recall``: share of truly bad actions labelled negative;
    - ``negative_precision_after_closest``: share of negative labels at or after the true closest approach K*;
    - ``good_labelled_negative``: share of good actions labelled negative;
    - ``discarded_fraction``: share of steps discarded;
    - ``failure_point_error``: mean ``|K - K*|``, K from ``values`` (with ``smoothing``) as failure point detection
      takes it, whichever labelling made ``labels``;
    - ``bad_fraction``: share of truly bad actions (the precision of labelling everything negative).

    :param buffer: the episodes.
    :param labels: their labels (``sb3_recap.recap.labeling`` constants).
    :param values: the critics' mean values of every step.
    :param tolerance: metres by which the hand must get closer for an action to count as good.
    :param smoothing: moving-average window for K, as ``failure_point_smoothing``.
    :return: the figures above, and ``n_failed_episodes``.
    """
    labels = np.asarray(labels)
    if labels.shape != (buffer.n_steps,) or np.shape(values) != (buffer.n_steps,):
        raise ValueError(f"labels and values need one entry per stored step ({buffer.n_steps})")
    episode_of_step, position, _ = episode_layout(buffer.episode_starts, buffer.episode_lengths)
    has_oracle = np.isfinite(buffer.distances) & np.isfinite(distances_before(buffer))
    failed_episode = ~buffer.successes
    considered = failed_episode[episode_of_step] & ~buffer.interventions & has_oracle
    bad = truly_bad_actions(buffer, tolerance) & considered
    negative = (labels == NEGATIVE) & considered
    closest = closest_approach_steps(buffer)
    after_closest = position >= closest[episode_of_step]
    k = failure_points(values, buffer.episode_starts, buffer.episode_lengths, smoothing)
    complete = np.logical_and.reduceat(has_oracle, buffer.episode_starts) if buffer.n_episodes else np.zeros(0, bool)
    failed_with_oracle = failed_episode & complete  # K* needs every distance of the episode
    return {
        "negative_precision": _ratio(np.sum(negative & bad), np.sum(negative)),
        "negative_recall": _ratio(np.sum(negative & bad), np.sum(bad)),
        "negative_precision_after_closest": _ratio(np.sum(negative & after_closest), np.sum(negative)),
        "good_labelled_negative": _ratio(np.sum(negative & ~bad), np.sum(considered & ~bad)),
        "discarded_fraction": _ratio(np.sum((labels == DISCARDED) & considered), np.sum(considered)),
        "failure_point_error": float(np.mean(np.abs(k - closest)[failed_with_oracle])) if failed_with_oracle.any() else np.nan,
        "bad_fraction": _ratio(np.sum(bad), np.sum(considered)),
        "n_failed_episodes": int(failed_episode.sum()),
    }


def lapse_label_accuracy(buffer: EpisodeBuffer, labels: np.ndarray) -> dict[str, float]:
    """
    The labels of failed episodes against the lapse oracle (a human who lapses, ``EpisodeBuffer.lapses``): an action
    is truly bad when it comes on or after the first lapse of an episode that then failed. Counted over every step of
    the failed episodes with a lapse, whoever acted (a demonstration labelled by advantage is where a lapse is met).

    - ``lapse_negative_precision``: share of the negative labels there that are on or after the lapse;
    - ``lapse_negative_recall``: share of the steps on or after the lapse labelled negative;
    - ``lapse_discarded_before``: share of the steps before the lapse discarded (failure point detection's aim);
    - ``lapse_negative_before``: share of the steps before the lapse labelled negative (original RECAP's mislabels).

    :param buffer: the episodes.
    :param labels: their labels (``sb3_recap.recap.labeling`` constants).
    :return: the figures above, and ``n_lapsed_failures``.
    """
    labels = np.asarray(labels)
    if labels.shape != (buffer.n_steps,):
        raise ValueError(f"labels need one entry per stored step ({buffer.n_steps}), got shape {labels.shape}")
    episode_of_step, position, _ = episode_layout(buffer.episode_starts, buffer.episode_lengths)
    lapsed = np.logical_or.reduceat(buffer.lapses, buffer.episode_starts) if buffer.n_episodes else np.zeros(0, bool)
    considered_episode = lapsed & ~buffer.successes
    # the first lapse of each episode (its length where it has none)
    first = np.full(buffer.n_episodes, np.iinfo(np.int64).max)
    np.minimum.at(first, episode_of_step[buffer.lapses], position[buffer.lapses])
    considered = considered_episode[episode_of_step]
    after = considered & (position >= first[episode_of_step])
    before = considered & ~after
    negative = (labels == NEGATIVE) & considered
    return {
        "lapse_negative_precision": _ratio(np.sum(negative & after), np.sum(negative)),
        "lapse_negative_recall": _ratio(np.sum(negative & after), np.sum(after)),
        "lapse_discarded_before": _ratio(np.sum((labels == DISCARDED) & before), np.sum(before)),
        "lapse_negative_before": _ratio(np.sum(negative & before), np.sum(before)),
        "n_lapsed_failures": int(considered_episode.sum()),
    }


def fails_within(buffer: EpisodeBuffer, k: int) -> np.ndarray:
    """Per step: its episode failed and ended within ``k`` steps of it (the event active requests should foresee)."""
    episode_of_step, position, _ = episode_layout(buffer.episode_starts, buffer.episode_lengths)
    steps_left = buffer.episode_lengths[episode_of_step] - position
    return ~buffer.successes[episode_of_step] & (steps_left <= k)


def steps_lost(earlier: np.ndarray, now: np.ndarray, window: int) -> np.ndarray:
    """
    The progress signal, the one formula of it: the steps lost over ``window`` steps, ``window - (T_earlier - T_now)``,
    from the value's predicted steps-to-success ``window`` steps ago and now (0: one step of progress a step).
    """
    return window - (earlier - now)


def steps_lost_over_window(buffer: EpisodeBuffer, steps_to_success: np.ndarray, robot: np.ndarray, window: int) -> np.ndarray:
    """
    The progress signal at every stored step, as :meth:`RECAP.steps_lost` computes it online: at step t,
    ``window - (T[t - window] - T[t])`` when steps t - window .. t are all ``robot`` steps of t's episode; NaN otherwise
    (the window restarts at each episode and after each human step).

    :param steps_to_success: the value's predicted steps-to-success T of every step's observation.
    :param robot: per step, the robot controlled it (the human neither paused nor controlled it).
    :param window: the window in steps, >= 1.
    :return: shape (n_steps,).
    """
    _, position, _ = episode_layout(buffer.episode_starts, buffer.episode_lengths)
    robot = np.asarray(robot, dtype=bool)
    run = np.zeros(len(robot), dtype=np.int64)  # consecutive robot steps of the episode ending at each step
    for step in np.flatnonzero(robot):
        run[step] = 1 + (run[step - 1] if position[step] > 0 else 0)
    lost = np.full(len(robot), np.nan)
    full = np.flatnonzero(run > window)
    lost[full] = steps_lost(steps_to_success[full - window], steps_to_success[full], window)
    return lost


def steps_until_watching_human(buffer: EpisodeBuffer, patience: int = 10, progress_tolerance: float = 0.01) -> np.ndarray:
    """
    Per stored step, how many steps later a watching human would step in (0: right after this step), replaying
    :class:`~sb3_recap.common.wrappers.InterventionWrapper`'s patience rule (the same
    :func:`~sb3_recap.common.wrappers.progress_judgement`) on the stored distances: the best distance
    has not improved by ``progress_tolerance`` for ``patience`` robot steps. The judgement starts afresh at each
    human step (as after a hand-back) and each time it fires (as the unseen judge of requests mode does). The pushes
    are not stored, so the wrapper's drift rule is left out. An episode with an unknown (NaN) distance at a step has
    no judgement at all, as a human cannot judge what it cannot see; an unknown reset distance counts as infinitely
    far, as the wrapper counts a missing one.

    :param patience: the wrapper's ``patience``, >= 1.
    :param progress_tolerance: the wrapper's ``progress_tolerance``, >= 0.
    :return: shape (n_steps,), int; a very large number where the human would not step in before the robot's
        stretch of control ends, and at the human's own steps.
    """
    check_int("patience", patience)
    if not (np.isfinite(progress_tolerance) and progress_tolerance >= 0):
        raise ValueError(f"progress_tolerance must be a finite number >= 0, got {progress_tolerance!r}")
    never = np.iinfo(np.int64).max // 2
    until = np.full(buffer.n_steps, never, dtype=np.int64)
    robot = ~buffer.interventions & ~buffer.paused
    for episode, (start, length) in enumerate(zip(buffer.episode_starts, buffer.episode_lengths, strict=True)):
        if np.isnan(buffer.distances[start : start + length]).any():
            continue
        best, since, stretch = float(np.nan_to_num(buffer.initial_distances[episode], nan=np.inf)), 0, []
        for step in range(start, start + length):
            distance = float(buffer.distances[step])
            if not robot[step]:
                best, since, stretch = distance, 0, []
                continue
            stretch.append(step)
            best, since = progress_judgement(best, since, distance, progress_tolerance)
            if since >= patience:
                until[stretch] = step - np.asarray(stretch)
                best, since, stretch = distance, 0, []
    return until


def auroc(scores: np.ndarray, positives: np.ndarray) -> float:
    """Area under the ROC curve of ``scores`` for ``positives`` (Mann-Whitney, ties counted half); NaN if one class."""
    scores, positives = np.asarray(scores, dtype=np.float64), np.asarray(positives, dtype=bool)
    n_positive, n_negative = int(positives.sum()), int((~positives).sum())
    if n_positive == 0 or n_negative == 0:
        return float("nan")
    order = np.argsort(scores, kind="mergesort")
    ranks = np.empty(len(scores))
    sorted_scores = scores[order]
    # average ranks over ties
    _, first, counts = np.unique(sorted_scores, return_index=True, return_counts=True)
    average = first + (counts - 1) / 2.0 + 1.0
    ranks[order] = np.repeat(average, counts)
    return float((ranks[positives].sum() - n_positive * (n_positive + 1) / 2.0) / (n_positive * n_negative))


def uncertainty_auroc(buffer: EpisodeBuffer, uncertainties: np.ndarray, k: int = 10) -> float:
    """AUROC of ``u(s)`` on the robot's own steps for "this episode fails within k steps"."""
    robot = ~buffer.interventions & ~buffer.paused
    return auroc(np.asarray(uncertainties)[robot], fails_within(buffer, k)[robot])
