"""
Pure numpy labelling for RECAP: step-count returns, advantages, the binary indicator, episode labels.

Conventions (those of the critics): a normalised return or value lies in [-1, 0]; higher is closer to success.
Labels are int8: ``POSITIVE`` (1), ``NEGATIVE`` (0) and ``DISCARDED`` (-1, left out of the policy loss).
No torch here: these functions take and return numpy arrays.
"""

from __future__ import annotations

import numpy as np

from sb3_recap.common.policies import DISCARDED, NEGATIVE, POSITIVE
from sb3_recap.common.utils import check_choice, check_fraction, check_int, check_number

LABELING_MODES = ("trajectory", "failure_point")
SUCCESS_LABELS = ("advantage", "all_positive")
FAILURE_MARGINS = ("hard", "soft")
HUMAN_LABELS = ("advantage", "positive")
# RECAP's labeling_kwargs, each key with its default
LABELING_SETTINGS = {
    "min_advantage": None,
    "advantage_n_steps": 3,
    "failure_cost": "auto",
    "success_labels": "advantage",
    "failure_point_smoothing": None,
    "failure_margin": "hard",
    "margin_steps": 5,
    "margin_decay": 0.5,
    "demonstration_labels": "advantage",
    "correction_labels": "positive",
    "unlikely_human_share": None,
}


def check_labeling_settings(settings: dict) -> dict:
    """
    RECAP's ``labeling_kwargs`` (all of :data:`LABELING_SETTINGS`), checked, as the model keeps them.

    - ``min_advantage``: a positive step's advantage must also exceed this (finite), so that the positive share is
      at most ``positive_fraction``; None: the share alone decides (original RECAP).
    - ``advantage_n_steps``: N for n-step advantages ``sum_{t..t+N-1} r / T_max + V(s_{t+N}) - V(s_t)``, or None for
      Monte Carlo advantages ``G_t - V(s_t)``. pi*0.6 uses N = 50 on episodes of thousands of steps; here episodes
      are 20-100 steps, and a short N credits each action rather than its whole episode.
    - ``failure_cost``: C_fail of RECAP's step-count reward, >= 0, or ``"auto"``: the time limit
      (``max_episode_steps``). Returns are divided by the time limit and clipped at -1, so a cost below it lets a
      failed step late in an episode look better than a success far away; at the limit every failed step is -1.
    - ``success_labels``: with failure point detection, successful episodes keep their advantage labels
      (``"advantage"``) or are all positive (``"all_positive"``, the method's pipeline box).
    - ``failure_point_smoothing``: moving-average window over the values before taking K (None: off).
    - ``failure_margin``: ``"hard"`` cut at K, or ``"soft"``: negatives weighted by how fast the value fell, and
      ``margin_steps`` steps before K rejoin as negatives with weight ``margin_decay ** (K - t)``.
    - ``margin_steps``: soft margin length before K.
    - ``margin_decay``: soft margin decay per step, in (0, 1).
    - ``demonstration_labels``: how demonstrations are labelled in the RECAP iterations after pre-training:
      ``"advantage"`` like the robot's own steps (an imperfect demonstrator's better actions become positive), or
      ``"positive"`` always, like corrections.
    - ``correction_labels``: how the human's corrections are labelled: ``"positive"`` always (RECAP), or
      ``"advantage"``, ranked with the robot's steps, so that only a noisy human's better actions become positive.
    - ``unlikely_human_share``: in the iterations after pre-training, this share of the human's steps (demonstrations
      and corrections), those whose action is least likely under the policy conditioned "positive", is labelled
      negative whatever its advantage: a lapse the value cannot see is an action the human seldom takes where it
      stands (docs/metaworld.md, push). None: off (RECAP). Needs a policy with a likelihood (``MlpPolicy``).
    """
    check_number("min_advantage", settings["min_advantage"], optional=True)
    if settings["advantage_n_steps"] is not None:
        check_int("advantage_n_steps", settings["advantage_n_steps"])
    failure_cost = settings["failure_cost"]
    if not (isinstance(failure_cost, str) and failure_cost == "auto"):
        check_number("failure_cost (a number >= 0, or 'auto')", failure_cost, low=0)
    check_choice("success_labels", settings["success_labels"], SUCCESS_LABELS)
    if settings["failure_point_smoothing"] is not None:
        check_int("failure_point_smoothing", settings["failure_point_smoothing"])
    check_choice("failure_margin", settings["failure_margin"], FAILURE_MARGINS)
    check_int("margin_steps", settings["margin_steps"], minimum=0)
    check_fraction("margin_decay", settings["margin_decay"])
    check_choice("demonstration_labels", settings["demonstration_labels"], HUMAN_LABELS)
    check_choice("correction_labels", settings["correction_labels"], HUMAN_LABELS)
    if settings["unlikely_human_share"] is not None:
        check_fraction("unlikely_human_share", settings["unlikely_human_share"])
    min_advantage = settings["min_advantage"]
    return {
        **settings,
        "min_advantage": None if min_advantage is None else float(min_advantage),
        "failure_cost": failure_cost if isinstance(failure_cost, str) else float(failure_cost),
    }


def least_likely(log_likelihood: np.ndarray, share: float) -> np.ndarray:
    """
    The steps whose log-likelihood is among the lowest ``share`` of the finite ones (NaN: not a candidate).

    :param log_likelihood: per step, NaN where the step is not ranked.
    :param share: in (0, 1).
    """
    ranked = np.isfinite(log_likelihood)
    if not ranked.any():
        return ranked
    return ranked & (np.nan_to_num(log_likelihood, nan=np.inf) <= np.quantile(log_likelihood[ranked], share))


def step_count_rewards(length: int, success: bool, failure_cost: float) -> np.ndarray:
    """
    RECAP's reward for one episode: -1 a step, 0 on the step that reaches success, ``-failure_cost`` on the last
    step of an episode that ended without success (a safety failure or the time limit).

    :param length: number of steps (actions) in the episode, at least 1.
    :param success: whether the episode ended in success.
    :param failure_cost: the cost C_fail of failing, >= 0.
    :return: rewards of shape (length,).
    """
    if length < 1:
        raise ValueError(f"an episode needs at least one step, got length {length}")
    if not (np.isfinite(failure_cost) and failure_cost >= 0):
        raise ValueError(f"failure_cost must be finite and >= 0, got {failure_cost!r}")
    rewards = -np.ones(length, dtype=np.float64)
    rewards[-1] = 0.0 if success else -float(failure_cost)
    return rewards


def monte_carlo_returns(rewards: np.ndarray) -> np.ndarray:
    """
    Undiscounted return-to-go ``G_t = sum_{k >= t} r_k`` of one episode.

    :param rewards: rewards of shape (T,).
    :return: returns of shape (T,).
    """
    return np.cumsum(np.asarray(rewards, dtype=np.float64)[::-1])[::-1].copy()


def normalise_returns(returns: np.ndarray, max_episode_steps: int) -> np.ndarray:
    """
    Returns divided by the maximum episode length and clipped to [-1, 0], the critics' target.

    :param returns: undiscounted step-count returns.
    :param max_episode_steps: the time limit of the task.
    :return: normalised returns in [-1, 0].
    """
    if max_episode_steps < 1:
        raise ValueError(f"max_episode_steps must be >= 1, got {max_episode_steps}")
    return np.clip(np.asarray(returns, dtype=np.float64) / max_episode_steps, -1.0, 0.0)


def episode_targets(length: int, success: bool, failure_cost: float, max_episode_steps: int) -> np.ndarray:
    """Normalised Monte Carlo return of every step of one episode: the value ensemble's training target."""
    return normalise_returns(monte_carlo_returns(step_count_rewards(length, success, failure_cost)), max_episode_steps)


def step_count_targets(
    episode_starts: np.ndarray,
    episode_lengths: np.ndarray,
    successes: np.ndarray,
    failure_cost: float,
    max_episode_steps: int,
) -> np.ndarray:
    """
    :func:`episode_targets` of all episodes at once: the step-count return has the closed form
    ``G_t = -(T - 1 - t) - failure_cost * [failed]``, normalised and clipped.

    :return: normalised returns of every step, shape (sum of lengths,).
    """
    if not (np.isfinite(failure_cost) and failure_cost >= 0):
        raise ValueError(f"failure_cost must be finite and >= 0, got {failure_cost!r}")
    episode_of_step, position, _ = episode_layout(episode_starts, episode_lengths)
    lengths = np.asarray(episode_lengths, dtype=np.int64)[episode_of_step]
    failed = ~np.asarray(successes, dtype=bool)[episode_of_step]
    returns = -(lengths - 1 - position).astype(np.float64) - failure_cost * failed
    return normalise_returns(returns, max_episode_steps)


def monte_carlo_advantages(normalised_returns: np.ndarray, values: np.ndarray) -> np.ndarray:
    """
    ``A_t = G_t - V(s_t)`` with the full (normalised) Monte Carlo return.

    :param normalised_returns: normalised returns of shape (T,).
    :param values: normalised values V(s_t) of shape (T,).
    """
    normalised_returns, values = np.asarray(normalised_returns), np.asarray(values)
    if normalised_returns.shape != values.shape:
        raise ValueError(f"returns and values differ in shape: {normalised_returns.shape} vs {values.shape}")
    return normalised_returns - values


def n_step_advantages(
    rewards: np.ndarray, values: np.ndarray, n_steps: int, max_episode_steps: int, terminal_value: float = 0.0
) -> np.ndarray:
    """
    n-step advantages of one episode: ``sum_{k=t}^{t+N-1} r_k / T_max + V(s_{t+N}) - V(s_t)``.

    The bootstrapped target is clipped to [-1, 0] like the Monte Carlo target. Where ``t + N`` runs past the end of
    the episode the sum stops at the last reward and ``terminal_value`` (0: no steps left) stands for the value.

    :param rewards: step-count rewards of shape (T,).
    :param values: normalised values V(s_t) of shape (T,).
    :param n_steps: N >= 1.
    :param max_episode_steps: the normaliser T_max.
    :param terminal_value: value after the last step.
    :return: advantages of shape (T,).
    """
    rewards, values = np.asarray(rewards, dtype=np.float64), np.asarray(values, dtype=np.float64)
    if rewards.shape != values.shape or rewards.ndim != 1:
        raise ValueError(f"rewards and values must be 1-D of one length, got {rewards.shape} and {values.shape}")
    if n_steps < 1:
        raise ValueError(f"n_steps must be >= 1, got {n_steps}")
    length = len(rewards)
    cumulative = np.concatenate([[0.0], np.cumsum(rewards / max_episode_steps)])
    t = np.arange(length)
    end = np.minimum(t + n_steps, length)
    bootstrap = np.append(values, terminal_value)[end]
    targets = np.clip(cumulative[end] - cumulative[t] + bootstrap, -1.0, 0.0)
    return targets - values


def binarize_advantages(
    advantages: np.ndarray,
    positive_fraction: float,
    eligible: np.ndarray | None = None,
    min_advantage: float | None = None,
) -> tuple[np.ndarray, float]:
    """
    The indicator ``I_t = [A_t > epsilon]``, with epsilon chosen so that ``positive_fraction`` of the eligible steps
    are positive, and at least ``min_advantage`` where that is set.

    Ranking, not a plain percentile: the top ``round(positive_fraction * n)`` eligible steps are positive, ties broken
    by position, so that the share is exact even when many advantages are equal. With ``min_advantage`` the share is
    at most that: a robot that nearly always fails has few steps better than the value expected, and a fixed share
    would call its failing steps good.

    :param advantages: advantages of shape (N,).
    :param positive_fraction: share of eligible steps to mark positive, in (0, 1).
    :param eligible: boolean mask of the steps that take part (others come back False); all by default.
    :param min_advantage: a positive step's advantage must exceed it too; None: the share alone decides.
    :return: the indicator (bool, shape (N,)) and epsilon, the largest advantage left negative (-inf if none).
    """
    check_fraction("positive_fraction", positive_fraction)
    advantages = np.asarray(advantages, dtype=np.float64)
    if not np.all(np.isfinite(advantages)):
        raise ValueError("advantages contain NaN or inf: the values or returns are broken")
    eligible = np.ones(advantages.shape, dtype=bool) if eligible is None else np.asarray(eligible, dtype=bool)
    indices = np.flatnonzero(eligible)
    indicator = np.zeros(advantages.shape, dtype=bool)
    n_positive = int(round(positive_fraction * len(indices)))
    if len(indices) == 0:
        return indicator, float("inf")
    order = indices[np.argsort(-advantages[indices], kind="stable")]
    if min_advantage is not None:
        n_positive = min(n_positive, int(np.sum(advantages[indices] > min_advantage)))
    indicator[order[:n_positive]] = True
    threshold = float(advantages[order[n_positive]]) if n_positive < len(order) else float("-inf")
    return indicator, threshold


def failure_point(values: np.ndarray) -> int:
    """
    The failure point K of a failed episode: the step the value calls closest to success.

    The critics predict a normalised return in [-1, 0] (minus the steps to success), so the argmin of predicted
    steps-to-success is the argmax of the value; ties go to the earliest step.

    :param values: normalised values of one episode, shape (T,).
    :return: K in [0, T).
    """
    values = np.asarray(values, dtype=np.float64)
    if values.ndim != 1 or len(values) == 0:
        raise ValueError(f"failure_point needs the values of one non-empty episode, got shape {values.shape}")
    if not np.all(np.isfinite(values)):
        raise ValueError("failure_point got NaN or inf values")
    return int(np.argmax(values))  # np.argmax returns the first maximum


def episode_layout(episode_starts: np.ndarray, episode_lengths: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """For every step its episode index and its position in that episode, and the episode starts as integers."""
    starts = np.asarray(episode_starts, dtype=np.int64)
    lengths = np.asarray(episode_lengths, dtype=np.int64)
    if np.any(lengths < 1):
        raise ValueError("every episode needs at least one step")
    episode_of_step = np.repeat(np.arange(len(lengths)), lengths)
    position = np.arange(int(lengths.sum())) - starts[episode_of_step] if len(lengths) else np.zeros(0, dtype=np.int64)
    return episode_of_step, position, starts


def smooth_values(values: np.ndarray, episode_starts: np.ndarray, episode_lengths: np.ndarray, window: int) -> np.ndarray:
    """
    Centred moving average of the values inside each episode (the window shrinks at episode edges and never
    crosses into a neighbouring episode). ``window`` <= 1 returns the values unchanged.

    :param values: normalised values of all steps, shape (N,).
    :param window: width of the moving average, in steps.
    """
    values = np.asarray(values, dtype=np.float64)
    if window is None or window <= 1:
        return values
    episode_of_step, position, starts = episode_layout(episode_starts, episode_lengths)
    ends = starts + np.asarray(episode_lengths, dtype=np.int64)
    half = window // 2
    index = np.arange(len(values))
    low = np.maximum(index - half, starts[episode_of_step])
    high = np.minimum(index + (window - half), ends[episode_of_step])
    cumulative = np.concatenate([[0.0], np.cumsum(values)])
    return (cumulative[high] - cumulative[low]) / (high - low)


def failure_points(
    values: np.ndarray, episode_starts: np.ndarray, episode_lengths: np.ndarray, smoothing: int | None = None
) -> np.ndarray:
    """
    :func:`failure_point` of every episode at once, optionally on values smoothed with ``smoothing`` steps.

    :return: K of each episode, relative to its start, shape (n_episodes,).
    """
    values = np.asarray(values, dtype=np.float64)
    if not np.all(np.isfinite(values)):
        raise ValueError("failure_points got NaN or inf values")
    values = smooth_values(values, episode_starts, episode_lengths, smoothing or 0)
    episode_of_step, position, starts = episode_layout(episode_starts, episode_lengths)
    if len(starts) == 0:
        return np.zeros(0, dtype=np.int64)
    episode_max = np.maximum.reduceat(values, starts)[episode_of_step]
    # smoothed plateaus come out of a running sum and differ in their last bits: they must still tie to the earliest
    tolerance = 1e-12 * np.maximum(1.0, np.abs(episode_max)) if smoothing and smoothing > 1 else 0.0
    at_max = values >= episode_max - tolerance
    candidates = np.where(at_max, position, np.iinfo(np.int64).max)
    return np.minimum.reduceat(candidates, starts)  # the earliest step at each episode's maximum


def label_steps(
    indicator: np.ndarray,
    interventions: np.ndarray,
    episode_starts: np.ndarray,
    episode_lengths: np.ndarray,
    successes: np.ndarray,
    values: np.ndarray,
    labeling: str = "trajectory",
    success_labels: str = "advantage",
    failure_point_smoothing: int | None = None,
) -> np.ndarray:
    """
    Labels of all steps from the binarised advantages.

    ``labeling="trajectory"`` (original RECAP): positive where the indicator says so, negative elsewhere.
    ``labeling="failure_point"``: in a failed episode the steps before the failure point K are discarded and the
    steps from K on are negative; successful episodes follow ``success_labels`` (``"advantage"``: the
    indicator as in original RECAP; ``"all_positive"``: every step positive). Steps in ``interventions`` (human
    corrections) are positive in every mode. Vectorised over episodes.

    :param indicator: binarised advantages, bool of shape (N,).
    :param interventions: bool of shape (N,), True where a step is forced positive.
    :param episode_starts: index of each episode's first step.
    :param episode_lengths: each episode's length.
    :param successes: each episode's outcome.
    :param values: normalised values of all steps (for the failure point).
    :param labeling: ``"trajectory"`` or ``"failure_point"``.
    :param success_labels: ``"advantage"`` or ``"all_positive"``.
    :param failure_point_smoothing: moving-average window applied to the values before taking K (None: off).
    :return: int8 labels of shape (N,).
    """
    check_choice("labeling", labeling, LABELING_MODES)
    check_choice("success_labels", success_labels, SUCCESS_LABELS)
    labels = np.where(np.asarray(indicator, dtype=bool), POSITIVE, NEGATIVE).astype(np.int8)
    if labeling == "failure_point":
        episode_of_step, position, _ = episode_layout(episode_starts, episode_lengths)
        successes = np.asarray(successes, dtype=bool)
        failed = ~successes[episode_of_step]
        k = failure_points(values, episode_starts, episode_lengths, failure_point_smoothing)
        before = position < k[episode_of_step]
        labels[failed & before] = DISCARDED
        labels[failed & ~before] = NEGATIVE
        if success_labels == "all_positive":
            labels[~failed] = POSITIVE
    labels[np.asarray(interventions, dtype=bool)] = POSITIVE
    return labels


def soft_negative_weights(
    values: np.ndarray,
    episode_starts: np.ndarray,
    episode_lengths: np.ndarray,
    successes: np.ndarray,
    failure_point_steps: np.ndarray,
    margin_steps: int = 5,
    margin_decay: float = 0.5,
    floor: float = 0.1,
) -> tuple[np.ndarray, np.ndarray]:
    """
    Soft failure margins: per-step weights of the negative label in failed episodes, instead of a hard cut at K.

    From K on, a step's weight grows with how fast the value fell over it, ``fall_t = max(0, V_t - V_{t+1})``
    (the last step compares with -1, the value of failing): ``floor + (1 - floor) * fall_t / max_fall`` of the
    episode, so it is in [floor, 1] and monotone in the fall. The ``margin_steps`` steps before K, which led
    into the failure, are kept as negatives too with weight ``margin_decay ** (K - t)``; earlier steps weigh 0.
    Successful episodes get weight 1 (their labels are not negatives of a failure).

    :return: ``(weights, in_margin)``: weights in [0, 1] of shape (N,), and a mask of the pre-K margin steps.
    """
    if not 0.0 <= floor <= 1.0 or not 0.0 < margin_decay < 1.0 or margin_steps < 0:
        raise ValueError(
            f"need 0 <= floor <= 1, 0 < margin_decay < 1, margin_steps >= 0; got {floor}, {margin_decay}, {margin_steps}"
        )
    values = np.asarray(values, dtype=np.float64)
    episode_of_step, position, starts = episode_layout(episode_starts, episode_lengths)
    lengths = np.asarray(episode_lengths, dtype=np.int64)
    failed = ~np.asarray(successes, dtype=bool)[episode_of_step]
    last = position == lengths[episode_of_step] - 1
    next_values = np.where(last, -1.0, np.append(values[1:], -1.0))
    fall = np.maximum(0.0, values - next_values)
    k = np.asarray(failure_point_steps, dtype=np.int64)[episode_of_step]
    after = position >= k
    episode_max_fall = np.zeros(len(lengths))
    np.maximum.at(episode_max_fall, episode_of_step[after & failed], fall[after & failed])
    scale = episode_max_fall[episode_of_step]
    weights = np.ones(len(values))
    relative = np.divide(fall, scale, out=np.zeros_like(fall), where=scale > 0)
    weights[failed & after] = floor + (1.0 - floor) * relative[failed & after]
    distance_to_k = k - position
    in_margin = failed & (distance_to_k >= 1) & (distance_to_k <= margin_steps)
    weights[in_margin] = margin_decay ** distance_to_k[in_margin]
    weights[failed & ~after & ~in_margin] = 0.0
    return weights, in_margin
