"""
When each request signal would ask, against when a watching human steps in and when the episode fails (issue 16).

A saved run's policy plays ``--episodes`` seeded evaluation episodes alone, inside an ``InterventionWrapper`` in
requests mode that is never asked: the robot acts throughout, and the passive human's judgement runs unseen
(``info["passive_would_take_over"]``). Every step is scored by the run's final value ensemble: novelty
``u = Var_i V_i(s)`` against the run's own theta, risk ``P(failure bin)`` against a theta calibrated as RECAP
calibrates it (the run's ``target_request_rate`` on the robot's steps of its last iteration), and progress (the steps
lost over the last ``--progress-window`` steps, :meth:`RECAP.steps_lost`) against ``--progress-threshold``. Per failed
episode it reports the first step above each theta, the passive human's first step and the failure, and plots one of
them. ``--sweep`` prints the progress signal's timing over a grid of windows and thresholds instead (how the defaults
were chosen, on tuning seeds), and every signal's per-step AUROC for "this episode fails from here".

``--sample`` lets the policy act as ``learn`` collects (sampled actions at ``collection_guidance``) instead of
deterministically. With it, the timing over every episode where both a signal and the watching human come is the
counterfactual twin of the study's "request first": in training a request pauses the robot, and so stops the unseen
judgement of the stall it asked about; here nothing is honoured, so both are judged on the same trajectory.

    python -m study.diagnoses.request_timeline logs/study3/main/RECAP_both/seed_0 -o docs/images/request_timeline.png
    python -m study.diagnoses.request_timeline logs/s5/main/RECAP_both/seed_1000 logs/s5/main/RECAP_both/seed_1001 --sweep
    python -m study.diagnoses.request_timeline logs/study5/main/RECAP_both/seed_* --sample --progress-threshold 4 \
        --output-json F
"""

from __future__ import annotations

import argparse
import json
import pathlib

import gymnasium as gym
import numpy as np
import torch as th

import sb3_recap  # noqa: F401
from sb3_recap import RECAP
from sb3_recap.common.buffers import EpisodeBuffer
from sb3_recap.common.calibration import threshold_for_request_rate
from sb3_recap.common.wrappers import InterventionWrapper
from sb3_recap.envs import ReachExpert
from sb3_recap.plots import first_crossing, plot_request_timeline
from sb3_recap.recap.metrics import auroc
from study.report import request_first_and_lead, timing_summary
from study.reporting import report

SWEEP_WINDOWS = (3, 5, 8, 12)
SWEEP_THRESHOLDS = (1.0, 2.0, 3.0, 4.0, 6.0)


def risk_threshold(model: RECAP, buffer: EpisodeBuffer) -> float:
    """Risk's theta as RECAP calibrates it: the target request rate on the robot's steps of the newest iteration."""
    risks = model.critics.failure_probability(buffer.observations[model._recent_robot_steps(buffer)])
    return threshold_for_request_rate(risks, model.target_request_rate)


def steps_lost(model: RECAP, values: np.ndarray, window: int) -> np.ndarray:
    """The progress signal along one episode's values, computed by RECAP's own rule with this ``window``."""
    model.progress_window, model._progress_history, model._human_busy = window, None, np.zeros(1, dtype=bool)
    lost = []
    for step, value in enumerate(values):
        model._last_episode_starts = np.array([step == 0])
        lost.append(model.steps_lost(np.array([value]))[0])
    return np.array(lost)


def play(model: RECAP, seed: int, n_episodes: int, sample: bool = False) -> list[dict[str, np.ndarray]]:
    """
    Each episode's distances, values, both scores and the passive human's judgement, the policy acting alone:
    deterministically, or (``sample``) as ``learn`` collects, sampling at ``collection_guidance``.
    """
    env = InterventionWrapper(gym.make("RecapReach-v0"), expert=ReachExpert(), trigger="requests")
    env.reset(seed=seed)
    th.manual_seed(seed)  # the sampled actions' noise
    if sample and model.collection_guidance is not None:
        model.policy.guidance = model.collection_guidance
    episodes = []
    for _ in range(n_episodes):
        observation, _ = env.reset()
        rows: dict[str, list] = {"distance": [], "value": [], "novelty": [], "risk": [], "passive": []}
        done = False
        while not done:
            novelty, risk, value = model.critics.request_scores_numpy(observation[None])
            action, _ = model.predict(observation, deterministic=not sample)
            observation, _, terminated, truncated, info = env.step(action)
            rows["distance"].append(info["distance"])
            rows["novelty"].append(novelty[0])
            rows["risk"].append(risk[0])
            rows["value"].append(value[0])
            rows["passive"].append(info["passive_would_take_over"])
            done, success, reason = terminated or truncated, bool(info["is_success"]), info["failure"]
        outcome = "success" if success else f"failure: {reason}" if reason else "time-out"
        episodes.append({**{key: np.array(value) for key, value in rows.items()}, "success": success, "outcome": outcome})
    env.close()
    return episodes


def timing(episodes: list[dict], signal: str, theta: float) -> str:
    """When ``signal`` first exceeds ``theta`` in the failed episodes, against the watching human, and how often it
    would ask in the successful ones (its cost)."""
    failed = [episode for episode in episodes if not episode["success"]]
    succeeded = [episode for episode in episodes if episode["success"]]
    asked = [first_crossing(episode[signal], theta) for episode in failed]
    passive = [first_crossing(episode["passive"].astype(float), 0.5) for episode in failed]
    both = [(a, p) for a, p in zip(asked, passive, strict=True) if a >= 0 and p >= 0]
    first = np.mean([a < p for a, p in both]) if both else float("nan")
    lead = np.median([p - a for a, p in both]) if both else float("nan")
    ahead_of_end = [len(e["distance"]) - 1 - a for e, a in zip(failed, asked, strict=True) if a >= 0]
    before_end = np.median(ahead_of_end) if ahead_of_end else float("nan")
    false_alarms = np.mean([first_crossing(episode[signal], theta) >= 0 for episode in succeeded]) if succeeded else 0.0
    return (
        f"asks in {sum(a >= 0 for a in asked)} of {len(failed)} failures; before the watching human in {first:.2f} of "
        f"{len(both)} (median lead {lead:+.0f}); median {before_end:.0f} steps before the end; asks in "
        f"{false_alarms:.2f} of {len(succeeded)} successes"
    )


def first_and_lead(episodes: list[dict], signal: str, theta: float) -> dict[str, float]:
    """
    ``signal``'s timing over every episode (successes too) against the watching human's: the share of episodes it
    would ask in; of the episodes where both come, how many, the share where the signal came first and the median
    lead (human's step − signal's step, the human's step being the one it would act from, as
    ``HumanEffortCallback`` records it); and, as a detector of the human's episodes, the share of them where it came
    first, and the share of the others where it asks at all (its false alarms).
    """
    asked = np.array([first_crossing(episode[signal], theta) for episode in episodes])
    passive = np.array([first_crossing(episode["passive"].astype(float), 0.5) for episode in episodes])
    # the study's own rule, on rows laid out as HumanEffortCallback.takeover_timing (length and success unused here)
    acting = np.where(passive >= 0, passive + 1, -1)
    timing = np.column_stack([np.zeros(len(episodes)), asked, acting, np.zeros(len(episodes))])
    return {"episodes": len(episodes), **timing_summary(timing)}


def steps_without_new_best(values: np.ndarray, max_episode_steps: int, window: int) -> np.ndarray:
    """
    A variant of the progress signal, offline only: the steps of the last ``window`` that did not lower the best
    predicted steps-to-success so far, ``window - (best(t - window) - best(t))`` with ``best(t) = min T(s_0..s_t)``
    (the watching human's patience rule, read on the value instead of the distance); NaN before a full window.
    """
    best = np.minimum.accumulate(-np.asarray(values, dtype=np.float64) * max_episode_steps)
    lost = np.full(len(best), np.nan)
    lost[window:] = window - (best[:-window] - best[window:])
    return lost


def anticipation_auroc(episodes: list[dict], signal: str) -> float:
    """
    How well ``signal`` tells, before the watching human acts, the episodes where the human would step in from the
    others, at every theta at once: the AUROC of each episode's highest score, over the steps before the human's
    acting step in the human's episodes and over the whole episode in the others. At a theta, the first share is the
    share of the human's episodes where the signal comes first, the second its false alarms.
    """
    highest, human = [], []
    for episode in episodes:
        passive = first_crossing(episode["passive"].astype(float), 0.5)
        scores = episode[signal][: passive + 1] if passive >= 0 else episode[signal]
        finite = scores[np.isfinite(scores)]
        highest.append(finite.max() if len(finite) else -np.inf)
        human.append(passive >= 0)
    return auroc(np.array(highest), np.array(human))


def per_step_auroc(episodes: list[dict], signal: str) -> tuple[float, float]:
    """AUROC of a signal's per-step score for "this episode fails from here", on all steps and on the first 30."""
    scores = np.concatenate([episode[signal] for episode in episodes])
    fails = np.concatenate([np.full(len(episode[signal]), not episode["success"]) for episode in episodes])
    early = np.concatenate([np.arange(len(episode[signal])) < 30 for episode in episodes])
    finite = np.isfinite(scores)  # the progress signal has no score before its first full window
    return auroc(scores[finite], fails[finite]), auroc(scores[finite & early], fails[finite & early])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("runs", nargs="+", help="study run folders: model.zip and episodes.npz")
    parser.add_argument("--episodes", type=int, default=100)
    parser.add_argument("--seed", type=int, help="first evaluation episode's seed (default 10,000 + the run's seed)")
    parser.add_argument("--progress-window", type=int, help="default: the model's own progress_window")
    parser.add_argument("--progress-threshold", type=float, help="default: the threshold in force in the model")
    parser.add_argument("--sweep", action="store_true", help="the progress signal over a grid of windows and thresholds")
    parser.add_argument("--sample", action="store_true", help="act as learn() collects: sampled, at collection_guidance")
    parser.add_argument("--output-json", help="append one row per run: each signal's timing over every episode")
    parser.add_argument("-o", "--output", help="plot the first failed episode where every signal and the human act")
    args = parser.parse_args()
    episodes, thresholds = [], {}
    for run in args.runs:
        folder = pathlib.Path(run)
        model = RECAP.load(folder / "model.zip", device="cpu")
        buffer = EpisodeBuffer.load(folder / "episodes.npz")
        window = args.progress_window or model.progress_window
        thresholds = {
            "novelty": model.uncertainty_threshold,
            "risk": risk_threshold(model, buffer),
            "progress": args.progress_threshold or model.steps_lost_threshold,
        }
        if not np.isfinite(thresholds["progress"]):
            parser.error(f"{folder}'s model has no calibrated progress threshold: give --progress-threshold")
        seed = args.seed if args.seed is not None else 10_000 + int(folder.name.rsplit("_", 1)[-1])
        played = play(model, seed, args.episodes, sample=args.sample)
        for episode in played:
            episode["progress"] = steps_lost(model, episode["value"], window)
            episode["progress_best"] = steps_without_new_best(episode["value"], model.max_episode_steps, window)
            episode["clock"] = np.arange(len(episode["value"]), dtype=np.float64)  # the baseline: the step alone
            for size in SWEEP_WINDOWS if args.sweep else ():
                episode[f"progress_{size}"] = steps_lost(model, episode["value"], size)
        failed = [episode for episode in played if not episode["success"]]
        theta = ", ".join(f"{name} {value:.3g}" for name, value in thresholds.items())
        print(f"{folder}: {len(failed)} of {len(played)} episodes failed; θ {theta} (progress window {window})")
        for index, episode in enumerate(failed):
            passive = first_crossing(episode["passive"].astype(float), 0.5)
            crossings = {name: first_crossing(episode[name], theta) for name, theta in thresholds.items()}
            print(
                f"  failed episode {index} ({episode['outcome']}): {len(episode['distance'])} steps, closest "
                f"{episode['distance'].min():.3f} m; "
                + ", ".join(f"{name} asks at {step}" for name, step in crossings.items())
                + f", watching human at {passive}"
            )
        for name, theta in thresholds.items():
            print(f"  {name}: {timing(played, name, theta)}")
        row = {
            "run": str(folder),
            "sample": args.sample,
            "request_on": model.request_on,
            "seed": seed,
            "thresholds": thresholds,
        }
        row["timing"] = {name: first_and_lead(played, name, theta) for name, theta in thresholds.items()}
        signals = (*thresholds, "progress_best", "clock")
        row["anticipation_auroc"] = {name: anticipation_auroc(played, name) for name in signals}
        record = folder / "record.json"
        if record.exists():  # the same run's training figure, judged online, for comparison
            first, lead = request_first_and_lead(json.loads(record.read_text()))
            row["online"] = {"request_first": first, "median_lead": lead}
        if args.output_json:
            report(row, args.output_json)
        episodes += played
    if len(args.runs) > 1:  # the per-run thetas differ for novelty and risk: only the fixed progress theta pools
        print(f"all {len(args.runs)} runs, progress: {timing(episodes, 'progress', thresholds['progress'])}")
    if args.sweep:
        for size in SWEEP_WINDOWS:
            for theta in SWEEP_THRESHOLDS:
                if theta < size:
                    print(f"progress window {size:2d}, θ {theta:g}: {timing(episodes, f'progress_{size}', theta)}")
        for name in ("novelty", "risk", *(f"progress_{size}" for size in SWEEP_WINDOWS)):
            every, early = per_step_auroc(episodes, name)
            print(f"AUROC of {name} for 'this episode fails from here': {every:.3f} (first 30 steps: {early:.3f})")
    plotted = next(
        (
            episode
            for episode in episodes
            if not episode["success"]
            and first_crossing(episode["passive"].astype(float), 0.5) >= 0
            and min(first_crossing(episode[name], theta) for name, theta in thresholds.items()) >= 0
        ),
        None,
    )
    if args.output and plotted is not None:
        passive = first_crossing(plotted["passive"].astype(float), 0.5)
        signals = {
            "novelty u(s)": (plotted["novelty"], thresholds["novelty"]),
            "risk P(fail)": (plotted["risk"], thresholds["risk"]),
            "progress: steps lost": (plotted["progress"], thresholds["progress"]),
        }
        env = gym.make("RecapReach-v0")
        success_distance = env.unwrapped.success_threshold
        env.close()
        outcome = plotted["outcome"]
        written = plot_request_timeline(plotted["distance"], signals, args.output, passive, success_distance, outcome)
        print(f"wrote {written}")


if __name__ == "__main__":
    main()
