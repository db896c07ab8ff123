"""Relabelling speed: 1M stored steps in 10k episodes, given their values (target: under 2 s).

python -m benchmarks.bench_labeling [--episodes 10000] [--steps-per-episode 100]
"""

import argparse
import time

import numpy as np

from sb3_recap.recap import labeling


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--episodes", type=int, default=10_000)
    parser.add_argument("--steps-per-episode", type=int, default=100)
    args = parser.parse_args()
    rng = np.random.default_rng(0)
    lengths = rng.integers(args.steps_per_episode // 2, 3 * args.steps_per_episode // 2 + 1, size=args.episodes)
    starts = np.concatenate([[0], np.cumsum(lengths)[:-1]])
    n_steps = int(lengths.sum())
    successes = rng.random(args.episodes) < 0.5
    values = -rng.random(n_steps)
    interventions = rng.random(n_steps) < 0.1

    timings = {}
    start = time.perf_counter()
    targets = labeling.step_count_targets(starts, lengths, successes, 100.0, 150)
    advantages = labeling.monte_carlo_advantages(targets, values)
    indicator, _ = labeling.binarize_advantages(advantages, 0.3, eligible=~interventions)
    timings["targets + advantages + binarising"] = time.perf_counter() - start
    for mode in labeling.LABELING_MODES:
        start = time.perf_counter()
        labeling.label_steps(indicator, interventions, starts, lengths, successes, values, labeling=mode)
        timings[f"label_steps({mode})"] = time.perf_counter() - start
    start = time.perf_counter()
    k = labeling.failure_points(values, starts, lengths, smoothing=5)
    labeling.soft_negative_weights(values, starts, lengths, successes, k)
    timings["smoothed failure points + soft weights"] = time.perf_counter() - start

    print(f"{n_steps:,} steps in {args.episodes:,} episodes")
    for name, seconds in timings.items():
        print(f"  {name:<42} {seconds:6.3f} s")
    full = timings["targets + advantages + binarising"] + timings["label_steps(failure_point)"]
    print(f"  full relabel with failure point detection  {full:6.3f} s  (target < 2 s)")


if __name__ == "__main__":
    main()
