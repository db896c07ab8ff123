"""
Which part is at fault, the labels or the fit: fit a fresh policy offline on one saved run's episodes under several
labellings and evaluate each on the same seeded episodes (no human).

Labellings: ``hg_dagger`` (the human's steps only), ``recap`` (the run's own labelling from its final value
ensemble), ``bc`` (every step positive), ``n<N>`` (RECAP with N-step advantages of the same values, human steps
ranked too) and ``oracle`` (the top ``--positive-fraction`` of steps by how much the step brought the hand closer,
an oracle RECAP never sees). Also prints how well each advantage tracks that oracle progress (Pearson r).

``--weight-within RADIUS WEIGHT`` also fits each labelling with the steps taken within RADIUS metres of the target
(an oracle distance RECAP never sees) weighted WEIGHT in the loss: whether the final approach is short of data.

    python benchmarks/offline_refit.py logs/study/main/RECAP_both/seed_0 --seed 0 --gradient-steps 6500
    python benchmarks/offline_refit.py logs/study/main/RECAP/seed_0 --seed 0 --only hg_dagger --weight-within 0.12 4
"""

from __future__ import annotations

import argparse
import json
import pathlib
import time

import numpy as np
import torch as th

import sb3_recap  # noqa: F401
from sb3_recap import RECAP
from sb3_recap.common.buffers import EpisodeBuffer
from sb3_recap.common.evaluation import evaluate_outcomes, throughput
from sb3_recap.recap import labeling as labeling_module
from sb3_recap.recap.metrics import distances_before


def n_step_advantages(model: RECAP, buffer: EpisodeBuffer, values: np.ndarray, n_steps: int) -> np.ndarray:
    """N-step advantages of every step of ``buffer`` under ``model``'s step-count reward."""
    return np.concatenate(
        [
            labeling_module.n_step_advantages(
                labeling_module.step_count_rewards(int(length), bool(success), model.failure_cost),
                values[start : start + length],
                n_steps,
                model.max_episode_steps,
            )
            for start, length, success in zip(buffer.episode_starts, buffer.episode_lengths, buffer.successes, strict=True)
        ]
    )


def ranked_labels(scores: np.ndarray, buffer: EpisodeBuffer, positive_fraction: float) -> np.ndarray:
    """The top ``positive_fraction`` of the non-paused steps by ``scores`` positive, the rest negative."""
    indicator, _ = labeling_module.binarize_advantages(scores, positive_fraction, eligible=~buffer.paused)
    labels = np.where(indicator, labeling_module.POSITIVE, labeling_module.NEGATIVE).astype(np.int8)
    labels[buffer.paused] = labeling_module.DISCARDED
    return labels


def labellings(model: RECAP, buffer: EpisodeBuffer, positive_fraction: float, n_steps: list[int]) -> dict[str, np.ndarray]:
    """Every labelling compared, by name."""
    values, _, _ = model.values(buffer.observations)
    _, recap_labels, _ = model.compute_labels(values, model.value_targets(buffer), buffer)
    human = np.where(buffer.interventions & ~buffer.paused, labeling_module.POSITIVE, labeling_module.DISCARDED)
    every = np.where(buffer.paused, labeling_module.DISCARDED, labeling_module.POSITIVE)
    progress = np.nan_to_num(distances_before(buffer) - buffer.distances)
    found = {"hg_dagger": human.astype(np.int8), "recap": recap_labels, "bc": every.astype(np.int8)}
    for n in n_steps:
        found[f"n{n}"] = ranked_labels(n_step_advantages(model, buffer, values, n), buffer, positive_fraction)
    found["oracle"] = ranked_labels(progress, buffer, positive_fraction)
    usable = ~buffer.paused & np.isfinite(distances_before(buffer) - buffer.distances)
    for n in n_steps:
        correlation = np.corrcoef(n_step_advantages(model, buffer, values, n)[usable], progress[usable])[0, 1]
        print(f"r(A_{n}, oracle progress) = {correlation:.2f}")
    correlation = np.corrcoef((model.value_targets(buffer) - values)[usable], progress[usable])[0, 1]
    print(f"r(A_MC, oracle progress) = {correlation:.2f}")
    return found


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("run", help="a study run's folder (model.zip and episodes.npz)")
    parser.add_argument("--seed", type=int, default=0, help="the fresh policy's seed; evaluation episodes 10,000 + seed")
    parser.add_argument("--gradient-steps", type=int, default=6500)
    parser.add_argument("--positive-fraction", type=float, default=0.3)
    parser.add_argument("--n-steps", type=int, nargs="*", default=[1, 3, 10])
    parser.add_argument("--only", nargs="*", help="only these labellings")
    parser.add_argument("--eval-episodes", type=int, default=100)
    parser.add_argument("--output", help="append one JSON line per labelling here")
    parser.add_argument(
        "--critic-steps",
        type=int,
        default=0,
        help="fit the run's value ensemble this many more minibatch steps on the whole buffer before labelling",
    )
    parser.add_argument("--fresh-critics", action="store_true", help="refit the value ensemble from fresh weights")
    parser.add_argument("--weight-within", type=float, nargs=2, metavar=("RADIUS", "WEIGHT"), help="also weighted fits")
    args = parser.parse_args(argv)
    if args.weight_within is not None and not (args.weight_within[0] > 0 and args.weight_within[1] >= 0):
        parser.error(f"--weight-within needs a radius > 0 (metres) and a weight >= 0, got {args.weight_within}")
    th.set_num_threads(1)
    run = pathlib.Path(args.run)
    model = RECAP.load(run / "model.zip")
    buffer = EpisodeBuffer.load(run / "episodes.npz")
    model.episode_buffer = buffer
    if args.fresh_critics:
        model._setup_model()
    if args.critic_steps:
        model.set_random_seed(args.seed)
        loss = model._fit_critics(args.critic_steps)
        print(f"value ensemble fitted {args.critic_steps} more steps (fresh: {args.fresh_critics}), loss {loss:.4f}")
    weightings: dict[str, np.ndarray | None] = {"": None}
    if args.weight_within is not None:
        radius, weight = args.weight_within
        weightings[f" x{weight:g} within {radius:g} m"] = np.where(distances_before(buffer) < radius, weight, 1.0)
    fits = [
        (name + suffix, labels, weights)
        for name, labels in labellings(model, buffer, args.positive_fraction, args.n_steps).items()
        if not args.only or name in args.only
        for suffix, weights in weightings.items()
    ]
    for name, labels, weights in fits:
        started = time.perf_counter()
        fresh = RECAP("MlpPolicy", model.env or "RecapReach-v0", seed=args.seed, intervention="none", expert=None)
        fresh.fit_policy(labels, buffer, weights=weights, gradient_steps=args.gradient_steps)
        figures = throughput(*evaluate_outcomes(fresh, "RecapReach-v0", args.eval_episodes, 10_000 + args.seed))
        row = {
            "run": str(run),
            "labels": name,
            "critic_steps": args.critic_steps,
            "fresh_critics": args.fresh_critics,
            "positive": float(np.mean(labels == labeling_module.POSITIVE)),
            **figures,
        }
        print(
            f"{name:24s} success {figures['success_rate']:.2f}  success length {figures['mean_success_length']:5.1f}  "
            f"successes/1k {figures['successes_per_1000_steps']:5.1f}  positive {row['positive']:.2f}  "
            f"({time.perf_counter() - started:.0f} s)",
            flush=True,
        )
        if args.output:
            with open(args.output, "a") as file:
                file.write(json.dumps(row) + "\n")


if __name__ == "__main__":
    main()
