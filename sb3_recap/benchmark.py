"""
The study: four RECAP variants, SAC with demonstrations and corrections (SACfD), SB3's PPO and SAC and behaviour
cloning on RecapReach-v0, each seed a zoo run (``train.py`` with a config of ``zoo_configs/``) under one env-step
budget, measured the same way by :class:`StudyCallback`; then ``docs/results.md`` and its plots are written from
the run records (:mod:`sb3_recap.results`).

    python -m sb3_recap.benchmark                  # the full study (make study)
    python -m sb3_recap.benchmark --quick -f /tmp/study --docs /tmp/docs   # minutes: the same pipeline, tiny runs
    python -m sb3_recap.benchmark --report-only    # rewrite the report from the finished runs

Runs are independent processes (``--jobs``, default 2, one torch thread each). A finished run leaves
``record.json`` in its folder and is not redone; an interrupted one is started again from scratch.
"""

from __future__ import annotations

import argparse
import concurrent.futures
import dataclasses
import json
import os
import pathlib
import re
import shlex
import shutil
import subprocess
import sys
import time
from typing import Any

from sb3_recap.callbacks import LearningCurveCallback
from sb3_recap.envs import ReachExpert
from sb3_recap.evaluation import episode_outcomes, success_rate, throughput
from sb3_recap.files import atomic_path
from sb3_recap.zoo import CONFIG_FOLDER

ROOT = CONFIG_FOLDER.parent
ENV_ID = "RecapReach-v0"


@dataclasses.dataclass(frozen=True)
class Method:
    """A row of the study: a zoo algorithm, its config and hyperparameter overrides (``-params``)."""

    algo: str
    config: str
    overrides: tuple[tuple[str, Any], ...] = ()
    minutes: float = 2.5  # rough cost at the full budget, to start the longest runs first


METHODS = {
    "RECAP": Method("recap", "recap_original.yml"),
    "RECAP+FPD": Method("recap", "recap_fpd.yml"),
    "RECAP+AIR": Method("recap", "recap_air.yml"),
    "RECAP+both": Method("recap", "recap.yml"),
    "RECAP+both (flow)": Method("recap", "recap_flow.yml", minutes=3),
    "HG-DAgger": Method("hg_dagger", "hg_dagger.yml", minutes=1.5),
    "BC": Method("recap", "recap_original.yml", (("n_iterations", 0),), minutes=0.3),  # demonstrations and their fit
    # the same information as RECAP: its step-count reward
    "SACfD (step-count reward)": Method("sacfd", "sacfd_step_count.yml", minutes=11),
    "SAC (step-count reward)": Method("sac", "sac_step_count.yml", minutes=11),
    # more information than RECAP: the dense distance reward (DENSE_REWARD)
    "SACfD": Method("sacfd", "sacfd.yml", minutes=11),
    "PPO": Method("ppo", "ppo.yml", minutes=1),
    "SAC": Method("sac", "sac.yml", minutes=11),
    # a milder human: ReachExpert noise 0.3 instead of 1.0
    "RECAP+both, expert noise 0.3": Method("recap", "recap_mild_expert.yml"),
    "HG-DAgger, expert noise 0.3": Method("hg_dagger", "hg_dagger_mild_expert.yml", minutes=1.5),
    "SACfD, expert noise 0.3": Method("sacfd", "sacfd_mild_expert.yml", minutes=11),
}
# rows whose reward tells distance to the target (more information than RECAP's success and time)
DENSE_REWARD = ("SACfD", "PPO", "SAC", "SACfD, expert noise 0.3")
# paired comparisons of the report (same seeds, same evaluation episodes): (method, its simplest peer on the same data)
COMPARISONS = (
    ("RECAP+both", "HG-DAgger"),
    ("RECAP", "HG-DAgger"),
    ("RECAP+both", "RECAP"),
    ("RECAP+FPD", "RECAP"),
    ("RECAP+AIR", "RECAP"),
    ("RECAP+both, expert noise 0.3", "HG-DAgger, expert noise 0.3"),
    ("RECAP+both", "SACfD (step-count reward)"),
    # the human it learnt from, on the same evaluation episodes (results.EXPERT_PEER + the noise)
    ("RECAP+both", "ReachExpert, noise 1"),
    ("RECAP", "ReachExpert, noise 1"),
    ("HG-DAgger", "ReachExpert, noise 1"),
    ("RECAP+both, expert noise 0.3", "ReachExpert, noise 0.3"),
)
# the scripted human's own speed on the same evaluation episodes, for the throughput comparison
REFERENCE_EXPERT_NOISES = (0.0, 0.3, 1.0)

# One change each to RECAP+both (recap.yml); its main-study runs are the baseline row.
ABLATIONS = {
    "n_critics=2": Method("recap", "recap.yml", (("n_critics", 2),)),
    "n_critics=10": Method("recap", "recap.yml", (("n_critics", 10),)),
    "positive_fraction=0.1": Method("recap", "recap.yml", (("positive_fraction", 0.1),)),
    "positive_fraction=0.5": Method("recap", "recap.yml", (("positive_fraction", 0.5),)),
    "value_training_data=success": Method("recap", "recap.yml", (("value_training_data", "success"),)),
    "failure_margin=soft": Method("recap", "recap.yml", (("failure_margin", "soft"),)),
    "action_chunk=4, temporal ensemble": Method(
        "recap", "recap.yml", (("action_chunk", 4), ("chunk_execution", "temporal_ensemble")), minutes=3
    ),
    # leads from the offline refits of the second edition (not searched; the defaults stay the searched ones)
    "correction_labels=advantage": Method("recap", "recap.yml", (("correction_labels", "advantage"),)),
    "expert noise 0.3, demonstration_labels=positive": Method(
        "recap", "recap_mild_expert.yml", (("demonstration_labels", "positive"),)
    ),
}
# Guidance acts at inference only: these methods' trained models are evaluated again with these beta (no retraining).
GUIDANCE_VALUES = (1.5, 2.5)
GUIDANCE_METHODS = ("RECAP+both", "RECAP+both (flow)")
QUICK_ABLATIONS = ("n_critics=2", "failure_margin=soft")

# --quick: every algorithm's iteration made tiny, so the whole pipeline runs in a couple of minutes.
QUICK_OVERRIDES = {
    "recap": {
        "n_steps": 200,
        "n_demo_episodes": 2,
        "pretrain_gradient_steps": 10,
        "policy_gradient_steps": 10,
        "policy_epochs": None,
        "critic_gradient_steps": 10,
        "batch_size": 64,
    },
    "sacfd": {"n_demo_episodes": 2, "batch_size": 32},
    "sac": {"learning_starts": 100, "batch_size": 32},
    "ppo": {"n_steps": 128, "batch_size": 32, "n_epochs": 2},
}


@dataclasses.dataclass(frozen=True)
class Settings:
    """What every run of one study shares."""

    budget: int = 20_000
    seeds: tuple[int, ...] = (0, 1, 2)
    ablation_seeds: tuple[int, ...] = (0,)
    eval_freq: int = 2000
    n_eval_episodes: int = 50
    n_final_episodes: int = 100
    ablations: tuple[str, ...] = tuple(ABLATIONS)
    quick: bool = False

    @classmethod
    def quick_settings(cls) -> Settings:
        return cls(
            400, (0,), (0,), eval_freq=200, n_eval_episodes=3, n_final_episodes=5, ablations=QUICK_ABLATIONS, quick=True
        )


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
            **self._recap_figures(),
        }
        write_json_atomically(self.record_path, record)

    def _expert_throughput(self) -> dict[str, dict[str, float]]:
        """The scripted human's throughput on the same evaluation episodes, at each reference noise level."""
        figures = {}
        for noise in REFERENCE_EXPERT_NOISES:
            self.eval_env.seed(self.eval_seed)
            expert = ReachExpert(noise=noise, seed=self.eval_seed)  # batches in, batches out: a model to SB3
            figures[f"{noise:g}"] = throughput(*episode_outcomes(expert, self.eval_env, self.n_final_episodes))
        return figures

    def _recap_figures(self) -> dict[str, Any]:
        from sb3_recap.hg_dagger import HGDAgger
        from sb3_recap.metrics import label_accuracy, uncertainty_auroc
        from sb3_recap.recap import RECAP

        model = self.model
        if not isinstance(model, RECAP) or model.episode_buffer is None or model.episode_buffer.n_steps == 0:
            return {}
        folder = self.record_path.parent
        if isinstance(model, HGDAgger):  # no value, no labels: keep the episodes and the model for offline refits
            model.save_episode_buffer(folder / "episodes.npz")
            model.save(folder / "model")
            return {}
        buffer = model.episode_buffer
        values, uncertainties, _ = model.values(buffer.observations)
        _, labels, _ = model.compute_labels(values, model.value_targets())
        model.save_episode_buffer(folder / "episodes.npz")
        model.save(folder / "model")
        trained_guidance, guided = model.policy.guidance, {}
        for guidance in self.guidance_values:
            model.policy.guidance = guidance
            self.eval_env.seed(self.eval_seed)
            guided[str(guidance)] = success_rate(model, self.eval_env, self.n_final_episodes)
        model.policy.guidance = trained_guidance
        return {
            "guidance_success": guided,
            "labeling": model.labeling,
            "labels": label_accuracy(buffer, labels, values, smoothing=model.failure_point_smoothing),
            "uncertainty_auroc": uncertainty_auroc(buffer, uncertainties, model.failure_horizon),
            "threshold": model.uncertainty_threshold if model.intervention == "requests" else None,
        }


def write_json_atomically(path: pathlib.Path, data: Any) -> None:
    """Write ``data`` as JSON to a temporary file beside ``path``, then rename: a reader never sees half a file."""
    with atomic_path(path) as temporary, open(temporary, "w") as file:
        json.dump(data, file, indent=1, default=float)


@dataclasses.dataclass(frozen=True)
class Run:
    """One seed of one method (or ablation)."""

    name: str
    method: Method
    seed: int
    group: str  # "main" or "ablation"

    @property
    def folder_name(self) -> str:
        name = re.sub(r"[^A-Za-z0-9_.-]+", "_", self.name.replace("=", "-")).strip("_")
        return f"{self.group}/{name}/seed_{self.seed}"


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
        "sb3_recap.benchmark.StudyCallback": {
            "record_path": str(folder / "record.json"),
            "n_final_episodes": settings.n_final_episodes,
            "eval_freq": settings.eval_freq,
            "n_eval_episodes": settings.n_eval_episodes,
            "eval_seed": 10_000 + run.seed,
            "record": record,
            "guidance_values": GUIDANCE_VALUES if run.name in GUIDANCE_METHODS else (),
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


def execute(run: Run, study_folder: pathlib.Path, settings: Settings) -> tuple[Run, str]:
    """Train and measure one run unless its record exists; a half-finished run is wiped and started again."""
    folder = study_folder / run.folder_name
    if (folder / "record.json").exists():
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
    record["wall_seconds"] = round(time.perf_counter() - started, 1)
    write_json_atomically(folder / "record.json", record)
    return run, f"{time.perf_counter() - started:.0f} s, success {record['success']:.2f}"


def run_study(study_folder: pathlib.Path, settings: Settings, jobs: int = 2, **plan_kwargs: Any) -> float:
    """Run (or resume) every run of the study in ``jobs`` parallel processes; returns the wall-clock seconds."""
    runs = plan(settings, **plan_kwargs)
    started = time.perf_counter()
    failures = []
    with concurrent.futures.ThreadPoolExecutor(max_workers=jobs) as pool:
        futures = [pool.submit(execute, run, study_folder, settings) for run in runs]
        for done, future in enumerate(concurrent.futures.as_completed(futures), 1):
            try:
                run, outcome = future.result()
                print(f"[{done}/{len(runs)}] {run.name} seed {run.seed}: {outcome}", flush=True)
            except RuntimeError as error:
                failures.append(str(error))
                print(f"[{done}/{len(runs)}] {error}", flush=True)
    if failures:
        raise SystemExit("some runs failed:\n" + "\n".join(failures))
    return time.perf_counter() - started


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(
        prog="python -m sb3_recap.benchmark", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("-f", "--folder", default="logs/study", help="where the runs go")
    parser.add_argument("--docs", default="docs", help="where results.md and images/ go")
    parser.add_argument("--quick", action="store_true", help="tiny runs, one seed: the pipeline end to end in minutes")
    parser.add_argument("--jobs", type=int, default=2, help="runs in parallel")
    parser.add_argument("--seeds", type=int, nargs="+", help="seeds of the main runs (default 0 1 2; --quick: 0)")
    parser.add_argument("--ablation-seeds", type=int, nargs="+", help="seeds of the ablation runs (default 0)")
    parser.add_argument("--methods", nargs="+", choices=list(METHODS), help="only these methods")
    parser.add_argument("--no-ablations", action="store_true")
    parser.add_argument("--ablations", nargs="+", choices=list(ABLATIONS), help="only these ablations")
    parser.add_argument("--report-only", action="store_true", help="only rewrite the report from finished runs")
    parser.add_argument("--readme", help="refresh this README's headline block (default: README.md, not with --quick)")
    parser.add_argument("--no-readme", action="store_true", help="leave the README alone (a partial study elsewhere)")
    args = parser.parse_args(argv)
    if args.jobs < 1:
        parser.error(f"--jobs must be >= 1, got {args.jobs}")
    settings = Settings.quick_settings() if args.quick else Settings()
    if args.seeds:
        settings = dataclasses.replace(settings, seeds=tuple(args.seeds))
    if args.ablation_seeds:
        settings = dataclasses.replace(settings, ablation_seeds=tuple(args.ablation_seeds))
    if args.ablations:
        settings = dataclasses.replace(settings, ablations=tuple(args.ablations))
    study_folder = pathlib.Path(args.folder)
    study_folder.mkdir(parents=True, exist_ok=True)
    command = " ".join(["python -m sb3_recap.benchmark", *map(shlex.quote, argv if argv is not None else sys.argv[1:])])
    if not args.report_only:
        seconds = run_study(study_folder, settings, args.jobs, methods=args.methods, ablations=not args.no_ablations)
        history = study_folder / "study_runs.jsonl"
        with open(history, "a") as file:  # every invocation's wall-clock, resumed ones included
            file.write(json.dumps({"command": command, "seconds": round(seconds, 1), "jobs": args.jobs}) + "\n")
        print(f"study: {seconds / 60:.1f} min")
    from sb3_recap.results import write_report

    readme = None if args.no_readme else args.readme or (None if args.quick else str(ROOT / "README.md"))
    report = write_report(study_folder, pathlib.Path(args.docs), command, dataclasses.asdict(settings), readme)
    print(f"report: {report}")


if __name__ == "__main__":
    main()
