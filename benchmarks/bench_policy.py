"""Speed of the flow-matching actor against the Gaussian one, measured as ratios in one run on this machine.

1. ``RECAP.predict`` latency for one observation (deterministic, as a deployed robot calls it): MlpPolicy, and
   FlowMlpPolicy with guidance 1 (one velocity evaluation per Euler step) and 1.5 (the conditional and
   unconditional halves batched in one evaluation per step), at the default 10 integration steps; and, with
   ``action_chunk=4`` open-loop, the mean over a chunk (one actor call every 4 steps).
2. Collection env steps per second (``collect_rollouts`` alone, no training, no human) for the same policies,
   on one RecapReach-v0 env.

Untrained networks: the cost of a forward does not depend on the weights.

    python -m benchmarks.bench_policy [--calls 2000] [--collection-steps 4000] [--output rows.jsonl]
"""

import argparse
import platform
import time

import gymnasium as gym
import numpy as np
import torch as th

import sb3_recap  # noqa: F401
from benchmarks.bench_recap import collection_fps
from sb3_recap import RECAP
from sb3_recap.common.argument_groups import group_arguments
from study.reporting import report

VARIANTS = {
    "MlpPolicy": dict(policy="MlpPolicy"),
    "FlowMlpPolicy": dict(policy="FlowMlpPolicy"),
    "FlowMlpPolicy, guidance 1.5": dict(policy="FlowMlpPolicy", guidance=1.5),
    "MlpPolicy, chunk 4 open-loop": dict(policy="MlpPolicy", action_chunk=4),
    "FlowMlpPolicy, chunk 4 open-loop": dict(policy="FlowMlpPolicy", action_chunk=4),
}


def make_model(policy: str, **kwargs) -> RECAP:
    return RECAP(policy, "RecapReach-v0", intervention="none", n_demo_episodes=0, seed=0, **group_arguments(RECAP, kwargs))


def predict_seconds(model: RECAP, observation: np.ndarray, calls: int) -> float:
    """Mean seconds of one ``predict`` call on one observation, chunk state passed back as a robot loop would."""
    state = None
    for _ in range(50):
        _, state = model.predict(observation, state=state, deterministic=True)
    start = time.perf_counter()
    for _ in range(calls):
        _, state = model.predict(observation, state=state, deterministic=True)
    return (time.perf_counter() - start) / calls


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--calls", type=int, default=2000)
    parser.add_argument("--collection-steps", type=int, default=4000)
    parser.add_argument("--output")
    args = parser.parse_args()
    print(f"machine: {platform.machine()}, {th.get_num_threads()} torch threads, torch {th.__version__}")
    observation, _ = gym.make("RecapReach-v0").reset(seed=0)
    rows = {}
    for name, kwargs in VARIANTS.items():
        model = make_model(**kwargs)
        rows[name] = {
            "variant": name,
            "predict_us": predict_seconds(model, observation, args.calls) * 1e6,
            "collection_fps": collection_fps(model, args.collection_steps)[0],
        }
    gaussian = rows["MlpPolicy"]
    for row in rows.values():
        row["predict_latency_ratio"] = row["predict_us"] / gaussian["predict_us"]
        row["collection_fps_ratio"] = row["collection_fps"] / gaussian["collection_fps"]
        row["torch_threads"] = th.get_num_threads()
        report(row, args.output)
    print("\n| Actor | predict, one observation [µs] | vs MlpPolicy | collection [env steps/s] | vs MlpPolicy |")
    print("|---|---|---|---|---|")
    for row in rows.values():
        print(
            f"| {row['variant']} | {row['predict_us']:.0f} | {row['predict_latency_ratio']:.2f}× | "
            f"{row['collection_fps']:.0f} | {row['collection_fps_ratio']:.2f}× |"
        )


if __name__ == "__main__":
    main()
