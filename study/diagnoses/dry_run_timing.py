"""
The request timing of dry runs (issue 16): RECAP with ``intervention="passive", dry_run_requests=True`` computes its
request signal and notes where it would have asked, but never asks, so the watching human acts on every episode as
in the passive run. The note and the human's step are then judged on the same, unchanged episodes, which the study's
online figure cannot do: there a request pauses the robot and stops the human's judgement of that stall.

Per group (a folder of ``seed_*/record.json`` runs with a ``dry_run_timing``), averaged over its runs, each with its
95% bootstrap interval over the runs:

- ``noted``: share of robot episodes with a note; ``human``: with the human's step; ``both``;
- ``first (of both)``, ``median lead``: the study's rule (:func:`study.report.request_first_and_lead`), the bar of
  the issue being 0.70 and +5 steps;
- ``human's episodes noted first``: of the episodes where the human stepped in, the share where a note came before
  (a detector's recall); ``noted without human``: of the others, the share with a note (its false alarms);
- ``lead over failure``: in failed episodes with a note, the median of (episode length − first note).

``--online FOLDER`` adds, for the same seeds, the requests-mode runs' online figures (their ``takeover_timing``), and
the difference dry run − online paired by seed, with its interval.

    python -m study.diagnoses.dry_run_timing logs/dry_run/tune/RECAP_FPD_dry_run_request_on-novelty \
        --online docs/study_records/main/RECAP_both
"""

from __future__ import annotations

import argparse
import json
import pathlib

import numpy as np

from study.report import paired_difference, timing_summary  # noqa: E402

COLUMNS = (
    "noted",
    "human",
    "both",
    "first (of both)",
    "median lead",
    "human's episodes noted first",
    "noted without human",
    "lead over failure",
)


def run_figures(timing: np.ndarray) -> dict[str, float]:
    """One run's figures from rows (length, first note or -1, first human step or -1, success)."""
    timing = np.asarray(timing, dtype=np.float64).reshape(-1, 4)
    summary = timing_summary(timing)
    failed_noted = (timing[:, 1] >= 0) & (timing[:, 3] == 0)
    return {
        "noted": summary["with_request"],
        "human": summary["human_episodes"] / len(timing),
        "both": summary["both"] / len(timing),
        "first (of both)": summary["request_first"],
        "median lead": summary["median_lead"],
        "human's episodes noted first": summary["first_of_human_episodes"],
        "noted without human": summary["asked_without_human"],
        "lead over failure": float(np.median(timing[failed_noted, 0] - timing[failed_noted, 1]))
        if failed_noted.any()
        else float("nan"),
    }


def records_by_seed(folder: pathlib.Path, key: str) -> dict[int, np.ndarray]:
    """Each run's ``key`` rows, by seed; a folder without such a run is refused."""
    runs = {}
    for path in sorted(folder.glob("seed_*/record.json")):
        record = json.loads(path.read_text())
        if key not in record:
            hint = ": was it run with dry_run_requests=True?" if key == "dry_run_timing" else ""
            raise SystemExit(f"{path} has no {key!r}{hint}")
        if not record[key]:
            raise SystemExit(f"{path} has no robot episode in {key!r}")
        runs[int(record["seed"])] = np.asarray(record[key], dtype=np.float64)
    if not runs:
        raise SystemExit(f"{folder} has no seed_*/record.json")
    return dict(sorted(runs.items()))


def cell(values: list[float], column: str, signed: bool = False) -> str:
    """Mean over the runs and its 95% bootstrap interval (leads in steps, the rest shares); NaN runs left out."""
    finite = [value for value in values if np.isfinite(value)]
    if not finite:
        return "—"
    mean, low, high = paired_difference(finite) if len(finite) > 1 else (finite[0],) * 3
    number = ("{:+.1f}" if "lead" in column else "{:+.2f}") if signed or "lead" in column else "{:.2f}"
    text = f"{number} [{number}, {number}]".format(mean, low, high)
    return text + ("" if len(finite) == len(values) else f" ({len(finite)} runs)")


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("folders", nargs="+", type=pathlib.Path, help="dry-run groups: folders of seed_*/record.json")
    parser.add_argument("--online", type=pathlib.Path, help="requests-mode runs of the same seeds, for their online figures")
    parser.add_argument("--seeds", type=int, nargs="+", help="only these seeds (default: every run of the folder)")
    args = parser.parse_args(argv)
    online = records_by_seed(args.online, "takeover_timing") if args.online else None
    print("| group | runs | " + " | ".join(COLUMNS) + " |")
    print("|---|---|" + "---|" * len(COLUMNS))
    for folder in args.folders:
        runs = records_by_seed(folder, "dry_run_timing")
        if args.seeds:
            missing = sorted(set(args.seeds) - set(runs))
            if missing:
                raise SystemExit(f"{folder} lacks seeds {missing}")
            runs = {seed: runs[seed] for seed in sorted(args.seeds)}
        figures = [run_figures(timing) for timing in runs.values()]
        cells = [cell([run[column] for run in figures], column) for column in COLUMNS]
        print(f"| {folder.name} | {len(runs)} (seeds {', '.join(map(str, runs))}) | " + " | ".join(cells) + " |")
        if online is not None:
            missing = sorted(set(runs) - set(online))
            if missing:
                raise SystemExit(f"--online {args.online} lacks seeds {missing}")
            judged = [run_figures(online[seed]) for seed in runs]
            cells = [cell([run[column] for run in judged], column) for column in COLUMNS]
            print(f"| online: {args.online.name} | {len(runs)} | " + " | ".join(cells) + " |")
            # paired by seed: the same seed's dry run (a passive run) and requests-mode run
            differences = [[dry[column] - run[column] for dry, run in zip(figures, judged, strict=True)] for column in COLUMNS]
            cells = [cell(values, column, signed=True) for values, column in zip(differences, COLUMNS, strict=True)]
            print(f"| dry run − online, paired by seed | {len(runs)} | " + " | ".join(cells) + " |")


if __name__ == "__main__":
    main()
