"""
The fleet table from ``active_requests.py --fleet ROBOTS HUMANS --output FILE`` rows: per (humans, request rate,
whether a waiting robot holds still or acts: ``-w act_while_waiting=true``, the request signal ``request_on``, the
longest takeover ``-w max_takeover_steps=N``, the queue: ``-f update_priorities=true``, ``-f allow_withdrawal=true``),
the success, its paired difference from the reference group (the same seeds and evaluation episodes) with a 95%
bootstrap interval over the seeds, the waiting steps per request, the human utilisation, the successes per 1k env
steps and the attended steps.

    python -m benchmarks.active_requests --seeds 0 1 2 3 4 --interventions requests --fleet 10 1 \
        -p labeling=failure_point -p target_request_rate=0.02 --output logs/fleet.jsonl     # and 10 humans, ...
    python -m benchmarks.fleet_table logs/fleet.jsonl logs/fleet_act.jsonl --reference-humans 10 --reference-rate 0.02
    python -m benchmarks.fleet_table logs/fleet_act.jsonl --reference-humans 1 --reference-acts   # against 1 human acting
"""

from __future__ import annotations

import argparse
import inspect
import json
import pathlib
from typing import NamedTuple

import numpy as np

from sb3_recap.common.wrappers import InterventionWrapper  # noqa: E402
from study.report import paired_difference  # noqa: E402


class Group(NamedTuple):
    """What the rows of one group share: the fleet's set-up and RECAP's settings that the table compares."""

    humans: int
    rate: float  # target request rate
    acts: bool  # a waiting robot acts
    signal: str  # request_on
    takeover: int  # longest takeover
    queue: str
    human_weight: float


DEFAULT_MAX_TAKEOVER = inspect.signature(InterventionWrapper).parameters["max_takeover_steps"].default
FIXED_QUEUE = "fixed"


def queue_name(fleet_params: dict) -> str:
    """How the fleet's queue treats a waiting request: ``fixed`` (the Fleet's default), or what its keywords change."""
    keywords = (("update_priorities", "re-ranked"), ("allow_withdrawal", "withdrawn"))
    changes = [name for key, name in keywords if fleet_params.get(key)]
    return ", ".join(changes) or FIXED_QUEUE


def groups(rows: list[dict]) -> dict[Group, dict[int, dict]]:
    """
    The rows by (humans, target request rate, a waiting robot acts, request signal, longest takeover, queue,
    ``human_weight``), each by seed.

    :raises SystemExit: a seed twice in one group (a rerun appended to the same file): which to keep is the user's call.
    """
    grouped: dict[Group, dict[int, dict]] = {}
    for row in rows:
        wrapper = row.get("wrapper_params", {})
        acts = bool(wrapper.get("act_while_waiting", False))
        params = row["params"]
        rate, signal = float(params.get("target_request_rate", 0.02)), params.get("request_on", "novelty")
        takeover = int(wrapper.get("max_takeover_steps", DEFAULT_MAX_TAKEOVER))
        queue, human_weight = queue_name(row.get("fleet_params", {})), float(params.get("human_weight", 1.0))
        key = Group(int(row["fleet"][1]), rate, acts, signal, takeover, queue, human_weight)
        seed = int(row["seed"])
        if seed in grouped.setdefault(key, {}):
            raise SystemExit(f"seed {seed} is in the rows twice for {key}; keep one")
        grouped[key][seed] = row
    return grouped


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("rows", nargs="+", help="files of JSON lines of active_requests.py --fleet")
    parser.add_argument("--reference-humans", type=int, default=10)
    parser.add_argument("--reference-rate", type=float, default=0.02)
    parser.add_argument("--reference-acts", action="store_true", help="the reference's waiting robots act")
    parser.add_argument("--reference-takeover", type=int, default=DEFAULT_MAX_TAKEOVER, help="its longest takeover")
    parser.add_argument("--reference-queue", default=FIXED_QUEUE, help="its queue, as the table names it")
    parser.add_argument("--reference-human-weight", type=float, default=1.0, help="its RECAP human_weight")
    parser.add_argument("--seeds", type=int, nargs="+", help="only these seeds (e.g. a search's, or its confirmation's)")
    args = parser.parse_args(argv)
    rows = [json.loads(line) for path in args.rows for line in pathlib.Path(path).read_text().splitlines() if line.strip()]
    if args.seeds is not None:
        rows = [row for row in rows if int(row["seed"]) in set(args.seeds)]
    grouped = groups(rows)
    reference_key = Group(
        args.reference_humans,
        args.reference_rate,
        args.reference_acts,
        "novelty",
        args.reference_takeover,
        args.reference_queue,
        args.reference_human_weight,
    )
    if reference_key not in grouped:
        raise SystemExit(
            f"no rows of {args.reference_humans} humans at rate {args.reference_rate}, robots "
            f"{'acting' if args.reference_acts else 'holding still'}, novelty requests, takeovers of at most "
            f"{args.reference_takeover} steps, a {args.reference_queue} queue, human_weight {args.reference_human_weight:g}"
        )
    reference = grouped[reference_key]
    robot_counts = {int(row["fleet"][0]) for row in rows}
    if len(robot_counts) != 1:
        raise SystemExit(f"the rows mix fleets of {sorted(robot_counts)} robots; give one fleet size at a time")
    robots = robot_counts.pop()
    reference_name = f"{args.reference_humans} human{'s' if args.reference_humans > 1 else ''}"
    reference_name += f"{', acting' if args.reference_acts else ''} at {args.reference_rate:g}"
    if args.reference_human_weight != 1.0:
        reference_name += f", human_weight {args.reference_human_weight:g}"
    print(
        f"| humans for {robots} robots | request rate | signal | a waiting robot | longest takeover | queue | human weight | "
        "seeds | success | "
        f"− {reference_name} [95% CI] | seeds below | "
        "waiting steps per request | human utilisation | successes per 1k env steps | attended steps |"
    )
    print("|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|")

    def place(group: Group) -> tuple:  # novelty first, by rate (highest first), holding still first, humans, takeover, queue
        return (
            group.signal != "novelty",
            group.signal,
            -group.rate,
            group.acts,
            group.humans,
            -group.takeover,
            group.queue != FIXED_QUEUE,
            group.queue,
            group.human_weight,
        )

    for group, by_seed in sorted(grouped.items(), key=lambda item: place(item[0])):
        seeds = sorted(by_seed)
        runs = [by_seed[seed] for seed in seeds]
        paired = sorted(set(seeds) & set(reference))
        if group == reference_key:
            difference, below = "—", "—"
        else:
            differences = [by_seed[seed]["success"] - reference[seed]["success"] for seed in paired]
            mean, low, high = paired_difference(differences)
            difference = f"{mean:+.2f} [{low:+.2f}, {high:+.2f}]"
            below = f"{sum(value < 0 for value in differences)}/{len(paired)}"

        def mean_of(key: str, runs: list[dict] = runs) -> float:
            return float(np.mean([run[key] for run in runs]))

        print(
            f"| {group.humans} | {group.rate:g} | {group.signal} | {'acts' if group.acts else 'holds still'} | "
            f"{group.takeover} | {group.queue} | {group.human_weight:g} | {', '.join(map(str, seeds))} | "
            f"{mean_of('success'):.2f} ± {np.std([run['success'] for run in runs]):.2f} | {difference} | {below} | "
            f"{mean_of('fleet_waiting_steps_per_request'):.1f} | {mean_of('fleet_human_utilisation'):.2f} | "
            f"{mean_of('fleet_successes_per_1k_steps'):.1f} | {mean_of('attention_steps'):,.0f} |"
        )


if __name__ == "__main__":
    main()
