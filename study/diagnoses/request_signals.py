"""
How well each candidate request signal foresees failure, on saved runs, with no new training (issue 16's first
measurement). Per run (``model.zip`` and ``episodes.npz`` of a study run), on the robot's own steps of its rollout
episodes, the AUROC of:

- ``novelty``: the value ensemble's disagreement ``u = Var_i V_i(s)`` (today's trigger);
- ``risk_value``: minus the ensemble's mean value, ``-mean_i V_i(s)`` (more steps to success, or failure);
- ``risk_failure_bin``: the members' mean probability of the failure bin (normalised return -1: with RECAP's
  ``failure_cost`` of a whole time limit, every failure's target lands there);
- ``progress``: the steps the value says the robot lost over the model's ``progress_window`` robot steps
  (:func:`sb3_recap.recap.metrics.steps_lost_over_window`; -inf before a window is full, where it never asks online);
- ``clock``: the step's position in its episode, not a signal (the observation has no clock) but the reference
  that shows how much of an event is a question about time: the failures here are mostly time-outs;
- ``risk_time_left``: the distributional value read with the clock, the members' mean probability that the steps
  to success are at least the steps left before the time limit (the failure bin included): whether knowing the time
  would lift the risk;

for four events: the episode fails within ``--horizon`` steps; the episode fails from here; the same on the
first 30 steps of an episode (an early warning); and a watching human would step in within ``--human-horizon``
steps (by default its patience: the steps where its clock runs, in which a request would come first). That last is
replayed from the stored distances with ``InterventionWrapper``'s patience rule
(:func:`sb3_recap.recap.metrics.steps_until_watching_human`, ``--patience``, ``--progress-tolerance``). The pushes are
not stored, so its drift rule is left out: the replay fires a little less often than the live judgement does.

``--by-position`` adds, per signal, the AUROC for "fails from here" on bands of the episode's steps, and how close
the failed episodes' hands came to their targets at the true closest approach (``metrics.closest_approach_steps``:
are the failures near-misses?).

``--by-iteration N`` adds, per signal, the AUROC for "fails from here" (all robot steps, and the first 30) on the
episodes of the first N and of the last N iterations, and the share of those episodes that failed: whether the
signal foresees the failures of the policy that is asking, or those of the early policies in the same buffer.

    python -m study.diagnoses.request_signals logs/study3/main/RECAP_both/seed_* logs/study3/main/RECAP_AIR/seed_*
"""

from __future__ import annotations

import argparse
import json
import pathlib

import numpy as np
import torch as th

import sb3_recap  # noqa: F401
from sb3_recap import RECAP
from sb3_recap.common.buffers import SOURCE_ROLLOUT, EpisodeBuffer
from sb3_recap.recap.labeling import episode_layout
from sb3_recap.recap.metrics import (
    auroc,
    closest_approach_steps,
    distances_before,
    fails_within,
    steps_lost_over_window,
    steps_until_watching_human,
)

EARLY_STEPS = 30
POSITION_BANDS = ((0, 10), (10, 30), (30, 50), (50, 70), (70, None))


def robot_steps(buffer: EpisodeBuffer) -> np.ndarray:
    """Per step: the robot acted (no human paused or controlled it) in a rollout episode (not a demonstration)."""
    episode_of_step, _, _ = episode_layout(buffer.episode_starts, buffer.episode_lengths)
    return ~buffer.interventions & ~buffer.paused & (buffer.sources[episode_of_step] == SOURCE_ROLLOUT)


def signals(model: RECAP, buffer: EpisodeBuffer) -> dict[str, np.ndarray]:
    """Every candidate score of every step of ``buffer``, by name (higher: more likely to fail)."""
    observations = th.as_tensor(buffer.observations, dtype=th.float32, device=model.critics.device)
    with th.no_grad():
        probabilities = th.softmax(model.critics(observations), dim=-1).cpu().numpy()  # (members, steps, bins)
    members = probabilities @ model.critics.bin_values.cpu().numpy()
    steps_to_success = -members.mean(axis=0) * model.max_episode_steps
    lost = steps_lost_over_window(buffer, steps_to_success, robot_steps(buffer), model.progress_window)
    position = episode_layout(buffer.episode_starts, buffer.episode_lengths)[1]
    steps_of_bin = -model.critics.bin_values.cpu().numpy() * model.max_episode_steps
    too_slow = steps_of_bin[None, :] >= (model.max_episode_steps - position)[:, None]  # (steps, bins)
    return {
        "novelty": members.var(axis=0),
        "risk_value": -members.mean(axis=0),
        "risk_failure_bin": probabilities[..., 0].mean(axis=0),
        "progress": np.nan_to_num(lost, nan=-np.inf),
        "clock": position.astype(np.float64),
        "risk_time_left": (probabilities.mean(axis=0) * too_slow).sum(axis=-1),  # the member mean first: one bin array
    }


def events(
    buffer: EpisodeBuffer, horizon: int, human_horizon: int = 10, patience: int = 10, progress_tolerance: float = 0.01
) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """Each event as (steps it is judged on, whether it happens there), over every step of ``buffer``."""
    episode_of_step, position, _ = episode_layout(buffer.episode_starts, buffer.episode_lengths)
    robot = robot_steps(buffer)
    fails = ~buffer.successes[episode_of_step]
    return {
        f"fails within {horizon} steps": (robot, fails_within(buffer, horizon)),
        "episode fails from here": (robot, fails),
        f"episode fails, first {EARLY_STEPS} steps": (robot & (position < EARLY_STEPS), fails),
        f"a watching human steps in within {human_horizon} steps": (
            robot,
            steps_until_watching_human(buffer, patience, progress_tolerance) < human_horizon,
        ),
    }


def by_position(scores: dict[str, np.ndarray], buffer: EpisodeBuffer) -> dict[str, float]:
    """Each signal's AUROC for "this episode fails from here" on the robot steps of each band of positions."""
    episode_of_step, position, _ = episode_layout(buffer.episode_starts, buffer.episode_lengths)
    fails, robot = ~buffer.successes[episode_of_step], robot_steps(buffer)
    row = {}
    for low, high in POSITION_BANDS:
        band = robot & (position >= low) & (position < (high if high is not None else np.inf))
        for name, score in scores.items():
            row[f"{name} | fails from here, steps {low}–{high if high is not None else ''}"] = auroc(score[band], fails[band])
    return row


def by_iteration(scores: dict[str, np.ndarray], buffer: EpisodeBuffer, n_iterations: int) -> dict[str, float]:
    """
    Each signal's AUROC for "this episode fails from here" (all robot steps, and the first 30) on the rollout episodes
    of the first and of the last ``n_iterations`` iterations, with the share of those episodes that failed.
    """
    episode_of_step, position, _ = episode_layout(buffer.episode_starts, buffer.episode_lengths)
    fails, robot = ~buffer.successes[episode_of_step], robot_steps(buffer)
    rollouts = buffer.sources == SOURCE_ROLLOUT
    iterations = np.unique(buffer.iterations[rollouts])
    row = {}
    for band, chosen in (("first", iterations[:n_iterations]), ("last", iterations[-n_iterations:])):
        episodes = rollouts & np.isin(buffer.iterations, chosen)
        row[f"failed episodes, {band} {n_iterations} iterations"] = float(np.mean(~buffer.successes[episodes]))
        for name, score in scores.items():
            for steps, judged in (("", robot), (f", first {EARLY_STEPS} steps", robot & (position < EARLY_STEPS))):
                judged = judged & episodes[episode_of_step]
                key = f"{name} | fails from here{steps}, {band} {n_iterations} iterations"
                row[key] = auroc(score[judged], fails[judged])
    return row


def closest_approach_of_failures(buffer: EpisodeBuffer) -> np.ndarray:
    """Per failed rollout episode, the hand's distance to its target at the true closest approach K*."""
    closest = distances_before(buffer)[buffer.episode_starts + closest_approach_steps(buffer)]
    return closest[~buffer.successes & (buffer.sources == SOURCE_ROLLOUT)]


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("runs", nargs="+", help="study run folders (model.zip and episodes.npz)")
    parser.add_argument("--horizon", type=int, default=10)
    parser.add_argument("--human-horizon", type=int, default=10, help="k of 'a watching human steps in within k steps'")
    parser.add_argument("--patience", type=int, default=10, help="the watching human's (InterventionWrapper's default)")
    parser.add_argument("--progress-tolerance", type=float, default=0.01, help="the watching human's, in metres")
    parser.add_argument("--output", help="append one JSON line per run here")
    parser.add_argument("--by-position", action="store_true", help="also 'fails from here' by band of episode steps")
    parser.add_argument(
        "--by-iteration", type=int, metavar="N", help="also 'fails from here' on the first and last N iterations"
    )
    args = parser.parse_args(argv)
    th.set_num_threads(1)
    table: dict[tuple[str, str], list[float]] = {}
    closest: list[np.ndarray] = []
    for run in map(pathlib.Path, args.runs):
        model = RECAP.load(run / "model.zip")
        buffer = EpisodeBuffer.load(run / "episodes.npz")
        scores = signals(model, buffer)
        row = {"run": str(run)}
        judged_events = events(buffer, args.horizon, args.human_horizon, args.patience, args.progress_tolerance)
        for event, (judged, happens) in judged_events.items():
            for name, score in scores.items():
                value = auroc(score[judged], happens[judged])
                table.setdefault((name, event), []).append(value)
                row[f"{name} | {event}"] = value
        if args.by_position:
            for key, value in by_position(scores, buffer).items():
                table.setdefault(tuple(key.split(" | ")), []).append(value)
                row[key] = value
            closest.append(closest_approach_of_failures(buffer))
        if args.by_iteration:
            for key, value in by_iteration(scores, buffer, args.by_iteration).items():
                if " | " in key:
                    table.setdefault(tuple(key.split(" | ")), []).append(value)
                row[key] = value
        print(json.dumps(row), flush=True)
        if args.output:
            with open(args.output, "a") as file:
                file.write(json.dumps(row) + "\n")
    event_names = list(dict.fromkeys(event for _, event in table))
    print(f"\n| signal | {' | '.join(event_names)} |\n|---|{'---|' * len(event_names)}")
    for name in dict.fromkeys(name for name, _ in table):
        cells = [table[(name, event)] for event in event_names]
        ranges = (f"{np.nanmin(c):.2f}–{np.nanmax(c):.2f} (mean {np.nanmean(c):.2f})" for c in cells)
        print(f"| {name} | " + " | ".join(ranges) + " |")
    if closest:
        quartiles = np.percentile(np.concatenate(closest), [25, 50, 75])
        print(f"\nclosest approach of the failed episodes' hands, quartiles (m): {np.round(quartiles, 3).tolist()}")


if __name__ == "__main__":
    main()
