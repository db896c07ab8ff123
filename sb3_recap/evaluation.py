"""Success rate of a policy by SB3's ``evaluate_policy``: deterministic, seeded, no human."""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from stable_baselines3.common.evaluation import evaluate_policy
from stable_baselines3.common.vec_env import DummyVecEnv, VecEnv, VecNormalize


def evaluate_success_rate(
    model: Any,
    env_id: str = "RecapReach-v0",
    n_episodes: int = 100,
    seed: int = 0,
    vec_normalize_path: str | None = None,
    **env_kwargs: Any,
) -> float:
    """
    Share of ``n_episodes`` that end with ``info["is_success"]``, acting deterministically (RECAP: on "positive").

    :param model: anything with SB3's ``predict``.
    :param env_id: a fresh env without interventions is made from this id.
    :param n_episodes: evaluation episodes (>= 100 for a standard error near 5 points).
    :param seed: seeds the sequence of evaluation episodes.
    :param vec_normalize_path: observation statistics (``vecnormalize.pkl``) the model was trained with, if any.
    :param env_kwargs: keyword arguments of the env.
    """
    env = gym.make(env_id, **env_kwargs)
    env.reset(seed=seed)
    if vec_normalize_path is not None:
        # the statistics are frozen: evaluation must not update them, and rewards stay raw
        env = VecNormalize.load(vec_normalize_path, DummyVecEnv([lambda: env]))
        env.training, env.norm_reward = False, False
    try:
        return success_rate(model, env, n_episodes)
    finally:
        env.close()


def success_rate(model: Any, env: gym.Env | VecEnv, n_episodes: int) -> float:
    """
    Share of ``n_episodes`` of ``env`` (seeded and wrapped by the caller) that end with ``info["is_success"]``,
    acting deterministically.
    """
    successes: list[bool] = []

    def record(local_vars: dict, _globals: dict) -> None:
        if local_vars["done"]:
            successes.append(bool(local_vars["info"].get("is_success", False)))

    evaluate_policy(model, env, n_eval_episodes=n_episodes, deterministic=True, callback=record, warn=False)
    return float(np.mean(successes))


def main(argv: list[str] | None = None) -> None:
    """``python -m sb3_recap.evaluation -f logs --algo recap``: success rate of the latest zoo run's model."""
    import argparse
    import os

    from rl_zoo3.utils import ALGOS, get_latest_run_id

    import sb3_recap  # noqa: F401
    from sb3_recap.zoo import register

    register()
    parser = argparse.ArgumentParser(prog="python -m sb3_recap.evaluation", description=main.__doc__)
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
    env_kwargs = {"reward_type": "dense"} if args.algo != "recap" and args.env == "RecapReach-v0" else {}
    statistics = os.path.join(algo_folder, f"{args.env}_{exp_id}", args.env, "vecnormalize.pkl")
    statistics = statistics if os.path.exists(statistics) else None
    rate = evaluate_success_rate(model, args.env, args.n_episodes, args.seed, statistics, **env_kwargs)
    print(f"evaluation: success rate {rate:.2f} over {args.n_episodes} episodes (deterministic, no human), model {path}")


if __name__ == "__main__":
    main()
