"""
Which part is at fault, the labels or the fit: fit a fresh policy offline on one saved run's episodes under several
labellings and evaluate each on the same seeded episodes (no human).

Labellings: ``hg_dagger`` (the human's steps only), ``recap`` (the run's own labelling from its final value
ensemble), ``bc`` (every step positive), ``n<N>`` (RECAP with N-step advantages of the same values, human steps
ranked too), ``recap_floor_mc`` and ``recap_floor_n<N>`` (the run's labelling with Monte Carlo or its own
N-step advantages, positives only where the advantage is above 0: ``min_advantage=0``), ``outcome`` (the human's
steps and those of successful episodes positive, the rest negative), ``oracle`` (the top ``--positive-fraction``
of steps by how much the step brought the hand closer, an oracle RECAP never sees), ``human_successful`` (the
human's steps of its successful episodes only: BC on the successes), ``human_no_lapses`` (the human's steps
without its lapse steps: the lapse oracle, which RECAP never sees) and ``recap_lapse_oracle`` (the run's labels with
every lapse step negative). Without the oracle: ``human_likely`` (the human's steps without the ``--unlikely-share``
whose action is least likely under the run's own positive-conditioned policy) and ``recap_likelihood_filter`` (the
run's labels with those steps negative); Gaussian policies only. Also prints how well each advantage tracks that
oracle progress (Pearson r), and how well the value's advantage and the policy's likelihood rank the lapses (AUROC).

``--cross-fit K`` labels with out-of-fold values instead of the run's own: the episodes are dealt into K folds
(alternately) and each fold's steps are valued by a fresh ensemble with the run's settings fitted on the other folds
(``--critic-steps`` minibatch steps, default 3,000). The run's critic was fitted on the very episodes it labels, and a
critic that recalls each episode's outcome leaves no advantage to find; ``--fresh-critics --critic-steps N`` is the
same fresh fit on every episode, its in-sample twin.

``--weight-within RADIUS WEIGHT`` also fits each labelling with the steps taken within RADIUS metres of the target
(an oracle distance RECAP never sees) weighted WEIGHT in the loss: whether the final approach is short of data.
``--human-weight W ...`` also fits each labelling with the human's steps weighted W (RECAP's ``human_weight``):
whether the robot's own steps swamp the human's.

    python -m benchmarks.offline_refit logs/study/main/RECAP_both/seed_0 --seed 0 --gradient-steps 6500
    python -m benchmarks.offline_refit logs/study/main/RECAP/seed_0 --seed 0 --only hg_dagger --weight-within 0.12 4
    python -m benchmarks.offline_refit logs/study5/main/RECAP_both/seed_5 --only recap --cross-fit 2
    python -m benchmarks.offline_refit RUN --env RecapMW-pick-place-v3 --only hg_dagger recap bc oracle
"""

from __future__ import annotations

import argparse
import json
import pathlib
import time
from collections.abc import Sequence

import numpy as np
import torch as th

import sb3_recap  # noqa: F401
from sb3_recap import RECAP
from sb3_recap.common.buffers import EpisodeBuffer
from sb3_recap.common.evaluation import evaluate_outcomes, throughput
from sb3_recap.recap import labeling as labeling_module
from sb3_recap.recap.metrics import auroc, distances_before


def n_step_advantages(model: RECAP, buffer: EpisodeBuffer, values: np.ndarray, n_steps: int) -> np.ndarray:
    """N-step advantages of every step of ``buffer`` under ``model``'s step-count reward."""
    return np.concatenate(
        [
            labeling_module.n_step_advantages(
                labeling_module.step_count_rewards(int(length), bool(success), model.failure_cost_value),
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


def unlikely_human_steps(model: RECAP, buffer: EpisodeBuffer, share: float) -> tuple[np.ndarray, np.ndarray]:
    """
    The human's steps whose action is least likely under the run's own policy conditioned "positive" (the lowest
    ``share`` of them: RECAP's ``unlikely_human_share``), and each step's log-likelihood (NaN off the human's steps).
    """
    log_likelihood = model.human_action_log_likelihood(buffer)
    return labeling_module.least_likely(log_likelihood, share), log_likelihood


def cross_fitted_values(model: RECAP, buffer: EpisodeBuffer, folds: int, gradient_steps: int, seed: int) -> np.ndarray:
    """
    Each step's mean value from a fresh ensemble with ``model``'s settings fitted on the other folds' episodes only
    (episode i in fold i mod ``folds``), so that no step is valued by a critic that saw its episode.
    """
    fold_of_step = (np.arange(buffer.n_episodes) % folds)[buffer.episode_index()]
    targets, values = model.value_targets(buffer), np.empty(buffer.n_steps)
    for fold in range(folds):
        th.manual_seed(seed + fold)
        critics = model.new_value_ensemble(buffer.observations.shape[1])
        fit_on = fold_of_step != fold
        generator = np.random.default_rng(seed + fold)
        episodes = buffer.episode_index()[fit_on]
        critics.fit(
            buffer.observations[fit_on], targets[fit_on], gradient_steps, model.batch_size, generator, episodes=episodes
        )
        values[~fit_on] = critics.values(buffer.observations[~fit_on])[0]
    return values


def labellings(
    model: RECAP,
    buffer: EpisodeBuffer,
    positive_fraction: float,
    n_steps: list[int],
    values: np.ndarray | None = None,
    unlikely_share: float = 0.1,
) -> dict[str, np.ndarray]:
    """Every labelling compared, by name; ``values``: the steps' values to label with (default: the run's critics)."""
    if values is None:
        values, _, _ = model.values(buffer.observations)
    _, recap_labels, _ = model.compute_labels(values, model.value_targets(buffer), buffer)
    human = np.where(buffer.interventions & ~buffer.paused, labeling_module.POSITIVE, labeling_module.DISCARDED)
    every = np.where(buffer.paused, labeling_module.DISCARDED, labeling_module.POSITIVE)
    progress = np.nan_to_num(distances_before(buffer) - buffer.distances)
    # the outcome alone: the human's steps and every step of a successful episode positive, the rest negative
    successful = buffer.successes[buffer.episode_index()] | buffer.interventions
    outcome = np.where(successful, labeling_module.POSITIVE, labeling_module.NEGATIVE)
    outcome = np.where(buffer.paused, labeling_module.DISCARDED, outcome)
    floored = {}
    for n in (None, model.advantage_n_steps):  # the run's own labelling, with positives only above A = 0
        settings = (model.advantage_n_steps, model.min_advantage)
        model.advantage_n_steps, model.min_advantage = n, 0.0
        try:
            floored[f"recap_floor_{'mc' if n is None else f'n{n}'}"] = model.compute_labels(
                values, model.value_targets(buffer), buffer
            )[1]
        finally:
            model.advantage_n_steps, model.min_advantage = settings
    lapses = buffer.lapses & ~buffer.paused
    in_a_success = buffer.successes[buffer.episode_index()]
    found = {
        **floored,
        "hg_dagger": human.astype(np.int8),
        "human_successful": np.where(in_a_success, human, labeling_module.DISCARDED).astype(np.int8),
        "human_no_lapses": np.where(lapses, labeling_module.DISCARDED, human).astype(np.int8),
        "recap_lapse_oracle": np.where(lapses, labeling_module.NEGATIVE, recap_labels).astype(np.int8),
        "recap": recap_labels,
        "bc": every.astype(np.int8),
        "outcome": outcome.astype(np.int8),
    }
    for n in n_steps:
        found[f"n{n}"] = ranked_labels(n_step_advantages(model, buffer, values, n), buffer, positive_fraction)
    found["oracle"] = ranked_labels(progress, buffer, positive_fraction)
    if hasattr(model.policy, "log_prob"):  # the flow policy has no likelihood to rank by
        unlikely, log_likelihood = unlikely_human_steps(model, buffer, unlikely_share)
        found["human_likely"] = np.where(unlikely, labeling_module.DISCARDED, human).astype(np.int8)
        found["recap_likelihood_filter"] = np.where(unlikely, labeling_module.NEGATIVE, recap_labels).astype(np.int8)
        human_steps = human == labeling_module.POSITIVE
        if buffer.lapses[human_steps].any() and not buffer.lapses[human_steps].all():
            lapse = buffer.lapses[human_steps]
            advantage = (model.value_targets(buffer) - values)[human_steps]
            print(
                f"lapses among the human's steps: AUROC of -advantage {auroc(-advantage, lapse):.2f}, "
                f"of -log-likelihood {auroc(-log_likelihood[human_steps], lapse):.2f}"
            )
    usable = ~buffer.paused & np.isfinite(distances_before(buffer) - buffer.distances)
    for n in n_steps:
        correlation = np.corrcoef(n_step_advantages(model, buffer, values, n)[usable], progress[usable])[0, 1]
        print(f"r(A_{n}, oracle progress) = {correlation:.2f}")
    correlation = np.corrcoef((model.value_targets(buffer) - values)[usable], progress[usable])[0, 1]
    print(f"r(A_MC, oracle progress) = {correlation:.2f}")
    return found


def loss_weightings(
    buffer: EpisodeBuffer, weight_within: Sequence[float] | None = None, human_weights: Sequence[float] = ()
) -> dict[str, np.ndarray | None]:
    """
    The per-step loss weights each labelling is fitted under, by the suffix of its row's name: unweighted; the steps
    within RADIUS metres of the target weighted WEIGHT; the human's steps weighted W (RECAP's ``human_weight``).

    :param weight_within: (RADIUS, WEIGHT), or None.
    :param human_weights: one weighted fit per W.
    """
    weightings: dict[str, np.ndarray | None] = {"": None}
    if weight_within is not None:
        radius, weight = weight_within
        weightings[f" x{weight:g} within {radius:g} m"] = np.where(distances_before(buffer) < radius, weight, 1.0)
    for weight in human_weights:
        weightings[f" human x{weight:g}"] = np.where(buffer.interventions, weight, 1.0)
    return weightings


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("run", help="a study run's folder (model.zip and episodes.npz)")
    parser.add_argument("--seed", type=int, default=0, help="the fresh policy's seed; evaluation episodes 10,000 + seed")
    parser.add_argument("--gradient-steps", type=int, default=6500)
    parser.add_argument("--env", default="RecapReach-v0", help="the run's env id (fit on, and evaluated on)")
    parser.add_argument("--positive-fraction", type=float, default=0.3)
    parser.add_argument(
        "--unlikely-share", type=float, default=0.1, help="human_likely: the share of the human's steps dropped as unlikely"
    )
    parser.add_argument("--n-steps", type=int, nargs="*", default=[1, 3, 10])
    parser.add_argument("--only", nargs="*", help="only these labellings (a name with its weighting's suffix: that fit alone)")
    parser.add_argument("--eval-episodes", type=int, default=100)
    parser.add_argument("--output", help="append one JSON line per labelling here")
    parser.add_argument(
        "--critic-steps",
        type=int,
        default=0,
        help="fit the run's value ensemble this many more minibatch steps on the whole buffer before labelling",
    )
    parser.add_argument("--fresh-critics", action="store_true", help="refit the value ensemble from fresh weights")
    parser.add_argument("--cross-fit", type=int, metavar="K", help="label with out-of-fold values of K folds of episodes")
    parser.add_argument("--weight-within", type=float, nargs=2, metavar=("RADIUS", "WEIGHT"), help="also weighted fits")
    parser.add_argument(
        "--human-weight",
        type=float,
        nargs="*",
        default=[],
        metavar="W",
        help="also fits with the human's steps weighted W in the loss (RECAP's human_weight)",
    )
    parser.add_argument(
        "--failure-cost",
        type=float,
        help="label with this failure cost instead of the run's (its value targets change: use with --fresh-critics)",
    )
    args = parser.parse_args(argv)
    if args.failure_cost is not None and not (args.fresh_critics and args.critic_steps):
        parser.error("--failure-cost changes the value targets: refit the values with --fresh-critics --critic-steps N")
    if args.weight_within is not None and not (args.weight_within[0] > 0 and args.weight_within[1] >= 0):
        parser.error(f"--weight-within needs a radius > 0 (metres) and a weight >= 0, got {args.weight_within}")
    if any(not weight > 0 for weight in args.human_weight):
        parser.error(f"--human-weight needs weights > 0, got {args.human_weight}")
    if not 0 < args.unlikely_share < 1:
        parser.error(f"--unlikely-share is a share of the human's steps, strictly between 0 and 1, got {args.unlikely_share}")
    if args.cross_fit is not None and (args.cross_fit < 2 or args.fresh_critics):
        parser.error(
            f"--cross-fit needs K >= 2 folds and fits its own fresh critics (no --fresh-critics), got {args.cross_fit}"
        )
    th.set_num_threads(1)
    run = pathlib.Path(args.run)
    model = RECAP.load(run / "model.zip")
    if args.failure_cost is not None:
        model.failure_cost = args.failure_cost
    buffer = EpisodeBuffer.load(run / "episodes.npz")
    if args.fresh_critics:
        model._setup_model()  # fresh networks, and an empty episode buffer: the saved one goes in after
    model.episode_buffer = buffer
    values = None
    if args.cross_fit is not None:
        values = cross_fitted_values(model, buffer, args.cross_fit, args.critic_steps or 3000, args.seed)
        print(f"labelling with out-of-fold values: {args.cross_fit} folds, {args.critic_steps or 3000} steps each")
    elif args.critic_steps:
        model.set_random_seed(args.seed)
        loss = model._fit_critics(args.critic_steps)
        print(f"value ensemble fitted {args.critic_steps} more steps (fresh: {args.fresh_critics}), loss {loss:.4f}")
    weightings = loss_weightings(buffer, args.weight_within, args.human_weight)
    fits = [
        (name + suffix, labels, weights)
        for name, labels in labellings(
            model, buffer, args.positive_fraction, args.n_steps, values, args.unlikely_share
        ).items()
        for suffix, weights in weightings.items()
        if not args.only or name in args.only or name + suffix in args.only  # 'recap human x4': that fit alone
    ]
    for name, labels, weights in fits:
        started = time.perf_counter()
        fresh = RECAP("MlpPolicy", args.env, seed=args.seed, intervention="none", expert=None)
        fresh.fit_policy(labels, buffer, weights=weights, gradient_steps=args.gradient_steps)
        figures = throughput(*evaluate_outcomes(fresh, args.env, args.eval_episodes, 10_000 + args.seed))
        row = {
            "run": str(run),
            "env": args.env,
            "labels": name,
            "seed": args.seed,
            "gradient_steps": args.gradient_steps,
            "eval_episodes": args.eval_episodes,
            **({"unlikely_share": args.unlikely_share} if name in ("human_likely", "recap_likelihood_filter") else {}),
            "critic_steps": args.critic_steps,
            "fresh_critics": args.fresh_critics,
            "failure_cost": model.failure_cost_value,
            "cross_fit": args.cross_fit,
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
