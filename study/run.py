"""
The study: four RECAP variants, SAC with demonstrations and corrections (SACfD), SB3's PPO and SAC and behaviour
cloning on RecapReach-v0, each seed a zoo run (``train.py`` with a config of ``zoo_configs/``) under one env-step
budget, measured the same way by :class:`StudyCallback`; then ``docs/results.md`` and its plots are written from
the run records (:mod:`study.report`).

    python -m study.run                  # the full study (make study)
    python -m study.run --quick -f /tmp/study --docs /tmp/docs   # minutes: the same pipeline, tiny runs
    python -m study.run --report-only    # rewrite the report from the finished runs
    python -m study.run --ray auto -f /shared/study   # the runs as Ray tasks on a cluster (pip install 'sb3-recap[fleet]')

Runs are independent processes (``--jobs``, default 2, one torch thread each). A finished run leaves
``record.json`` (with the runner's ``wall_seconds``) in its folder and is not redone; an interrupted one is started
again from scratch.
With ``--ray ADDRESS`` each run is a Ray task of one CPU (still a ``train.py`` subprocess writing the same record),
so the cluster's CPUs bound the parallelism; every node needs this checkout at the same path, and the folder must be
one they all see (a shared filesystem).
"""

from __future__ import annotations

import argparse
import concurrent.futures
import dataclasses
import functools
import importlib
import json
import os
import pathlib
import platform
import shlex
import shutil
import subprocess
import sys
import time
from collections.abc import Callable, Iterable, Iterator
from typing import Any

import numpy as np

from sb3_recap.common.callbacks import LearningCurveCallback
from sb3_recap.common.evaluation import episode_outcomes, throughput
from sb3_recap.common.files import atomic_path
from sb3_recap.common.ray_vec_env import LOCAL_RAY_SYSTEM_CONFIG, import_ray
from sb3_recap.envs import ReachExpert
from study.report import write_report
from study.reporting import report
from study.spec import (
    ABLATIONS,
    GUIDANCE_VALUES,
    METHODS,
    QUICK_OVERRIDES,
    REFERENCE_EXPERT_NOISES,
    ROOT,
    Run,
    Settings,
)
from study.statistics import REPETITIONS

CONFIG_FOLDER = ROOT / "zoo_configs"
ENV_ID = "RecapReach-v0"


class StudyCallback(LearningCurveCallback):
    """
    The learning curve and human effort of :class:`LearningCurveCallback`, a final evaluation on more episodes
    at the end, and for RECAP the label accuracy of its last labelling; all written to ``record_path`` as JSON
    (atomically), with the RECAP episodes and model kept beside it for the plots.

    :param record_path: where the run's record goes.
    :param n_final_episodes: episodes of the final evaluation.
    :param record: fields copied into the record (method, seed, command, ...).
    :param guidance_values: RECAP: also evaluate the final policy with these guidance weights (inference only).
    """

    def __init__(
        self,
        record_path: str,
        n_final_episodes: int = 100,
        record: dict[str, Any] | None = None,
        guidance_values: tuple[float, ...] = (),
        **kwargs: Any,
    ):
        super().__init__(**kwargs)
        self.record_path = pathlib.Path(record_path)
        self.n_final_episodes = n_final_episodes
        self.record = dict(record or {})
        self.guidance_values = tuple(guidance_values)
        self._written = False

    def _on_training_end(self) -> None:
        if self._written:  # rl_zoo3 calls on_training_end of its first callback a second time
            return
        self._written = True
        training_seconds = self.training_seconds
        final = self.evaluate(self.n_final_episodes)
        record = {
            **self.record,
            "env_steps": int(self.model.num_timesteps),
            "success": final,
            "throughput": throughput(*self.last_outcomes),
            "expert_throughput": self._expert_throughput(),
            "training_seconds": round(training_seconds, 1),
            "evaluation_seconds": round(self.evaluation_seconds, 1),
            "curve": [list(point) for point in self.curve],
            "effort": self.summary(),
            "takeover_timing": [list(row) for row in self.takeover_timing],
            **self._dry_run_timing(),
            **self._recap_figures(),
        }
        write_json_atomically(self.record_path, record)

    def _dry_run_timing(self) -> dict[str, list[list[int]]]:
        """RECAP with ``dry_run_requests``: the noted requests' timing, laid out as ``takeover_timing``."""
        if not getattr(self.model, "dry_run_requests", False):
            return {}
        return {"dry_run_timing": [list(row) for row in self.dry_run_timing]}

    def _expert_throughput(self) -> dict[str, dict[str, float]]:
        """The scripted human's throughput on the same evaluation episodes, at each reference noise level."""
        figures = {}
        for noise in REFERENCE_EXPERT_NOISES:
            self.eval_env.seed(self.eval_seed)
            expert = ReachExpert(noise=noise, seed=self.eval_seed)  # batches in, batches out: a model to SB3
            figures[f"{noise:g}"] = throughput(*episode_outcomes(expert, self.eval_env, self.n_final_episodes))
        return figures

    def _recap_figures(self) -> dict[str, Any]:
        from sb3_recap.common.episodic import EpisodicAlgorithm
        from sb3_recap.recap import RECAP
        from sb3_recap.recap.metrics import label_accuracy, uncertainty_auroc

        model = self.model
        if not isinstance(model, EpisodicAlgorithm) or model.episode_buffer is None or model.episode_buffer.n_steps == 0:
            return {}
        folder = self.record_path.parent
        if not isinstance(model, RECAP):  # HG-DAgger: no value, no labels; keep the episodes and the model for refits
            model.save_episode_buffer(folder / "episodes.npz")
            model.save(folder / "model")
            return {}
        buffer = model.episode_buffer
        values, uncertainties, _ = model.values(buffer.observations)
        _, labels, _ = model.compute_labels(values, model.value_targets())
        model.save_episode_buffer(folder / "episodes.npz")
        model.save(folder / "model")
        trained_guidance, guided, guided_throughput = model.policy.guidance, {}, {}
        for guidance in self.guidance_values:
            model.policy.guidance = guidance
            self.eval_env.seed(self.eval_seed)
            outcomes = episode_outcomes(model, self.eval_env, self.n_final_episodes)
            guided[str(guidance)] = float(np.mean(outcomes[0]))
            guided_throughput[str(guidance)] = throughput(*outcomes)
        model.policy.guidance = trained_guidance
        return {
            "deployed_guidance": trained_guidance,
            "guidance_success": guided,
            "guidance_throughput": guided_throughput,
            "labeling": model.labeling,
            "labels": label_accuracy(buffer, labels, values, smoothing=model.failure_point_smoothing),
            "uncertainty_auroc": uncertainty_auroc(buffer, uncertainties, model.failure_horizon),
            "threshold": model.uncertainty_threshold if model.intervention == "requests" else None,
        }


def write_json_atomically(path: pathlib.Path, data: Any) -> None:
    """Write ``data`` as JSON to a temporary file beside ``path``, then rename: a reader never sees half a file."""
    with atomic_path(path) as temporary, open(temporary, "w") as file:
        json.dump(data, file, indent=1, default=float)


def zoo_value(value: Any) -> str:
    """A Python literal as rl_zoo3's ``-params`` evaluates it."""
    return repr(value)


def run_command(run: Run, folder: pathlib.Path, settings: Settings) -> list[str]:
    """The ``train.py`` command line of a run."""
    method = run.method
    overrides = dict(method.overrides)
    if settings.quick:
        overrides = {**QUICK_OVERRIDES.get(method.algo, {}), **overrides}
    record = {
        "name": run.name,
        "group": run.group,
        "algo": method.algo,
        "config": method.config,
        "overrides": overrides,
        "seed": run.seed,
        "budget": settings.budget,
        "quick": settings.quick,
    }
    callback = {
        "study.run.StudyCallback": {
            "record_path": str(folder / "record.json"),
            "n_final_episodes": settings.n_final_episodes,
            "eval_freq": settings.eval_freq,
            "n_eval_episodes": settings.n_eval_episodes,
            "eval_seed": 10_000 + run.seed,
            "record": record,
            "guidance_values": GUIDANCE_VALUES if method.algo == "recap" else (),
        }
    }
    command = [sys.executable, str(ROOT / "train.py"), "--algo", method.algo, "--env", ENV_ID]
    command += ["-conf", str(CONFIG_FOLDER / method.config), "-n", str(settings.budget), "--seed", str(run.seed)]
    command += ["-f", str(folder / "zoo"), "--eval-freq", "-1", "--num-threads", "1", "--verbose", "0"]
    command += ["-params", *(f"{key}:{zoo_value(value)}" for key, value in overrides.items()), f"callback:{[callback]!r}"]
    return command


def plan(settings: Settings, methods: list[str] | None = None, ablations: bool = True) -> list[Run]:
    """Every run of the study, the longest first (so that two workers finish close together)."""
    runs = [Run(name, METHODS[name], seed, "main") for name in (methods or METHODS) for seed in settings.seeds]
    if ablations:
        seeds = settings.ablation_seeds
        runs += [Run(name, ABLATIONS[name], seed, "ablation") for name in settings.ablations for seed in seeds]
    return sorted(runs, key=lambda run: -run.method.minutes)


def finished(folder: pathlib.Path) -> bool:
    """
    Whether the run in ``folder`` is complete: its record exists and carries the runner's ``wall_seconds``, written
    after ``train.py`` exited cleanly. A ``train.py`` stopped by a signal still writes its callback's record (of a
    model trained on part of the budget), so the record alone does not say that the run finished.
    """
    path = folder / "record.json"
    if not path.exists():
        return False
    try:
        return "wall_seconds" in json.loads(path.read_text())
    except json.JSONDecodeError:
        return False


def execute(run: Run, study_folder: pathlib.Path, settings: Settings) -> tuple[Run, str]:
    """Train and measure one run unless it finished before; a half-finished run is wiped and started again."""
    folder = study_folder / run.folder_name
    if finished(folder):
        return run, "done before"
    if folder.exists():
        shutil.rmtree(folder)
    folder.mkdir(parents=True)
    command = run_command(run, folder, settings)
    environment = {**os.environ, "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}
    started = time.perf_counter()
    with open(folder / "train.log", "w") as log:
        result = subprocess.run(command, stdout=log, stderr=subprocess.STDOUT, env=environment, cwd=ROOT)
    if result.returncode != 0 or not (folder / "record.json").exists():
        raise RuntimeError(f"{run.name} seed {run.seed} failed (exit {result.returncode}); see {folder / 'train.log'}")
    record = json.loads((folder / "record.json").read_text())
    record["command"] = command
    record["machine"], record["commit"] = machine_name(), source_commit()
    # the priority its train.py ran at (inherited): a run below its neighbours' is slower on a busy host, not worse
    record["niceness"] = os.nice(0) if hasattr(os, "nice") else 0
    record["wall_seconds"] = round(time.perf_counter() - started, 1)
    write_json_atomically(folder / "record.json", record)
    return run, f"{time.perf_counter() - started:.0f} s, success {record['success']:.2f}"


def resumable_runs(
    names: Iterable[str], work: Callable[[str], dict[str, Any]], folder: pathlib.Path | None
) -> Iterator[tuple[str, dict[str, Any] | None]]:
    """
    A tool's own per-seed loop, resumed as the study's runs are: ``work(name)`` trains and measures one run and
    returns its row, kept as ``folder/name/record.json`` (atomically, with the machine, the commit and
    ``wall_seconds``). A run whose record is there is not redone; an interrupted one is wiped and run again.

    :param names: the runs, each a folder name (``work`` may keep its model and episodes in ``folder/name``).
    :param work: trains and measures the run of a name; returns its row.
    :param folder: where the records go; None: every run runs and nothing is kept.
    :return: each name with its new row, or with None where it was done before.
    """
    for name in names:
        run_folder = None if folder is None else folder / name
        if run_folder is not None and finished(run_folder):
            yield name, None
            continue
        if run_folder is not None and run_folder.exists():
            shutil.rmtree(run_folder)
        started = time.perf_counter()
        row = work(name)
        if run_folder is not None:
            run_folder.mkdir(parents=True, exist_ok=True)
            record = {**row, "machine": machine_name(), "commit": source_commit()}
            record["wall_seconds"] = round(time.perf_counter() - started, 1)  # last: finished() reads it
            write_json_atomically(run_folder / "record.json", record)
        yield name, row


def report_resumable_runs(
    names: Iterable[str], work: Callable[[str], dict[str, Any]], folder: pathlib.Path | None, output: str | None
) -> None:
    """:func:`resumable_runs`, each new row reported (``study.reporting.report``: stdout and ``output``), each run done
    before named with its record."""
    for name, row in resumable_runs(names, work, folder):
        if row is None:
            print(f"{name}: done before ({folder / name / 'record.json'})", flush=True)
        else:
            report(row, output)


def machine_name() -> str:
    """The CPU this run trained on (its model name where Linux says it), so that records from two machines are told apart."""
    try:
        for line in pathlib.Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return f"{line.split(':', 1)[1].strip()}, {os.cpu_count()} CPUs"
    except OSError:
        pass
    return f"{platform.processor() or platform.machine()}, {os.cpu_count()} CPUs"


def source_commit() -> str | None:
    """The checkout's git commit, with ``+changes`` when it has uncommitted ones; None outside a git checkout."""
    try:
        commit = subprocess.run(["git", "rev-parse", "HEAD"], cwd=ROOT, capture_output=True, text=True, check=True)
        changed = subprocess.run(
            ["git", "status", "--porcelain", "--untracked-files=no"], cwd=ROOT, capture_output=True, text=True
        )
    except (OSError, subprocess.CalledProcessError):
        return None
    return commit.stdout.strip() + ("+changes" if changed.stdout.strip() else "")


def run_study(
    study_folder: pathlib.Path, settings: Settings, jobs: int = 2, ray_address: str | None = None, **plan_kwargs: Any
) -> float:
    """
    Run (or resume) every run of the study without a record: in ``jobs`` parallel processes, or as Ray tasks on
    the cluster at ``ray_address`` (``local``: a new one on this machine); returns the wall-clock seconds.
    """
    runs = plan(settings, **plan_kwargs)
    todo = [run for run in runs if not finished(study_folder / run.folder_name)]
    print(f"study: {len(todo)} of {len(runs)} runs to do", flush=True)
    started = time.perf_counter()
    failures = []
    if ray_address:
        results = ray_tasks(todo, study_folder, settings, ray_address)
    else:
        results = threads(todo, study_folder, settings, jobs)
    for done, result in enumerate(results, 1):
        try:
            run, outcome = result()
            print(f"[{done}/{len(todo)}] {run.name} seed {run.seed}: {outcome}", flush=True)
        except RuntimeError as error:
            failures.append(str(getattr(error, "cause", error)))  # a Ray task's error carries the run's own
            print(f"[{done}/{len(todo)}] {failures[-1]}", flush=True)
    if failures:
        raise SystemExit("some runs failed:\n" + "\n".join(failures))
    return time.perf_counter() - started


def threads(runs: list[Run], study_folder: pathlib.Path, settings: Settings, jobs: int) -> Iterator[Callable]:
    """The runs in ``jobs`` threads, each waiting on its ``train.py``: their results, as they finish."""
    with concurrent.futures.ThreadPoolExecutor(max_workers=jobs) as pool:
        futures = [pool.submit(execute, run, study_folder, settings) for run in runs]
        for future in concurrent.futures.as_completed(futures):
            yield future.result


def ray_tasks(runs: list[Run], study_folder: pathlib.Path, settings: Settings, address: str) -> Iterator[Callable]:
    """The runs as Ray tasks of one CPU on the cluster at ``address``: their results, as they finish."""
    try:
        ray = import_ray()
    except ImportError as error:
        raise SystemExit(f"--ray: {error}") from None
    if not runs:
        return
    started_here = not ray.is_initialized()
    if started_here:
        # a new local Ray runs its tasks at the study's niceness: at Ray's default (15) a busy host starves every run
        # (tests/test_study_run.py's quick study on Ray took 1,093 s beside three busy processes; at 0, 69 s beside two)
        start = {"_system_config": LOCAL_RAY_SYSTEM_CONFIG} if address == "local" else {}
        ray.init(address=address, include_dashboard=False, logging_level="ERROR", **start)
    # study.run's execute, by reference even when this is __main__ (python -m study.run): each worker imports it
    execute_there = ray.remote(num_cpus=1)(importlib.import_module("study.run").execute)
    try:
        pending = [execute_there.remote(run, study_folder.resolve(), settings) for run in runs]
        while pending:
            [ready], pending = ray.wait(pending)
            yield functools.partial(ray.get, ready)
    finally:
        if started_here:
            ray.shutdown()


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(
        prog="python -m study.run", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("-f", "--folder", default="logs/study", help="where the runs go")
    parser.add_argument("--docs", default="docs", help="where results.md and images/ go")
    parser.add_argument("--quick", action="store_true", help="tiny runs, one seed: the pipeline end to end in minutes")
    parser.add_argument("--jobs", type=int, default=2, help="runs in parallel (without --ray)")
    parser.add_argument(
        "--ray",
        metavar="ADDRESS",
        help="the runs as Ray tasks on this cluster (auto, ray://host:10001, or local: a new one here); "
        "the folder must be on a filesystem every node sees",
    )
    parser.add_argument("--seeds", type=int, nargs="+", help="seeds of the main runs (default 0 1 2; --quick: 0)")
    parser.add_argument("--budget", type=int, help="env steps per run (default 20,000; a longer-horizon study elsewhere)")
    parser.add_argument("--eval-freq", type=int, help="env steps between learning-curve points (default 2,000)")
    parser.add_argument("--ablation-seeds", type=int, nargs="+", help="seeds of the ablation runs (default 0)")
    parser.add_argument("--methods", nargs="+", choices=list(METHODS), help="only these methods")
    parser.add_argument("--no-ablations", action="store_true")
    parser.add_argument("--ablations", nargs="+", choices=list(ABLATIONS), help="only these ablations")
    parser.add_argument("--report-only", action="store_true", help="only rewrite the report from finished runs")
    parser.add_argument("--readme", help="refresh this README's headline block (default: README.md, not with --quick)")
    parser.add_argument("--no-readme", action="store_true", help="leave the README alone (a partial study elsewhere)")
    parser.add_argument(
        "--repetitions",
        type=int,
        default=REPETITIONS,
        help=f"resamples of each rliable bootstrap in the report (default {REPETITIONS:,}; fewer: quicker and coarser)",
    )
    args = parser.parse_args(argv)
    for name in ("jobs", "repetitions"):
        if getattr(args, name) < 1:
            parser.error(f"--{name} must be >= 1, got {getattr(args, name)}")
    settings = Settings.quick_settings() if args.quick else Settings()
    for name in ("budget", "eval_freq"):
        value = getattr(args, name)
        if value is not None and value < 1:
            parser.error(f"--{name.replace('_', '-')} must be >= 1, got {value}")
    if args.budget:
        settings = dataclasses.replace(settings, budget=args.budget)
    if args.eval_freq:
        settings = dataclasses.replace(settings, eval_freq=args.eval_freq)
    if args.seeds:
        settings = dataclasses.replace(settings, seeds=tuple(args.seeds))
    if args.ablation_seeds:
        settings = dataclasses.replace(settings, ablation_seeds=tuple(args.ablation_seeds))
    if args.ablations:
        settings = dataclasses.replace(settings, ablations=tuple(args.ablations))
    study_folder = pathlib.Path(args.folder)
    study_folder.mkdir(parents=True, exist_ok=True)
    command = " ".join(["python -m study.run", *map(shlex.quote, argv if argv is not None else sys.argv[1:])])
    if not args.report_only:
        seconds = run_study(study_folder, settings, args.jobs, args.ray, methods=args.methods, ablations=not args.no_ablations)
        history = study_folder / "study_runs.jsonl"
        with open(history, "a") as file:  # every invocation's wall-clock, resumed ones included
            entry = {"command": command, "seconds": round(seconds, 1), "jobs": args.jobs, "ray": args.ray}
            file.write(json.dumps(entry) + "\n")
        print(f"study: {seconds / 60:.1f} min")

    readme = None if args.no_readme else args.readme or (None if args.quick else str(ROOT / "README.md"))
    report = write_report(
        study_folder, pathlib.Path(args.docs), command, dataclasses.asdict(settings), readme, repetitions=args.repetitions
    )
    print(f"report: {report}")


if __name__ == "__main__":
    main()
