"""
The rows of metaworld_probe.py as one markdown table: a group per algorithm, mode and parameters, with success, its
length, successes per 1,000 env steps, human steps and wall-clock, and each group's paired difference in success
from a reference group on the seeds both have (mean and 95% bootstrap interval, study.report.paired_difference).

    python -m benchmarks.metaworld_table benchmarks/results/metaworld_demonstrations_only.jsonl \
        --reference "recap bc pretrain_gradient_steps=5000"
"""

from __future__ import annotations

import argparse
import json
import pathlib
from collections import defaultdict

import numpy as np

from study.report import paired_difference  # noqa: E402

HIDDEN_PARAMS = ("n_iterations",)  # what --bc sets: the mode says it
UNBUDGETED_MODES = ("bc", "human")


def group_label(row: dict) -> str:
    """``algo mode steps=N key=value ... human:key=value ...``, each sorted (a row without ``algo`` is RECAP's).

    ``steps`` is the env-step budget of a run that learns; BC's and the human's rows have none (BC's env steps are
    its demonstrations, which its human budget names). A changed human's keywords (``--human-param``) come last.
    """
    params = {key: value for key, value in (row.get("params") or {}).items() if key not in HIDDEN_PARAMS}
    if row["mode"] not in UNBUDGETED_MODES and row.get("steps") is not None:
        params["steps"] = row["steps"]
    settings = " ".join(f"{key}={value}" for key, value in sorted(params.items()))
    human = " ".join(f"human:{key}={value}" for key, value in sorted((row.get("human_params") or {}).items()))
    # a row scored on other than the study's 100 evaluation episodes (metaworld_probe.py --eval-episodes) says so
    scored = f"eval_episodes={row['eval_episodes']}" if "eval_episodes" in row else ""
    return " ".join(part for part in (row.get("algo", "recap"), row["mode"], settings, human, scored) if part)


def table(rows: list[dict], reference: str | None, seeds: set[int] | None = None) -> str:
    """The markdown table of the rows' groups, a task at a time (only ``seeds`` where given); the reference group
    is the one of the same task."""
    groups: dict[tuple[str, str], dict[int, dict]] = defaultdict(dict)
    for row in rows:
        if seeds is None or row["seed"] in seeds:
            groups[(row.get("task", ""), group_label(row))][row["seed"]] = row  # a rerun of a seed replaces it
    labels = {label for _, label in groups}
    if reference is not None and reference not in labels:
        raise SystemExit(f"no group {reference!r}; the groups are {sorted(labels)}")
    lines = [
        "| task | group | seeds | success | success length | successes / 1k steps | human steps | wall (s) "
        "| − reference [95% CI] |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for (task, label), by_seed in sorted(groups.items()):
        runs = list(by_seed.values())

        def mean(key: str, runs: list[dict] = runs) -> float:
            values = [run[key] for run in runs if run.get(key) is not None]
            return float(np.mean(values)) if values else float("nan")

        success = [run["success"] for run in runs]
        difference = "—"
        peer = groups.get((task, reference), {}) if reference is not None else {}
        if label != reference and peer:
            common = sorted(set(by_seed) & set(peer))
            if common:
                low_high = paired_difference([by_seed[s]["success"] - peer[s]["success"] for s in common])
                difference = f"{low_high[0]:+.2f} [{low_high[1]:+.2f}, {low_high[2]:+.2f}] ({len(common)} pairs)"
        lines.append(
            f"| {task} | {label} | {','.join(map(str, sorted(by_seed)))} | {np.mean(success):.2f} ± {np.std(success):.2f} | "
            f"{mean('success_length'):.1f} | {mean('successes_per_1000_steps'):.1f} | {mean('human_steps'):,.0f} | "
            f"{mean('wall'):.0f} | {difference} |"
        )
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("rows", nargs="+", help=".jsonl files of metaworld_probe.py")
    parser.add_argument("--reference", help="the group every other is compared with, by its label")
    parser.add_argument("--seeds", type=int, nargs="*", help="only these seeds")
    args = parser.parse_args(argv)
    rows = [json.loads(line) for path in args.rows for line in pathlib.Path(path).read_text().splitlines() if line]
    print(table(rows, args.reference, None if args.seeds is None else set(args.seeds)))


if __name__ == "__main__":
    main()
