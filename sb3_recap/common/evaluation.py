"""Success rate of a policy by SB3's ``evaluate_policy``: deterministic, seeded, no human."""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from stable_baselines3.common.evaluation import evaluate_policy
from stable_baselines3.common.vec_env import DummyVecEnv, VecEnv, VecNormalize

from sb3_recap.common.utils import check_bool


def evaluate_success_rate(
    model: Any,
    env_id: str | None = None,
    n_episodes: int = 100,
    seed: int = 0,
    vec_normalize_path: str | None = None,
    **env_kwargs: Any,
) -> float:
    """
    Share of ``n_episodes`` that end with ``info["is_success"]``, acting deterministically (RECAP: on "positive").

    :param model: anything with SB3's ``predict``.
    :param env_id: a fresh env without interventions is made from this id; None: the id (and keyword arguments) of
        the model's own env, which must then have a registered spec.
    :param n_episodes: evaluation episodes (>= 100 for a standard error near 5 points).
    :param seed: seeds the sequence of evaluation episodes.
    :param vec_normalize_path: observation statistics (``vecnormalize.pkl``) the model was trained with, if any.
    :param env_kwargs: keyword arguments of the env (with ``env_id=None``: on top of the model's env's).
    """
    return float(np.mean(evaluate_outcomes(model, env_id, n_episodes, seed, vec_normalize_path, **env_kwargs)[0]))


def evaluate_outcomes(
    model: Any,
    env_id: str | None = None,
    n_episodes: int = 100,
    seed: int = 0,
    vec_normalize_path: str | None = None,
    **env_kwargs: Any,
) -> tuple[np.ndarray, np.ndarray]:
    """Success flags and lengths of ``n_episodes`` seeded episodes, as :func:`evaluate_success_rate` plays them."""
    if env_id is None:
        env_id, own_kwargs = _model_env_spec(model)
        env_kwargs = {**own_kwargs, **env_kwargs}
    env = gym.make(env_id, **env_kwargs)
    env.reset(seed=seed)
    if vec_normalize_path is not None:
        # the statistics are frozen: evaluation must not update them, and rewards stay raw
        env = VecNormalize.load(vec_normalize_path, DummyVecEnv([lambda: env]))
        env.training, env.norm_reward = False, False
    try:
        return episode_outcomes(model, env, n_episodes)
    finally:
        env.close()


def _model_env_spec(model: Any) -> tuple[str, dict[str, Any]]:
    env = model.get_env() if callable(getattr(model, "get_env", None)) else None
    if env is None:
        raise ValueError("the model has no env to be evaluated on: pass env_id=... (a registered gymnasium id)")
    spec = env.get_attr("spec", indices=[0])[0]
    if spec is None or getattr(spec, "id", None) is None:
        raise ValueError("the model's env has no registered spec, so a fresh copy cannot be made: pass env_id=...")
    kwargs = {key: value for key, value in (spec.kwargs or {}).items() if key != "render_mode"}
    return spec.id, kwargs


def success_rate(model: Any, env: gym.Env | VecEnv, n_episodes: int) -> float:
    """
    Share of ``n_episodes`` of ``env`` (seeded and wrapped by the caller) that end with ``info["is_success"]``,
    acting deterministically.
    """
    return float(np.mean(episode_outcomes(model, env, n_episodes)[0]))


def episode_outcomes(model: Any, env: gym.Env | VecEnv, n_episodes: int) -> tuple[np.ndarray, np.ndarray]:
    """
    Success flags and lengths of ``n_episodes`` of ``env`` (seeded and wrapped by the caller), acting
    deterministically with SB3's ``evaluate_policy``.
    """
    successes: list[bool] = []

    def record(local_vars: dict, _globals: dict) -> None:
        if local_vars["done"]:
            success = local_vars["info"].get("is_success", False)
            check_bool("info['is_success']", success)  # bool("False") would count as a success
            successes.append(bool(success))

    _, lengths = evaluate_policy(
        model, env, n_eval_episodes=n_episodes, deterministic=True, callback=record, warn=False, return_episode_rewards=True
    )
    return np.asarray(successes[:n_episodes], dtype=bool), np.asarray(lengths, dtype=np.int64)


def throughput(successes: np.ndarray, lengths: np.ndarray) -> dict[str, float]:
    """
    What the evaluation episodes say about speed: the mean length of the successful ones and successes per 1,000
    env steps (pi*0.6's throughput), next to the success rate.

    :param successes: per-episode success flags.
    :param lengths: per-episode lengths in env steps.
    """
    successes, lengths = np.asarray(successes, dtype=bool), np.asarray(lengths, dtype=np.float64)
    if successes.shape != lengths.shape or successes.ndim != 1 or len(successes) == 0:
        raise ValueError(
            f"successes and lengths must be 1-D, non-empty and of one length, got {successes.shape} and {lengths.shape}"
        )
    return {
        "success_rate": float(successes.mean()),
        "mean_success_length": float(lengths[successes].mean()) if successes.any() else float("nan"),
        "successes_per_1000_steps": float(1000.0 * successes.sum() / lengths.sum()),
    }
