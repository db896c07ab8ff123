"""`make train`: RECAP on RecapReach-v0 with noisy demonstrations and passive corrections, then an evaluation.

python scripts/train_recap.py [--timesteps 20000] [--seed 0] [--output logs/recap_reach]
"""

import argparse
import pathlib

import sb3_recap  # noqa: F401
from sb3_recap import RECAP
from sb3_recap.envs import ReachExpert
from sb3_recap.evaluation import evaluate_success_rate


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

    success = evaluate_success_rate(model, n_episodes=args.eval_episodes, seed=10_000 + args.seed)
    human = int(model.episode_buffer.interventions.sum())
    print(f"\nevaluation: success rate {success:.2f} over {args.eval_episodes} episodes (deterministic, no human)")
    print(f"training: {model.num_timesteps} env steps, {human} of them by the expert, {model.iteration} iterations")
    print(f"model saved to {output}.zip, episodes to {buffer_path}")


if __name__ == "__main__":
    main()
