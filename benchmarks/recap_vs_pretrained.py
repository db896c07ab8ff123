"""Does RECAP improve on the policy pre-trained on noisy demonstrations alone? Measured per seed.

For each seed: RECAP with the given settings collects ``n_demo_episodes`` noisy demonstrations and pre-trains
(the SFT stage), the pre-trained policy is evaluated, then RECAP iterates with passive human corrections up to the
env-step budget and is evaluated again. Evaluations: ``evaluate_policy``, deterministic, conditioned on
"positive", no human, on the same seeded episodes.

    python benchmarks/recap_vs_pretrained.py --seeds 0 1 2 --timesteps 20000 [--expert-noise 1.0] [-p key=value ...]
"""

import argparse
import time

from reporting import key_values, report  # benchmarks/reporting.py, next to this script

import sb3_recap  # noqa: F401
from sb3_recap import RECAP
from sb3_recap.common.evaluation import evaluate_success_rate
from sb3_recap.envs import ReachExpert


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    parser.add_argument("--timesteps", type=int, default=20_000)
    parser.add_argument("--eval-episodes", type=int, default=100)
    parser.add_argument("--expert-noise", type=float, default=1.0)
    parser.add_argument("-p", "--param", action="append", default=[], help="RECAP keyword as key=value (YAML value)")
    parser.add_argument("--output", help="append one JSON line per seed to this file")
    args = parser.parse_args()
    params = key_values(args.param, "-p")

    for seed in args.seeds:
        start = time.perf_counter()
        model = RECAP(
            "MlpPolicy",
            "RecapReach-v0",
            expert=ReachExpert(noise=args.expert_noise, seed=seed),
            seed=seed,
            **{**params, "n_iterations": 0},
        )
        model.learn(args.timesteps)  # collects the demonstrations and pre-trains on them, no RECAP iteration yet
        demo_steps = model.num_timesteps
        pretrained = evaluate_success_rate(model, n_episodes=args.eval_episodes, seed=10_000 + seed)
        model.n_iterations = params.get("n_iterations")
        model.learn(args.timesteps - demo_steps, reset_num_timesteps=False)
        final = evaluate_success_rate(model, n_episodes=args.eval_episodes, seed=10_000 + seed)
        buffer = model.episode_buffer
        row = {
            "seed": seed,
            "params": params,
            "expert_noise": args.expert_noise,
            "env_steps": model.num_timesteps,
            "demonstration_steps": demo_steps,
            "human_steps": int(buffer.interventions.sum()),
            "iterations": model.iteration,
            "pretrained_success": pretrained,
            "recap_success": final,
            "seconds": round(time.perf_counter() - start, 1),
        }
        report(row, args.output)


if __name__ == "__main__":
    main()
