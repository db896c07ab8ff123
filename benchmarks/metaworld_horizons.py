"""
The episode limit of each Meta-World task: how often the default human (MetaWorldExpert: noise 0.3, lapses) succeeds
within T steps, for T = 100, 150, ..., 500, on seeded layouts. ``HORIZONS`` in sb3_recap/envs/metaworld.py is the
shortest T with success >= 0.8 (where none is, the shortest within 0.05 of the success at 500: :func:`shortest_limit`).

    python -m benchmarks.metaworld_horizons --rewrite benchmarks/results/metaworld_horizons.jsonl  # the table again

    OMP_NUM_THREADS=1 python -m benchmarks.metaworld_horizons --tasks pick-place-v3 push-v3 --episodes 100 --output F.jsonl
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np

from sb3_recap.envs.metaworld import DEFAULT_HORIZON, TASKS, MetaWorldExpert, make_metaworld

LIMITS = tuple(range(100, DEFAULT_HORIZON + 1, 50))


def success_by_limit(task: str, episodes: int, seed: int, **expert_kwargs) -> dict:
    """Success within each of LIMITS steps over ``episodes`` seeded episodes of the human alone."""
    env = make_metaworld(task, max_episode_steps=DEFAULT_HORIZON)
    expert = MetaWorldExpert(task, seed=seed, **expert_kwargs)
    lengths, successes, lapsed = [], [], []
    start = time.perf_counter()
    for episode in range(episodes):
        observation, _ = env.reset(seed=seed + episode)
        expert.new_episode()
        any_lapse = False
        for step in range(1, DEFAULT_HORIZON + 1):  # noqa: B007  (the length, read after the loop)
            action, _ = expert.predict(observation)
            any_lapse |= expert.lapsing
            observation, _, terminated, truncated, info = env.step(action)
            if terminated or truncated:
                break
        lengths.append(step)
        successes.append(bool(info["is_success"]))
        lapsed.append(any_lapse)
    env.close()
    lengths, successes = np.array(lengths), np.array(successes)
    return {
        "task": task,
        "episodes": episodes,
        "seed": seed,
        "expert_kwargs": expert_kwargs,
        "success_within": {str(limit): float(np.mean(successes & (lengths <= limit))) for limit in LIMITS},
        "mean_success_length": float(lengths[successes].mean()) if successes.any() else None,
        "episodes_with_lapse": float(np.mean(lapsed)),
        "seconds": time.perf_counter() - start,
    }


def shortest_limit(row: dict, target: float = 0.8, plateau: float = 0.05) -> int:
    """
    The shortest limit whose success reaches ``target``; where none does, the shortest that comes within ``plateau``
    of the success at the longest limit (more steps would not make the human much better).
    """
    rates = {int(limit): rate for limit, rate in row["success_within"].items()}
    reached = [limit for limit, rate in rates.items() if rate >= target]
    if reached:
        return min(reached)
    return min(limit for limit, rate in rates.items() if rate >= rates[max(rates)] - plateau)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--tasks", nargs="+", default=list(TASKS))
    parser.add_argument("--episodes", type=int, default=100)
    parser.add_argument("--seed", type=int, default=10_000)
    parser.add_argument("--output", help="a .jsonl file, one row a task (appended)")
    parser.add_argument("--rewrite", help="recompute the horizons of this file's rows and print HORIZONS")
    args = parser.parse_args(argv)
    if args.rewrite:
        with open(args.rewrite) as file:
            rows = [json.loads(line) for line in file]
        for row in rows:
            row["horizon"] = shortest_limit(row)
        with open(args.rewrite, "w") as file:
            file.writelines(json.dumps(row) + "\n" for row in rows)
        print("HORIZONS = {" + ", ".join(f"{row['task']!r}: {row['horizon']}" for row in rows) + "}")
        return
    if not args.output:
        parser.error("--output is needed to measure")
    for task in args.tasks:
        row = success_by_limit(task, args.episodes, args.seed)
        row["horizon"] = shortest_limit(row)
        with open(args.output, "a") as file:
            file.write(json.dumps(row) + "\n")
        print(task, row["horizon"], row["success_within"], flush=True)


if __name__ == "__main__":
    main()
