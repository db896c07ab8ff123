"""Does smoothing the value curve before taking K help? Scores saved runs with several windows.

Reads models and episode buffers saved by ``benchmarks/label_accuracy.py --save-dir DIR`` and, for each run and
each window, labels with failure point detection and scores against the oracle.

    python benchmarks/failure_point_smoothing.py logs/label_accuracy --windows 1 3 5 9
"""

import argparse
import pathlib

import numpy as np

from sb3_recap import RECAP
from sb3_recap.common.buffers import EpisodeBuffer
from sb3_recap.recap.metrics import label_accuracy


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("folder")
    parser.add_argument("--windows", type=int, nargs="+", default=[1, 3, 5, 9])
    args = parser.parse_args()
    results: dict[tuple[str, int], list[dict[str, float]]] = {}
    for model_path in sorted(pathlib.Path(args.folder).glob("*.zip")):
        model = RECAP.load(model_path)
        model.episode_buffer = EpisodeBuffer.load(model_path.with_name(model_path.stem + "_episodes.npz"))
        values, _, _ = model.values(model.episode_buffer.observations)
        targets = model.value_targets()
        variant = "successes" if "value_training_data-success" in model_path.stem else "all data"
        for window in args.windows:
            model.failure_point_smoothing = window if window > 1 else None
            _, labels, _ = model.compute_labels(values, targets)
            accuracy = label_accuracy(model.episode_buffer, labels, values, smoothing=model.failure_point_smoothing)
            results.setdefault((variant, window), []).append(accuracy)
    print("| value trained on | window | negative precision | abs(K - K*) | discarded |")
    print("| --- | --- | --- | --- | --- |")
    for (variant, window), rows in results.items():
        figure = {key: (np.mean([row[key] for row in rows]), np.std([row[key] for row in rows])) for key in rows[0]}
        print(
            f"| {variant} | {window} | {figure['negative_precision'][0]:.2f} ± {figure['negative_precision'][1]:.2f} "
            f"| {figure['failure_point_error'][0]:.1f} ± {figure['failure_point_error'][1]:.1f} "
            f"| {figure['discarded_fraction'][0]:.2f} | ({len(rows)} runs)"
        )


if __name__ == "__main__":
    main()
