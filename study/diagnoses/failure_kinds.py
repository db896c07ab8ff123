"""
How a saved model's evaluation episodes fail: success, time-out or a safety failure, with the closest and the final
distance of each failed episode and its mean |action|. Episode i is seeded ``--eval-seed`` + i.

``--expert-finish RADIUS`` is an oracle finish: once the hand is within RADIUS metres of the target, a noise-free
``ReachExpert`` acts for the rest of the episode. Against the same episodes without it, it sizes how much success
is lost in the final approach alone.

    python -m study.diagnoses.failure_kinds logs/diag/recap/recap/RecapReach-v0_1/RecapReach-v0.zip --algo recap
    python -m study.diagnoses.failure_kinds MODEL.zip --algo hg_dagger --expert-finish 0.12
"""

from __future__ import annotations

import argparse
import collections

import gymnasium as gym
import numpy as np

import sb3_recap  # noqa: F401
from sb3_recap import RECAP
from sb3_recap.envs import ReachExpert
from sb3_recap.hg_dagger import HGDAgger

ALGORITHMS = {"recap": RECAP, "hg_dagger": HGDAgger}


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("model", help="a saved RECAP or HG-DAgger model (.zip)")
    parser.add_argument("--algo", choices=sorted(ALGORITHMS), required=True)
    parser.add_argument("--episodes", type=int, default=100)
    parser.add_argument("--eval-seed", type=int, default=10_000)
    parser.add_argument("--expert-finish", type=float, metavar="RADIUS", help="a clean expert acts within RADIUS metres")
    args = parser.parse_args(argv)
    if args.expert_finish is not None and not args.expert_finish > 0:
        parser.error(f"--expert-finish must be a positive distance in metres, got {args.expert_finish}")
    model = ALGORITHMS[args.algo].load(args.model, device="cpu")
    env = gym.make("RecapReach-v0")
    expert = ReachExpert(noise=0.0)
    kinds: collections.Counter[str] = collections.Counter()
    for index in range(args.episodes):
        observation, info = env.reset(seed=args.eval_seed + index)
        closest, speeds, done, finishing = info["distance"], [], False, False
        while not done:
            finishing = finishing or (args.expert_finish is not None and info["distance"] < args.expert_finish)
            action, _ = (expert if finishing else model).predict(observation, deterministic=True)
            speeds.append(float(np.abs(action).mean()))
            observation, _, terminated, truncated, info = env.step(action)
            closest, done = min(closest, info["distance"]), terminated or truncated
        kind = "success" if info["is_success"] else (info["failure"] or "time-out")
        kinds[kind] += 1
        if kind != "success":
            print(
                f"episode {index}: {kind} after {len(speeds)} steps, closest {closest:.3f} m, final {info['distance']:.3f} m, "
                f"mean |action| {np.mean(speeds):.2f}"
            )
    print(dict(kinds))


if __name__ == "__main__":
    main()
