"""
The study's interval estimates, with rliable (Agarwal et al. 2021, "Deep RL at the Edge of the Statistical
Precipice", https://arxiv.org/abs/2108.13264): IQM and mean with 95% stratified bootstrap intervals over the seeds,
probabilities of improvement with their intervals, and performance profiles. One task (RecapReach-v0): a method's
scores are its seeds' figures, an (n_seeds, 1) matrix as rliable wants.
"""

from __future__ import annotations

import contextlib
import pathlib
from collections.abc import Iterator
from typing import Any

import matplotlib

matplotlib.use("Agg")  # headless: files only
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.lines import Line2D  # noqa: E402

from sb3_recap.plots import save_figure  # noqa: E402

# 95% percentile intervals of stratified bootstrap resamples, as rliable computes them; 2,000 resamples (rliable's
# default is 50,000) keep a whole report's estimates to seconds; against 20,000 they moved the fourth edition's
# success intervals by 0.002 at most
CONFIDENCE = 0.95
REPETITIONS = 2_000
SEED = 0
# (method, peer, the figure compared, higher is better): the claims of the study
CLAIMS = (
    ("RECAP+FPD", "RECAP", "success", True),
    ("RECAP+both", "RECAP+AIR", "success", True),
    ("RECAP+AIR", "RECAP", "success", True),
    ("RECAP+AIR", "RECAP", "attention_steps", False),
    ("RECAP+both", "HG-DAgger", "success", True),
    ("RECAP+both", "HG-DAgger", "successes_per_1000_steps", True),
    ("RECAP+both", "SACfD (step-count reward)", "success", True),
)


@contextlib.contextmanager
def seeded_numpy(seed: int) -> Iterator[None]:
    """
    numpy's global generator seeded for the block, then put back: rliable 1.2's stratified bootstrap draws its
    resamples with ``np.random.choice`` whatever ``random_state`` it is given, so this is what makes a cell
    reproducible.
    """
    state = np.random.get_state()
    np.random.seed(seed)
    try:
        yield
    finally:
        np.random.set_state(state)


def figure(record: dict[str, Any], name: str) -> float | None:
    """One run's figure by name: success, successes per 1,000 steps or attended steps (None if not recorded)."""
    if name == "success":
        return record.get("success")
    if name == "successes_per_1000_steps":
        return (record.get("throughput") or {}).get(name)
    if name == "attention_steps":
        return (record.get("effort") or {}).get(name)
    raise ValueError(f"unknown figure {name!r}; known: success, successes_per_1000_steps, attention_steps")


def score_matrix(records: list[dict[str, Any]], name: str) -> np.ndarray:
    """The seeds' figures as rliable's (n_runs, n_tasks) matrix, runs without the figure left out."""
    values = [value for value in (figure(record, name) for record in records) if value is not None]
    return np.asarray(values, dtype=np.float64).reshape(-1, 1)


def scored_rows(groups: dict[str, list[dict[str, Any]]], name: str) -> dict[str, np.ndarray]:
    """Each row's score matrix of ``name``, for the rows with at least two runs (a bootstrap needs two)."""
    scores = {method: score_matrix(records, name) for method, records in groups.items()}
    return {method: matrix for method, matrix in scores.items() if len(matrix) >= 2}


def interval_estimates(
    groups: dict[str, list[dict[str, Any]]], name: str, repetitions: int = REPETITIONS, seed: int = SEED
) -> dict[str, dict[str, float]]:
    """
    Per method with at least two runs: IQM and mean of ``name`` over its seeds, each with its 95% stratified
    bootstrap interval (``rliable.library.get_interval_estimates``).

    :return: per method ``{"n", "iqm", "iqm_low", "iqm_high", "mean", "mean_low", "mean_high"}``.
    """
    from rliable import library, metrics

    scores = scored_rows(groups, name)
    if not scores:
        return {}

    def aggregate(matrix: np.ndarray) -> np.ndarray:
        return np.array([metrics.aggregate_iqm(matrix), metrics.aggregate_mean(matrix)])

    estimates = {}
    for method, matrix in scores.items():  # each seeded afresh: a cell does not depend on the other rows
        with seeded_numpy(seed):
            points, intervals = library.get_interval_estimates(
                {method: matrix}, aggregate, reps=repetitions, confidence_interval_size=CONFIDENCE
            )
        point, interval = points[method], intervals[method]
        estimates[method] = {
            "n": len(matrix),
            "iqm": float(point[0]),
            "iqm_low": float(interval[0, 0]),
            "iqm_high": float(interval[1, 0]),
            "mean": float(point[1]),
            "mean_low": float(interval[0, 1]),
            "mean_high": float(interval[1, 1]),
        }
    return estimates


def probability_of_improvement(
    method: list[dict[str, Any]],
    peer: list[dict[str, Any]],
    name: str,
    higher_is_better: bool = True,
    repetitions: int = REPETITIONS,
    seed: int = SEED,
) -> tuple[float, float, float] | None:
    """
    P(a run of ``method`` beats a run of ``peer`` on ``name``), ties counting half (rliable's Mann-Whitney form),
    with its 95% stratified bootstrap interval; None when either side has fewer than two runs.

    :param higher_is_better: False for a cost (attended steps): the figures are negated first.
    :return: ``(point, low, high)``.
    """
    from rliable import library, metrics

    x, y = score_matrix(method, name), score_matrix(peer, name)
    if len(x) < 2 or len(y) < 2:
        return None
    if not higher_is_better:
        x, y = -x, -y
    with seeded_numpy(seed):
        points, intervals = library.get_interval_estimates(
            {"pair": (x, y)}, metrics.probability_of_improvement, reps=repetitions, confidence_interval_size=CONFIDENCE
        )
    interval = np.asarray(intervals["pair"]).ravel()
    return float(np.asarray(points["pair"]).ravel()[0]), float(interval[0]), float(interval[1])


def plot_performance_profiles(
    groups: dict[str, list[dict[str, Any]]],
    output: str | pathlib.Path,
    name: str = "success",
    seed: int = SEED,
    repetitions: int = REPETITIONS,
) -> pathlib.Path:
    """
    rliable's performance profile of ``name``: per threshold tau, the share of a method's runs scoring above tau,
    with 95% bootstrap bands.
    """
    from rliable import library, plot_utils

    scores = scored_rows(groups, name)
    if not scores:
        raise ValueError(f"no method has two runs with {name!r}")
    thresholds = np.linspace(0.0, 1.0, 201)
    with seeded_numpy(seed):
        distributions, bands = library.create_performance_profile(
            scores, thresholds, reps=repetitions, confidence_interval_size=CONFIDENCE
        )
    figure_, axis = plt.subplots(figsize=(7, 4.5))
    colors = dict(zip(scores, plt.rcParams["axes.prop_cycle"].by_key()["color"] * 3, strict=False))
    plot_utils.plot_performance_profiles(
        distributions, thresholds, performance_profile_cis=bands, colors=colors, xlabel=r"success rate $\tau$", ax=axis
    )
    handles = [Line2D([0], [0], color=colors[method]) for method in scores]  # the lines, not their bands
    axis.legend(handles, list(scores), fontsize=7, loc="lower left")
    lowest = min(float(matrix.min()) for matrix in scores.values())
    axis.set_xlim(max(0.0, lowest - 0.05), 1.0)
    return save_figure(figure_, output)
