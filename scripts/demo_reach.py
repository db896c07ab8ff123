"""A short look at RecapReach-v0: the scripted expert, a noisy expert and a random policy, 20 episodes each."""

import gymnasium as gym
import numpy as np
from tqdm import tqdm

import sb3_recap  # noqa: F401
from sb3_recap.envs import ReachExpert


def success_rate(env: gym.Env, act, n_episodes: int, label: str) -> float:
    successes = []
    for seed in tqdm(range(n_episodes), desc=label):
        obs, _ = env.reset(seed=seed)
        terminated = truncated = False
        while not (terminated or truncated):
            obs, _, terminated, truncated, info = env.step(act(obs))
        successes.append(info["is_success"])
    return float(np.mean(successes))


if __name__ == "__main__":
    env = gym.make("RecapReach-v0")
    env.action_space.seed(0)
    expert, noisy = ReachExpert(), ReachExpert(noise=3.0, seed=0)
    rates = {
        "expert": success_rate(env, lambda obs: expert.predict(obs)[0], 20, "expert"),
        "noisy expert (noise=3)": success_rate(env, lambda obs: noisy.predict(obs)[0], 20, "noisy expert"),
        "random": success_rate(env, lambda obs: env.action_space.sample(), 20, "random"),
    }
    for name, rate in rates.items():
        print(f"{name:>24}: success rate {rate:.2f}")
