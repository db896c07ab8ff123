"""
Offline to online without a human: RECAP with ``expert=None`` learns from a Minari dataset of noisy demonstrations
and its own steps, against BC fitted on the same dataset (RECAP stopped after its pre-training), one seed per call.
The demonstrations are the study's human's (``ReachExpert(noise=1.0)``, ``--episodes`` of them, seeded by the run's
seed), written with :func:`sb3_recap.datasets.to_minari` and read back through ``demonstrations=``. Both are evaluated
on 100 seeded episodes (10**6 + seed) with no human; one JSON line per method.

    OMP_NUM_THREADS=1 python -m study.diagnoses.dataset_demonstrations --seed S --output ROWS.jsonl
    python -m study.diagnoses.dataset_demonstrations --table ROWS.jsonl
    OMP_NUM_THREADS=1 python -m study.diagnoses.dataset_demonstrations --export-timing RUN [RUN ...] --env ENV --output F
"""

from __future__ import annotations

import argparse
import json
import os
import pathlib
import tempfile
import time

import numpy as np
import torch as th
from scipy import stats

import sb3_recap  # noqa: F401
from sb3_recap import RECAP
from sb3_recap.common.buffers import EpisodeBuffer
from sb3_recap.common.evaluation import evaluate_outcomes, throughput
from sb3_recap.datasets import episodes_from, to_minari
from sb3_recap.envs import ReachExpert
from study.reporting import report

ENV_ID = "RecapReach-v0"
EVALUATION_SEED_OFFSET = 1_000_000


def run(seed: int, n_episodes: int, steps: int, output: str | None) -> None:
    th.set_num_threads(1)
    with tempfile.TemporaryDirectory() as folder:
        os.environ["MINARI_DATASETS_PATH"] = folder  # the dataset lives for this run only
        human = ReachExpert(noise=1.0)
        recorder = RECAP("MlpPolicy", ENV_ID, expert=human, n_demo_episodes=n_episodes, n_iterations=0, seed=seed)
        recorder.learn(10**6)  # the demonstrations (and a pre-training nobody uses)
        started = time.perf_counter()
        dataset = to_minari(recorder, f"recap/reach-noisy-demonstrations-seed{seed}-v0")
        export_seconds = time.perf_counter() - started
        dataset_id = dataset.spec.dataset_id
        # BC as RECAP starts (its default pre-training), BC fitted as long as RECAP's last fit, and RECAP itself
        methods = {"bc": dict(n_iterations=0), "bc_5000": dict(n_iterations=0, pretrain_gradient_steps=5000), "recap": {}}
        for method, settings in methods.items():
            started = time.perf_counter()
            model = RECAP(
                "MlpPolicy", ENV_ID, expert=None, intervention="none", demonstrations=dataset_id, seed=seed, **settings
            )
            model.learn(steps)
            wall = time.perf_counter() - started
            figures = throughput(*evaluate_outcomes(model, ENV_ID, 100, EVALUATION_SEED_OFFSET + seed))
            buffer = model.episode_buffer
            row = {
                "seed": seed,
                "method": method,
                "demonstrations": n_episodes,
                "demonstration_steps": int(recorder.episode_buffer.n_steps),
                "demonstration_success": float(recorder.episode_buffer.successes.mean()),
                "env_steps": int(model.num_timesteps),
                "success": figures["success_rate"],
                "success_length": figures["mean_success_length"],
                "rollout_success": float(buffer.successes[buffer.sources == 0].mean())
                if (buffer.sources == 0).any()
                else None,
                "human_steps": int(model.human_steps),
                "wall": wall,
                "export_seconds": export_seconds,
            }
            report(row, output)


def table(path: str) -> None:
    rows = [json.loads(line) for line in pathlib.Path(path).read_text().splitlines() if line.strip()]
    by_seed: dict[int, dict[str, dict]] = {}
    for row in rows:
        by_seed.setdefault(row["seed"], {})[row["method"]] = row
    pairs = sorted(seed for seed, methods in by_seed.items() if {"bc", "bc_5000", "recap"} <= set(methods))
    success = {method: np.array([by_seed[seed][method]["success"] for seed in pairs]) for method in ("bc", "bc_5000", "recap")}
    print("| seed | demonstrations (their success) | BC (RECAP's pre-training) | BC, 5,000 steps | RECAP, expert=None |")
    print("|---|---|---|---|---|")
    for index, seed in enumerate(pairs):
        demo = by_seed[seed]["bc"]
        figures = " | ".join(f"{success[method][index]:.2f}" for method in ("bc", "bc_5000", "recap"))
        print(f"| {seed} | {demo['demonstrations']} ({demo['demonstration_success']:.2f}) | {figures} |")
    for peer in ("bc", "bc_5000"):
        differences = success["recap"] - success[peer]
        if len(differences) >= 2:
            interval = stats.bootstrap((differences,), np.mean, confidence_level=0.95, method="percentile", random_state=0)
            low, high = interval.confidence_interval
            mean = differences.mean()
            print(f"RECAP - {peer} over {len(pairs)} paired seeds: {mean:+.3f} [{low:+.3f}, {high:+.3f}] (95% bootstrap)")


def export_timing(runs: list[str], env_id: str, output: str | None) -> None:
    """Export and import times and the dataset's size for the saved runs' episodes together (labelled by the first)."""
    th.set_num_threads(1)
    model = RECAP.load(pathlib.Path(runs[0]) / "model", device="cpu")
    episodes = [EpisodeBuffer.load(pathlib.Path(run) / "episodes.npz") for run in runs]
    together = EpisodeBuffer(episodes[0].observation_dim, episodes[0].action_dim)
    for buffer in episodes:
        for index in range(buffer.n_episodes):
            together.add(buffer.episode(index))
    model.episode_buffer = together
    with tempfile.TemporaryDirectory() as folder:
        os.environ["MINARI_DATASETS_PATH"] = folder
        started = time.perf_counter()
        to_minari(model, "timing/run-v0", env=env_id)
        exported = time.perf_counter() - started
        size = sum(path.stat().st_size for path in pathlib.Path(folder).rglob("*") if path.is_file())
        started = time.perf_counter()
        imported = episodes_from("timing/run-v0", model.observation_space, model.action_space)
        import_seconds = time.perf_counter() - started
        assert imported.n_steps == together.n_steps
        npz = together.save(pathlib.Path(folder) / "episodes.npz").stat().st_size
    row = {"env": env_id, "runs": len(runs), "steps": together.n_steps, "episodes": together.n_episodes}
    row |= {"export_seconds": exported, "import_seconds": import_seconds, "dataset_bytes": size, "episode_file_bytes": npz}
    report(row, output)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--episodes", type=int, default=20, help="demonstrations in the dataset")
    parser.add_argument("--steps", type=int, default=20_000, help="RECAP's own env steps (the zoo's budget)")
    parser.add_argument("--output", help="append the rows to this .jsonl file")
    parser.add_argument("--table", help="print the paired table of these rows instead of running")
    parser.add_argument("--export-timing", nargs="+", metavar="RUN", help="time export and import of these saved runs")
    parser.add_argument("--env", default=ENV_ID, help="--export-timing: the runs' env")
    args = parser.parse_args(argv)
    if args.export_timing:
        export_timing(args.export_timing, args.env, args.output)
    elif args.table:
        table(args.table)
    else:
        run(args.seed, args.episodes, args.steps, args.output)


if __name__ == "__main__":
    main()
