"""Label accuracy of failure point detection vs trajectory labelling, on the same episodes and values.

For each seed, RECAP (defaults unless ``-p key=value``; ``labeling=failure_point`` trains with FPD) runs on
RecapReach-v0 with its default disturbances and passive corrections. At the end, the final value ensemble scores
every stored step once, and both labellings are computed from those values and scored against the oracle
(``sb3_recap.recap.metrics.label_accuracy``, tolerance 0 and 1 mm).

    python -m benchmarks.label_accuracy --seeds 0 1 2 --timesteps 20000 [-p value_training_data=success] \
        [--save-dir logs/label_accuracy] [--output results.jsonl]
"""

import argparse
import pathlib
import time

import sb3_recap  # noqa: F401
from sb3_recap import RECAP
from sb3_recap.common.argument_groups import group_arguments
from sb3_recap.envs import ReachExpert
from sb3_recap.recap.metrics import label_accuracy
from study.reporting import key_values
from study.run import report_resumable_runs


def score_labelings(model: RECAP) -> dict[str, dict[str, float]]:
    """Both labellings of the model's buffer from its current values, scored against the oracle."""
    buffer = model.episode_buffer
    values, _, _ = model.values(buffer.observations)
    targets = model.value_targets()
    trained_with = model.labeling
    scores = {}
    for labeling in ("trajectory", "failure_point"):
        model.labeling = labeling
        _, labels, _ = model.compute_labels(values, targets)
        for tolerance in (0.0, 0.001):
            accuracy = label_accuracy(buffer, labels, values, tolerance=tolerance, smoothing=model.failure_point_smoothing)
            scores[f"{labeling}@{tolerance * 1000:g}mm"] = accuracy
    model.labeling = trained_with
    return scores


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    parser.add_argument("--timesteps", type=int, default=20_000)
    parser.add_argument("--expert-noise", type=float, default=1.0)
    parser.add_argument("-p", "--param", action="append", default=[], help="RECAP keyword as key=value (YAML value)")
    save_help = "keep each seed's model, episodes (for the failure-point plot) and row in DIR/<run>/; a rerun resumes"
    parser.add_argument("--save-dir", metavar="DIR", help=save_help)
    parser.add_argument("--output", help="append one JSON line per seed to this file")
    args = parser.parse_args(argv)
    params = key_values(args.param, "-p")

    folder = pathlib.Path(args.save_dir) if args.save_dir else None
    settings = [f"{key}-{value}" for key, value in params.items()]
    runs = {"_".join([f"seed{seed}", *settings]): seed for seed in args.seeds}

    def train_and_score(name: str) -> dict:
        seed, start = runs[name], time.perf_counter()
        expert = ReachExpert(noise=args.expert_noise, seed=seed)
        model = RECAP("MlpPolicy", "RecapReach-v0", expert=expert, seed=seed, **group_arguments(RECAP, params))
        model.learn(args.timesteps)
        row = {
            "seed": seed,
            "params": params,
            "env_steps": model.num_timesteps,
            "episodes": model.episode_buffer.n_episodes,
            "scores": score_labelings(model),
            "seconds": round(time.perf_counter() - start, 1),
        }
        if folder is not None:
            model.save(folder / name / "model")
            model.save_episode_buffer(folder / name / "episodes")
        return row

    report_resumable_runs(runs, train_and_score, folder, args.output)


if __name__ == "__main__":
    main()
