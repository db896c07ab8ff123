"""
The trial table of an rl_zoo3 ``-optimize`` study (``train.py --algo recap ... -optimize --storage sqlite:///...``):
every trial's parameters, per-seed success and score, best first, as CSV and markdown.

    python -m benchmarks.search_table --storage sqlite:///logs/search/recap.db --study-name recap_both \
        -o benchmarks/results/search_recap
"""

from __future__ import annotations

import argparse
import json
import pathlib

import optuna


def trial_rows(study: optuna.Study) -> list[dict]:
    """One row per finished or pruned trial: number, state, score, per-seed success and the sampled parameters."""
    rows = []
    for trial in study.trials:
        if trial.state not in (optuna.trial.TrialState.COMPLETE, optuna.trial.TrialState.PRUNED):
            continue
        rows.append(
            {
                "trial": trial.number,
                "state": trial.state.name.lower(),
                "score": trial.value,
                "success_per_seed": trial.user_attrs.get("success_per_seed", []),
                "seconds": round(trial.duration.total_seconds()) if trial.duration else None,
                **trial.params,
            }
        )
    return sorted(rows, key=lambda row: (row["state"] != "complete", -(row["score"] or 0.0)))


def markdown(rows: list[dict]) -> str:
    """The rows as a markdown table (floats to 3 significant digits)."""
    if not rows:
        return "(no finished trials)\n"
    columns = list(dict.fromkeys(key for row in rows for key in row))

    def cell(value: object) -> str:
        if isinstance(value, float):
            return f"{value:.3g}"
        if isinstance(value, list):
            return " / ".join(f"{item:.2f}" for item in value)
        return "—" if value is None else str(value)

    lines = ["| " + " | ".join(columns) + " |", "|" + "---|" * len(columns)]
    lines += ["| " + " | ".join(cell(row.get(column)) for column in columns) + " |" for row in rows]
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--storage", required=True)
    parser.add_argument("--study-name", required=True)
    parser.add_argument("-o", "--output", required=True, help="path prefix: writes PREFIX.csv-like .jsonl and PREFIX.md")
    args = parser.parse_args(argv)
    study = optuna.load_study(study_name=args.study_name, storage=args.storage)
    rows = trial_rows(study)
    output = pathlib.Path(args.output)
    output.parent.mkdir(parents=True, exist_ok=True)
    output.with_suffix(".jsonl").write_text("".join(json.dumps(row) + "\n" for row in rows))
    header = f"Study `{args.study_name}`: {len(rows)} trials; command: `{study.user_attrs.get('command', '?')}`\n\n"
    output.with_suffix(".md").write_text(header + markdown(rows))
    print(header + markdown(rows))


if __name__ == "__main__":
    main()
