"""The study's plots, from its run records: learning curves, human effort, request timing."""

from __future__ import annotations

import pathlib

import matplotlib

matplotlib.use("Agg")  # headless: files only
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from sb3_recap.plots import save_figure  # noqa: E402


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
    return save_figure(figure, output)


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
    return save_figure(figure, output)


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
    return save_figure(figure, output)
