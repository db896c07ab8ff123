"""
The refits of ``offline_refit.py`` as one table: per labelling and fit length, its success on each seed, and its
difference from a peer fit of the same buffers, paired over the seeds both have, with a 95% bootstrap interval.

    python -m benchmarks.refit_table benchmarks/results/metaworld_refit_tight.jsonl --peer hg_dagger@5000

A fit is ``LABELS@GRADIENT_STEPS``, as the rows name them (``recap human x4@26000``, say).
"""

from __future__ import annotations

import argparse
import json
import pathlib
from collections import defaultdict

import numpy as np

from study.report import paired_difference


def fits(rows: list[dict], runs: str | None = None) -> dict[str, dict[int, float]]:
    """Success by fit (``labels@gradient_steps``), then by seed; a later row of the same fit and seed replaces one.

    :param runs: keep only the rows whose run folder's path contains this (one family of saved runs).
    """
    by_fit: dict[str, dict[int, float]] = defaultdict(dict)
    for row in rows:
        if runs is None or runs in row["run"]:
            by_fit[f"{row['labels']}@{row['gradient_steps']}"][row["seed"]] = row["success_rate"]
    return dict(by_fit)


def table(by_fit: dict[str, dict[int, float]], peer: str) -> str:
    """One line per fit: seeds, mean success, each seed's, and the paired difference from ``peer``."""
    if peer not in by_fit:
        raise ValueError(f"the peer fit {peer!r} is not among the rows' fits: {', '.join(sorted(by_fit))}")
    lines = ["| fit | seeds | success | per seed | − " + peer + ", paired [95% CI] |", "|---|---|---|---|---|"]
    for name, by_seed in sorted(by_fit.items()):
        seeds = sorted(by_seed)
        common = [seed for seed in seeds if seed in by_fit[peer]]
        if name == peer or not common:
            difference = "—"
        else:
            mean, low, high = paired_difference([by_seed[seed] - by_fit[peer][seed] for seed in common])
            interval = f" [{low:+.2f}, {high:+.2f}]" if np.isfinite(low) else ""
            difference = f"{mean:+.2f}{interval} ({len(common)} pair{'s' if len(common) > 1 else ''})"
        per_seed = ", ".join(f"{by_seed[seed]:.2f}" for seed in seeds)
        seed_list = ",".join(map(str, seeds))
        lines.append(f"| {name} | {seed_list} | {np.mean(list(by_seed.values())):.2f} | {per_seed} | {difference} |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("rows", help="a .jsonl file of offline_refit.py --output")
    parser.add_argument("--peer", required=True, help="the fit every other is paired with, LABELS@GRADIENT_STEPS")
    parser.add_argument("--runs", help="only the rows whose run folder contains this")
    args = parser.parse_args(argv)
    rows = [json.loads(line) for line in pathlib.Path(args.rows).read_text().splitlines() if line.strip()]
    try:
        print(table(fits(rows, args.runs), args.peer))
    except ValueError as error:
        parser.error(str(error))


if __name__ == "__main__":
    main()
