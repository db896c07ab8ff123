"""
The averaged policy fit (``policy_ema_decay``) on the study seeds, paired: each method's new runs against the same
seeds' fourth-edition runs (the last-iterate fit), and RECAP+both against HG-DAgger within each fit. Differences
are per-seed pairs with scipy's 95% percentile bootstrap (``study.report.paired_difference``). Only seeds both sides
have are paired. Where the new records hold the ablation ``policy_ema_decay=0`` (RECAP+both with the last iterate,
run beside them), RECAP+both is also compared with it: the same machine and library versions.

    python benchmarks/averaged_fit_comparison.py --new docs/study_records_averaged_fit --old docs/study_records_fourth_edition

``--guidance BETA`` adds RECAP+both's averaged models evaluated with guidance BETA at inference (the records'
``guidance_success``, same models and episodes) against the same models at 1 and against HG-DAgger (averaged).
"""

from __future__ import annotations

import argparse
import pathlib
import sys

import numpy as np

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[1]))  # the study is in the checkout, not installed
from study.report import group_records, load_records, paired_difference  # noqa: E402

FIGURES = {
    "success": lambda record: record["success"],
    "success length": lambda record: record["throughput"]["mean_success_length"],
    "successes / 1k steps": lambda record: record["throughput"]["successes_per_1000_steps"],
    "human steps": lambda record: record["effort"]["human_steps"],
}


def finished_records(folder: str) -> list[dict]:
    """
    The folder's records of runs that trained their whole budget. An interrupted ``train.py`` leaves a record of part
    of it. The runner's ``wall_seconds`` marks a finished run, but a record whose ``env_steps`` reached the budget is
    finished too: its runner was stopped after ``train.py`` wrote it (HG-DAgger seed 5 of the averaged fit).
    """
    records = load_records(folder)
    return [record for record in records if "wall_seconds" in record or record["env_steps"] >= record["budget"]]


def by_seed(records: list[dict]) -> dict[int, dict]:
    return {record["seed"]: record for record in records}


def guided(records: dict[int, dict], beta: float) -> dict[int, dict]:
    """The records as if their model had acted with guidance ``beta``: its success and throughput with that beta."""
    key, views = str(beta), {}
    for seed, record in records.items():
        if key in record.get("guidance_success", {}):
            throughput = record.get("guidance_throughput", {}).get(key)
            view = {**record, "success": record["guidance_success"][key]}
            # older records lack the guided throughput: a NaN drops those figures from the comparison, not the seed
            nan = {"mean_success_length": float("nan"), "successes_per_1000_steps": float("nan")}
            views[seed] = {**view, "throughput": throughput or nan}
    return views


def comparison(left: dict[int, dict], right: dict[int, dict], left_name: str, right_name: str) -> list[str]:
    """
    Markdown rows: each figure's paired difference left - right over the seeds both have where both sides have
    the figure (older records lack the guided throughput, and a run with no success has no success length).
    """
    rows = []
    for figure, read in FIGURES.items():
        seeds = [seed for seed in sorted(set(left) & set(right)) if np.isfinite(read(left[seed]) - read(right[seed]))]
        if not seeds:
            continue
        differences = [read(left[seed]) - read(right[seed]) for seed in seeds]
        mean, low, high = paired_difference(differences)
        wins = sum(difference > 0 for difference in differences)
        rows.append(
            f"| {left_name} − {right_name} | {figure} | {len(seeds)} ({', '.join(map(str, seeds))}) | "
            f"{np.mean([read(left[seed]) for seed in seeds]):.3g} vs {np.mean([read(right[seed]) for seed in seeds]):.3g} | "
            f"{mean:+.3g} [{low:+.3g}, {high:+.3g}] | {wins} of {len(seeds)} |"
        )
    return rows


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--new", required=True, help="records of the runs with the averaged fit")
    parser.add_argument("--old", required=True, help="the fourth edition's records (the last-iterate fit)")
    parser.add_argument("--methods", nargs="+", default=["RECAP+both", "HG-DAgger"])
    parser.add_argument("--guidance", type=float, help="also RECAP+both's averaged models acting with this beta")
    parser.add_argument("--seeds", type=int, nargs="+", help="only these seeds (default: every seed both sides have)")
    args = parser.parse_args(argv)
    kept_new, kept_old = (
        [record for record in finished_records(folder) if not args.seeds or record["seed"] in args.seeds]
        for folder in (args.new, args.old)
    )
    new, old = group_records(kept_new, "main"), group_records(kept_old, "main")
    print("| comparison | figure | seeds | means | paired difference [95% CI] | seeds with difference > 0 |")
    print("|---|---|---|---|---|---|")
    rows = []
    if all(method in new for method in args.methods[:2]):
        first, second = args.methods[:2]
        rows += comparison(by_seed(new[first]), by_seed(new[second]), f"{first} (averaged)", f"{second} (averaged)")
        # the last-iterate pair on the same seeds as the averaged one, so that both rows see the same episodes
        paired = set(by_seed(new[first])) & set(by_seed(new[second]))
        old_first = {seed: record for seed, record in by_seed(old.get(first, [])).items() if seed in paired}
        old_second = {seed: record for seed, record in by_seed(old.get(second, [])).items() if seed in paired}
        rows += comparison(old_first, old_second, f"{first} (last iterate)", f"{second} (last iterate)")
        # each algorithm with the fit it ships with: RECAP's last iterate against HG-DAgger's average
        rows += comparison(old_first, by_seed(new[second]), f"{first} (last iterate)", f"{second} (averaged)")
        if args.guidance is not None:
            beta = f"{first} (averaged, guidance {args.guidance:g})"
            rows += comparison(guided(by_seed(new[first]), args.guidance), by_seed(new[first]), beta, "guidance 1")
            rows += comparison(guided(by_seed(new[first]), args.guidance), by_seed(new[second]), beta, f"{second} (averaged)")
            rows += comparison(
                guided(by_seed(new[first]), args.guidance), by_seed(old[first]), beta, f"{first} (last iterate)"
            )
    for method in args.methods:
        if method in new and method in old:
            rows += comparison(by_seed(new[method]), by_seed(old[method]), f"{method} averaged", "last iterate")
    # the same machine and code: RECAP+both against its own ablation with the last iterate
    same_machine = group_records(kept_new, "ablation").get("policy_ema_decay=0")
    if same_machine and "RECAP+both" in new:
        rows += comparison(by_seed(new["RECAP+both"]), by_seed(same_machine), "RECAP+both averaged", "policy_ema_decay=0")
    print("\n".join(rows))


if __name__ == "__main__":
    main()
