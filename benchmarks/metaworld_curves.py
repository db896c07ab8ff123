"""
Success against env steps and against human steps for one Meta-World task, from metaworld_probe.py's rows: one
figure with two panels. Rows with a learning curve (``--curve-every``) draw it against env steps; every group's final
success is a point at its env steps and at its human steps, with a 95% bootstrap interval over its seeds.

    python -m benchmarks.metaworld_curves benchmarks/results/metaworld_push_budget.jsonl --task push-v3 \
        --name "recap none ... unlikely_human_share=0.1=RECAP from BC, 60k" -o docs/images/metaworld_push_curves.png

``--name LABEL=NAME`` keeps only the named groups (labels as metaworld_table.py prints them) under short names.
"""

from __future__ import annotations

import argparse
import json
import pathlib
from collections import defaultdict

import numpy as np

from benchmarks.metaworld_table import group_label
from study.report import paired_difference


def grouped(rows: list[dict], task: str, names: dict[str, str] | None) -> dict[str, list[dict]]:
    """The task's rows by group, under their short names where ``names`` is given (then only those groups)."""
    groups: dict[str, dict[int, dict]] = defaultdict(dict)
    for row in rows:
        label = group_label(row)
        if row["task"] == task and (names is None or label in names):
            groups[label if names is None else names[label]][row["seed"]] = row  # a rerun of a seed replaces it
    return {name: list(by_seed.values()) for name, by_seed in groups.items()}


def mean_curve(runs: list[dict]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Env steps, mean success and its 95% interval's half-widths (low, high stacked) over the runs with a curve."""
    by_step: dict[int, list[float]] = defaultdict(list)
    for run in runs:
        for point in run.get("curve", []):
            by_step[int(point["steps"])].append(float(point["success"]))
    steps = np.array(sorted(by_step))
    figures = np.array([paired_difference(by_step[step]) for step in steps]).reshape(-1, 3)
    return steps, figures[:, 0], np.nan_to_num(np.abs(figures[:, 1:].T - figures[:, 0]))


def figure(groups: dict[str, list[dict]], task: str, path: pathlib.Path) -> None:
    """Draw both panels and save them to ``path``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (by_env, by_human) = plt.subplots(1, 2, figsize=(11, 4.2), sharey=True)
    for index, (name, runs) in enumerate(sorted(groups.items())):
        color = f"C{index % 10}"
        success, low, high = paired_difference([run["success"] for run in runs])
        error = np.nan_to_num([[success - low], [high - success]])  # one seed: no interval
        if any("curve" in run for run in runs):
            steps, mean, interval = mean_curve(runs)
            by_env.plot(steps, mean, color=color, alpha=0.6, linestyle="--")
            by_env.fill_between(steps, mean - interval[0], mean + interval[1], color=color, alpha=0.12)
        env_steps = float(np.mean([run["steps"] for run in runs]))
        human_steps = float(np.mean([run["human_steps"] for run in runs]))
        label = f"{name} ({len(runs)} seeds)"
        by_env.errorbar([env_steps], [success], yerr=error, fmt="o", color=color, capsize=3, label=label)
        by_human.errorbar([human_steps], [success], yerr=error, fmt="o", color=color, capsize=3)
    by_env.set(xlabel="env steps (demonstrations included)", ylabel="success (evaluation, no human)", ylim=(0, 1.02))
    by_human.set(xlabel="human steps (demonstrations included)")
    by_human.set_xscale("log")
    by_env.legend(fontsize=7, loc="lower right")
    fig.suptitle(f"{task}: success against env steps and against human steps (dashed: curves on 20 episodes a point)")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("rows", nargs="+", help=".jsonl files of metaworld_probe.py")
    parser.add_argument("--task", required=True, help="the Meta-World task, such as push-v3")
    parser.add_argument("--name", action="append", default=[], help="LABEL=NAME: keep this group, under this name")
    parser.add_argument("-o", "--output", required=True, help="the figure (.png)")
    args = parser.parse_args(argv)
    names = None
    if args.name:
        if any("=" not in entry for entry in args.name):
            parser.error("--name takes LABEL=NAME, with the group's label as metaworld_table.py prints it")
        names = dict(entry.rsplit("=", 1) for entry in args.name)
    rows = [json.loads(line) for path in args.rows for line in pathlib.Path(path).read_text().splitlines() if line]
    groups = grouped(rows, args.task, names)
    if not groups:
        parser.error(f"no rows of task {args.task!r} (in the groups named); the tasks are {sorted({r['task'] for r in rows})}")
    if names is not None and set(names.values()) - set(groups):
        parser.error(f"no rows for {sorted(set(names.values()) - set(groups))}")
    figure(groups, args.task, pathlib.Path(args.output))
    print(f"wrote {args.output}: {len(groups)} groups")


if __name__ == "__main__":
    main()
