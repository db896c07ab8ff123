"""
Would the value foresee failures better if it knew the clock? (issue 16, a diagnosis of the gap to the ceiling)

``failure_ceiling.py`` found the value's risk far below what the state and the clock allow, and the step number
alone above the risk. The observation has no clock, so a value of a time-limited task cannot tell a state early in
its episode from the same state late in it (Pardo et al. 2018, "Time limits in reinforcement learning";
sb3-contrib's ``TimeFeatureWrapper`` adds the remaining time to the observation for that reason). This script asks
whether that input is what the value lacks, with no new collection.

Per saved run (``model.zip`` and ``episodes.npz``): its episodes are split into two halves (alternate episodes, so
each half spans every iteration). Two fresh value ensembles with the run's settings are fitted on the first half's
steps with the run's own step-count targets, alike in everything else (the same generator seed, so the same
minibatches): one on the observation, one on the observation and the remaining time, ``1 - step / time limit``
(``TimeFeatureWrapper``'s feature). The AUROC of each one's risk (the members' mean probability of the failure bin)
and novelty (the variance of the members' values, the default trigger's score) for the events of
``request_signals.py`` except the human's, on the robot steps of each half, and of the run's own critic on the
second half. That last is in-sample, as ``request_signals.py``'s table is: the run's critic was fitted
on those episodes. A trigger scores states its critic has not been fitted on yet (each iteration's new ones), so the
held-out half is the trigger's case. Paired over the runs: the clock minus without it (held out), held out minus
in-sample (without the clock), and the fresh fit held out minus the run's critic in-sample.

    python -m study.diagnoses.clock_critic logs/study5/main/RECAP_both/seed_* [--gradient-steps 6000]
"""

from __future__ import annotations

import argparse
import json
import pathlib

import numpy as np
import torch as th

import sb3_recap  # noqa: F401  (registers RecapReach-v0)
from sb3_recap import RECAP
from sb3_recap.common.buffers import EpisodeBuffer
from sb3_recap.recap.critics import ValueEnsemble
from sb3_recap.recap.labeling import episode_layout
from sb3_recap.recap.metrics import auroc
from study.diagnoses.request_signals import events
from study.report import paired_difference

EVENTS = ("fails within 10 steps", "episode fails from here", "episode fails, first 30 steps")


def time_feature(buffer: EpisodeBuffer, max_episode_steps: int) -> np.ndarray:
    """Each step's remaining time as a fraction of the time limit, ``TimeFeatureWrapper``'s ``1 - t / T``."""
    position = episode_layout(buffer.episode_starts, buffer.episode_lengths)[1]
    return 1.0 - position / max_episode_steps


def scores(critics: ValueEnsemble, inputs: np.ndarray) -> dict[str, np.ndarray]:
    """The risk (the members' mean failure-bin probability) and the novelty (the variance of their values)."""
    _, novelty, _, risk = critics.values_and_risk(inputs)
    return {"risk": risk, "novelty": novelty}


def fitted_scores(
    model: RECAP,
    train: EpisodeBuffer,
    scored: list[EpisodeBuffer],
    with_clock: bool,
    gradient_steps: int,
    seed: int,
) -> list[dict[str, np.ndarray]]:
    """
    The risk and the novelty on each buffer of ``scored`` of a fresh ensemble with ``model``'s settings, fitted on
    ``train`` with or without the remaining time beside the observation.
    """

    def inputs(buffer: EpisodeBuffer) -> np.ndarray:
        if not with_clock:
            return buffer.observations
        return np.column_stack([buffer.observations, time_feature(buffer, model.max_episode_steps)])

    train_inputs = inputs(train)
    th.manual_seed(seed)
    critics = model.new_value_ensemble(train_inputs.shape[1])
    generator = np.random.default_rng(seed)
    critics.fit(
        train_inputs, model.value_targets(train), gradient_steps, model.batch_size, generator, episodes=train.episode_index()
    )
    return [scores(critics, inputs(buffer)) for buffer in scored]


def event_aurocs(row: dict, prefix: str, named_scores: dict[str, np.ndarray], buffer: EpisodeBuffer) -> None:
    """Write into ``row`` each score's AUROC for each event on ``buffer``'s robot steps: ``"<score>: <prefix> | <event>"``."""
    judged = events(buffer, horizon=10)
    for name, score in named_scores.items():
        for event in EVENTS:
            steps, happens = judged[event]
            row[f"{name}: {prefix} | {event}"] = auroc(score[steps], happens[steps])


def measure(run: pathlib.Path, gradient_steps: int, seed: int) -> dict:
    """
    One run's AUROC of each event: the run's own critic on the second half (episodes it was trained on, as the
    README's in-sample table), and the fresh fits with and without the clock on the half they were fitted on and on
    the half they never saw.
    """
    model = RECAP.load(run / "model.zip", device="cpu")
    buffer = EpisodeBuffer.load(run / "episodes.npz")
    episodes = np.arange(buffer.n_episodes)
    train, held_out = buffer.subset(episodes[episodes % 2 == 0]), buffer.subset(episodes[episodes % 2 == 1])
    row: dict = {"run": str(run), "gradient_steps": gradient_steps, "seed": seed, "held_out_episodes": held_out.n_episodes}
    event_aurocs(
        row, "run's critic, held-out half (seen in its training)", scores(model.critics, held_out.observations), held_out
    )
    for with_clock in (False, True):
        on_train, on_held_out = fitted_scores(model, train, [train, held_out], with_clock, gradient_steps, seed)
        variant = "clock" if with_clock else "no clock"
        event_aurocs(row, f"{variant}, fitted-on half", on_train, train)
        event_aurocs(row, f"{variant}, held-out half", on_held_out, held_out)
    steps, happens = events(held_out, horizon=10)["episode fails from here"]
    row["held_out_failing_episodes"] = int((~held_out.successes).sum())
    row["held_out_robot_steps"] = int(steps.sum())
    row["failing_share_of_robot_steps"] = float(happens[steps].mean())
    return row


def summary_line(rows: list[dict], event: str, minuend: str, subtrahend: str) -> str:
    """Mean of two figures over the runs and their paired difference with its 95% bootstrap interval."""
    first = np.array([row[f"{minuend} | {event}"] for row in rows])
    second = np.array([row[f"{subtrahend} | {event}"] for row in rows])
    both = ~np.isnan(first) & ~np.isnan(second)
    mean, low, high = paired_difference(list(first[both] - second[both]))
    return (
        f"{minuend} {np.nanmean(first):.3f} - {subtrahend} {np.nanmean(second):.3f}: {mean:+.3f} [{low:+.3f}, {high:+.3f}]"
        f" ({int((first[both] > second[both]).sum())} of {int(both.sum())} runs higher)"
    )


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("runs", nargs="+", type=pathlib.Path, help="run folders with model.zip and episodes.npz")
    parser.add_argument("--gradient-steps", type=int, default=6000, help="minibatch steps of each fresh fit")
    parser.add_argument("--seed", type=int, default=0, help="seed of both fits (their weights and minibatches)")
    parser.add_argument("--output-json", type=pathlib.Path, help="append one JSON row per run")
    args = parser.parse_args(argv)
    if args.gradient_steps < 1:
        parser.error(f"--gradient-steps must be >= 1, got {args.gradient_steps}")
    rows = []
    for run in args.runs:
        row = measure(run, args.gradient_steps, args.seed)
        rows.append(row)
        print(
            f"{run}: risk held out, without -> with the clock: "
            + ", ".join(
                f"{event} {row[f'risk: no clock, held-out half | {event}']:.3f}"
                f" -> {row[f'risk: clock, held-out half | {event}']:.3f}"
                for event in EVENTS
            ),
            flush=True,
        )
        if args.output_json is not None:
            with args.output_json.open("a") as file:
                file.write(json.dumps(row) + "\n")
    for score in ("risk", "novelty"):
        print(f"\nAUROC of the {score}, mean over {len(rows)} runs; paired differences [95% CI]:")
        for event in EVENTS:
            print(f"  {event}:")
            for minuend, subtrahend in (
                ("clock, held-out half", "no clock, held-out half"),
                ("no clock, held-out half", "no clock, fitted-on half"),
                ("no clock, held-out half", "run's critic, held-out half (seen in its training)"),
            ):
                print("    " + summary_line(rows, event, f"{score}: {minuend}", f"{score}: {subtrahend}"))


if __name__ == "__main__":
    main()
