"""`make train`: RECAP on RecapReach-v0 with noisy demonstrations and passive corrections, then an evaluation.

python scripts/train_recap.py [--timesteps 20000] [--seed 0] [--output logs/recap_reach]
"""

import argparse
import pathlib

import gymnasium as gym
import numpy as np
from stable_baselines3.common.evaluation import evaluate_policy

import sb3_recap  # noqa: F401
from sb3_recap import RECAP
from sb3_recap.envs import ReachExpert


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--timesteps", type=int, default=20_000)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--eval-episodes", type=int, default=100)
    parser.add_argument("--output", default="logs/recap_reach")
    args = parser.parse_args()

    model = RECAP("MlpPolicy", "RecapReach-v0", expert=ReachExpert(noise=1.0, seed=args.seed), seed=args.seed, verbose=1)
    model.learn(args.timesteps, progress_bar=True)
    output = pathlib.Path(args.output)
    output.parent.mkdir(parents=True, exist_ok=True)
    model.save(output)
    buffer_path = model.save_episode_buffer(output.with_name(output.name + "_episodes"))

    env = gym.make("RecapReach-v0")
    env.reset(seed=10_000 + args.seed)
    successes = []
    evaluate_policy(
        model,
        env,
        n_eval_episodes=args.eval_episodes,
        deterministic=True,
        warn=False,
        callback=lambda local_vars, _: successes.append(local_vars["info"]["is_success"]) if local_vars["done"] else None,
    )
    human = int(model.episode_buffer.interventions.sum())
    print(f"\nevaluation: success rate {np.mean(successes):.2f} over {args.eval_episodes} episodes (deterministic, no human)")
    print(f"training: {model.num_timesteps} env steps, {human} of them by the expert, {model.iteration} iterations")
    print(f"model saved to {output}.zip, episodes to {buffer_path}")


if __name__ == "__main__":
    main()
