"""
Plots of a RECAP run: the value and failure points of failed episodes, one episode's request signals.

    python -m sb3_recap.plots failure-points MODEL_OR_BUFFER [-o failure_points.png] [--episodes 4]

``MODEL_OR_BUFFER`` is a saved model (``.zip``, its episodes read from ``--buffer`` or ``<name>_episodes.npz``
beside it) or an episode buffer (``.npz``, its model read from ``--model`` or ``<name without _episodes>.zip``).
"""

from __future__ import annotations

import argparse
import pathlib

import matplotlib

matplotlib.use("Agg")  # headless: files only
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from sb3_recap.common.buffers import EpisodeBuffer  # noqa: E402
from sb3_recap.recap.labeling import failure_points  # noqa: E402
from sb3_recap.recap.metrics import closest_approach_steps, distances_before  # noqa: E402


def _resolve(path: pathlib.Path, model: str | None, buffer: str | None) -> tuple[pathlib.Path, pathlib.Path]:
    if path.suffix == ".zip":
        model_path = path
        buffer_path = pathlib.Path(buffer) if buffer else path.with_name(path.stem + "_episodes.npz")
    elif path.suffix == ".npz":
        buffer_path = path
        model_path = pathlib.Path(model) if model else path.with_name(path.stem.removesuffix("_episodes") + ".zip")
    else:
        raise ValueError(f"{path} is neither a saved model (.zip) nor an episode buffer (.npz)")
    for needed in (model_path, buffer_path):
        if not needed.exists():
            raise FileNotFoundError(f"{needed} not found (a failure-point plot needs both the model and its episodes)")
    return model_path, buffer_path


def pick_failed_episodes(buffer: EpisodeBuffer, n_episodes: int) -> np.ndarray:
    """Failed episodes with oracle distances, those whose distance first falls and then rises first."""
    before = distances_before(buffer)
    closest = closest_approach_steps(buffer)
    candidates, turned = [], []
    for index in np.flatnonzero(~buffer.successes):
        start, length = buffer.episode_starts[index], buffer.episode_lengths[index]
        distance = before[start : start + length]
        if not np.all(np.isfinite(distance)) or length < 3:
            continue
        candidates.append(index)
        turned.append(0 < closest[index] < length - 1 and distance[-1] - distance[closest[index]] > 0.05)
    order = np.argsort(~np.array(turned, dtype=bool), kind="stable")
    return np.array(candidates, dtype=np.int64)[order][:n_episodes]


def plot_failure_points(
    buffer: EpisodeBuffer,
    member_values: np.ndarray,
    output: str | pathlib.Path,
    n_episodes: int = 4,
    smoothing: int | None = None,
) -> pathlib.Path:
    """
    Value curve (ensemble mean and spread), oracle distance, detected K and true K* for a few failed episodes.

    :param buffer: the episodes.
    :param member_values: per-member values of every stored step, shape (M, n_steps).
    :param output: PNG path.
    :param n_episodes: how many failed episodes to draw.
    :param smoothing: the ``failure_point_smoothing`` used to take K.
    """
    episodes = pick_failed_episodes(buffer, n_episodes)
    if len(episodes) == 0:
        raise ValueError("the buffer holds no failed episode with oracle distances to plot")
    mean, spread = member_values.mean(axis=0), member_values.std(axis=0)
    k = failure_points(mean, buffer.episode_starts, buffer.episode_lengths, smoothing)
    k_star = closest_approach_steps(buffer)
    before = distances_before(buffer)
    figure, axes = plt.subplots(len(episodes), 1, figsize=(7, 2.4 * len(episodes)), squeeze=False, sharex=False)
    for axis, index in zip(axes[:, 0], episodes, strict=True):
        start, length = buffer.episode_starts[index], buffer.episode_lengths[index]
        steps = np.arange(length)
        episode = slice(start, start + length)
        axis.plot(steps, mean[episode], color="tab:blue", label="value (ensemble mean)")
        axis.fill_between(steps, (mean - spread)[episode], (mean + spread)[episode], color="tab:blue", alpha=0.2)
        axis.set_ylabel("value")
        twin = axis.twinx()
        twin.plot(steps, before[episode], color="tab:gray", linestyle="--", label="distance to target (oracle)")
        twin.set_ylabel("distance [m]")
        axis.axvline(k[index], color="tab:red", label=f"K = {k[index]} (argmax value)")
        axis.axvline(k_star[index], color="tab:green", linestyle=":", label=f"K* = {k_star[index]} (closest approach)")
        expert = np.flatnonzero(buffer.interventions[episode])
        if len(expert):
            axis.scatter(expert, mean[episode][expert], s=6, color="tab:orange", label="expert steps", zorder=3)
        handles = axis.get_legend_handles_labels()[0] + twin.get_legend_handles_labels()[0]
        axis.legend(handles=handles, fontsize=7, loc="lower left")
        axis.set_title(f"failed episode {index} (iteration {buffer.iterations[index]})", fontsize=9)
    axes[-1, 0].set_xlabel("step")
    figure.tight_layout()
    output = pathlib.Path(output)
    output.parent.mkdir(parents=True, exist_ok=True)
    figure.savefig(output, dpi=110)
    plt.close(figure)
    return output


def plot_saved_failure_points(
    model_path: str | pathlib.Path, buffer_path: str | pathlib.Path, output: str | pathlib.Path, n_episodes: int = 4
) -> pathlib.Path:
    """:func:`plot_failure_points` for a saved RECAP model and its saved episodes, scored by that model's values."""
    from sb3_recap.recap import RECAP  # the plotting helpers above need no torch

    model = RECAP.load(model_path, device="cpu")
    buffer = EpisodeBuffer.load(buffer_path)
    _, _, member_values = model.values(buffer.observations)
    return plot_failure_points(buffer, member_values, output, n_episodes, model.failure_point_smoothing)


def save_figure(figure: plt.Figure, output: str | pathlib.Path) -> pathlib.Path:
    """Write ``figure`` as a PNG (its folder made if missing) and close it."""
    output = pathlib.Path(output)
    output.parent.mkdir(parents=True, exist_ok=True)
    figure.tight_layout()
    figure.savefig(output, dpi=110)
    plt.close(figure)
    return output


def first_crossing(scores: np.ndarray, threshold: float) -> int:
    """The first step whose score exceeds ``threshold`` (where a request on that signal fires), or -1."""
    above = np.flatnonzero(np.asarray(scores) > threshold)
    return int(above[0]) if len(above) else -1


def plot_request_timeline(
    distances: np.ndarray,
    signals: dict[str, tuple[np.ndarray, float]],
    output: str | pathlib.Path,
    passive_step: int = -1,
    success_distance: float | None = None,
    outcome: str = "failure",
) -> pathlib.Path:
    """
    One episode as the request signals saw it: the distance to the target, then each signal with its threshold,
    the step it would first have asked, the step a watching human would first have taken over, and the end.

    :param distances: per step, shape (T,).
    :param signals: per signal name, its per-step scores, shape (T,), and its threshold.
    :param output: the PNG to write.
    :param passive_step: the passive human's first takeover step, -1 if none.
    :param success_distance: drawn as a line on the distance panel, if given.
    :param outcome: the label of the episode's last step.
    """
    distances = np.asarray(distances, dtype=np.float64)
    for name, (scores, _) in signals.items():
        if np.shape(scores) != distances.shape:
            shapes = f"signal {name!r} has shape {np.shape(scores)}, the distances {distances.shape}"
            raise ValueError(f"{shapes}: one score a step")
    figure, axes = plt.subplots(1 + len(signals), 1, figsize=(7, 2.2 * (1 + len(signals))), sharex=True)
    steps = np.arange(len(distances))
    axes[0].plot(steps, distances, color="black")
    if success_distance is not None:
        axes[0].axhline(success_distance, color="green", linestyle=":", label="success distance")
    axes[0].set_ylabel("distance (m)")
    for axis, (name, (scores, threshold)) in zip(axes[1:], signals.items(), strict=True):
        axis.plot(steps, scores, color="tab:blue")
        axis.axhline(threshold, color="tab:blue", linestyle="--", label=f"θ = {threshold:.3g}")
        crossing = first_crossing(scores, threshold)
        if crossing >= 0:
            axis.axvline(crossing, color="tab:orange", label=f"would ask (step {crossing})")
        axis.set_ylabel(name)
    for axis in axes:
        if passive_step >= 0:
            axis.axvline(passive_step, color="tab:red", linestyle="-.", label=f"watching human steps in ({passive_step})")
        axis.axvline(len(distances) - 1, color="gray", linestyle=":", label=f"{outcome} ({len(distances) - 1})")
        axis.legend(fontsize=7, loc="upper left")
    axes[-1].set_xlabel("step")
    return save_figure(figure, output)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(prog="python -m sb3_recap.plots", description=__doc__)
    commands = parser.add_subparsers(dest="command", required=True)
    failure = commands.add_parser("failure-points", help="value curves, K and K* of failed episodes")
    failure.add_argument("path", help="saved model (.zip) or episode buffer (.npz)")
    failure.add_argument("-o", "--output", default="failure_points.png")
    failure.add_argument("--episodes", type=int, default=4)
    failure.add_argument("--model", help="model zip, when PATH is a buffer")
    failure.add_argument("--buffer", help="episode buffer, when PATH is a model")
    args = parser.parse_args(argv)

    model_path, buffer_path = _resolve(pathlib.Path(args.path), args.model, args.buffer)
    output = plot_saved_failure_points(model_path, buffer_path, args.output, args.episodes)
    print(f"wrote {output}")


if __name__ == "__main__":
    main()
