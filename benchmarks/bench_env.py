"""Speed of RecapReach-v0 against its physics limit, and of ReachExpert on a batch, measured in one run.

python -m benchmarks.bench_env [--steps 20000]
"""

import argparse
import platform
import time

import gymnasium as gym
import mujoco
import numpy as np

import sb3_recap  # noqa: F401
from sb3_recap.envs import ReachExpert


def env_steps_per_second(n_steps: int) -> float:
    env = gym.make("RecapReach-v0")
    env.action_space.seed(0)
    env.reset(seed=0)
    actions = [env.action_space.sample() for _ in range(n_steps)]  # sampling is not part of the env's cost
    start = time.perf_counter()
    for action in actions:
        _, _, terminated, truncated, _ = env.step(action)
        if terminated or truncated:
            env.reset()
    return n_steps / (time.perf_counter() - start)


def physics_limit(n_substeps: int, frame_skip: int) -> float:
    """Raw mj_step rate on the same model from the env's start pose, divided by the substeps of one env step."""
    env = gym.make("RecapReach-v0").unwrapped
    env.reset(seed=0)
    model, data = env.model, env.data
    start = time.perf_counter()
    for _ in range(n_substeps):
        mujoco.mj_step(model, data)
    return n_substeps / (time.perf_counter() - start) / frame_skip


def expert_observations_per_second(batch_size: int = 64, repeats: int = 300) -> float:
    env = gym.make("RecapReach-v0")
    observations = np.stack([env.reset(seed=seed)[0] for seed in range(batch_size)])
    expert = ReachExpert()
    start = time.perf_counter()
    for _ in range(repeats):
        expert.predict(observations)
    return batch_size * repeats / (time.perf_counter() - start)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--steps", type=int, default=20_000)
    args = parser.parse_args()
    frame_skip = gym.make("RecapReach-v0").unwrapped.frame_skip
    limit = physics_limit(args.steps * frame_skip // 2, frame_skip)
    env_rate = env_steps_per_second(args.steps)
    expert_rate = expert_observations_per_second()
    machine = platform.processor() or platform.machine()
    print(f"machine: {machine}, python {platform.python_version()}, mujoco {mujoco.__version__}")
    print(f"RecapReach-v0 (gym.make, random actions): {env_rate:,.0f} env steps/s")
    print(f"physics limit (mj_step rate / {frame_skip} substeps): {limit:,.0f} env steps/s")
    print(f"ratio env / limit: {env_rate / limit:.2f}  (target >= 0.5)")
    print(f"ReachExpert.predict, batch of 64: {expert_rate:,.0f} obs/s  (target >= 5,000)")


if __name__ == "__main__":
    main()
