"""Thresholds for active intervention requests: when is the value ensemble's disagreement ``u(s)`` high enough?"""

from __future__ import annotations

import numpy as np


def _finite_1d(name: str, values: np.ndarray) -> np.ndarray:
    values = np.asarray(values)
    # keep float32 inputs in float32: a theta placed between two float32 values must survive the comparison with them
    values = values if values.dtype in (np.float32, np.float64) else values.astype(np.float64)
    if values.ndim != 1:
        raise ValueError(f"{name} must be one-dimensional, got shape {values.shape}")
    if not np.all(np.isfinite(values)):
        raise ValueError(f"{name} contain NaN or inf")
    return values


def threshold_for_request_rate(uncertainties: np.ndarray, target_rate: float) -> float:
    """
    theta such that a share ``target_rate`` of the given states have ``u(s) > theta`` (a quantile of u over
    recent robot-controlled states, as ThriftyDAgger sets its novelty threshold).

    :param uncertainties: u(s) of recent robot-controlled states.
    :param target_rate: wanted share of states that ask for help, in (0, 1).
    :return: theta; ``inf`` when there are no states to calibrate on.
    """
    if not (np.isfinite(target_rate) and 0.0 < target_rate < 1.0):
        raise ValueError(
            f"target_rate (RECAP's target_request_rate) must lie strictly between 0 and 1, got {target_rate!r} "
            "(0 would never ask: use intervention='none'; 1 would always ask: use expert control)"
        )
    uncertainties = _finite_1d("uncertainties", uncertainties)
    if len(uncertainties) == 0:
        return float("inf")
    # theta is the (k+1)-th largest value: at most k = floor(rate * n) states lie strictly above it, fewer on ties
    n_asking = _largest_count_within(target_rate, len(uncertainties))
    return float(np.sort(uncertainties)[len(uncertainties) - 1 - n_asking])


def _largest_count_within(fraction: float, n: int) -> int:
    """The largest k <= n with k / n <= fraction, robust to floating point (0.29 * 100 is 28.999...)."""
    k = int(np.floor(fraction * n))
    while k + 1 <= n and (k + 1) / n <= fraction:
        k += 1
    return min(k, n - 1) if n else 0


def threshold_for_false_negative_rate(
    uncertainties: np.ndarray, fails_soon: np.ndarray, target_false_negative_rate: float
) -> float:
    """
    The largest theta whose false-negative rate stays within the target: among states that led to a failure
    soon after (``fails_soon``), the share with ``u(s) <= theta`` (the robot would not have asked) is at most
    ``target_false_negative_rate``.

    :param uncertainties: u(s) of held-out states.
    :param fails_soon: bool per state, the episode failed within k steps of it.
    :param target_false_negative_rate: in (0, 1).
    :return: theta; ``inf`` when no held-out state failed soon (nothing to catch).
    """
    if not (np.isfinite(target_false_negative_rate) and 0.0 < target_false_negative_rate < 1.0):
        raise ValueError(f"target_false_negative_rate must lie strictly between 0 and 1, got {target_false_negative_rate!r}")
    uncertainties = _finite_1d("uncertainties", uncertainties)
    fails_soon = np.asarray(fails_soon, dtype=bool)
    if fails_soon.shape != uncertainties.shape:
        raise ValueError(f"fails_soon has shape {fails_soon.shape}, uncertainties {uncertainties.shape}")
    risky = np.sort(uncertainties[fails_soon])
    if len(risky) == 0:
        return float("inf")
    allowed_misses = _largest_count_within(target_false_negative_rate, len(risky))
    # at most `allowed_misses` risky states may have u <= theta: theta just below the next risky value
    return float(np.nextafter(risky[allowed_misses], risky.dtype.type(-np.inf)))


def false_negative_rate(uncertainties: np.ndarray, fails_soon: np.ndarray, threshold: float) -> float:
    """Share of soon-failing states in which the robot would not have asked (``u(s) <= threshold``)."""
    uncertainties, fails_soon = np.asarray(uncertainties), np.asarray(fails_soon, dtype=bool)
    risky = uncertainties[fails_soon]
    return float(np.mean(risky <= threshold)) if len(risky) else float("nan")
