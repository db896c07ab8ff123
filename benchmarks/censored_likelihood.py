"""
The censored (Tobit) likelihood of the Gaussian policy against the plain density, online, on tuning seeds: RECAP+both
(zoo_configs/recap.yml) and HG-DAgger (zoo_configs/hg_dagger.yml), each with ``policy_kwargs`` ``censored_likelihood``
False and True, 20k env steps, expert noise 1, success and speed on 100 episodes seeded 10,000 + seed. Runs are the
study's own (:func:`sb3_recap.benchmark.execute`, ``record.json`` per run, resumable).

    python benchmarks/censored_likelihood.py -f logs/tune_censor --seeds 1000 1001
"""

from __future__ import annotations

import argparse
import concurrent.futures
import json
import pathlib

import numpy as np

from sb3_recap import benchmark

PEERS = {"RECAP+both": ("recap", "recap.yml"), "HG-DAgger": ("hg_dagger", "hg_dagger.yml")}


def runs(seeds: tuple[int, ...]) -> list[benchmark.Run]:
    """One run per peer, likelihood and seed."""
    found = []
    for censored in (False, True):
        for name, (algo, config) in PEERS.items():
            method = benchmark.Method(algo, config, (("policy_kwargs", {"censored_likelihood": censored}),))
            found += [benchmark.Run(f"{name} censored={censored}", method, seed, "tune") for seed in seeds]
    return found


def table(folder: pathlib.Path) -> str:
    """A markdown table of the finished runs: success and mean success length per seed, and their means."""
    rows: dict[str, list[dict]] = {}
    for path in sorted(folder.glob("tune/*/seed_*/record.json")):
        record = json.loads(path.read_text())
        rows.setdefault(record["name"], []).append(record)
    lines = ["| run | seeds | success | mean success length | per seed (success, length) |", "|---|---|---|---|---|"]
    for name, records in sorted(rows.items()):
        success = np.mean([record["success"] for record in records])
        length = np.mean([record["throughput"]["mean_success_length"] for record in records])
        per_seed = ", ".join(
            f"{record['seed']}: {record['success']:.2f}, {record['throughput']['mean_success_length']:.1f}"
            for record in records
        )
        lines.append(f"| {name} | {len(records)} | {success:.3f} | {length:.1f} | {per_seed} |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("-f", "--folder", default="logs/tune_censor")
    parser.add_argument("--seeds", type=int, nargs="+", default=[1000, 1001], help="tuning seeds, never the study's")
    parser.add_argument("--jobs", type=int, default=2)
    args = parser.parse_args(argv)
    folder = pathlib.Path(args.folder)
    settings = benchmark.Settings(20_000, tuple(args.seeds), (), eval_freq=20_000, n_eval_episodes=5, ablations=())
    with concurrent.futures.ThreadPoolExecutor(args.jobs) as pool:
        futures = [pool.submit(benchmark.execute, run, folder, settings) for run in runs(settings.seeds)]
        for future in concurrent.futures.as_completed(futures):
            run, outcome = future.result()
            print(f"{run.name} seed {run.seed}: {outcome}", flush=True)
    print(table(folder))


if __name__ == "__main__":
    main()
