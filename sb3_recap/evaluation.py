"""Success rate of a policy by SB3's ``evaluate_policy``: deterministic, seeded, no human."""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from stable_baselines3.common.evaluation import evaluate_policy


def evaluate_success_rate(
    model: Any, env_id: str = "RecapReach-v0", n_episodes: int = 100, seed: int = 0, **env_kwargs: Any
) -> float:
    """
    Share of ``n_episodes`` that end with ``info["is_success"]``, acting deterministically (RECAP: on "positive").

    :param model: anything with SB3's ``predict``.
    :param env_id: a fresh env without interventions is made from this id.
    :param n_episodes: evaluation episodes (>= 100 for a standard error near 5 points).
    :param seed: seeds the sequence of evaluation episodes.
    :param env_kwargs: keyword arguments of the env.
    """
    env = gym.make(env_id, **env_kwargs)
    env.reset(seed=seed)
    successes: list[bool] = []

    def record(local_vars: dict, _globals: dict) -> None:
        if local_vars["done"]:
            successes.append(bool(local_vars["info"].get("is_success", False)))

    evaluate_policy(model, env, n_eval_episodes=n_episodes, deterministic=True, callback=record, warn=False)
    env.close()
    return float(np.mean(successes))
