"""Soak: RECAP.learn for a long run; memory and time per iteration as the episode buffer grows.

Records, per iteration: stored steps, the buffer's bytes, the process's peak resident memory, and the seconds
spent collecting and training. The gradient-step counts are fixed and RECAP relabels at most ``relabel_steps``
stored steps an iteration, so the training time should stop growing once the buffer outgrows that cap. Prints one
JSON line per iteration and a summary: bytes per stored step, the time per iteration at the start and the end,
and the slope of the training time over the stored steps beyond the cap.

    python -m benchmarks.soak --timesteps 200000 [--relabel-steps 50000] [--output soak.jsonl]
    python -m benchmarks.soak --summarize soak.jsonl [--relabel-steps 50000]   # the summary of written rows
"""

import argparse
import json
import resource
import time

import numpy as np
from stable_baselines3.common.callbacks import BaseCallback

import sb3_recap  # noqa: F401
from sb3_recap import RECAP
from sb3_recap.envs import ReachExpert


class IterationTimer(BaseCallback):
    """Seconds of collection (rollout start to end) and of everything else (training) per iteration."""

    def __init__(self, output: str | None):
        super().__init__()
        self.output = output
        self.rows: list[dict] = []
        self._collect_start = self._collect_end = None

    def _on_rollout_start(self) -> None:
        now = time.perf_counter()
        if self._collect_end is not None:  # the time since the last rollout ended went to training
            self._record(now)
        self._collect_start = now

    def _on_rollout_end(self) -> None:
        self._collect_end = time.perf_counter()

    def _on_training_end(self) -> None:
        if self._collect_end is not None:
            self._record(time.perf_counter())

    def _record(self, now: float) -> None:
        buffer = self.model.episode_buffer
        row = {
            "iteration": int(self.model.iteration),
            "env_steps": int(self.model.num_timesteps),
            "stored_steps": int(buffer.n_steps),
            "buffer_bytes": int(buffer.nbytes()),
            "peak_rss_bytes": int(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss) * 1024,
            "collect_seconds": round(self._collect_end - self._collect_start, 3),
            "train_seconds": round(now - self._collect_end, 3),
        }
        self.rows.append(row)
        print(json.dumps(row), flush=True)
        if self.output:
            with open(self.output, "a") as file:
                file.write(json.dumps(row) + "\n")

    def _on_step(self) -> bool:
        return True


def summarize(rows: list[dict], relabel_steps: int | None) -> dict:
    """
    Figures of the per-iteration rows (the demonstrations' row left out): peak memory and training time against
    the stored steps, over the whole run and beyond the relabelling cap, and the first and last tenth's means.
    """
    tenth = max(len(rows) // 10, 1)
    first, last = rows[:tenth], rows[-tenth:]

    def slope(selected: list[dict], key: str) -> float:
        if len(selected) < 2:
            return float("nan")
        return float(np.polyfit([row["stored_steps"] for row in selected], [row[key] for row in selected], 1)[0])

    capped = [row for row in rows if relabel_steps is not None and row["stored_steps"] > relabel_steps]
    return {
        "relabel_steps": relabel_steps,
        "stored_steps": rows[-1]["stored_steps"],
        "buffer_bytes_per_stored_step": rows[-1]["buffer_bytes"] / rows[-1]["stored_steps"],
        "peak_rss_bytes": rows[-1]["peak_rss_bytes"],
        "peak_rss_growth_per_stored_step": slope(rows, "peak_rss_bytes"),
        "peak_rss_growth_per_stored_step_beyond_cap": slope(capped, "peak_rss_bytes"),
        "train_seconds_first_tenth": float(np.mean([row["train_seconds"] for row in first])),
        "train_seconds_last_tenth": float(np.mean([row["train_seconds"] for row in last])),
        "collect_seconds_first_tenth": float(np.mean([row["collect_seconds"] for row in first])),
        "collect_seconds_last_tenth": float(np.mean([row["collect_seconds"] for row in last])),
        "train_seconds_per_100k_stored_steps_beyond_cap": slope(capped, "train_seconds") * 100_000,
        "collect_seconds_per_100k_stored_steps": slope(rows, "collect_seconds") * 100_000,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--timesteps", type=int, default=200_000)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--relabel-steps", type=int, default=50_000, help="RECAP's relabel_steps; 0 relabels everything")
    parser.add_argument("--output")
    parser.add_argument("--summarize", metavar="ROWS", help="only print the summary of a ROWS file an earlier run wrote")
    args = parser.parse_args()
    relabel_steps = args.relabel_steps or None
    if args.summarize:
        with open(args.summarize) as file:
            rows = [json.loads(line) for line in file][1:]  # the first is the demonstrations and pre-training
        print(json.dumps({"summary": summarize(rows, relabel_steps)}), flush=True)
        return
    model = RECAP(
        "MlpPolicy",
        "RecapReach-v0",
        expert=ReachExpert(noise=1.0, seed=args.seed),
        seed=args.seed,
        fit_kwargs=dict(relabel_steps=relabel_steps),
    )
    timer = IterationTimer(args.output)
    start = time.perf_counter()
    model.learn(args.timesteps, callback=timer)
    summary = {
        "env_steps": model.num_timesteps,
        "seconds": round(time.perf_counter() - start, 1),
        **summarize(timer.rows[1:], relabel_steps),
    }
    print(json.dumps({"summary": summary}), flush=True)


if __name__ == "__main__":
    main()
