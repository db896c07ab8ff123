"""
One-knob comparisons on the tuning seeds: each ``--values`` entry of ``--key`` is one study-style run per seed
(:func:`study.run.execute`: ``record.json`` per run, resumable), 20k env steps, evaluated on 100 episodes
seeded 10,000 + seed. Prints success, speed, human effort and the request timing per run (a dry run's noted requests, with
``--set dry_run_requests=true``).

    python -m benchmarks.tuning_runs --key human_weight --values 3.0 -f logs/tune_human_weight
    python -m benchmarks.tuning_runs --key request_on --values risk either -f logs/tune_request_on
    python -m benchmarks.tuning_runs --name "RECAP+both progress" --set request_on=progress \
        --key target_request_rate --values 0.04 -f logs/tune_rate

``--set KEY=VALUE`` (repeatable) changes a hyperparameter in every run, the compared ones included.
"""

from __future__ import annotations

import argparse
import concurrent.futures
import json
import pathlib

import yaml

from study import report, spec  # noqa: E402
from study import run as runner  # noqa: E402
from study.reporting import key_values


def summary(record: dict) -> str:
    """One line: success, mean success length, human effort and how early the requests came."""
    effort = record["effort"]
    # a dry run (dry_run_requests) only notes its requests: their timing is the one to show
    timing_key, asked = ("dry_run_timing", "noted") if "dry_run_timing" in record else ("takeover_timing", "request")
    first, lead = report.request_first_and_lead(record, timing_key)
    return (
        f"{record['name']} seed {record['seed']}: success {record['success']:.2f}, "
        f"length {record['throughput']['mean_success_length']:.1f}, attention {effort['attention_steps']}, "
        f"expert steps {effort['expert_steps']}, {asked} first {first:.2f} (median lead {lead:+.0f})"
    )


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--algo", default="recap")
    parser.add_argument("--config", default="recap.yml", help="a file of zoo_configs/")
    parser.add_argument("--name", default="RECAP+both", help="the row's name; runs go to FOLDER/tune/<name>_<key>-<value>")
    parser.add_argument("--key", required=True, help="the hyperparameter compared")
    parser.add_argument("--values", nargs="+", required=True, help="its values (YAML)")
    parser.add_argument("--seeds", type=int, nargs="+", default=[1000, 1001], help="tuning seeds, never the study's")
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="fixed in every run (YAML value)")
    parser.add_argument("-f", "--folder", required=True)
    parser.add_argument("--jobs", type=int, default=2)
    args = parser.parse_args(argv)
    settings = spec.Settings(20_000, tuple(args.seeds), (), eval_freq=20_000, n_eval_episodes=5, ablations=())
    fixed = tuple(key_values(args.set, "--set").items())
    runs = []
    for text in args.values:
        value = yaml.safe_load(text)
        method = spec.Method(args.algo, args.config, (*fixed, (args.key, value)))
        runs += [spec.Run(f"{args.name} {args.key}={value}", method, seed, "tune") for seed in settings.seeds]
    folder = pathlib.Path(args.folder)
    with concurrent.futures.ThreadPoolExecutor(args.jobs) as pool:
        for future in concurrent.futures.as_completed([pool.submit(runner.execute, run, folder, settings) for run in runs]):
            run, outcome = future.result()
            print(f"{run.name} seed {run.seed}: {outcome}", flush=True)
    for run in runs:
        print(summary(json.loads((folder / run.folder_name / "record.json").read_text())))


if __name__ == "__main__":
    main()
