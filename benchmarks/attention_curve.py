"""
Attention against success over the request rate (theta), from tuning_runs.py records: per rate, the mean success,
the attended steps, and the paired difference from the passive twin (same seeds, same evaluation episodes) with a
95% bootstrap interval, how many times less attention the requests took, and how early they came (per seed: the
share of episodes where the request came before the watching human, and the median lead; then the mean over seeds).

    python benchmarks/tuning_runs.py --name RECAP+both --key target_request_rate \
        --values 0.005 0.01 0.02 0.04 0.08 --seeds 0 1 2 3 4 -f logs/attention_curve
    python benchmarks/tuning_runs.py --config recap_fpd.yml --name RECAP+FPD --key target_request_rate \
        --values 0.02 --seeds 0 1 2 3 4 -f logs/attention_curve        # the passive twin (the rate is unused)
    python benchmarks/attention_curve.py logs/attention_curve --passive RECAP_FPD_target_request_rate-0.02
"""

from __future__ import annotations

import argparse
import json
import pathlib
import sys

import numpy as np

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[1]))  # the study is in the checkout, not installed
from study.report import paired_difference, request_first_and_lead  # noqa: E402


def records(folder: pathlib.Path) -> dict[int, dict]:
    """The run records of one row, by seed."""
    return {record["seed"]: record for record in (json.loads(path.read_text()) for path in folder.glob("seed_*/record.json"))}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("folder", help="tuning_runs.py's -f folder")
    parser.add_argument("--passive", required=True, help="the passive twin's row folder name under FOLDER/tune")
    args = parser.parse_args()
    rows = {path.name: records(path) for path in sorted((pathlib.Path(args.folder) / "tune").iterdir()) if path.is_dir()}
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


if __name__ == "__main__":
    main()
