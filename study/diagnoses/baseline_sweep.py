"""A small documented sweep for the SB3 baselines on RecapReach-v0 (dense reward), through train.py.

Each setting trains once from ``zoo_configs/<algo>.yml`` with ``-params`` overrides, and the saved model is
evaluated on 100 seeded episodes (deterministic). The best setting per algorithm goes into its config.

    python -m study.diagnoses.baseline_sweep --timesteps 20000 --seed 0 --folder logs/baseline_sweep
"""

import argparse
import pathlib
import subprocess
import sys
import time

from sb3_recap.common.evaluation import evaluate_success_rate
from sb3_recap.zoo import register
from study.reporting import report

ROOT = pathlib.Path(__file__).resolve().parent.parent
SETTINGS = {
    "sac": [[], ["gamma:0.95"], ["learning_rate:0.001"], ["batch_size:512", "gamma:0.95"]],
    "ppo": [[], ["gamma:0.95"], ["n_envs:1", "n_steps:1024"], ["n_epochs:20", "gamma:0.95"]],
    "sacfd": [[], ["env_kwargs:dict(reward_type='recap')"]],
}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--timesteps", type=int, default=20_000)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--algos", nargs="+", default=list(SETTINGS))
    parser.add_argument("--settings", type=int, nargs="+", help="indices into each algorithm's settings (default: all)")
    parser.add_argument("--folder", default="logs/baseline_sweep")
    parser.add_argument("--output", help="append one JSON line per setting")
    args = parser.parse_args()
    register()
    from rl_zoo3.utils import ALGOS

    for algo in args.algos:
        for index, overrides in enumerate(SETTINGS[algo]):
            if args.settings is not None and index not in args.settings:
                continue
            folder = pathlib.Path(args.folder) / f"{algo}_{index}"
            start = time.perf_counter()
            command = [sys.executable, str(ROOT / "train.py"), "--algo", algo, "--env", "RecapReach-v0", "-n"]
            command += [str(args.timesteps), "--seed", str(args.seed), "-f", str(folder)]
            command += ["-params", *overrides] if overrides else []
            command += ["--eval-freq", "-1", "--num-threads", "1"]
            subprocess.run(command, check=True, capture_output=True)
            run = folder / algo / "RecapReach-v0_1"
            model = ALGOS[algo].load(run / "RecapReach-v0.zip")
            statistics = run / "RecapReach-v0" / "vecnormalize.pkl"
            statistics = str(statistics) if statistics.exists() else None
            row = {
                "algo": algo,
                "overrides": overrides,
                "timesteps": args.timesteps,
                "seed": args.seed,
                "success": evaluate_success_rate(
                    model, n_episodes=100, seed=10_000 + args.seed, vec_normalize_path=statistics, reward_type="dense"
                ),
                "seconds": round(time.perf_counter() - start, 1),
            }
            report(row, args.output)


if __name__ == "__main__":
    main()
