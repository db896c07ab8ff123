"""
Saved RECAP runs evaluated again at several deployed guidance weights (``RECAP.policy.guidance``, beta of
classifier-free guidance), with no training: one JSON line per run and weight. A run folder is metaworld_probe.py's
``--save`` layout (``model.zip``); its evaluation seeds are those of its row, 10**6 + the run's seed.

    OMP_NUM_THREADS=1 python -m benchmarks.guidance_sweep RUN [RUN ...] --env RecapMW-pick-place-v3 --guidances 1 1.5 2.5
"""

from __future__ import annotations

import argparse
import pathlib

import torch as th

import sb3_recap  # noqa: F401  (registers the envs)
from sb3_recap import RECAP
from sb3_recap.common.evaluation import evaluate_outcomes, throughput
from sb3_recap.common.utils import check_guidance
from study.reporting import report

EVALUATION_SEED_OFFSET = 1_000_000  # metaworld_probe.py's


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("runs", nargs="+", help="folders holding model.zip")
    parser.add_argument("--env", required=True, help="the env id the runs trained on")
    parser.add_argument("--guidances", type=float, nargs="+", default=[1.0, 1.5, 2.0, 2.5, 3.0])
    parser.add_argument("--episodes", type=int, default=100)
    parser.add_argument("--output", help="append the rows to this .jsonl file")
    args = parser.parse_args(argv)
    for guidance in args.guidances:
        check_guidance(guidance)
    th.set_num_threads(1)
    for run in args.runs:
        model = RECAP.load(pathlib.Path(run) / "model", device="cpu")
        trained_with = model.policy.guidance
        for guidance in args.guidances:
            model.policy.guidance = guidance
            figures = throughput(*evaluate_outcomes(model, args.env, args.episodes, EVALUATION_SEED_OFFSET + model.seed))
            row = {"run": str(run), "env": args.env, "seed": model.seed, "guidance": guidance, "saved_guidance": trained_with}
            row |= {
                "success": figures["success_rate"],
                "success_length": figures["mean_success_length"],
                "successes_per_1000_steps": figures["successes_per_1000_steps"],
            }
            report(row, args.output)


if __name__ == "__main__":
    main()
