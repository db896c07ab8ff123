"""
How large ReachExpert's noise is next to its own actions: the per-dimension spread (std) and mean magnitude of the
clean expert's actions over its own episodes, against the noise levels the study uses. ``--within RADIUS`` also
reports the steps taken with the hand within RADIUS metres of the target (the final approach) on their own.

    python -m study.diagnoses.expert_noise_scale --episodes 50 [--within 0.12]
"""

from __future__ import annotations

import argparse

import gymnasium as gym
import numpy as np

import sb3_recap  # noqa: F401
from sb3_recap.envs import ReachExpert


def clean_actions(n_episodes: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """
    Every action the clean expert takes on ``n_episodes`` seeded episodes, shape (steps, 7), and the hand's distance
    to the target when it was taken, shape (steps,).
    """
    env, expert, actions, distances = gym.make("RecapReach-v0"), ReachExpert(noise=0.0), [], []
    for episode in range(n_episodes):
        observation, info = env.reset(seed=seed + episode)
        done = False
        while not done:
            action, _ = expert.predict(observation)
            actions.append(action)
            distances.append(info["distance"])
            observation, _, terminated, truncated, info = env.step(action)
            done = terminated or truncated
    return np.asarray(actions), np.asarray(distances)


def describe(actions: np.ndarray, label: str) -> None:
    spread, magnitude = actions.std(axis=0), np.abs(actions).mean(axis=0)
    rms = np.sqrt((actions**2).mean(axis=0))
    print(f"{label}: {len(actions)} clean-expert actions (action range [-1, 1])")
    print("  per-dimension std:  " + " ".join(f"{value:.2f}" for value in spread))
    print("  per-dimension |a|:  " + " ".join(f"{value:.2f}" for value in magnitude))
    print("  per-dimension rms:  " + " ".join(f"{value:.2f}" for value in rms))
    print(f"  action norm: mean {np.linalg.norm(actions, axis=1).mean():.2f}")
    for noise in (0.3, 1.0):
        print(
            f"  noise {noise}: {noise / spread.mean():.1f}x the mean per-dimension std ({spread.mean():.2f}), "
            f"{noise / magnitude.mean():.1f}x the mean |a| ({magnitude.mean():.2f}), "
            f"{noise / rms.max():.1f}-{noise / rms.min():.1f}x the per-dimension rms"
        )


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--episodes", type=int, default=50)
    parser.add_argument("--seed", type=int, default=0, help="episode i is seeded SEED + i")
    parser.add_argument("--within", type=float, metavar="RADIUS", help="also the steps within RADIUS metres of the target")
    args = parser.parse_args(argv)
    if args.within is not None and not args.within > 0:
        parser.error(f"--within must be a positive distance in metres, got {args.within}")
    actions, distances = clean_actions(args.episodes, args.seed)
    describe(actions, f"every step of {args.episodes} episodes")
    if args.within is not None:
        near = distances < args.within
        describe(actions[near], f"within {args.within} m of the target ({near.mean():.0%} of the steps)")
        describe(actions[~near], f"farther than {args.within} m")


if __name__ == "__main__":
    main()
