"""Active intervention requests vs a passive human: attention, expert steps and success, same env-step budget.

For each seed and each ``--interventions`` mode, RECAP trains on RecapReach-v0 (defaults unless ``-p``), then the
policy is evaluated (100 seeded episodes, deterministic, no human). Human effort counts the robot's episodes
(demonstrations excluded). ``--fleet ROBOTS HUMANS`` runs the requests mode on ROBOTS envs that share HUMANS.

    python -m benchmarks.active_requests --seeds 0 1 2 --timesteps 20000 --interventions passive requests
    python -m benchmarks.active_requests --seeds 0 --timesteps 20000 --interventions requests --fleet 10 1
    python -m benchmarks.active_requests --seeds 0 --interventions requests --fleet 10 1 -w act_while_waiting=true
    python -m benchmarks.active_requests --seeds 0 --interventions requests --fleet 10 1 -f allow_withdrawal=true

``--save DIR`` keeps each run's model and episodes as ``DIR/seed_<seed>_<intervention>/{model.zip,episodes.npz}``,
the layout ``offline_refit.py`` reads: e.g. whether one human's fleet is short of data or of labels. Each run's row
is kept there too (``record.json``, study.run's ``resumable_runs``): run again, the same command redoes only the runs
without one.
"""

import argparse
import pathlib
import time

import numpy as np
import torch as th
from stable_baselines3.common.env_util import make_vec_env

import sb3_recap  # noqa: F401
from sb3_recap import RECAP
from sb3_recap.common.argument_groups import group_arguments
from sb3_recap.common.evaluation import evaluate_success_rate
from sb3_recap.common.fleet import Fleet
from sb3_recap.common.wrappers import InterventionWrapper
from sb3_recap.envs import ReachExpert
from sb3_recap.recap.metrics import human_effort, uncertainty_auroc
from study.reporting import key_values
from study.run import report_resumable_runs


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    parser.add_argument("--timesteps", type=int, default=20_000)
    parser.add_argument("--interventions", nargs="+", default=["passive", "requests"])
    parser.add_argument("--expert-noise", type=float, default=1.0)
    parser.add_argument("--eval-episodes", type=int, default=100)
    parser.add_argument("--fleet", type=int, nargs=2, metavar=("ROBOTS", "HUMANS"))
    parser.add_argument("-p", "--param", action="append", default=[], help="RECAP keyword as key=value (YAML value)")
    parser.add_argument(
        "-w", "--wrapper-param", action="append", default=[], help="InterventionWrapper keyword as key=value (YAML value)"
    )
    parser.add_argument("-f", "--fleet-param", action="append", default=[], help="Fleet keyword as key=value (YAML value)")
    parser.add_argument("--output", help="append one JSON line per run to this file")
    parser.add_argument("--save", metavar="DIR", help="keep each run's model.zip and episodes.npz under DIR")
    threads_help = "1, as the study's runs: side by side on 2 cores, a fleet run took 60 s with 1 thread, 557 s with 2"
    parser.add_argument("--torch-threads", type=int, default=1, help=threads_help)
    args = parser.parse_args(argv)
    th.set_num_threads(args.torch_threads)
    params = key_values(args.param, "-p")
    wrapper_params = key_values(args.wrapper_param, "-w")
    fleet_params = key_values(args.fleet_param, "-f")
    if fleet_params and not args.fleet:
        raise SystemExit("-f sets a Fleet's keywords: it needs --fleet ROBOTS HUMANS")
    if not args.fleet and wrapper_params:  # the wrapper RECAP puts around the env it makes
        params["intervention_kwargs"] = {**params.get("intervention_kwargs", {}), **wrapper_params}

    folder = pathlib.Path(args.save) if args.save else None
    runs = {f"seed_{seed}_{mode}": (seed, mode) for seed in args.seeds for mode in args.interventions}

    def train_and_measure(name: str) -> dict:
        seed, intervention = runs[name]
        start = time.perf_counter()
        expert = ReachExpert(noise=args.expert_noise, seed=seed)
        env, fleet = "RecapReach-v0", None
        if args.fleet:
            robots, humans = args.fleet
            venv = make_vec_env(
                "RecapReach-v0",
                n_envs=robots,
                seed=seed,
                wrapper_class=InterventionWrapper,
                wrapper_kwargs={"expert": expert, "trigger": intervention, **wrapper_params},
            )
            env = fleet = Fleet(venv, humans, **fleet_params) if intervention == "requests" else venv
        model = RECAP("MlpPolicy", env, expert=expert, intervention=intervention, seed=seed, **group_arguments(RECAP, params))
        model.learn(args.timesteps)
        buffer = model.episode_buffer
        effort = human_effort(buffer)
        _, uncertainties, _ = model.values(buffer.observations)
        row = {
            "seed": seed,
            "intervention": intervention,
            "params": params,
            "wrapper_params": wrapper_params,
            "fleet": args.fleet,
            **({"fleet_params": fleet_params} if fleet_params else {}),  # the rows before the flag have none
            "env_steps": model.num_timesteps,
            "success": evaluate_success_rate(model, n_episodes=args.eval_episodes, seed=10_000 + seed),
            "rollout_success": float(np.mean(buffer.successes[buffer.iterations > 0])),
            **effort,
            "uncertainty_auroc": uncertainty_auroc(buffer, uncertainties, model.failure_horizon),
            "threshold": model.uncertainty_threshold,
            "seconds": round(time.perf_counter() - start, 1),
        }
        if fleet is not None:
            row.update({f"fleet_{key}": value for key, value in fleet.statistics().items()})
        if folder is not None:
            model.save_episode_buffer(folder / name / "episodes.npz")
            model.save(folder / name / "model")
        return row

    report_resumable_runs(runs, train_and_measure, folder, args.output)


if __name__ == "__main__":
    main()
