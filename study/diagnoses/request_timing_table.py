"""
The request timing of saved runs, judged two ways, as one table (issue 16): online, as the study records it in
training, and counterfactually, from ``request_timeline.py --output-json`` rows, where the policy acts on and nothing
is honoured.

Online, a request pauses the robot, and the watching human's unseen judgement stops with it. A request that comes
during a stall therefore removes the human's step for that stall from the episode, and the episode counts in
"both" only if the human judges a later stall. The counterfactual replay judges both on the same trajectory.

Per group (one ``--output-json`` file): the signal each run asked on (its ``request_on``) and, averaged over the
runs, the share of episodes where it would ask; those where the watching human would step in, and those where
both come; as a detector of the human's episodes, the share of them where it came
first and the share of the others where it asks at all; then, of the episodes where both come, the share where it
came first and the median lead, next to the same runs' online figures, with the paired difference
(counterfactual − online) and its 95% bootstrap interval over the runs. A second table compares the signals at
every theta at once: each one's anticipation AUROC (``request_timeline.anticipation_auroc``).

    python -m study.diagnoses.request_timing_table logs/counterfactual/progress_0.04_sampled.jsonl ...
"""

from __future__ import annotations

import argparse
import json
import pathlib

import numpy as np

from study.report import paired_difference


def rows_of(path: pathlib.Path) -> list[dict]:
    rows = [json.loads(line) for line in path.read_text().splitlines() if line.strip()]
    if not rows:
        raise SystemExit(f"{path} has no rows")
    runs = [row["run"] for row in rows]
    if len(set(runs)) != len(runs):
        raise SystemExit(f"{path} has a run twice: {sorted({run for run in runs if runs.count(run) > 1})}")
    return rows


def group_line(name: str, rows: list[dict]) -> str:
    """One table row: the runs' own signal, counterfactual and online, and their paired differences."""
    signals = {row["request_on"] for row in rows}
    if len(signals) != 1 or signals == {"either"}:
        raise SystemExit(f"{name}: the runs must ask on one signal, got {sorted(signals)}")
    signal = signals.pop()
    own = [row["timing"][signal] for row in rows]
    online = [row.get("online", {"request_first": float("nan"), "median_lead": float("nan")}) for row in rows]
    cells = [name, signal, str(len(rows)), f"{np.mean([t['with_request'] for t in own]):.2f}"]
    cells += [f"{np.mean([t[key] / t['episodes'] for t in own]):.2f}" for key in ("human_episodes", "both")]
    cells += [f"{np.nanmean([t[key] for t in own]):.2f}" for key in ("first_of_human_episodes", "asked_without_human")]
    for key, fmt in (("request_first", "{:.2f}"), ("median_lead", "{:+.1f}")):
        pairs = [(t[key], o[key]) for t, o in zip(own, online, strict=True) if np.isfinite(t[key]) and np.isfinite(o[key])]
        counterfactual, judged_online = np.nanmean([t[key] for t in own]), np.nanmean([o[key] for o in online])
        mean, low, high = paired_difference([c - o for c, o in pairs]) if pairs else (float("nan"),) * 3
        cells += [fmt.format(counterfactual), fmt.format(judged_online)]
        cells.append(f"{mean:+.2f} [{low:+.2f}, {high:+.2f}] ({len(pairs)} runs)")
    return "| " + " | ".join(cells) + " |"


ANTICIPATION_SIGNALS = ("novelty", "risk", "progress", "progress_best", "clock")


def anticipation_line(name: str, rows: list[dict]) -> str:
    """One row of the threshold-free comparison: each signal's anticipation AUROC, mean [min, max] over the runs."""
    cells = [name, str(len(rows))]
    for signal in ANTICIPATION_SIGNALS:
        values = np.array([row.get("anticipation_auroc", {}).get(signal, np.nan) for row in rows], dtype=float)
        values = values[np.isfinite(values)]
        cells.append(f"{values.mean():.3f} [{values.min():.3f}, {values.max():.3f}]" if len(values) else "—")
    return "| " + " | ".join(cells) + " |"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("files", nargs="+", help="request_timeline.py --output-json files, one group each")
    args = parser.parse_args()
    print(
        "| group | signal | runs | episodes asked | human's episodes | both | first, of the human's episodes | "
        "asked, of the others | request first, counterfactual | online | difference [95% CI] | "
        "median lead, counterfactual | online | difference [95% CI] |"
    )
    print("|---" * 14 + "|")
    groups = {pathlib.Path(file).stem: rows_of(pathlib.Path(file)) for file in args.files}
    for name, rows in groups.items():
        print(group_line(name, rows))
    print("\nBefore the watching human, at every theta: AUROC of each episode's highest score for 'the human would step in'")
    print("(`request_timeline.anticipation_auroc`), mean [min, max] over the runs:\n")
    print("| group | runs | " + " | ".join(ANTICIPATION_SIGNALS) + " |")
    print("|---" * (2 + len(ANTICIPATION_SIGNALS)) + "|")
    for name, rows in groups.items():
        print(anticipation_line(name, rows))


if __name__ == "__main__":
    main()
