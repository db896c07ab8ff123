"""
Requests on Meta-World (issue 42), written into the sixth edition's page by ``metaworld_edition.py`` from committed
rows: each signal's AUROC for "fails from here" beside the Monte Carlo ceiling (``failure_ceiling.py``), the request's
timing against a watching human's takeover by replays (``metaworld_probe.py --replay-requests``), and one human for
ten robots against ten humans (``metaworld_probe.py --fleet``). Each of the issue's targets is read off the rows.
"""

from __future__ import annotations

import json
import pathlib
import re
from collections.abc import Sequence

import numpy as np
import yaml

from benchmarks.failure_ceiling import SCORES
from benchmarks.ray_fleet import crossing, mean_rows, one_human
from sb3_recap.recap.requests import REQUEST_SETTINGS, SIGNALS
from study.report import paired_difference

CEILING_RECORDS = "metaworld_failure_ceiling.jsonl"
SWEEP_RECORDS = "metaworld_ray_fleet.jsonl"  # ray_fleet.py --env RecapMW-<task> --replay-requests: a saved model
FLEET_RECORDS = "metaworld_fleet.jsonl"
EPISODE_RECORD = "metaworld_failure_episode.json"  # failure_episode.py --output-json, beside its figure
EPISODE_FIGURE = "images/metaworld_failure_episode.png"
# the rows that may carry request_timing: the study's, the tuning seeds' and assembly's
TIMING_RECORDS = ("metaworld_human_budget.jsonl", "metaworld_tuning_budget.jsonl", "metaworld_assembly_budget.jsonl")
ZOO_CONFIG = pathlib.Path(__file__).resolve().parents[1] / "zoo_configs" / "recap.yml"


def metaworld_trigger(config: pathlib.Path = ZOO_CONFIG) -> str:
    """The signal the zoo's ``RecapMW-<task>`` section asks on (RECAP's own default where it names none)."""
    section = yaml.safe_load(config.read_text())["RecapMW-<task>"]
    return (section.get("request_kwargs") or {}).get("request_on", REQUEST_SETTINGS["request_on"])


DEFAULT_TRIGGER = metaworld_trigger()
SEED_TRIGGER = "novelty"  # the seed's signal: the value ensemble's disagreement
CEILING_SHARE = 0.9  # the default trigger's AUROC ≥ 0.9× the ceiling's
FIRST_TUNING_SEED = 100  # the tuning seeds are 100 and up; the study's are 0-9
REQUEST_FIRST, MEDIAN_LEAD = 0.7, 5.0
MAX_WAIT = 5.0  # robots per human before a request waits more than this many steps
FLEET_MARGIN, FLEET_SEEDS = 0.03, 20  # one human within 3 points of ten, by the interval over ≥ 20 paired seeds
BANDS = {"early": "first 30 steps", "all": "every step"}
COST_RECORD = "metaworld_cost_of_asking.txt"  # bench_recap.py --micro-only --env RecapMW-pick-place-v3, its output
ASKING_SPEED = 0.95  # collection with requests ≥ 0.95× collection without


def _rows(folder: pathlib.Path, name: str) -> list[dict]:
    path = folder / name
    if not path.exists():
        return []
    return [json.loads(line) for line in path.read_text().splitlines() if line.strip()]


def _policy(row: dict) -> str:
    """Which policy of the run the ceiling scored: the final one, or a checkpoint at N env steps."""
    model = pathlib.Path(row.get("model", "model.zip")).name
    return "final" if model == "model.zip" else model.removeprefix("model_").removesuffix(".zip").replace("_", " ")


def _task(row: dict) -> str:
    return row["env"].removeprefix("RecapMW-")


def ceiling_table(rows: list[dict]) -> str:
    """Per scored policy and band: the states, the ceiling's AUROC and each signal's, as AUROC (× the ceiling)."""
    signals = [score for score in SCORES if score != "ceiling"]
    lines = [
        "| task | run | policy | steps | states (failing) | ceiling | " + " | ".join(signals) + " |",
        "|---|---|---|---|---|---|" + "---|" * len(signals),
    ]
    for row in rows:
        for band, name in BANDS.items():
            ceiling = row[f"ceiling_{band}"]
            if np.isfinite(ceiling):
                cells = [f"{row[f'{score}_{band}']:.2f} ({row[f'{score}_{band}'] / ceiling:.2f}×)" for score in signals]
                said = f"{ceiling:.2f}"
            else:  # every kept state failed (or none did): "fails from here" has one class, and no AUROC
                cells, said = ["—"] * len(signals), "— (one class)"
            lines.append(
                f"| {_task(row)} | {pathlib.Path(row['run']).name} | {_policy(row)} | {name} | "
                f"{row[f'states_{band}']} ({row[f'failing_states_{band}']}) | {said} | " + " | ".join(cells) + " |"
            )
    return "\n".join(lines)


def ceiling_targets(rows: list[dict]) -> list[tuple[str, str]]:
    """The default trigger's held-out AUROC ≥ 0.9× the ceiling on the final policies, per task and band."""
    results = []
    for task in ("pick-place-v3", "assembly-v3", "push-v3"):
        for band, name in BANDS.items():
            target = f"{task}: {DEFAULT_TRIGGER}'s AUROC ≥ {CEILING_SHARE}× the ceiling, final policies, {name}"
            final = [
                row for row in rows if _task(row) == task and _policy(row) == "final" and np.isfinite(row[f"ceiling_{band}"])
            ]  # a policy whose kept states all fail (or none does) has no AUROC to hold
            if not final:
                results.append((target, "not run"))
                continue
            shares = [row[f"{DEFAULT_TRIGGER}_{band}"] / row[f"ceiling_{band}"] for row in final]
            best = max(SCORES[1:], key=lambda score: np.mean([row[f"{score}_{band}"] for row in final]))
            lowest = f" (the lowest {min(shares):.3f}×)" if len(final) > 1 else ""
            figures = (
                f"{np.mean(shares):.2f}× over {len(final)} run(s){lowest}; the best signal there: {best}, "
                f"{np.mean([row[f'{best}_{band}'] / row[f'ceiling_{band}'] for row in final]):.2f}×"
            )
            results.append((target, f"{'met' if min(shares) >= CEILING_SHARE else '**not met**'}: {figures}"))
    return results


def trigger_choice(rows: list[dict]) -> list[tuple[str, str]]:
    """
    The trigger the tuning seeds choose: of ``request_on``'s signals, the one whose AUROC is the highest share of the
    ceiling, averaged over the tuning seeds' final policies and both bands (the first 30 steps, every step).
    """
    target = "the trigger the tuning seeds choose (request_on's signals, final policies, both bands, × the ceiling)"
    tuning = [
        row
        for row in rows
        if row.get("seed", 0) >= FIRST_TUNING_SEED
        and _policy(row) == "final"
        and all(np.isfinite(row[f"ceiling_{band}"]) for band in BANDS)
    ]
    if not tuning:
        return [(target, "not run")]
    share = {
        signal: float(np.mean([row[f"{signal}_{band}"] / row[f"ceiling_{band}"] for row in tuning for band in BANDS]))
        for signal in SIGNALS
    }
    ranked = sorted(share, key=share.__getitem__, reverse=True)
    verdict = (
        f"{ranked[0]}, the zoo's Meta-World default"
        if ranked[0] == DEFAULT_TRIGGER
        else f"**{ranked[0]}, not the zoo's Meta-World default ({DEFAULT_TRIGGER})**"
    )
    runs = "; ".join(f"{_task(row)} seed {row['seed']}" for row in tuning)
    said = ", ".join(f"{signal} {share[signal]:.2f}×" for signal in ranked)
    return [(target, f"{verdict}: {said} ({len(tuning)} run(s): {runs})")]


def timing_rows(folder: pathlib.Path) -> list[dict]:
    """
    The rows timed by replays: those of learning runs (``policy`` "learning"), and those of a saved model's collection
    with as many humans as robots (``policy`` "final", no request waits; ray_fleet's other sizes repeat or queue).
    """
    learning = [
        {**row, "policy": "learning"} for name in TIMING_RECORDS for row in _rows(folder, name) if "request_timing" in row
    ]
    final = [
        {**row, "task": row["env"].removeprefix("RecapMW-"), "policy": "final"}
        for row in _rows(folder, SWEEP_RECORDS)
        if "request_timing" in row and row["humans"] == row["robots"]
    ]
    return learning + final


def timing_table(rows: list[dict]) -> str:
    lines = [
        "| task | policy | seed | robots | episodes | both a request and a takeover | request first | median lead (steps) "
        "| online only (biased): both, request first |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for row in rows:
        timing, online = row["request_timing"], row["request_timing_online_only"]
        lines.append(
            f"| {row['task']} | {row['policy']} | {row['seed']} | {row.get('robots', 1)} | {timing['episodes']} | "
            f"{timing['both']} | {timing['request_first']:.2f} | "
            f"{timing['median_lead']:+.1f} | {online['both']}, {online['request_first']:.2f} |"
        )
    return "\n".join(lines)


def timing_targets(rows: list[dict]) -> list[tuple[str, str]]:
    """Request first in ≥ 70% of the episodes where both happen, with a median lead ≥ +5 steps, on pick-place."""
    target = f"pick-place-v3: the request first in ≥ {REQUEST_FIRST:.0%} of the episodes, median lead ≥ +{MEDIAN_LEAD:.0f}"
    timed = [row["request_timing"] for row in rows if row["task"] == "pick-place-v3"]
    if not timed:
        return [(target, "not run")]
    both = sum(timing["both"] for timing in timed)
    first = sum(timing["request_first"] * timing["both"] for timing in timed if timing["both"]) / max(both, 1)
    lead = float(np.median([timing["median_lead"] for timing in timed if timing["both"]])) if both else float("nan")
    met = both > 0 and first >= REQUEST_FIRST and lead >= MEDIAN_LEAD
    return [
        (
            target,
            f"{'met' if met else '**not met**'}: {first:.2f} first, median lead {lead:+.1f} (the runs' medians' median)"
            f" ({both} episodes, {len(timed)} run(s))",
        )
    ]


def fleet_runs(rows: list[dict]) -> dict[tuple[int, int], dict[int, dict]]:
    """The fleet rows by (robots, humans), then by seed (a rerun, or the same run on Ray, replaces the earlier)."""
    runs: dict[tuple[int, int], dict[int, dict]] = {}
    for row in rows:
        runs.setdefault(tuple(row["fleet"]), {})[row["seed"]] = row
    return runs


def fleet_table(rows: list[dict]) -> str:
    lines = [
        "| robots | humans | backend | seeds | success | human steps | requests | waiting steps a request "
        "| human utilisation | wall (s) |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    groups: dict[tuple, list[dict]] = {}
    for row in rows:
        groups.setdefault((*row["fleet"], row["vec_env"]), []).append(row)
    for (robots, humans, backend), group in sorted(groups.items()):
        seeds = ",".join(str(row["seed"]) for row in sorted(group, key=lambda row: row["seed"]))
        mean = {key: float(np.mean([row[key] for row in group])) for key in ("success", "human_steps", "wall")}
        mean |= {key: float(np.mean([row[f"fleet_{key}"] for row in group])) for key in ("requests", "human_utilisation")}
        waiting = float(np.mean([row["fleet_waiting_steps_per_request"] for row in group]))
        lines.append(
            f"| {robots} | {humans} | {backend} | {seeds} | {mean['success']:.2f} | {mean['human_steps']:,.0f} | "
            f"{mean['requests']:,.0f} | {waiting:.1f} | {mean['human_utilisation']:.2f} | {mean['wall']:,.0f} |"
        )
    return "\n".join(lines)


def fleet_target(rows: list[dict]) -> list[tuple[str, str]]:
    """One human for ten robots within 3 points of ten humans, by the paired interval over ≥ 20 seeds."""
    target = f"pick-place-v3: one human for ten robots within {FLEET_MARGIN * 100:.0f} points of ten humans"
    runs = fleet_runs([row for row in rows if row["task"] == "pick-place-v3"])
    one, ten = runs.get((10, 1), {}), runs.get((10, 10), {})
    common = sorted(set(one) & set(ten))
    if not common:
        return [(target, "not run")]
    mean, low, high = paired_difference([one[seed]["success"] - ten[seed]["success"] for seed in common])
    interval = f"[{low:+.2f}, {high:+.2f}]" if np.isfinite(low) else "(one pair)"
    figures = f"one − ten: {mean:+.2f} {interval} ({len(common)} pairs)"
    if len(common) < FLEET_SEEDS:
        return [(target, f"short of seeds: {figures}; {FLEET_SEEDS} needed")]
    return [(target, f"{'met' if low >= -FLEET_MARGIN else '**not met**'}: {figures}")]


def sweep_target(rows: list[dict]) -> list[tuple[str, str]]:
    """Robots per human before a request waits more than 5 steps, from ray_fleet's 1-human sweep (mean over seeds)."""
    target = f"pick-place-v3: robots per human before a request waits more than {MAX_WAIT:g} steps"
    rows = [row for row in rows if row.get("env") == "RecapMW-pick-place-v3"]
    if not rows:
        return [(target, "not run")]
    sweep_backend = "dummy" if any(row["backend"] == "dummy" and row["humans"] == 1 for row in rows) else "ray"
    _, verdict = crossing(one_human(mean_rows(rows), sweep_backend), MAX_WAIT)
    seeds = sorted({row["seed"] for row in rows})
    return [(target, f"{verdict} (seeds {', '.join(map(str, seeds))}; `{SWEEP_RECORDS}`)")]


def cost_of_asking_target(folder: pathlib.Path) -> list[tuple[str, str]]:
    """Collection speed with requests ÷ without, from bench_recap's alternated pairs in one run (the medians), with
    asking's own share of the loop beside it: met when every env count's median ratio is ≥ 0.95."""
    target = f"Meta-World: collection with requests ≥ {ASKING_SPEED:g}× collection without, one run"
    path = folder / COST_RECORD
    text = path.read_text() if path.exists() else ""
    ratios = re.findall(r"(\d+) env\(s\):.*ratio median ([\d.]+), ([\d.]+)-([\d.]+) over (\d+) pairs", text)
    shares = re.findall(r"asking's share of the collection with requests: median ([\d.]+)", text)
    if not ratios or len(shares) != len(ratios):
        return [(target, "not run")]
    said = "; ".join(
        f"{envs} env(s): {float(ratio):.2f}× ({low}–{high} over {pairs} pairs), asking {float(share):.1%} of the loop"
        for (envs, ratio, low, high, pairs), share in zip(ratios, shares, strict=True)
    )
    met = all(float(ratio) >= ASKING_SPEED for _, ratio, *_ in ratios)
    return [(target, f"{'met' if met else '**not met**'} at the medians: {said} (`{COST_RECORD}`)")]


def requests_section(folder: pathlib.Path, extra_targets: Sequence[tuple[str, str]] = ()) -> list[str]:
    """
    The page's lines for issue 42: its targets, then the ceiling, the timing and the fleet tables.

    :param extra_targets: (target, status) read off the learning runs' rows by the edition, after the timing's
    """
    ceiling, timed, fleet = _rows(folder, CEILING_RECORDS), timing_rows(folder), _rows(folder, FLEET_RECORDS)
    lines = [
        "## Requests on Meta-World (issue 42)",
        "",
        f"The zoo's Meta-World default trigger is {DEFAULT_TRIGGER} (`zoo_configs/recap.yml`), chosen on the tuning seeds"
        f" below; the seed's signal is {SEED_TRIGGER} (the ensemble's disagreement), which the study's rows ask on"
        " unless they say otherwise. The ceiling: from"
        " each kept state of the policy that collects (sampled actions, no human), copies of the whole simulator"
        " played on by the same policy; the share that fail is the best any predictor of the state and the clock can"
        " know (`failure_ceiling.py`). Each signal is scored on the same held-out states, and given as a multiple of"
        " the ceiling's AUROC. The request's timing is by replays from the request with nothing honoured"
        " (`RequestReplayCallback`), beside the biased online count: in learning runs (`metaworld_probe.py"
        " --replay-requests`), and for a saved run's final policy collecting again with its requests answered and as"
        " many humans as robots (`ray_fleet.py --replay-requests`; its seeds are the collection's).",
        "",
        "| target | status |",
        "|---|---|",
        *(
            f"| {name} | {status} |"
            for name, status in ceiling_targets(ceiling)
            + trigger_choice(ceiling)
            + timing_targets(timed)
            + list(extra_targets)
            + fleet_target(fleet)
            + sweep_target(_rows(folder, SWEEP_RECORDS))
            + cost_of_asking_target(folder)
        ),
        "",
    ]
    if ceiling:
        lines += ['### Each signal against the ceiling (AUROC for "fails from here")', "", ceiling_table(ceiling), ""]
    if timed:
        lines += ["### The request against a watching human's takeover, by replays", "", timing_table(timed), ""]
    if fleet:
        lines += ["### One human for ten robots, and ten humans", "", fleet_table(fleet), ""]
    if (folder / EPISODE_RECORD).exists():
        lines += ["### One failed episode on one time axis", "", episode_caption(_rows(folder, EPISODE_RECORD)[0]), ""]
        lines += [
            f"![one failed episode: value, risk, disagreement, the ceiling, the lapse, the request]({EPISODE_FIGURE})",
            "",
        ]
    return lines


def episode_caption(record: dict) -> str:
    """What the figure shows, from its record: which episode, drawn how, and where its events fell."""
    events = {
        "the robot asked at step(s)": record["request_steps"],
        "the human lapsed at step(s)": record["lapse_steps"],
    }
    said = "; ".join(f"{name} {', '.join(map(str, steps[:8]))}" for name, steps in events.items() if steps)
    return (
        f"`{record['run']}` ({record['env']}): episode {record['episode']} of {record['episodes']} collected"
        f' ({record["failed_episodes"]} failed), drawn as "{record["drawn_as"]}"; {record["length"]} steps;'
        f" {said or 'no request and no lapse'}; the failure point at step {record['failure_point']}. The ceiling:"
        f" {record['rollouts']} copies every {record['every']} steps."
    )
