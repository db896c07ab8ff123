"""
The study's report, generated from its run records (``record.json`` under the study folder), never typed by hand:
``docs/results.md`` with the main and ablation tables and the plots in ``docs/images/``.
"""

from __future__ import annotations

import itertools
import json
import os
import pathlib
import platform
from collections import defaultdict
from importlib import metadata
from typing import Any

import numpy as np

from sb3_recap.plots import plot_saved_failure_points
from study import plots, statistics
from study.spec import ABLATIONS, COMPARISONS, DENSE_REWARD, GUIDANCE_METHODS, METHODS, ROOT, Run

# Main table: (column, how the cell is made); see main_rows.
MAIN_COLUMNS = (
    "Method",
    "Seeds",
    "Reward",
    "Success",
    "Success length",
    "Successes / 1k steps",
    "Label precision",
    "Label recall",
    "|K − K*|",
    "Interventions / episode",
    "Attention steps",
    "Human steps",
    "Env steps to 80%",
    "Env steps to 90%",
    "Human steps to 80%",
    "Human steps to 90%",
    "Wall-clock [s]",
)
ABLATION_COLUMNS = (
    "Setting",
    "Seeds",
    "Success",
    "Label precision",
    "|K − K*|",
    "Interventions / episode",
    "Attention steps",
    "Uncertainty AUROC",
)
# the README's one table: at most 8 columns (the full ones are in docs/results.md)
HEADLINE_COLUMNS = (
    "Method",
    "Seeds",
    "Reward",
    "Success",
    "Success IQM [95% CI]",
    "Successes / 1k steps",
    "Human steps",
    "Attention steps",
)
README_START, README_END = "<!-- study:start -->", "<!-- study:end -->"
HUMAN_IN_THE_LOOP = (
    "RECAP",
    "RECAP+FPD",
    "RECAP+AIR",
    "RECAP+both",
    "RECAP+both (flow)",
    "HG-DAgger",
    "SACfD",
    "SACfD (step-count reward)",
    "SACfD with requests (step-count reward)",
    "BC",
    "RECAP+both, expert noise 0.3",
    "HG-DAgger, expert noise 0.3",
    "SACfD, expert noise 0.3",
)
COMPARISON_COLUMNS = (
    "Method",
    "Peer",
    "Paired seeds",
    "Figure",
    "Method mean",
    "Peer mean",
    "Difference [95% CI]",
    "Method ahead",
)
COMPARED_FIGURES = ("Success", "Success length", "Successes / 1k steps", "Label precision")  # precision: where both label


def load_records(folder: str | pathlib.Path) -> list[dict[str, Any]]:
    """Every finished run's record under ``folder``, in a fixed order."""
    return [json.loads(path.read_text()) for path in sorted(pathlib.Path(folder).glob("*/*/seed_*/record.json"))]


def group_records(records: list[dict[str, Any]], group: str) -> dict[str, list[dict[str, Any]]]:
    """Records of one group (``"main"``, ``"ablation"``) by run name, each list sorted by seed."""
    groups: dict[str, list[dict[str, Any]]] = defaultdict(list)
    for record in records:
        if record["group"] == group:
            groups[record["name"]].append(record)
    return {name: sorted(runs, key=lambda record: record["seed"]) for name, runs in groups.items()}


def steps_to_success(curve: list[list[float]], threshold: float, column: int = 0) -> float:
    """Env steps (``column`` 0) or human steps (1) at the first evaluation reaching ``threshold``; inf if never."""
    for point in curve:
        if point[3] >= threshold:
            return float(point[column])
    return float("inf")


def _label(record: dict[str, Any], key: str) -> float | None:
    value = record.get("labels", {}).get(key)
    return None if value is None or not np.isfinite(value) else float(value)


def run_figures(record: dict[str, Any]) -> dict[str, float | None]:
    """The per-run numbers behind one table row (None where a figure does not apply)."""

    effort = record["effort"]
    human = effort["human_steps"] > 0
    speed = record.get("throughput", {})  # records of the first study have none
    return {
        "Reward": "dense (more information)" if record["name"] in DENSE_REWARD else "success and time only",
        "Success": record["success"],
        "Success IQM [95% CI]": None,  # a figure of the seeds together (update_readme fills it in)
        "Success length": speed.get("mean_success_length"),
        "Successes / 1k steps": speed.get("successes_per_1000_steps"),
        "Label precision": _label(record, "negative_precision"),
        "Label recall": _label(record, "negative_recall"),
        "|K − K*|": _label(record, "failure_point_error"),
        "Interventions / episode": effort["interventions_per_episode"] if human else None,
        "Attention steps": effort["attention_steps"] if human else None,
        "Human steps": effort["human_steps"] if human else None,
        "Env steps to 80%": steps_to_success(record["curve"], 0.8, 0),
        "Env steps to 90%": steps_to_success(record["curve"], 0.9, 0),
        "Human steps to 80%": steps_to_success(record["curve"], 0.8, 1) if human else None,
        "Human steps to 90%": steps_to_success(record["curve"], 0.9, 1) if human else None,
        "Wall-clock [s]": record["training_seconds"],
        "Uncertainty AUROC": record.get("uncertainty_auroc"),
    }


def format_cell(column: str, values: list[float | None]) -> str:
    """
    mean ± std (ddof 0) over the seeds; None (does not apply) gives "—". For steps-to-success columns inf means
    "never reached": the mean is over the seeds that got there, with how many did.
    """
    if all(value is None for value in values):
        return "—"
    if column == "Reward":
        return str(values[0])
    if column.startswith(("Env steps to", "Human steps to")):
        reached = [value for value in values if value is not None and np.isfinite(value)]
        return f"{np.mean(reached):,.0f} ({len(reached)}/{len(values)})" if reached else "not reached"
    present = [value for value in values if value is not None and np.isfinite(value)]
    if not present:
        return "—"
    decimals = {"Attention steps": 0, "Human steps": 0, "Wall-clock [s]": 0, "|K − K*|": 1, "Success length": 1}.get(column, 2)
    decimals = 1 if column == "Successes / 1k steps" else decimals
    mean, std = np.mean(present), np.std(present)
    return f"{mean:,.{decimals}f} ± {std:,.{decimals}f}" if len(present) > 1 else f"{mean:,.{decimals}f}"


def table_rows(groups: dict[str, list[dict[str, Any]]], columns: tuple[str, ...], order: list[str]) -> list[list[str]]:
    """One row of formatted cells per run name in ``order`` (names without runs are left out)."""
    rows = []
    for name in order:
        if name not in groups:
            continue
        figures = [run_figures(record) for record in groups[name]]
        rows.append([name, str(len(figures)), *(format_cell(column, [f[column] for f in figures]) for column in columns[2:])])
    return rows


def markdown_table(columns: tuple[str, ...], rows: list[list[str]]) -> str:
    """A GitHub markdown table (``|`` inside a cell escaped)."""

    def line(cells: list[str] | tuple[str, ...]) -> str:
        return "| " + " | ".join(cell.replace("|", "\\|") for cell in cells) + " |"

    return "\n".join([line(columns), "|" + "|".join("---" for _ in columns) + "|", *(line(row) for row in rows)])


def guidance_rows(records: list[dict[str, Any]]) -> list[list[str]]:
    """Success of the same trained models with each guidance weight at inference (first: the β they were run with)."""
    weights = sorted({float(beta) for record in records for beta in record.get("guidance_success", {})})
    deployed = sorted({float(record.get("deployed_guidance", 1.0)) for record in records})  # records before it: 1
    label = f"{'/'.join(f'{beta:g}' for beta in deployed)} (as run)"
    rows = [[label, str(len(records)), format_cell("Success", [record["success"] for record in records])]]
    for beta in weights:
        values = [record["guidance_success"].get(str(beta)) for record in records]
        rows.append([f"{beta:g}", str(sum(value is not None for value in values)), format_cell("Success", values)])
    return rows


def paired_difference(differences: list[float], seed: int = 0) -> tuple[float, float, float]:
    """
    Mean of paired per-seed differences and its 95% percentile bootstrap interval (scipy's ``bootstrap``, 10,000
    resamples of the seeds); the interval is NaN with fewer than two pairs.
    """
    from scipy.stats import bootstrap

    values = np.asarray(differences, dtype=np.float64)
    mean = float(np.mean(values))
    if len(values) < 2:
        return mean, float("nan"), float("nan")
    if np.ptp(values) == 0:  # every resample has the same mean (scipy refuses such a sample)
        return mean, mean, mean
    interval = bootstrap((values,), np.mean, n_resamples=10_000, method="percentile", random_state=seed).confidence_interval
    return mean, float(interval.low), float(interval.high)


EXPERT_PEER = "ReachExpert, noise "


def _expert_figures(throughput: dict[str, float]) -> dict[str, float]:
    return {
        "Success": throughput["success_rate"],
        "Success length": throughput["mean_success_length"],
        "Successes / 1k steps": throughput["successes_per_1000_steps"],
    }


def comparison_rows(groups: dict[str, list[dict[str, Any]]], comparisons: tuple[tuple[str, str], ...]) -> list[list[str]]:
    """
    Each (method, peer) pair on the seeds both ran (same seeds, same evaluation episodes): per figure, the two means,
    the mean per-seed difference with its 95% bootstrap interval, and on how many seeds the method was ahead
    (higher success and successes per 1k steps, shorter successful episodes).
    """
    rows = []
    for method, peer in comparisons:
        if method not in groups:
            continue
        if peer.startswith(EXPERT_PEER):  # the scripted human itself, on the method's own evaluation episodes
            noise = peer.removeprefix(EXPERT_PEER)
            peer_by_seed = {
                record["seed"]: _expert_figures(record["expert_throughput"][noise])
                for record in groups[method]
                if noise in record.get("expert_throughput", {})
            }
        elif peer in groups:
            peer_by_seed = {record["seed"]: run_figures(record) for record in groups[peer]}
        else:
            continue
        pairs = [
            (run_figures(record), peer_by_seed[record["seed"]]) for record in groups[method] if record["seed"] in peer_by_seed
        ]
        for figure in COMPARED_FIGURES:
            paired = [
                (ours[figure], theirs[figure])
                for ours, theirs in pairs
                if ours.get(figure) is not None and theirs.get(figure) is not None  # the scripted human has no labels
            ]
            paired = [(a, b) for a, b in paired if np.isfinite(a) and np.isfinite(b)]
            if not paired:
                continue
            differences = [a - b for a, b in paired]
            mean, low, high = paired_difference(differences)
            ahead = sum((d < 0) if figure == "Success length" else (d > 0) for d in differences)
            decimals = 2 if figure in ("Success", "Label precision") else 1
            interval = f"[{low:+.{decimals}f}, {high:+.{decimals}f}]" if np.isfinite(low) else "(one seed)"
            rows.append(
                [
                    method,
                    peer,
                    str(len(paired)),
                    figure,
                    f"{np.mean([a for a, _ in paired]):.{decimals}f}",
                    f"{np.mean([b for _, b in paired]):.{decimals}f}",
                    f"{mean:+.{decimals}f} {interval}",
                    f"{ahead}/{len(paired)}",
                ]
            )
    return rows


EXPERT_COLUMNS = ("Expert noise", "Evaluation seeds", "Success", "Success length", "Successes / 1k steps")


def expert_rows(records: list[dict[str, Any]]) -> list[list[str]]:
    """The scripted human's own throughput on the study's evaluation episodes (one entry per evaluation seed)."""
    by_noise: dict[str, dict[int, dict[str, float]]] = defaultdict(dict)
    for record in records:
        for noise, figures in record.get("expert_throughput", {}).items():
            by_noise[noise][record["seed"]] = figures
    rows = []
    for noise in sorted(by_noise, key=float):
        seeds = by_noise[noise]
        column = {key: [figures[key] for figures in seeds.values()] for key in next(iter(seeds.values()))}
        rows.append(
            [
                noise,
                str(len(seeds)),
                format_cell("Success", column["success_rate"]),
                format_cell("Success length", column["mean_success_length"]),
                format_cell("Successes / 1k steps", column["successes_per_1000_steps"]),
            ]
        )
    return rows


NOT_RECORDED = "not recorded"


def provenance_rows(groups: dict[str, list[dict[str, Any]]]) -> list[list[str]]:
    """
    Where each method's runs ran: the machines and source commits their records name, with run counts. A report may
    mix records carried from earlier invocations, so the report's own machine line does not say this.

    :param groups: records per method, in the report's order.
    :return: rows of method, seeds, machines (runs) and commits (runs); records older than these fields say so.
    """
    rows = []
    for name, runs in groups.items():
        machines: dict[str, int] = defaultdict(int)
        commits: dict[str, int] = defaultdict(int)
        for record in runs:
            machines[record.get("machine") or NOT_RECORDED] += 1
            commit = record.get("commit")
            # a commit is 40 hex digits, possibly with "+changes"; 7 name it unambiguously here
            commits[commit[:7] + commit[40:] if commit else NOT_RECORDED] += 1
        seeds = ", ".join(str(seed) for seed in sorted(record["seed"] for record in runs))
        rows.append([name, seeds, _counted(machines), _counted(commits)])
    return rows


def _counted(counts: dict[str, int]) -> str:
    """``"a (2); b (1)"`` in name order, with runs that recorded nothing last."""
    ordered = sorted(counts.items(), key=lambda item: (item[0] == NOT_RECORDED, item[0]))
    return "; ".join(f"{name} ({count})" for name, count in ordered)


def machine_description() -> str:
    """CPU model, cores and the versions that produced the numbers."""
    cpu = platform.processor() or platform.machine()
    try:
        for line in pathlib.Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    packages = ("sb3_recap", "stable_baselines3", "sb3_contrib", "rl_zoo3", "gymnasium", "mujoco", "torch", "numpy")
    versions = []
    for package in packages:
        try:
            versions.append(f"{package} {metadata.version(package.replace('_', '-'))}")
        except metadata.PackageNotFoundError:
            continue
    return f"{cpu}, {os.cpu_count()} cores, Python {platform.python_version()}; " + ", ".join(versions)


def _repository_relative(folder: pathlib.Path) -> str:
    """``folder`` as a path from the repository root when it lies inside it (how the docs name committed records)."""
    try:
        return folder.resolve().relative_to(ROOT).as_posix()
    except ValueError:
        return folder.as_posix()


def _number(value: Any) -> str:
    return f"{value:,}" if isinstance(value, (int, float)) else "?"


def _study_history(folder: pathlib.Path) -> list[dict[str, Any]]:
    history = folder / "study_runs.jsonl"
    if not history.exists():
        return []
    return [json.loads(line) for line in history.read_text().splitlines() if line.strip()]


def _study_seconds(folder: pathlib.Path) -> list[float]:
    return [entry["seconds"] for entry in _study_history(folder)]


def write_plots(folder: pathlib.Path, groups: dict[str, list[dict[str, Any]]], images: pathlib.Path) -> dict[str, str]:
    """The study's PNGs; returns {what: file name}."""

    images.mkdir(parents=True, exist_ok=True)
    written = {
        "curve_env": plots.plot_learning_curves(groups, images / "study_success_vs_env_steps.png", x="env").name,
        "curve_human": plots.plot_learning_curves(
            {name: runs for name, runs in groups.items() if name in HUMAN_IN_THE_LOOP},
            images / "study_success_vs_human_steps.png",
            x="human",
        ).name,
        "effort": plots.plot_human_effort(
            {name: runs for name, runs in groups.items() if name in HUMAN_IN_THE_LOOP}, images / "study_human_effort.png"
        ).name,
    }
    # the runs that asked for help (a help request is recorded as its step, -1 for none)
    timing = {
        name: runs
        for name, runs in groups.items()
        if any(row[1] >= 0 for run in runs for row in run.get("takeover_timing", []))
    }
    if timing:
        written["timing"] = plots.plot_takeover_timing(timing, images / "study_request_timing.png").name
    fpd = groups.get("RECAP+FPD") or groups.get("RECAP+both")
    if fpd:
        first = fpd[0]
        run_folder = folder / Run(first["name"], METHODS[first["name"]], first["seed"], "main").folder_name
        if (run_folder / "model.zip").exists():  # committed records come without their model and episodes
            try:
                output = plot_saved_failure_points(
                    run_folder / "model.zip", run_folder / "episodes.npz", images / "study_failed_episodes.png", 3
                )
                written["failed"] = output.name
            except ValueError:  # no failed episode with oracle distances (a tiny --quick run)
                pass
    return written


TIMING_COLUMNS = (
    "Method",
    "Robot episodes",
    "With a request",
    "Passive would take over",
    "Both",
    "Request first (of both)",
    "Median lead [steps]",
    "Failed, passive only",
)


def request_first_and_lead(record: dict[str, Any], timing_key: str = "takeover_timing") -> tuple[float, float]:
    """
    One run's request timing: over its robot episodes where both a request and the passive human's judgement came,
    the share where the request came first, and the median lead (passive step minus request step); NaN without such
    an episode.

    :param timing_key: ``"takeover_timing"`` (the requests the robot made) or ``"dry_run_timing"`` (those it only
        noted, ``dry_run_requests``, on a passive run's episodes).
    """
    timing = np.array(record.get(timing_key, []), dtype=np.float64).reshape(-1, 4)
    both = (timing[:, 1] >= 0) & (timing[:, 2] >= 0)
    if not both.any():
        return float("nan"), float("nan")
    lead = timing[both, 2] - timing[both, 1]
    return float(np.mean(lead > 0)), float(np.median(lead))


def timing_summary(timing: np.ndarray) -> dict[str, float]:
    """
    Request timing over rows laid out as ``HumanEffortCallback.takeover_timing`` (length, first request or -1, first
    step the human acts or -1, success): the share of episodes with a request; the number where the human stepped in
    and where both came; of those, :func:`request_first_and_lead`; and, as a detector of the human's episodes, the
    share of them where the request came first and the share of the others where it came at all (its false alarms).
    """
    timing = np.asarray(timing, dtype=np.float64).reshape(-1, 4)
    asked, human = timing[:, 1] >= 0, timing[:, 2] >= 0
    both = asked & human
    first, lead = request_first_and_lead({"takeover_timing": timing})
    return {
        "with_request": float(np.mean(asked)) if len(timing) else float("nan"),
        "human_episodes": int(human.sum()),
        "both": int(both.sum()),
        "request_first": first,
        "median_lead": lead,
        "first_of_human_episodes": float(np.nan_to_num(first) * both.sum() / human.sum()) if human.any() else float("nan"),
        "asked_without_human": float(np.mean(asked[~human])) if (~human).any() else float("nan"),
    }


def timing_rows(groups: dict[str, list[dict[str, Any]]]) -> list[list[str]]:
    """
    Request timing against the passive human's judgement on the same robot episodes (all seeds pooled): how often
    each happened, which came first, and by how many steps the request led (passive step minus request step). A
    group whose runs noted requests in a dry run (``dry_run_timing``) gets a second row, "<name>, dry run".
    """
    rows = []
    for (name, records), key in itertools.product(groups.items(), ("takeover_timing", "dry_run_timing")):
        timing = np.array([row for record in records for row in record.get(key, [])], dtype=np.float64)
        timing = timing.reshape(-1, 4)
        if not len(timing) or not np.any(timing[:, 1] >= 0):
            continue
        name = f"{name}, dry run" if key == "dry_run_timing" else name
        request, passive, success = timing[:, 1] >= 0, timing[:, 2] >= 0, timing[:, 3] > 0
        first, lead = request_first_and_lead({"takeover_timing": timing})  # over all the runs' episodes at once
        rows.append(
            [
                name,
                f"{len(timing):,}",
                f"{np.mean(request):.2f}",
                f"{np.mean(passive):.2f}",
                f"{np.mean(request & passive):.2f}",
                f"{first:.2f}" if np.isfinite(first) else "—",
                f"{lead:+.0f}" if np.isfinite(lead) else "—",
                f"{np.mean(~request & passive & ~success):.2f}",
            ]
        )
    return rows


COMPUTE_COLUMNS = ("Method", "Runs", "Training [s]", "× PPO's", "Runs' wall-clock [min]")


def compute_rows(groups: dict[str, list[dict[str, Any]]]) -> tuple[list[list[str]], float]:
    """
    Per method: its runs, mean training seconds, that mean over PPO's (when PPO ran), and its runs' summed wall-clock
    (training and evaluation). Each run is one process with one torch thread, so the sum over every run bounds the
    study's CPU time from above (a run waiting for a core still counts). Returns the rows and that sum in seconds.
    """
    ppo = [record["training_seconds"] for record in groups.get("PPO", [])]
    rows, total = [], 0.0
    for name, runs in groups.items():
        training = float(np.mean([record["training_seconds"] for record in runs]))
        wall = float(sum(record.get("wall_seconds", record["training_seconds"]) for record in runs))
        total += wall
        ratio = f"{training / np.mean(ppo):.1f}" if ppo else "—"
        rows.append([name, str(len(runs)), f"{training:,.0f}", ratio, f"{wall / 60:,.1f}"])
    return rows, total


def update_readme(
    readme: pathlib.Path,
    main: dict[str, list[dict[str, Any]]],
    order: list[str],
    plot: str | None,
    success: dict[str, dict[str, float]],
) -> None:
    """Replace the README's generated block (between the study markers) with the headline table and one plot."""
    text = readme.read_text()
    if README_START not in text or README_END not in text:
        raise ValueError(f"{readme} has no {README_START} ... {README_END} block for the study's headline")
    rows = table_rows(main, HEADLINE_COLUMNS, order)
    for row in rows:  # a group figure, not a per-run one: rliable's IQM with its stratified bootstrap interval
        row[HEADLINE_COLUMNS.index("Success IQM [95% CI]")] = interval_cell(success.get(row[0]), "iqm")
    block = [
        README_START,
        "",
        markdown_table(HEADLINE_COLUMNS, rows),
        "",
        "Success IQM: rliable's interquartile mean over the seeds with its 95% stratified bootstrap interval; the rest "
        "mean ± std. Every row, paired comparisons and the reading: [docs/results.md](docs/results.md).",
        "",
        *([f"![Success vs env steps](docs/images/{plot})", ""] if plot else []),
        README_END,
    ]
    before, rest = text.split(README_START, 1)
    after = rest.split(README_END, 1)[1]
    readme.write_text(before + "\n".join(block) + after)


INTERVAL_COLUMNS = ("Method", "Seeds", "Success IQM [95% CI]", "Success mean [95% CI]", "Successes / 1k steps IQM [95% CI]")
PROFILED = ("RECAP", "RECAP+FPD", "RECAP+AIR", "RECAP+both", "HG-DAgger", "SACfD (step-count reward)")
FIGURE_NAMES = {"success": "success", "successes_per_1000_steps": "successes / 1k steps", "attention_steps": "attended steps"}


def interval_cell(estimate: dict[str, float] | None, kind: str, digits: int = 3) -> str:
    """``point [low, high]`` of an rliable estimate (``kind`` "iqm" or "mean"), or — without one."""
    if estimate is None:
        return "—"
    point, low, high = estimate[kind], estimate[kind + "_low"], estimate[kind + "_high"]
    return f"{point:.{digits}f} [{low:.{digits}f}, {high:.{digits}f}]"


def interval_lines(
    main: dict[str, list[dict[str, Any]]],
    success: dict[str, dict[str, float]],
    images: pathlib.Path,
    plots_written: dict[str, str],
    repetitions: int = statistics.REPETITIONS,
) -> list[str]:
    """The rliable section: IQM and mean with stratified bootstrap intervals, probabilities of improvement, profiles."""
    speed = statistics.interval_estimates(main, "successes_per_1000_steps", repetitions)
    if not success:
        return []
    rows = [
        [
            name,
            str(success[name]["n"]),
            interval_cell(success[name], "iqm"),
            interval_cell(success[name], "mean"),
            interval_cell(speed.get(name), "iqm", digits=1),
        ]
        for name in main
        if name in success
    ]
    claims = []
    for method, peer, name, higher in statistics.CLAIMS:
        if method in main and peer in main:
            estimate = statistics.probability_of_improvement(main[method], main[peer], name, higher, repetitions)
            if estimate is not None:
                better = "higher" if higher else "fewer"
                claims.append(
                    [
                        f"{method} vs {peer}",
                        f"{FIGURE_NAMES[name]} ({better} is better)",
                        f"{estimate[0]:.2f} [{estimate[1]:.2f}, {estimate[2]:.2f}]",
                        f"{len(main[method])} / {len(main[peer])}",
                    ]
                )
    lines = [
        "## Interval estimates (rliable)",
        "",
        "With rliable (Agarwal et al. 2021): the interquartile mean (IQM) and the mean over the seeds, each with its",
        f"95% stratified bootstrap interval ({repetitions:,} resamples, seed {statistics.SEED}, per row). One",
        "task, so a method's scores are its seeds' final success rates (or throughputs).",
        "",
        markdown_table(INTERVAL_COLUMNS, rows),
        "",
    ]
    if claims:
        lines += [
            "Probability of improvement: P(a run of the method beats a run of the peer), ties counting half, with its 95%",
            "stratified bootstrap interval. 0.5 is a tie; an interval that contains 0.5 is undecided at this power.",
            "",
            markdown_table(("Claim", "Figure", "P(improvement) [95% CI]", "Seeds"), claims),
            "",
        ]
    profiled = {name: main[name] for name in PROFILED if name in main}
    try:
        output = statistics.plot_performance_profiles(
            profiled, images / "study_performance_profile.png", repetitions=repetitions
        )
        plots_written["profile"] = output.name
    except ValueError:  # no method with two seeds (a --quick study)
        pass
    return lines


def write_report(
    folder: str | pathlib.Path,
    docs: str | pathlib.Path,
    command: str = "",
    settings: dict[str, Any] | None = None,
    readme: str | pathlib.Path | None = None,
    repetitions: int = statistics.REPETITIONS,
) -> pathlib.Path:
    """
    Write ``docs/results.md`` and ``docs/images/study_*.png`` from the runs under ``folder``.

    :param folder: the study folder.
    :param docs: the folder for results.md (images go to ``docs/images``).
    :param command: the command that ran the study.
    :param settings: the study's shared settings (budget, seeds, evaluation).
    :param readme: also refresh this README's headline block (between the study markers).
    :param repetitions: resamples of each rliable bootstrap (fewer: a quicker, coarser report).
    :return: the path of results.md.
    """

    folder, docs = pathlib.Path(folder), pathlib.Path(docs)
    records = load_records(folder)
    if not records:
        raise ValueError(f"no finished run (record.json) under {folder}")
    main, ablation = group_records(records, "main"), group_records(records, "ablation")
    main = {name: main[name] for name in [*METHODS, *sorted(main)] if name in main}  # the study's order
    images = docs / "images"
    plots_written = write_plots(folder, main, images)
    # what the runs themselves say wins over the caller's settings (a --report-only call may not know them)
    settings = {
        **(settings or {}),
        "budget": max(record["budget"] for record in records),
        "seeds": sorted({record["seed"] for record in records if record["group"] == "main"}),
        "ablation_seeds": sorted({record["seed"] for record in records if record["group"] == "ablation"}),
    }
    seconds = _study_seconds(folder)
    records_folder = _repository_relative(folder)
    # the commands that ran the runs (a --report-only call only rewrote this file)
    ran = [entry["command"] for entry in _study_history(folder)] or [command or "python -m study.run"]
    commands = ", then ".join(f"`{text}`" for text in dict.fromkeys(ran))
    lines = [
        f"# Results on RecapReach-v0: {', '.join(main)}",
        "",
        "Generated by `python -m study.run` from the run records; do not edit by hand (the reading below",
        f"is kept in `results_reading.md` next to this file and included). The records are in `{records_folder}/`:",
        f"`python -m study.run --report-only -f {records_folder} --docs /tmp/docs` rebuilds these tables from them.",
        "",
        f"- Command: {commands}.",
        f"- Env-step budget per run: {_number(settings.get('budget'))} (demonstrations and human steps included); "
        f"seeds {list(settings.get('seeds', []))}, ablation seeds {list(settings.get('ablation_seeds', []))}.",
        f"- Success: {_number(settings.get('n_final_episodes'))} seeded evaluation episodes at the end (deterministic, "
        f"no human); the learning curves: {_number(settings.get('n_eval_episodes'))} episodes every "
        f"{_number(settings.get('eval_freq'))} env steps. Mean ± std over seeds (ddof 0).",
        f"- Machine: {machine_description()}.",
        f"- Study wall-clock: {sum(seconds) / 60:.1f} min over {len(seconds)} invocation(s), {len(records)} runs."
        if seconds
        else f"- {len(records)} runs.",
        "",
        "## Main table",
        "",
        markdown_table(MAIN_COLUMNS, table_rows(main, MAIN_COLUMNS, list(METHODS))),
        "",
        "Reward: what the learner is told. RECAP, BC and HG-DAgger see only success, failure and time (RECAP's",
        "step-count reward, or nothing), as do the step-count SAC rows; the rows marked dense are told the distance to",
        "the target at every step. Success length:",
        "mean length of the successful evaluation episodes; successes / 1k steps: successes per 1,000 evaluation env",
        "steps (pi*0.6's throughput). Records of the first study (2026-12-12) have no throughput (—).",
        "",
        "Label precision / recall: of the negative labels on the robot's steps of failed episodes, against the oracle",
        "(an action is bad when it does not bring the hand closer); `|K − K*|`: detected vs true closest approach.",
        "Both from the run's last values and labelling (trajectory labels for RECAP and RECAP+AIR). Attention steps:",
        "steps a human attended in the robot's episodes (passive: all of them). Human steps: expert-controlled steps,",
        "demonstrations included. Steps to X%: first learning-curve evaluation at or above X (seeds that got there);",
        "wall-clock: training only, evaluations excluded, two runs sharing the two cores.",
        "",
    ]
    lines += [
        "## Where the runs ran",
        "",
        "The machine and source commit each record names (runs in brackets). Runs of one seed are paired only within",
        "one machine where it matters: the same seed and settings differ by up to 0.10 in success between two CPUs.",
        f"Records written before 2026-12-17 carry neither ({NOT_RECORDED}).",
        "",
        markdown_table(("Method", "Seeds", "Machine", "Commit"), provenance_rows(main)),
        "",
    ]
    comparisons = comparison_rows(main, COMPARISONS)
    if comparisons:
        lines += [
            "## Paired comparisons",
            "",
            "Each method against its simplest peer on the same data, seed by seed (same training seed, same evaluation",
            "episodes): the mean of the per-seed differences (method − peer) with a 95% percentile bootstrap interval over",
            "the seeds (scipy.stats.bootstrap, 10,000 resamples). Method ahead: seeds on which the method was better",
            "(shorter is better for the success length).",
            "",
            markdown_table(COMPARISON_COLUMNS, comparisons),
            "",
        ]
    success = statistics.interval_estimates(main, "success", repetitions)  # the intervals section and the README's headline
    lines += interval_lines(main, success, images, plots_written, repetitions)
    experts = expert_rows([record for runs in main.values() for record in runs])
    if experts:
        lines += [
            "The scripted human on the same evaluation episodes (ReachExpert, no learner; noise is the standard",
            "deviation of the Gaussian added to each action dimension before clipping to [-1, 1]):",
            "",
            markdown_table(EXPERT_COLUMNS, experts),
            "",
        ]
    titles = {
        "curve_env": "Success vs env steps",
        "curve_human": "Success vs human steps",
        "effort": "Human effort per method",
        "failed": "Failed episodes: value, K and K*",
        "timing": "Request timing vs the passive human's",
        "profile": "Performance profiles of success",
    }
    lines += ["## Plots", ""]
    for key, name in plots_written.items():
        lines += [f"### {titles[key]}", "", f"![{titles[key]}](images/{name})", ""]
    timing = timing_rows(main)
    if timing:
        lines += [
            "## Request timing",
            "",
            "Per robot episode of the requests runs (seeds pooled): the first help request, and the first step a passive",
            "human would have taken over, judged unseen on the same episode (`info['passive_would_take_over']`). Shares of",
            "robot episodes; lead = passive step − request step (positive: the request came first); the last column is",
            "the share of episodes that failed with no request although a watching human would have stepped in.",
            "The judgement runs only while the robot acts: a request during a stall stops the judgement of that stall, so",
            'such an episode counts in "both" only if the human judges a later stall. "Request first" is therefore',
            "biased low; `study/diagnoses/request_timeline.py --output-json` replays a run with nothing honoured for the",
            "counterfactual figure. The dry-run rows are free of that bias: the run is the passive one, its human acting,",
            "and the requests the trigger would make are only noted (`dry_run_requests=True`), on episodes they do not",
            "change.",
            "",
            markdown_table(TIMING_COLUMNS, timing),
            "",
        ]
    if ablation:
        base = {}
        if "RECAP+both" in main:
            ablation_seeds = {record["seed"] for runs in ablation.values() for record in runs}
            same_seeds = [record for record in main["RECAP+both"] if record["seed"] in ablation_seeds]
            base = {"RECAP+both (base)": main["RECAP+both"], "RECAP+both (base, ablation seeds)": same_seeds}
        lines += [
            "## Ablations",
            "",
            "One change each to RECAP+both (`zoo_configs/recap.yml` with RECAP's defaults), or to HG-DAgger where the",
            "row's name says so; the base rows are RECAP+both of the main table, all seeds and the ablation seeds only",
            "(the like-for-like comparison).",
            "",
            markdown_table(
                ABLATION_COLUMNS,
                table_rows({**base, **ablation}, ABLATION_COLUMNS, [*base, *ABLATIONS]),
            ),
            "",
        ]
    guided = [name for name in GUIDANCE_METHODS if any(record.get("guidance_success") for record in main.get(name, []))]
    if guided:
        rows = [[name, *row] for name in guided for row in guidance_rows(main[name])]
        lines += [
            f"Guidance β acts at inference only, so the trained models of {', '.join(guided)} (every seed) are",
            "evaluated again with other β on the same evaluation episodes:",
            "",
            markdown_table(("Method", "Guidance β", "Seeds", "Success"), rows),
            "",
        ]
    compute, total = compute_rows({**main, **ablation})
    lines += [
        "## Compute",
        "",
        "Training seconds per run (mean over its runs; two runs shared the two cores), that mean over PPO's, and the",
        "method's runs' wall-clock summed (training and evaluation). Each run is one process with one torch thread, so",
        f"the sum, **{total / 3600:.1f} h** over {len(records)} runs, bounds the study's CPU time from above.",
        "",
        markdown_table(COMPUTE_COLUMNS, compute),
        "",
    ]
    reading = docs / "results_reading.md"
    if reading.exists():
        lines += ["## Reading", "", reading.read_text().strip(), ""]
    output = docs / "results.md"
    output.write_text("\n".join(lines))
    if readme is not None:
        update_readme(pathlib.Path(readme), main, list(METHODS), plots_written.get("curve_env"), success)
    return output
