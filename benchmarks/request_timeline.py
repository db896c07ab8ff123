"""
When each request signal would ask, against when a watching human steps in and when the episode fails (issue 16).

A saved run's policy plays ``--episodes`` seeded evaluation episodes alone, inside an ``InterventionWrapper`` in
requests mode that is never asked: the robot acts throughout, and the passive human's judgement runs unseen
(``info["passive_would_take_over"]``). Every step is scored by the run's final value ensemble: novelty
``u = Var_i V_i(s)`` against the run's own theta, and risk ``P(failure bin)`` against a theta calibrated as RECAP
calibrates it (the run's ``target_request_rate`` on the robot's steps of its last iteration). Per failed episode it
reports the first step above each theta, the passive human's first step and the failure, and plots one of them.

    python benchmarks/request_timeline.py logs/study3/main/RECAP_both/seed_0 -o docs/images/request_timeline.png
"""

from __future__ import annotations

import argparse
import pathlib

import gymnasium as gym
import numpy as np

import sb3_recap  # noqa: F401
from sb3_recap import RECAP
from sb3_recap.common.buffers import EpisodeBuffer
from sb3_recap.common.calibration import threshold_for_request_rate
from sb3_recap.common.wrappers import InterventionWrapper
from sb3_recap.envs import ReachExpert
from sb3_recap.plots import first_crossing, plot_request_timeline


def risk_threshold(model: RECAP, buffer: EpisodeBuffer) -> float:
    """Risk's theta as RECAP calibrates it: the target request rate on the robot's steps of the newest iteration."""
    risks = model.critics.failure_probability(buffer.observations[model._recent_robot_steps(buffer)])
    return threshold_for_request_rate(risks, model.target_request_rate)


def play(model: RECAP, seed: int, n_episodes: int) -> list[dict[str, np.ndarray]]:
    """Each episode's distances, both scores and the passive human's judgement, the policy acting alone."""
    env = InterventionWrapper(gym.make("RecapReach-v0"), expert=ReachExpert(), trigger="requests")
    env.reset(seed=seed)
    episodes = []
    for _ in range(n_episodes):
        observation, _ = env.reset()
        rows: dict[str, list] = {"distance": [], "novelty": [], "risk": [], "passive": []}
        done = False
        while not done:
            novelty, risk, _ = model.critics.request_scores_numpy(observation[None])
            action, _ = model.predict(observation, deterministic=True)
            observation, _, terminated, truncated, info = env.step(action)
            rows["distance"].append(info["distance"])
            rows["novelty"].append(novelty[0])
            rows["risk"].append(risk[0])
            rows["passive"].append(info["passive_would_take_over"])
            done, success, reason = terminated or truncated, bool(info["is_success"]), info["failure"]
        outcome = "success" if success else f"failure: {reason}" if reason else "time-out"
        episodes.append({**{key: np.array(value) for key, value in rows.items()}, "success": success, "outcome": outcome})
    env.close()
    return episodes


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("run", help="a study run's folder: model.zip and episodes.npz")
    parser.add_argument("--episodes", type=int, default=100)
    parser.add_argument("--seed", type=int, help="first evaluation episode's seed (default 10,000 + the run's seed)")
    parser.add_argument("-o", "--output", help="plot the first failed episode where both signals and the human act")
    args = parser.parse_args()
    folder = pathlib.Path(args.run)
    model = RECAP.load(folder / "model.zip", device="cpu")
    buffer = EpisodeBuffer.load(folder / "episodes.npz")
    thresholds = {"novelty": model.uncertainty_threshold, "risk": risk_threshold(model, buffer)}
    seed = args.seed if args.seed is not None else 10_000 + int(folder.name.rsplit("_", 1)[-1])
    episodes = play(model, seed, args.episodes)
    failed = [episode for episode in episodes if not episode["success"]]
    theta = f"θ novelty {thresholds['novelty']:.3g}, risk {thresholds['risk']:.3g}"
    print(f"{folder}: {len(failed)} of {len(episodes)} episodes failed; {theta}")
    plotted = None
    for index, episode in enumerate(failed):
        passive = first_crossing(episode["passive"].astype(float), 0.5)
        crossings = {name: first_crossing(episode[name], theta) for name, theta in thresholds.items()}
        end = len(episode["distance"]) - 1
        print(
            f"  failed episode {index} ({episode['outcome']}): {end + 1} steps, closest {episode['distance'].min():.3f} m; "
            + ", ".join(f"{name} asks at {step}" for name, step in crossings.items())
            + f", watching human at {passive}"
        )
        if plotted is None and passive >= 0 and min(crossings.values()) >= 0:
            plotted = episode, passive
    for name, theta in thresholds.items():
        asked = [first_crossing(episode[name], theta) for episode in failed]
        passive = [first_crossing(episode["passive"].astype(float), 0.5) for episode in failed]
        both = [(a, p) for a, p in zip(asked, passive, strict=True) if a >= 0 and p >= 0]
        first = np.mean([a < p for a, p in both]) if both else float("nan")
        lead = np.median([p - a for a, p in both]) if both else float("nan")
        ahead_of_end = [len(e["distance"]) - 1 - a for e, a in zip(failed, asked, strict=True) if a >= 0]
        before_end = np.median(ahead_of_end) if ahead_of_end else float("nan")
        print(
            f"  {name}: asks in {sum(a >= 0 for a in asked)} of {len(failed)} failures; before the watching human in "
            f"{first:.2f} of {len(both)} (median lead {lead:+.0f}); median {before_end:.0f} steps before the end"
        )
    if args.output and plotted is not None:
        episode, passive = plotted
        signals = {
            "novelty u(s)": (episode["novelty"], thresholds["novelty"]),
            "risk P(fail)": (episode["risk"], thresholds["risk"]),
        }
        env = gym.make("RecapReach-v0")
        success_distance = env.unwrapped.success_threshold
        env.close()
        outcome = episode["outcome"]
        written = plot_request_timeline(episode["distance"], signals, args.output, passive, success_distance, outcome)
        print(f"wrote {written}")


if __name__ == "__main__":
    main()
