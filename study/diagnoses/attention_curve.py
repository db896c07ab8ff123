"""
Attention against success over the request rate (theta), from tuning_runs.py records: per rate, the mean success,
the attended steps, and the paired difference from the passive twin (same seeds, same evaluation episodes) with a
95% bootstrap interval, how many times less attention the requests took, and how early they came (per seed: the
share of episodes where the request came before the watching human, and the median lead; then the mean over seeds).

    python -m benchmarks.tuning_runs --name RECAP+both --key target_request_rate \
        --values 0.005 0.01 0.02 0.04 0.08 --seeds 0 1 2 3 4 -f logs/attention_curve
    python -m benchmarks.tuning_runs --config recap_fpd.yml --name RECAP+FPD --key target_request_rate \
        --values 0.02 --seeds 0 1 2 3 4 -f logs/attention_curve        # the passive twin (the rate is unused)
    python -m study.diagnoses.attention_curve logs/attention_curve --passive RECAP_FPD_target_request_rate-0.02

Rows can also be named one by one (``--row NAME=FOLDER``, a folder of ``seed_*/record.json``), restricted to some
seeds (``--seeds``), and compared with one of them (``--against NAME``: paired differences of the success, the
attended steps, the request-first share and the median lead, with 95% bootstrap intervals):

    python -m study.diagnoses.attention_curve --row passive=docs/study_records/main/RECAP_FPD \
        --row novelty=docs/study_records/main/RECAP_both --row progress=docs/study_records_progress/fifth_edition_defaults \
        --passive passive --against novelty --seeds 0 1 2 3 4
"""

from __future__ import annotations

import argparse
import json
import pathlib

import numpy as np

from study.report import paired_difference, request_first_and_lead  # noqa: E402
from study.reporting import key_values


def records(folder: pathlib.Path) -> dict[int, dict]:
    """The run records of one row, by seed."""
    return {record["seed"]: record for record in (json.loads(path.read_text()) for path in folder.glob("seed_*/record.json"))}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("folder", nargs="?", help="tuning_runs.py's -f folder: each folder under FOLDER/tune is a row")
    parser.add_argument(
        "--row", action="append", default=[], metavar="NAME=FOLDER[,FOLDER]", help="one more row (its seeds from each folder)"
    )
    parser.add_argument("--passive", required=True, help="the passive twin's row")
    parser.add_argument("--against", help="also: every row's paired differences from this one")
    parser.add_argument("--seeds", type=int, nargs="+", help="only these seeds")
    args = parser.parse_args()
    rows = {}
    if args.folder:
        rows = {path.name: records(path) for path in sorted((pathlib.Path(args.folder) / "tune").iterdir()) if path.is_dir()}
    for name, folders in key_values(args.row, "--row", parse=str).items():
        rows[name] = {}
        for folder in folders.split(","):
            found = records(pathlib.Path(folder))
            if not found or set(found) & set(rows[name]):
                parser.error(f"row {name!r}: {folder} has no run records, or a seed another of its folders has")
            rows[name].update(found)
    if args.seeds is not None:
        rows = {name: {seed: row[seed] for seed in args.seeds if seed in row} for name, row in rows.items()}
    for name in filter(None, (args.passive, args.against)):
        if name not in rows:
            parser.error(f"no row named {name!r}; the rows are {sorted(rows)}")
    reference = rows.get(args.against) if args.against else None
    passive = rows.pop(args.passive)
    attention = np.mean([record["effort"]["attention_steps"] for record in passive.values()])
    success = np.mean([record["success"] for record in passive.values()])
    print(f"passive ({args.passive}): success {success:.3f}, {attention:,.0f} attended steps, seeds {sorted(passive)}")
    print(
        "| row | seeds | success | attended steps | success − passive [95% CI] | attention, passive ÷ requests "
        "| request first | median lead |"
    )
    print("|---|---|---|---|---|---|---|---|")
    for name, row in rows.items():
        seeds = sorted(set(row) & set(passive))
        if not seeds:  # none of the seeds asked for
            continue
        first, lead = np.array([request_first_and_lead(row[seed]) for seed in seeds]).T  # per seed, then averaged
        difference = paired_difference([row[seed]["success"] - passive[seed]["success"] for seed in seeds])
        ratio = np.mean(
            [passive[seed]["effort"]["attention_steps"] / row[seed]["effort"]["attention_steps"] for seed in seeds]
        )
        print(
            f"| {name} | {len(seeds)} | {np.mean([row[seed]['success'] for seed in seeds]):.3f} | "
            f"{np.mean([row[seed]['effort']['attention_steps'] for seed in seeds]):,.0f} | "
            f"{difference[0]:+.3f} [{difference[1]:+.3f}, {difference[2]:+.3f}] | {ratio:.1f}× | "
            f"{np.nanmean(first):.2f} | {np.nanmean(lead):+.1f} |"
        )
    if reference is not None:
        print(f"\n| row − {args.against} | seeds | success | attended steps | request first | median lead |")
        print("|---|---|---|---|---|---|")
        for name, row in rows.items():
            if row is reference or not set(row) & set(reference):
                continue
            print(f"| {name} | " + " | ".join(paired_figures(row, reference)) + " |")


def figures(record: dict) -> dict[str, float]:
    """What a row is compared on, for one run."""
    first, lead = request_first_and_lead(record)
    return {"success": record["success"], "attention": record["effort"]["attention_steps"], "first": first, "lead": lead}


def paired_figures(row: dict[int, dict], reference: dict[int, dict]) -> list[str]:
    """The number of common seeds, then each figure's mean paired difference [95% CI] (higher on k of n)."""
    seeds = sorted(set(row) & set(reference))
    ours, theirs = [figures(row[seed]) for seed in seeds], [figures(reference[seed]) for seed in seeds]
    cells = [str(len(seeds))]
    for key, form in (("success", "+.3f"), ("attention", "+,.0f"), ("first", "+.2f"), ("lead", "+.1f")):
        differences = [mine[key] - other[key] for mine, other in zip(ours, theirs, strict=True)]
        mean, low, high = paired_difference(differences)
        higher = sum(difference > 0 for difference in differences)
        cells.append(f"{mean:{form}} [{low:{form}}, {high:{form}}] ({higher}/{len(seeds)} higher)")
    return cells


if __name__ == "__main__":
    main()
