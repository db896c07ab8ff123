"""
Failure point detection against the lapse oracle: label one saved run's episodes with its own value ensemble both
ways (``labeling="trajectory"``, original RECAP, and ``"failure_point"``) and score each with
``metrics.lapse_label_accuracy``. No fitting: the same values, two labellings. One JSON line per run and labelling.

    python -m benchmarks.lapse_labels RUN [RUN ...] --output F.jsonl
"""

from __future__ import annotations

import argparse
import pathlib

from sb3_recap import RECAP
from sb3_recap.common.buffers import EpisodeBuffer
from sb3_recap.recap.metrics import lapse_label_accuracy
from study.reporting import report


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("runs", nargs="+", help="run folders holding model.zip and episodes.npz")
    parser.add_argument("--output", help="append the rows to this .jsonl file")
    args = parser.parse_args(argv)
    for run in map(pathlib.Path, args.runs):
        model = RECAP.load(run / "model.zip")
        buffer = EpisodeBuffer.load(run / "episodes.npz")
        values, _, _ = model.values(buffer.observations)
        targets = model.value_targets(buffer)
        for labeling in ("trajectory", "failure_point"):
            model.labeling = labeling
            _, labels, _ = model.compute_labels(values, targets, buffer)
            report({"run": str(run), "labeling": labeling, **lapse_label_accuracy(buffer, labels)}, args.output)


if __name__ == "__main__":
    main()
