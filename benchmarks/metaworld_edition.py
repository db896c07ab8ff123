"""
The study's sixth edition, on Meta-World: ``docs/results_metaworld.md`` written from the committed rows of
metaworld_probe.py (``benchmarks/results/metaworld_*.jsonl``). Per task, one table of the methods at the issue's human
budget; then the paired differences it asks for; then each of its targets, read off the rows as met, not met, short
of seeds, or not run. Nothing on the page is typed by hand: rerun this after rows land (a test checks it is current).

    python -m benchmarks.metaworld_edition [--output docs/results_metaworld.md]
"""

from __future__ import annotations

import argparse
import json
import pathlib
import re
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from benchmarks.metaworld_requests import requests_section
from benchmarks.metaworld_table import group_label
from sb3_recap.recap.requests import REQUEST_SETTINGS
from study.report import paired_difference

RESULTS = pathlib.Path(__file__).parent / "results"
PAGE = pathlib.Path(__file__).parents[1] / "docs" / "results_metaworld.md"
README = pathlib.Path(__file__).parents[1] / "README.md"
BUDGET_FIGURE = pathlib.Path(__file__).parents[1] / "docs" / "images" / "metaworld_pick_place_budgets.png"
README_START, README_END = "<!-- metaworld:start -->", "<!-- metaworld:end -->"

HUMAN_BUDGET = {"push-v3": 5000, "pick-place-v3": 5000, "assembly-v3": 10000}
TARGET_SUCCESS = {"push-v3": 0.95, "pick-place-v3": 0.95, "assembly-v3": 0.85}
STUDY_SEEDS = 10  # the issue's "≥ 10 seeds"
H3_ATTENTION_SHARE, H3_SUCCESS_MARGIN = 0.1, 0.02  # issue 42: ≤ 1/10 of the twin's attention at ≤ 2 points lower
THROUGHPUT_TARGET = 1.3  # RECAP+both's successes per 1k env steps ÷ the noisy human's, on pick-place
COST_TARGET = 1.0  # RECAP+both's wall-clock ÷ SB3 SAC's, the same env steps, one sitting


@dataclass(frozen=True)
class Method:
    """One row of the edition: the rows of the ``records`` files whose ``group_label`` is ``group``."""

    task: str
    name: str
    records: str | tuple[str, ...]
    group: str


def label(algo: str, mode: str, steps: int | None = None, **params: object) -> str:
    """The group label of rows run with these settings (``metaworld_table.group_label``)."""
    return group_label({"algo": algo, "mode": mode, "steps": steps, "params": params})


# the settings the sittings converged on (docs/metaworld.md): the searched fit, and the 240-epoch last fit
SEARCHED = dict(advantage_n_steps=None, min_advantage=0.0, pretrain_gradient_steps=5000, policy_epochs=80)
LAST_FIT_240 = SEARCHED | dict(final_policy_epochs=240)
# push's demonstrations-only setting, from its tuning seeds (docs/metaworld.md, the fourth sitting)
PUSH_STEPS, PUSH_UNLIKELY_SHARE = 60000, 0.1
HG_DAGGER_FIT = dict(pretrain_gradient_steps=5000, policy_epochs=None, policy_gradient_steps=5000)
HG_DAGGER_LONG_FIT = dict(pretrain_gradient_steps=5000, policy_epochs=80, final_policy_epochs=240)  # RECAP+both's

COST_RECORDS = "metaworld_cost.jsonl"  # RECAP+both and SAC side by side in one sitting

BOTH = "RECAP+both"  # 70 demonstrations, then requests, failure point detection, the 240-epoch last fit
BOTH_SETTINGS = dict(n_demo_episodes=70, labeling="failure_point")  # beside LAST_FIT_240 and the task's budget
BOTH_RISK = "RECAP+both, asking on risk"  # the trigger Meta-World's tuning seeds chose (zoo_configs/recap.yml)
FROM_BC = "RECAP, demonstrations only"  # every human step a demonstration, then the robot alone
FPD_FROM_BC = "RECAP+FPD, demonstrations only"
BC = "BC on the budget"
HG_DAGGER = "HG-DAgger"  # 20 demonstrations, then the passive human; 5,000 minibatches a fit
HG_DAGGER_70 = "HG-DAgger, 70 demonstrations"  # the budget spent as RECAP+both spends it
HG_DAGGER_70_FIT = "HG-DAgger, 70 demonstrations, the 240-epoch last fit"  # and fitted as RECAP+both is
SACFD = "SACfD (step-count reward)"
SAC = "SAC (dense reward)"
HUMAN = "the noisy human"


def _methods(
    task: str,
    records: str,
    human_records: str,
    extra: tuple[Method, ...] = (),
    from_bc_steps: int = 30000,
    **from_bc_settings: object,
) -> tuple[Method, ...]:
    """The task's rows; ``from_bc_steps`` and ``from_bc_settings``: the demonstrations-only setting its tuning chose."""
    budget = dict(max_human_steps=HUMAN_BUDGET[task])
    both = LAST_FIT_240 | budget | BOTH_SETTINGS
    from_bc = LAST_FIT_240 | budget | dict(n_demo_episodes=500) | from_bc_settings
    return (
        Method(task, BOTH, records, label("recap", "requests", 30000, **both)),
        Method(task, FROM_BC, records, label("recap", "none", from_bc_steps, **from_bc)),
        Method(task, FPD_FROM_BC, records, label("recap", "none", from_bc_steps, **from_bc, labeling="failure_point")),
        *extra,
        Method(task, BC, records, label("recap", "bc", **budget, n_demo_episodes=500, pretrain_gradient_steps=5000)),
        Method(task, HG_DAGGER, records, label("hg_dagger", "passive", 30000, **HG_DAGGER_FIT, **budget)),
        Method(
            task, HG_DAGGER_70, records, label("hg_dagger", "passive", 30000, **HG_DAGGER_FIT, **budget, n_demo_episodes=70)
        ),
        Method(
            task,
            HG_DAGGER_70_FIT,
            records,
            label("hg_dagger", "passive", 30000, **HG_DAGGER_LONG_FIT, **budget, n_demo_episodes=70),
        ),
        Method(task, SACFD, records, label("sacfd", "passive", 30000, **budget, n_demo_episodes=70)),
        Method(task, SAC, ("metaworld_sac.jsonl", COST_RECORDS), label("sac", "dense", 30000)),
        Method(task, HUMAN, human_records, label("human", "human")),
    )


OLD_BOTH = "RECAP+both, 20 demonstrations, last fit 80"
PASSIVE_TWIN = "RECAP, passive human, 20 demonstrations, last fit 80"  # OLD_BOTH's twin: a watching human, no requests
H3_CURVE_RECORDS = "metaworld_h3_curve.jsonl"  # OLD_BOTH at other request thresholds, and its twin rerun
H3_DEFAULT_RATE = REQUEST_SETTINGS["target_request_rate"]  # RECAP's own, OLD_BOTH's
H3_RATES = (0.005, 0.05)
H3_METHODS: tuple[Method, ...] = tuple(
    Method(
        "pick-place-v3",
        f"{OLD_BOTH}, target request rate {rate:g}",
        H3_CURVE_RECORDS,
        label(
            "recap", "requests", 30000, **SEARCHED, max_human_steps=5000, labeling="failure_point", target_request_rate=rate
        ),
    )
    for rate in H3_RATES
)
# BC's 5,000 minibatches were chosen on pick-place (5,000 human steps); assembly's 10,000 need a longer fit, and
# RECAP+both's last fit is about as long (240 epochs), so push gets the same peer
BC_LONG = "BC on the budget, 20,000 minibatches"
METHODS: tuple[Method, ...] = (
    *_methods(
        "pick-place-v3",
        "metaworld_human_budget.jsonl",
        "metaworld_human.jsonl",
        (
            Method(
                "pick-place-v3",
                BOTH_RISK,
                "metaworld_human_budget.jsonl",
                label("recap", "requests", 30000, **LAST_FIT_240, max_human_steps=5000, **BOTH_SETTINGS, request_on="risk"),
            ),
            Method(
                "pick-place-v3",
                OLD_BOTH,
                "metaworld_human_budget.jsonl",
                label("recap", "requests", 30000, **SEARCHED, max_human_steps=5000, labeling="failure_point"),
            ),
            Method(
                "pick-place-v3",
                PASSIVE_TWIN,
                ("metaworld_human_budget.jsonl", H3_CURVE_RECORDS),  # its reruns there count its attention
                label("recap", "passive", 30000, **SEARCHED, max_human_steps=5000),
            ),
        ),
    ),
    *_methods(
        "push-v3",
        "metaworld_push_budget.jsonl",
        "metaworld_push_human.jsonl",
        (
            Method(
                "push-v3",
                OLD_BOTH,
                "metaworld_push_budget.jsonl",
                label("recap", "requests", 30000, **SEARCHED, max_human_steps=5000, labeling="failure_point"),
            ),
            Method(
                "push-v3",
                BC_LONG,
                "metaworld_push_diagnosis.jsonl",
                label("recap", "bc", max_human_steps=5000, n_demo_episodes=500, pretrain_gradient_steps=20000),
            ),
        ),
        from_bc_steps=PUSH_STEPS,
        unlikely_human_share=PUSH_UNLIKELY_SHARE,
    ),
    *_methods(
        "assembly-v3",
        "metaworld_assembly_budget.jsonl",
        "metaworld_assembly_human.jsonl",
        (
            Method(
                "assembly-v3",
                OLD_BOTH,
                "metaworld_assembly_budget.jsonl",
                label("recap", "requests", 30000, **SEARCHED, max_human_steps=10000, labeling="failure_point"),
            ),
            Method(
                "assembly-v3",
                BC_LONG,
                "metaworld_assembly_diagnosis.jsonl",
                label("recap", "bc", max_human_steps=10000, n_demo_episodes=500, pretrain_gradient_steps=20000),
            ),
        ),
    ),
)

# a budget tight enough that HG-DAgger cannot reach 0.9 (the regime the method exists for): pick-place at 2,000
TIGHT_BUDGET = 2000
TIGHT_RECORDS = "metaworld_tight_budget.jsonl"
BOTH_TIGHT, FROM_BC_TIGHT, BC_TIGHT, HG_DAGGER_TIGHT = (
    f"{name}, {TIGHT_BUDGET:,} human steps" for name in (BOTH, FROM_BC, BC, HG_DAGGER)
)
_TIGHT = dict(max_human_steps=TIGHT_BUDGET)
TIGHT_METHODS: tuple[Method, ...] = (
    Method(
        "pick-place-v3",
        BOTH_TIGHT,
        TIGHT_RECORDS,
        label("recap", "requests", 30000, **LAST_FIT_240, **_TIGHT, n_demo_episodes=70, labeling="failure_point"),
    ),
    Method(
        "pick-place-v3",
        FROM_BC_TIGHT,
        TIGHT_RECORDS,
        label("recap", "none", 30000, **LAST_FIT_240, **_TIGHT, n_demo_episodes=500),
    ),
    Method(
        "pick-place-v3",
        BC_TIGHT,
        TIGHT_RECORDS,
        label("recap", "bc", **_TIGHT, n_demo_episodes=500, pretrain_gradient_steps=5000),
    ),
    Method("pick-place-v3", HG_DAGGER_TIGHT, TIGHT_RECORDS, label("hg_dagger", "passive", 30000, **HG_DAGGER_FIT, **_TIGHT)),
)

# (task, method, peer): success differences paired over the seeds both have
COMPARISONS: tuple[tuple[str, str, str], ...] = tuple(
    (task, method, peer)
    for task in HUMAN_BUDGET
    for method, peer in (
        (BOTH, HG_DAGGER),
        (BOTH, HG_DAGGER_70),
        (BOTH, HG_DAGGER_70_FIT),
        (BOTH, BC),
        (BOTH, BC_LONG),
        (BOTH, HUMAN),
        (BOTH, FROM_BC),
        (BOTH_RISK, BOTH),
        (FROM_BC, BC),
        (FROM_BC, BC_LONG),
        (BC_LONG, BC),
        (FPD_FROM_BC, FROM_BC),
        (OLD_BOTH, HG_DAGGER),
        (BC, HG_DAGGER),
        (BC, HG_DAGGER_70),
        (BOTH_TIGHT, HG_DAGGER_TIGHT),
        (BOTH_TIGHT, BC_TIGHT),
        (FROM_BC_TIGHT, BC_TIGHT),
        (BOTH_TIGHT, HUMAN),
        (BC_TIGHT, HG_DAGGER_TIGHT),
    )
)

LABEL_RECORDS = {"pick-place-v3": "metaworld_lapse_labels_frombc.jsonl"}  # lapse_labels.py on FPD_FROM_BC's runs


def load_rows(folder: pathlib.Path, name: str) -> list[dict]:
    path = folder / name
    if not path.exists():
        return []
    return [json.loads(line) for line in path.read_text().splitlines() if line.strip()]


def runs_by_seed(method: Method, folder: pathlib.Path) -> dict[int, dict]:
    """The method's rows, one per seed (a rerun replaces the earlier row, as metaworld_table.py does)."""
    by_seed: dict[int, dict] = {}
    names = (method.records,) if isinstance(method.records, str) else method.records
    for row in (row for name in names for row in load_rows(folder, name)):
        if row.get("task") == method.task and "mode" in row and group_label(row) == method.group:
            by_seed[row["seed"]] = row
    return by_seed


def _mean(runs: list[dict], key: str) -> float | None:
    values = [run[key] for run in runs if run.get(key) is not None and np.isfinite(run[key])]
    return float(np.mean(values)) if values else None


def _cell(value: float | None, form: str) -> str:
    return "—" if value is None else format(value, form)


def _seeds(seeds: list[int]) -> str:
    """``0–9`` for a run of consecutive seeds, else the list."""
    if len(seeds) > 2 and seeds == list(range(seeds[0], seeds[-1] + 1)):
        return f"{seeds[0]}–{seeds[-1]}"
    return ",".join(map(str, seeds))


def method_table(methods: tuple[Method, ...], runs: dict[tuple[str, str], dict[int, dict]]) -> str:
    lines = [
        "| method | seeds | success | success length | successes / 1k env steps | human steps | attention steps | wall (s) |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for method in methods:
        by_seed = runs[(method.task, method.name)]
        if not by_seed:
            lines.append(f"| {method.name} | not run | | | | | | |")
            continue
        rows = [by_seed[seed] for seed in sorted(by_seed)]
        success = [row["success"] for row in rows]
        lines.append(
            f"| {method.name} | {_seeds(sorted(by_seed))} | {np.mean(success):.2f} ± {np.std(success):.2f} | "
            f"{_cell(_mean(rows, 'success_length'), '.1f')} | {_cell(_mean(rows, 'successes_per_1000_steps'), '.1f')} | "
            f"{_cell(_mean(rows, 'human_steps'), ',.0f')} | {_cell(_mean(rows, 'attention_steps'), ',.0f')} | "
            f"{_cell(_mean(rows, 'wall'), ',.0f')} |"
        )
    return "\n".join(lines)


@dataclass(frozen=True)
class Paired:
    pairs: int
    mean: float
    low: float
    high: float

    def __str__(self) -> str:
        if self.pairs == 0:
            return "no common seeds"
        if not np.isfinite(self.low):
            return f"{self.mean:+.2f} (one pair)"
        return f"{self.mean:+.2f} [{self.low:+.2f}, {self.high:+.2f}] ({self.pairs} pairs)"

    @property
    def above_zero(self) -> bool:
        return self.pairs >= 2 and self.low > 0


def paired(ours: dict[int, dict], theirs: dict[int, dict], figure: Callable[[dict, dict], float]) -> Paired:
    """``figure(our row, their row)`` per common seed: its mean and 95% bootstrap interval."""
    common = sorted(set(ours) & set(theirs))
    if not common:
        return Paired(0, float("nan"), float("nan"), float("nan"))
    return Paired(len(common), *paired_difference([figure(ours[seed], theirs[seed]) for seed in common]))


def success_difference(ours: dict, theirs: dict) -> float:
    return ours["success"] - theirs["success"]


def throughput_ratio(ours: dict, theirs: dict) -> float:
    return ours["successes_per_1000_steps"] / theirs["successes_per_1000_steps"]


def comparison_table(runs: dict[tuple[str, str], dict[int, dict]]) -> str:
    lines = ["| task | method − peer | success, paired [95% CI] |", "|---|---|---|"]
    for task, method, peer in COMPARISONS:
        result = paired(runs.get((task, method), {}), runs.get((task, peer), {}), success_difference)
        if result.pairs:
            lines.append(f"| {task} | {method} − {peer} | {result} |")
    return "\n".join(lines)


def success_target(task: str, by_seed: dict[int, dict]) -> str:
    """RECAP+both at or above the task's success within its human budget, over the study's seeds."""
    target, budget = TARGET_SUCCESS[task], HUMAN_BUDGET[task]
    if not by_seed:
        return "not run"
    rows = list(by_seed.values())
    success, most_human = float(np.mean([row["success"] for row in rows])), max(row["human_steps"] for row in rows)
    episodes = {row.get("eval_episodes", 100) for row in rows}
    figures = f"{success:.3f} over {len(rows)} seeds, at most {most_human:,} human steps"
    if most_human > budget or episodes != {100}:
        return f"**not met** ({figures}; the budget is {budget:,}, 100 evaluation episodes)"
    if success < target:
        return f"**not met** ({figures})"
    if len(rows) < STUDY_SEEDS:
        return f"short of seeds ({figures}; {STUDY_SEEDS} needed)"
    return f"met ({figures})"


def interval_target(result: Paired) -> str:
    """A paired difference whose interval must lie above 0, over the study's seeds."""
    if result.pairs == 0:
        return "not run"
    if result.above_zero and result.pairs >= STUDY_SEEDS:
        return f"met: {result}"
    if result.pairs < STUDY_SEEDS:
        return f"short of seeds: {result}"
    return f"**not met**: {result}"


def targets(runs: dict[tuple[str, str], dict[int, dict]], folder: pathlib.Path) -> list[tuple[str, str]]:
    """Each of the issue's targets and what the rows say of it."""
    results = []
    for task in HUMAN_BUDGET:
        results.append(
            (
                f"{task}: {BOTH} ≥ {TARGET_SUCCESS[task]} with ≤ {HUMAN_BUDGET[task]:,} human steps",
                success_target(task, runs[(task, BOTH)]),
            )
        )
    for task in HUMAN_BUDGET:
        results.append(
            (
                f"{task}: {BOTH} above {HUMAN}",
                interval_target(paired(runs[(task, BOTH)], runs[(task, HUMAN)], success_difference)),
            )
        )
    ahead = {task: ahead_of_hg_dagger(task, runs) for task in HUMAN_BUDGET}
    decided = [task for task, (_, result) in ahead.items() if result.above_zero and result.pairs >= STUDY_SEEDS]
    results.append(
        (
            f"{BOTH} ahead of HG-DAgger (its best setting run) on the same budget, the interval above 0 on ≥ 2 tasks",
            ("met" if len(decided) >= 2 else "**not met** or short of seeds")
            + "; "
            + "; ".join(f"{task}, against {peer}: {result}" for task, (peer, result) in ahead.items()),
        )
    )
    for task in ("pick-place-v3", "push-v3"):
        peer = best_setting(task, runs, BC_SETTINGS)
        results.append(
            (
                f"{task}: the robot learns from its own attempts ({FROM_BC} − BC at its best setting run, the interval"
                " above 0)",
                f"against {peer}, "
                + interval_target(paired(runs[(task, FROM_BC)], runs.get((task, peer), {}), success_difference)),
            )
        )
    # where BC leaves room: at the tight budget BC is far below the 5,000-step one
    results.append(
        (
            f"pick-place-v3 at {TIGHT_BUDGET:,} human steps: the robot learns from its own attempts"
            f" ({FROM_BC} − {BC}, the interval above 0)",
            interval_target(
                paired(runs[("pick-place-v3", FROM_BC_TIGHT)], runs[("pick-place-v3", BC_TIGHT)], success_difference)
            ),
        )
    )
    for task in HUMAN_BUDGET:
        result = paired(runs[(task, FPD_FROM_BC)], runs[(task, FROM_BC)], success_difference)
        status = (
            "not run" if result.pairs == 0 else f"{'decided' if result.pairs >= STUDY_SEEDS else 'short of seeds'}: {result}"
        )
        results.append((f"{task}: H2, {FPD_FROM_BC} − {FROM_BC}", status))
    ratio = paired(runs[("pick-place-v3", BOTH)], runs[("pick-place-v3", HUMAN)], throughput_ratio)
    if ratio.pairs:
        met = "met" if ratio.mean >= THROUGHPUT_TARGET and ratio.pairs >= STUDY_SEEDS else "**not met** or short of seeds"
        throughput = f"{met}: {ratio.mean:.2f}× [{ratio.low:.2f}, {ratio.high:.2f}] ({ratio.pairs} pairs)"
    else:
        throughput = "not run"
    results.append((f"pick-place-v3: {BOTH}'s successes per 1k env steps ≥ {THROUGHPUT_TARGET}× {HUMAN}'s", throughput))
    tight = runs[("pick-place-v3", HG_DAGGER_TIGHT)]
    if tight:
        peer_success = float(np.mean([row["success"] for row in tight.values()]))
        difference = paired(runs[("pick-place-v3", BOTH_TIGHT)], tight, success_difference)
        status = f"{HG_DAGGER} reaches {peer_success:.2f} over {len(tight)} seeds; {BOTH} − {HG_DAGGER}: {difference}"
    else:
        status = "not run"
    results.append((f"pick-place-v3 at {TIGHT_BUDGET:,} human steps, where HG-DAgger should not reach 0.9", status))
    results.append((f"pick-place-v3: {BOTH}'s wall-clock ≤ {COST_TARGET}× SB3 SAC's, one sitting", cost_target(folder)))
    return results


def demonstrations_spend_the_budget(runs: dict[tuple[str, str], dict[int, dict]]) -> list[str]:
    """A note for each task where RECAP+both's 70 demonstrations leave no human budget for its requests."""

    def spent_at_once(task: str, row: dict) -> bool:  # every env step until the budget ran out was the human's
        return any(
            point["human_steps"] >= HUMAN_BUDGET[task] and point["human_steps"] == point["steps"]
            for point in row.get("curve") or []
        )

    spent = [
        task
        for task in HUMAN_BUDGET
        if runs[(task, BOTH)] and all(spent_at_once(task, row) for row in runs[(task, BOTH)].values())
    ]
    return [
        f"- On {task}, {BOTH}'s demonstrations spend the whole budget before its first iteration (the rows' curves"
        " reach the budget with as many human steps as env steps): no request is answered, and it is a"
        " demonstrations-only run with failure point detection."
        for task in spent
    ]


def attended(runs: dict[tuple[str, str], dict[int, dict]], method: str) -> dict[int, dict]:
    """The method's pick-place rows that count the human's attention (the older rows have no such count)."""
    return {seed: row for seed, row in runs.get(("pick-place-v3", method), {}).items() if row.get("attention_steps")}


def attention_share(ours: dict, theirs: dict) -> float:
    return ours["attention_steps"] / theirs["attention_steps"]


def h3_curve(runs: dict[tuple[str, str], dict[int, dict]]) -> list[str]:
    """H3's fallback: the requester's attention and success against its passive twin's over the request threshold
    (its target request rate), each paired over seeds, and where the success falls more than 2 points behind."""
    twin = attended(runs, PASSIVE_TWIN)
    requesters = sorted(
        [(H3_DEFAULT_RATE, OLD_BOTH)] + [(rate, method.name) for rate, method in zip(H3_RATES, H3_METHODS, strict=True)]
    )
    lines = [
        "| target request rate | seeds | success | human steps | attention steps | attention ÷ the twin's, paired"
        " | success − the twin's, paired |",
        "|---|---|---|---|---|---|---|",
    ]
    within: list[tuple[float, float]] = []  # (rate, mean attention share) of the points within 2 points of success
    for rate, method in requesters:
        asking = attended(runs, method)
        if not asking:
            lines.append(f"| {rate:g} | not run | | | | | |")
            continue
        share, success = paired(asking, twin, attention_share), paired(asking, twin, success_difference)
        mean = {key: np.mean([row[key] for row in asking.values()]) for key in ("success", "human_steps", "attention_steps")}
        shown = f"{share.mean:.2f}×" if share.pairs else "no common seeds"
        lines.append(
            f"| {rate:g} | {_seeds(sorted(asking))} | {mean['success']:.2f} | {mean['human_steps']:,.0f}"
            f" | {mean['attention_steps']:,.0f} | {shown} | {success} |"
        )
        if success.pairs and success.mean >= -H3_SUCCESS_MARGIN:
            within.append((rate, share.mean))
    if not twin:
        reading = "The twin's rows count no attention yet, so no point is paired."
    elif within:
        rate, share_mean = min(within, key=lambda point: point[1])
        reading = (
            f"The least attention within {H3_SUCCESS_MARGIN * 100:.0f} points of the twin's success (the paired mean):"
            f" {share_mean:.2f}× its attention, at target request rate {rate:g}."
        )
    else:
        reading = (
            f"No threshold run keeps the success within {H3_SUCCESS_MARGIN * 100:.0f} points of the twin's (the paired mean)."
        )
    return [
        f"### H3: attention against success over the request threshold ({OLD_BOTH}, pick-place-v3)",
        "",
        f"The twin: {PASSIVE_TWIN} (its attention counted on seeds {_seeds(sorted(twin)) if twin else 'none'}). A"
        " lower target rate asks less often; the human attends fewer steps only where the budget then outlasts the run.",
        "",
        *lines,
        "",
        reading,
        "",
    ]


def h3_target(runs: dict[tuple[str, str], dict[int, dict]]) -> tuple[str, str]:
    """H3 on pick-place: the requester's attention ≤ 1/10 of its passive twin's, at ≤ 2 points lower success (paired)."""
    name = (
        f"pick-place-v3: H3, {OLD_BOTH}'s attention ≤ {H3_ATTENTION_SHARE:g}× its passive twin's ({PASSIVE_TWIN}) at"
        f" ≤ {H3_SUCCESS_MARGIN * 100:.0f} points lower success"
    )

    asking, twin = attended(runs, OLD_BOTH), attended(runs, PASSIVE_TWIN)
    if not asking or not twin:
        return name, "not run"
    # the human attends every step it controls: a requester that spends its budget attends at least that long
    twin_attention = float(np.mean([row["attention_steps"] for row in twin.values()]))
    floor = np.mean([row["human_steps"] for row in asking.values()]) / twin_attention
    said = (
        f"the twin attends {twin_attention:,.0f} steps (seeds"
        f" {_seeds(sorted(twin))}), so a requester that spends its budget attends ≥ {floor:.2f}× as long"
    )
    share = paired(asking, twin, attention_share)
    success = paired(asking, twin, success_difference)
    if share.pairs:
        said = f"attention {share.mean:.2f}×, success {success}; {said}"
    if floor > H3_ATTENTION_SHARE:
        return name, f"**not met** at this budget: {said}; the curve over the request threshold is below"
    if share.pairs < STUDY_SEEDS:
        return name, f"short of seeds: {said}"
    met = share.high <= H3_ATTENTION_SHARE and success.low >= -H3_SUCCESS_MARGIN
    return name, f"{'met' if met else '**not met**'}: {said}"


def load_runs(folder: pathlib.Path) -> dict[tuple[str, str], dict[int, dict]]:
    """Every method's rows by (task, name), then by seed."""
    return {(method.task, method.name): runs_by_seed(method, folder) for method in METHODS + TIGHT_METHODS + H3_METHODS}


# the settings of one peer run on the same budget: each is held at its best (the highest mean success run)
HG_DAGGER_SETTINGS = (HG_DAGGER, HG_DAGGER_70, HG_DAGGER_70_FIT)
BC_SETTINGS = (BC, BC_LONG)


def best_setting(task: str, runs: dict[tuple[str, str], dict[int, dict]], names: tuple[str, ...]) -> str:
    """Of the named settings run on ``task``, the one with the highest mean success (the first name if none ran)."""
    run = [name for name in names if runs.get((task, name))]
    if not run:
        return names[0]
    return max(run, key=lambda name: np.mean([row["success"] for row in runs[(task, name)].values()]))


def ahead_of_hg_dagger(task: str, runs: dict[tuple[str, str], dict[int, dict]]) -> tuple[str, Paired]:
    """RECAP+both against the HG-DAgger setting with the highest mean success on this task (a peer at its best)."""
    best = best_setting(task, runs, HG_DAGGER_SETTINGS)
    return best, paired(runs[(task, BOTH)], runs.get((task, best), {}), success_difference)


def cost_target(folder: pathlib.Path) -> str:
    rows = load_rows(folder, COST_RECORDS)
    recap = [row for row in rows if row.get("algo") == "recap"]
    sac = {row["seed"]: row for row in rows if row.get("algo") == "sac"}
    ratios = [
        (row["wall"] / sac[row["seed"]]["wall"], row["wall"], sac[row["seed"]]["wall"]) for row in recap if row["seed"] in sac
    ]
    if not ratios:
        return "not run"
    ratio, ours, theirs = ratios[-1]
    return f"{'met' if ratio <= COST_TARGET else '**not met**'}: {ratio:.2f}× ({ours:,.0f} s against {theirs:,.0f} s)"


LABEL_FIGURES = ("lapse_negative_precision", "lapse_negative_recall", "lapse_discarded_before")


def label_table(folder: pathlib.Path) -> str:
    """Label precision and recall against the lapse oracle, with and without failure point detection, and the
    difference paired over the runs (the same buffers, the same values: only the labelling differs)."""
    lines = [
        "| task | labelling | runs | precision (negatives on or after the lapse) | recall | before the lapse, discarded |",
        "|---|---|---|---|---|---|",
    ]
    for task, records in LABEL_RECORDS.items():
        rows = load_rows(folder, records)
        by_labeling = {
            labeling: {int(re.search(r"seed(\d+)$", row["run"]).group(1)): row for row in rows if row["labeling"] == labeling}
            for labeling in ("trajectory", "failure_point")
        }
        for labeling, runs in by_labeling.items():
            if runs:
                figures = [_cell(_mean(list(runs.values()), key), ".2f") for key in LABEL_FIGURES]
                lines.append(f"| {task} | {labeling} | {len(runs)} | " + " | ".join(figures) + " |")
        ours, theirs = by_labeling["failure_point"], by_labeling["trajectory"]
        differences = [paired(ours, theirs, lambda a, b, key=key: a[key] - b[key]) for key in LABEL_FIGURES]
        if differences[0].pairs:
            cells = " | ".join(f"{d.mean:+.2f} [{d.low:+.2f}, {d.high:+.2f}]" for d in differences)
            lines.append(f"| {task} | failure_point − trajectory, paired | {differences[0].pairs} | {cells} |")
    return "\n".join(lines)


def _success_cell(by_seed: dict[int, dict]) -> str:
    if not by_seed:
        return "not run"
    return f"{np.mean([row['success'] for row in by_seed.values()]):.2f} ({len(by_seed)})"


def headline(folder: pathlib.Path = RESULTS) -> str:
    """
    The README's Meta-World block: per task and budget, a line of the main rows' success (seeds). Lines, not a
    table: the README keeps one results table.
    """
    runs = load_runs(folder)
    lines = [
        README_START,
        "",
        "Meta-World, success over 100 evaluation episodes with no human (the mean over seeds, their number in brackets):",
        "",
    ]
    rows = [(task, HUMAN_BUDGET[task], BOTH, FROM_BC, BC_SETTINGS, HG_DAGGER_SETTINGS) for task in HUMAN_BUDGET]
    rows.append(("pick-place-v3", TIGHT_BUDGET, BOTH_TIGHT, FROM_BC_TIGHT, (BC_TIGHT,), (HG_DAGGER_TIGHT,)))
    for task, budget, both, from_bc, bc_settings, hg_dagger_settings in rows:
        bc, hg_dagger = (runs[(task, best_setting(task, runs, names))] for names in (bc_settings, hg_dagger_settings))
        cells = [f"{BOTH}: {_success_cell(runs[(task, both)])}", f"{FROM_BC}: {_success_cell(runs[(task, from_bc)])}"]
        cells += [f"{BC} at its best fit: {_success_cell(bc)}", f"HG-DAgger at its best setting: {_success_cell(hg_dagger)}"]
        cells.append(f"{HUMAN}: {_success_cell(runs[(task, HUMAN)])}")
        lines.append(f"- **{task}, {budget:,} human steps a run.** " + "; ".join(cells) + ".")
    lines += [
        "",
        'Written from the committed rows by `python -m benchmarks.metaworld_edition`; "not run": this setting has not'
        " run on the task (other settings' rows are on the page). The targets, the paired differences and their"
        " intervals: [docs/results_metaworld.md](docs/results_metaworld.md).",
        "",
        README_END,
    ]
    return "\n".join(lines)


# pick-place's methods at each human budget run: (name on the figure, the budget each row is at, its row's name)
BUDGET_LINES: tuple[tuple[str, tuple[tuple[int, str], ...]], ...] = (
    (BOTH, ((TIGHT_BUDGET, BOTH_TIGHT), (HUMAN_BUDGET["pick-place-v3"], BOTH))),
    (BC, ((TIGHT_BUDGET, BC_TIGHT), (HUMAN_BUDGET["pick-place-v3"], BC))),
    (f"{HG_DAGGER} (20 demonstrations)", ((TIGHT_BUDGET, HG_DAGGER_TIGHT), (HUMAN_BUDGET["pick-place-v3"], HG_DAGGER))),
    (HG_DAGGER_70, ((HUMAN_BUDGET["pick-place-v3"], HG_DAGGER_70),)),
)


def budget_figure(folder: pathlib.Path, path: pathlib.Path) -> None:
    """Success against the human's budget on pick-place: each method's mean and 95% interval at each budget run."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    runs = {name: by_seed for (task, name), by_seed in load_runs(folder).items() if task == "pick-place-v3"}
    fig, axes = plt.subplots(figsize=(6.5, 4.2))
    for index, (name, points) in enumerate(BUDGET_LINES):
        budgets, means, errors = [], [], []
        for budget, row_name in points:
            success = [row["success"] for row in runs[row_name].values()]
            if success:
                mean, low, high = paired_difference(success)
                budgets.append(budget)
                means.append(mean)
                errors.append(np.nan_to_num([mean - low, high - mean]))
        if budgets:
            counts = "/".join(str(len(runs[row_name])) for _, row_name in points if runs[row_name])
            axes.errorbar(
                budgets,
                means,
                yerr=np.array(errors).T,
                fmt="o-",
                color=f"C{index}",
                capsize=3,
                label=f"{name} ({counts} seeds)",
            )
    human = [row["success"] for row in runs[HUMAN].values()]
    if human:
        axes.axhline(float(np.mean(human)), color="gray", linestyle=":", label=f"{HUMAN} ({len(human)} seeds)")
    axes.set(xlabel="human steps a run (demonstrations included)", ylabel="success (100 episodes, no human)", ylim=(0, 1.02))
    if axes.get_legend_handles_labels()[0]:
        axes.legend(fontsize=7, loc="lower right")
    axes.set_title("pick-place-v3: success against the human's budget (30k env steps)")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def update_readme(readme: pathlib.Path, block: str) -> None:
    """Replace the README's Meta-World block (between its markers) with ``block``."""
    text = readme.read_text()
    if README_START not in text or README_END not in text:
        raise ValueError(f"{readme} has no {README_START} ... {README_END} block for the Meta-World headline")
    before, rest = text.split(README_START, 1)
    readme.write_text(before + block + rest.split(README_END, 1)[1])


def render(folder: pathlib.Path = RESULTS) -> str:
    runs = load_runs(folder)
    sections = [
        "# Results on Meta-World: the sixth edition (in progress)",
        "",
        "Written by `python -m benchmarks.metaworld_edition` from the committed rows of `benchmarks/metaworld_probe.py`"
        " (`benchmarks/results/metaworld_*.jsonl`); do not edit by hand. How each row was run, the diagnoses and the"
        " reading: [metaworld.md](metaworld.md).",
        "",
        "- Human: `MetaWorldExpert`, noise 0.3 with lapses. Budget: "
        + ", ".join(f"{task} {budget:,} human steps" for task, budget in HUMAN_BUDGET.items())
        + " a run, demonstrations included. 30k env steps unless said otherwise here.",
        "- Success: 100 seeded evaluation episodes a run, deterministic, with no human. Mean ± std over seeds. Every"
        " difference is paired over the seeds both rows have, with a 95% bootstrap interval.",
        f"- {BOTH}: 70 demonstrations, then requests (novelty, target rate 0.02) until the budget is spent,"
        f" failure point detection, the 240-epoch last fit. {FROM_BC}: the whole budget as demonstrations, then the"
        f" robot's own steps alone, trajectory labels ({FPD_FROM_BC}: failure point detection); on push-v3 with"
        f" {PUSH_STEPS:,} env steps and the likelihood filter {PUSH_UNLIKELY_SHARE} (its tuning seeds' setting)."
        f' {BOTH_RISK}: the same, asking on the value\'s failure risk (`request_on="risk"`), the trigger the tuning'
        " seeds chose and the zoo's `RecapMW-<task>` default.",
        *demonstrations_spend_the_budget(runs),
        "",
        "## The issue's targets, read off the rows",
        "",
        "| target | status |",
        "|---|---|",
        *(f"| {name} | {status} |" for name, status in targets(runs, folder)),
        "",
    ]
    for task in HUMAN_BUDGET:
        sections += [
            f"## {task} ({HUMAN_BUDGET[task]:,} human steps)",
            "",
            method_table(tuple(method for method in METHODS if method.task == task), runs),
            "",
        ]
    sections += [
        f"## pick-place-v3 at a tight budget ({TIGHT_BUDGET:,} human steps)",
        "",
        method_table(TIGHT_METHODS, runs),
        "",
    ]
    sections += ["## Paired differences in success", "", comparison_table(runs), ""]
    sections += ["## Labels against the lapse oracle (the saved runs, no refit)", "", label_table(folder), ""]
    sections += [
        "## pick-place-v3: success against the human's budget",
        "",
        f"![pick-place-v3: success against the human's budget](images/{BUDGET_FIGURE.name})",
        "",
    ]
    sections += requests_section(folder, [h3_target(runs)])
    sections += h3_curve(runs)
    return "\n".join(sections)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--records", default=str(RESULTS), help="the folder of metaworld_*.jsonl")
    parser.add_argument("--output", default=str(PAGE), help="the page to write")
    parser.add_argument("--readme", default=str(README), help="the README whose Meta-World block is rewritten")
    parser.add_argument("--no-readme", action="store_true", help="leave the README alone")
    parser.add_argument("--budget-figure", default=str(BUDGET_FIGURE), help="the figure of success against the budget")
    args = parser.parse_args(argv)
    pathlib.Path(args.output).write_text(render(pathlib.Path(args.records)))
    print(args.output)
    budget_figure(pathlib.Path(args.records), pathlib.Path(args.budget_figure))
    print(args.budget_figure)
    if not args.no_readme:
        update_readme(pathlib.Path(args.readme), headline(pathlib.Path(args.records)))
        print(args.readme)


if __name__ == "__main__":
    main()
