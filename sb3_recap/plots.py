"""
Plots of a RECAP run.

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

from sb3_recap.buffers import EpisodeBuffer  # noqa: E402
from sb3_recap.labeling import failure_points  # noqa: E402
from sb3_recap.metrics import closest_approach_steps, distances_before  # noqa: E402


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

    from sb3_recap.recap import RECAP  # the plotting helpers above need no torch

    model_path, buffer_path = _resolve(pathlib.Path(args.path), args.model, args.buffer)
    model = RECAP.load(model_path)
    buffer = EpisodeBuffer.load(buffer_path)
    _, _, member_values = model.values(buffer.observations)
    output = plot_failure_points(buffer, member_values, args.output, args.episodes, model.failure_point_smoothing)
    print(f"wrote {output}")


if __name__ == "__main__":
    main()
