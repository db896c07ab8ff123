"""
Plots of a RECAP run (failure points, one episode's request signals), and of the study (learning curves, human
effort, request timing) from its run records.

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


def plot_saved_failure_points(
    model_path: str | pathlib.Path, buffer_path: str | pathlib.Path, output: str | pathlib.Path, n_episodes: int = 4
) -> pathlib.Path:
    """:func:`plot_failure_points` for a saved RECAP model and its saved episodes, scored by that model's values."""
    from sb3_recap.recap import RECAP  # the plotting helpers above need no torch

    model = RECAP.load(model_path, device="cpu")
    buffer = EpisodeBuffer.load(buffer_path)
    _, _, member_values = model.values(buffer.observations)
    return plot_failure_points(buffer, member_values, output, n_episodes, model.failure_point_smoothing)


def _save(figure: plt.Figure, output: str | pathlib.Path) -> pathlib.Path:
    output = pathlib.Path(output)
    output.parent.mkdir(parents=True, exist_ok=True)
    figure.tight_layout()
    figure.savefig(output, dpi=110)
    plt.close(figure)
    return output


def plot_learning_curves(groups: dict[str, list[dict]], output: str | pathlib.Path, x: str = "env") -> pathlib.Path:
    """
    Success rate (no human) against env steps (``x="env"``) or human steps (``x="human"``): the mean over seeds of
    each evaluation, the band between the worst and best seed; a single evaluation (BC) is a marker.

    :param groups: run records by method name (``record["curve"]`` rows: env steps, human steps, attention, success).
    """
    column = {"env": 0, "human": 1}[x]
    figure, axis = plt.subplots(figsize=(9, 4))
    colors = plt.get_cmap("tab20").colors  # more methods than the default cycle's 10 colours
    for index, (name, records) in enumerate(groups.items()):
        color = colors[(2 * index) % 20 + (index // 10) % 2]  # the dark shades first, then the light ones
        length = min(len(record["curve"]) for record in records)
        if length == 0:
            continue
        curves = np.array([record["curve"][:length] for record in records], dtype=np.float64)
        steps, success = curves[:, :, column].mean(axis=0), curves[:, :, 3]
        if length == 1:
            axis.scatter(steps, success.mean(axis=0), label=name, color=color, zorder=3)
            continue
        style = "--" if "noise" in name else "-"  # a variant's human, not its algorithm
        axis.plot(steps, success.mean(axis=0), label=name, color=color, linestyle=style)
        axis.fill_between(steps, success.min(axis=0), success.max(axis=0), color=color, alpha=0.1)
    axis.set_xlabel({"env": "env steps (demonstrations and human steps included)", "human": "human (expert) steps"}[x])
    axis.set_ylabel("success rate (no human)")
    axis.set_ylim(-0.02, 1.02)
    axis.grid(alpha=0.3)
    axis.legend(fontsize=7, loc="center left", bbox_to_anchor=(1.01, 0.5))
    return _save(figure, output)


def plot_human_effort(groups: dict[str, list[dict]], output: str | pathlib.Path) -> pathlib.Path:
    """Human steps (demonstrations, corrections) and attended steps per method: mean over seeds, seeds as dots."""
    keys = (
        ("demonstration_steps", "demonstration steps"),
        ("expert_steps", "correction steps"),
        ("attention_steps", "attended steps"),
    )
    names = list(groups)
    figure, axis = plt.subplots(figsize=(7, 3.6))
    width = 0.8 / len(keys)
    for offset, (key, label) in enumerate(keys):
        values = [[record["effort"][key] for record in groups[name]] for name in names]
        positions = np.arange(len(names)) + (offset - 1) * width
        axis.bar(positions, [np.mean(v) for v in values], width, label=label)
        for position, seeds in zip(positions, values, strict=True):
            axis.scatter([position] * len(seeds), seeds, s=8, color="black", zorder=3)
    axis.set_xticks(np.arange(len(names)), names, fontsize=8)
    axis.set_ylabel("steps per run")
    axis.legend(fontsize=8)
    axis.grid(axis="y", alpha=0.3)
    return _save(figure, output)


def plot_takeover_timing(groups: dict[str, list[dict]], output: str | pathlib.Path) -> pathlib.Path:
    """
    Per robot episode: the step of the first help request against the step a passive human would first have taken
    over (judged unseen on the same episode), and the share of episodes where only one of them happened.
    """
    figure, (scatter, bars) = plt.subplots(1, 2, figsize=(9, 3.8), gridspec_kw={"width_ratios": [1.3, 1]})
    categories = ("both", "request only", "passive only", "neither")
    width = 0.8 / max(len(groups), 1)
    for offset, (name, records) in enumerate(groups.items()):
        rows = np.array([row for record in records for row in record["takeover_timing"]], dtype=np.float64).reshape(-1, 4)
        request, passive = rows[:, 1] >= 0, rows[:, 2] >= 0
        both = request & passive
        scatter.scatter(rows[both, 2], rows[both, 1], s=6, alpha=0.4, label=name)
        masks = (both, request & ~passive, ~request & passive, ~request & ~passive)
        shares = [np.mean(mask) if len(rows) else 0.0 for mask in masks]
        bars.bar(np.arange(len(categories)) + offset * width, shares, width, label=name)
    limit = 100
    scatter.plot([0, limit], [0, limit], color="gray", linestyle="--", linewidth=1, label="same step")
    scatter.set_xlabel("passive human's first takeover step")
    scatter.set_ylabel("first help request step")
    scatter.legend(fontsize=7)
    bars.set_xticks(np.arange(len(categories)) + width * (len(groups) - 1) / 2, categories, fontsize=8)
    bars.set_ylabel("share of robot episodes")
    bars.legend(fontsize=7)
    return _save(figure, output)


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
    return _save(figure, output)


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
