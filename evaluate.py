"""Success rate of a zoo run's model, RECAP included: ``python evaluate.py -f logs --algo recap --env RecapReach-v0``.

The policy acts deterministically (RECAP: conditioned on "positive"), with no human, on 100 seeded episodes.
"""

import argparse
import os

from rl_zoo3.utils import ALGOS, get_latest_run_id

from sb3_recap.common.evaluation import evaluate_success_rate
from sb3_recap.zoo import register


def main(argv: list[str] | None = None) -> None:
    """Success rate of the latest zoo run's model."""
    register()
    parser = argparse.ArgumentParser(description=main.__doc__)
    parser.add_argument("-f", "--folder", default="logs")
    parser.add_argument("--algo", default="recap")
    parser.add_argument("--env", default="RecapReach-v0")
    parser.add_argument("--exp-id", type=int, default=0, help="run number; 0 takes the latest")
    parser.add_argument("-n", "--n-episodes", type=int, default=100)
    parser.add_argument("--seed", type=int, default=10_000)
    args = parser.parse_args(argv)
    algo_folder = os.path.join(args.folder, args.algo)
    exp_id = args.exp_id or get_latest_run_id(algo_folder, args.env)
    path = os.path.join(algo_folder, f"{args.env}_{exp_id}", f"{args.env}.zip")
    if not os.path.exists(path):
        raise SystemExit(f"no trained model at {path}")
    model = ALGOS[args.algo].load(path)
    # success does not depend on the reward; the dense one is what the RL baselines were trained on
    env_kwargs = {"reward_type": "dense"} if args.algo not in ("recap", "hg_dagger") and args.env == "RecapReach-v0" else {}
    statistics = os.path.join(algo_folder, f"{args.env}_{exp_id}", args.env, "vecnormalize.pkl")
    statistics = statistics if os.path.exists(statistics) else None
    rate = evaluate_success_rate(model, args.env, args.n_episodes, args.seed, statistics, **env_kwargs)
    print(f"evaluation: success rate {rate:.2f} over {args.n_episodes} episodes (deterministic, no human), model {path}")


if __name__ == "__main__":
    main()
