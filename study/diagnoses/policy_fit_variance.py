"""
How much of a run's final success is the luck of its last policy fit: fit a fresh policy on one saved run's episodes
and final labels, once per policy seed, and evaluate every fit on the same 100 seeded episodes (no human).

Labellings: ``recap`` (the run's own labels and loss weights from its final value ensemble) and ``hg_dagger`` (the
human's steps only). Each ``--decays`` entry is a ``policy_ema_decay`` (0: the last iterate, as before the average).

    python -m study.diagnoses.policy_fit_variance logs/s5/main/RECAP_both/seed_1000 --decays 0 0.995 --policy-seeds 5
"""

from __future__ import annotations

import argparse
import pathlib

import numpy as np
import torch as th

import sb3_recap  # noqa: F401
from sb3_recap import RECAP
from sb3_recap.common.buffers import EpisodeBuffer
from sb3_recap.common.evaluation import evaluate_outcomes, throughput
from sb3_recap.recap import labeling as labeling_module
from study.reporting import report


def run_labellings(model: RECAP, buffer: EpisodeBuffer) -> dict[str, tuple[np.ndarray, np.ndarray | None]]:
    """The labels (and loss weights) of each labelling compared."""
    values, _, _ = model.values(buffer.observations)
    _, labels, _ = model.compute_labels(values, model.value_targets(buffer), buffer)
    weights, labels = model.loss_weights(labels, values, buffer)
    human = np.where(buffer.interventions & ~buffer.paused, labeling_module.POSITIVE, labeling_module.DISCARDED)
    return {"recap": (labels, weights), "hg_dagger": (human.astype(np.int8), None)}


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("run", help="a study run's folder (model.zip and episodes.npz)")
    parser.add_argument("--decays", type=float, nargs="+", default=[0.0, 0.995])
    parser.add_argument("--policy-seeds", type=int, default=5, help="fits per setting, seeded 0, 1, ...")
    parser.add_argument("--gradient-steps", type=int, default=1600, help="about one final RECAP fit on a 20k buffer")
    parser.add_argument("--eval-seed", type=int, default=10_000)
    parser.add_argument("--eval-episodes", type=int, default=100)
    parser.add_argument("--output", help="append one JSON line per setting here")
    args = parser.parse_args(argv)
    th.set_num_threads(1)
    run = pathlib.Path(args.run)
    model = RECAP.load(run / "model.zip")
    buffer = EpisodeBuffer.load(run / "episodes.npz")
    for name, (labels, weights) in run_labellings(model, buffer).items():
        for decay in args.decays:
            outcomes = []
            for seed in range(args.policy_seeds):
                fresh = RECAP(
                    "MlpPolicy",
                    "RecapReach-v0",
                    seed=seed,
                    intervention="none",
                    expert=None,
                    fit_kwargs=dict(policy_ema_decay=decay),
                )
                fresh.fit_policy(labels, buffer, weights, gradient_steps=args.gradient_steps)
                outcomes.append(throughput(*evaluate_outcomes(fresh, "RecapReach-v0", args.eval_episodes, args.eval_seed)))
            success = [outcome["success_rate"] for outcome in outcomes]
            row = {
                "run": str(run),
                "labels": name,
                "policy_ema_decay": decay,
                "gradient_steps": args.gradient_steps,
                "success": success,
                "mean": float(np.mean(success)),
                "std": float(np.std(success)),
                "mean_success_length": float(np.mean([outcome["mean_success_length"] for outcome in outcomes])),
            }
            report(row, args.output)


if __name__ == "__main__":
    main()
