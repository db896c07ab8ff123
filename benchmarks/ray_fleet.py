"""
A large simulated fleet (issue 19): many robots on a RayVecEnv share a few humans, and ask for them themselves.

A trained RECAP model (``--model``, or one trained here: RECAP+both's defaults, ``--train-steps`` env steps) drives
``--robots`` robots (RecapReach-v0, each in an ``InterventionWrapper(trigger="requests")``) in Ray actors, wrapped in
a :class:`~sb3_recap.common.fleet.Fleet` of H humans for each ``--humans`` value. The policy and its requests
(``intervention="requests"``, the model's calibrated thresholds) collect ``--steps-per-robot`` env steps per robot,
with no training: ``_setup_learn`` then one ``collect_rollouts`` (what ``learn`` does before its first fit). A
``--sweep`` of fleet sizes with one human (on ``--sweep-backend``, DummyVecEnv by default: same seeds, same numbers)
gives the number of robots one human serves before the waiting per request passes ``--max-wait`` steps.

Per configuration: robots per human, requests, waiting steps per request (queued for a human, the response delay
after a human is granted excluded; Fleet's count), its median / 90th percentile / max over the requests, requests
abandoned (the episode ended in the queue), the human utilisation (Fleet: a human is busy from being granted until the
hand-back), successes per 1,000 env steps, successes per human step (human step: a step the expert controlled, the
buffer's ``interventions`` over the finished episodes; also per Fleet busy-human step), success rate and wall-clock.

    python -m benchmarks.ray_fleet --model logs/study4/main/RECAP_both/seed_0/model.zip \\
        --robots 100 --humans 1 2 5 10 --sweep 5 10 20 50 --output benchmarks/results/ray_fleet.jsonl
"""

from __future__ import annotations

import argparse
import os
import pathlib
import shlex
import sys
import tempfile
import time
from typing import Any

os.environ.setdefault("OMP_NUM_THREADS", "1")

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import torch as th  # noqa: E402
from stable_baselines3.common.callbacks import BaseCallback, CallbackList  # noqa: E402
from stable_baselines3.common.env_util import make_vec_env  # noqa: E402
from stable_baselines3.common.vec_env import DummyVecEnv, VecEnv  # noqa: E402

import sb3_recap  # noqa: E402, F401
from sb3_recap import RECAP  # noqa: E402
from sb3_recap.common.fleet import Fleet  # noqa: E402
from sb3_recap.common.ray_vec_env import RayVecEnv, import_ray  # noqa: E402
from sb3_recap.common.request_replay import RequestReplayCallback, request_first  # noqa: E402
from sb3_recap.common.wrappers import InterventionWrapper  # noqa: E402
from sb3_recap.envs import ReachExpert  # noqa: E402
from sb3_recap.plots import save_figure  # noqa: E402
from study.reporting import report

ENV_ID = "RecapReach-v0"
BACKENDS = {"ray": "RayVecEnv", "dummy": "DummyVecEnv"}
# each robot's own human (an import string: every wrapper builds its own, seeded by its env's reset seed)
HUMAN = {"expert": "sb3_recap.envs:ReachExpert", "expert_kwargs": {"noise": 1.0}, "trigger": "requests"}


def human_of(env_id: str) -> dict[str, Any]:
    """Each robot's own human on ``env_id``: RecapReach's, or the Meta-World task's lapsing one (as an import string)."""
    if env_id.startswith("RecapMW-"):
        task = env_id.removeprefix("RecapMW-")
        return {"expert": "sb3_recap.envs:MetaWorldExpert", "expert_kwargs": {"task": task}, "trigger": "requests"}
    return HUMAN


class WaitRecorder(BaseCallback):
    """Each request's wait in the queue, from the Fleet's ``info["waiting_for_human"]`` (a cross-check of its count)."""

    def __init__(self) -> None:
        super().__init__()
        self.streaks: np.ndarray | None = None
        self.waits: list[int] = []  # the requests that waited at least one step: granted, or abandoned
        self.abandoned = 0  # episodes that ended with their robot still in the queue

    def _on_step(self) -> bool:
        infos, dones = self.locals["infos"], self.locals["dones"]
        if self.streaks is None:
            self.streaks = np.zeros(len(infos), dtype=np.int64)
        for robot, info in enumerate(infos):
            if info.get("waiting_for_human", False):
                self.streaks[robot] += 1
                if dones[robot]:
                    self.abandoned += 1
                    self.waits.append(int(self.streaks[robot]))
                    self.streaks[robot] = 0
            elif self.streaks[robot]:
                self.waits.append(int(self.streaks[robot]))
                self.streaks[robot] = 0
        return True

    def distribution(self, requests: int) -> np.ndarray:
        """Every request's wait (the ones granted at once wait 0; those still queued at the end: their wait so far)."""
        waits = self.waits + [int(streak) for streak in (self.streaks if self.streaks is not None else []) if streak]
        return np.array(waits + [0] * max(requests - len(waits), 0), dtype=np.float64)


def make_robots(robots: int, seed: int, backend: str, envs_per_actor: int, actor_cpus: float, env_id: str = ENV_ID) -> VecEnv:
    """``robots`` envs of ``env_id``, each with its human wrapper (requests), on a RayVecEnv or a DummyVecEnv."""
    kwargs: dict[str, Any] = {"vec_env_cls": DummyVecEnv}
    if backend == "ray":
        options = {"envs_per_actor": envs_per_actor, "actor_options": {"num_cpus": actor_cpus}}
        kwargs = {"vec_env_cls": RayVecEnv, "vec_env_kwargs": options}
    return make_vec_env(
        env_id,
        n_envs=robots,
        seed=seed,
        wrapper_class=InterventionWrapper,
        wrapper_kwargs=human_of(env_id),
        monitor_kwargs={"info_keywords": ("is_success",)},
        **kwargs,
    )


def train_model(steps: int, seed: int, path: pathlib.Path) -> pathlib.Path:
    """RECAP+both (RECAP's defaults: failure-point labels, requests) trained ``steps`` env steps, saved at ``path``."""
    expert = ReachExpert(noise=1.0)
    model = RECAP("MlpPolicy", ENV_ID, expert=expert, labeling="failure_point", intervention="requests", seed=seed)
    model.learn(steps)
    model.save(path)
    return path


def load_asking(model_path: pathlib.Path, env: VecEnv, seed: int) -> RECAP:
    """
    A saved RECAP model on ``env`` (robots with their humans' wrappers), collecting as ``learn`` would with its
    requests answered: its human budget lifted, and, where its human was an object (not saved), the robots' own
    humans standing in for it (they answer; the model's must only exist). Seeded with ``seed``.
    """
    # load(env=...), SB3's way to give a saved model a different number of envs (set_env requires the same number)
    model = RECAP.load(model_path, env=env, device="cpu")
    model.tensorboard_log, model.verbose = None, 0  # nothing written next to the saved model
    model.set_random_seed(seed)  # torch (the policy's sampling), numpy, the envs' next reset seeds
    model.max_human_steps = None  # a model trained on a human budget would ask no more once it was spent
    if model.expert is None:
        model.expert = env.get_attr("expert", indices=[0])[0]
    return model


def measure(
    model_path: pathlib.Path, robots_env: VecEnv, humans: int, seed: int, steps_per_robot: int, replay_requests: bool = False
) -> dict[str, Any]:
    """
    Collect ``steps_per_robot`` steps per robot with ``humans`` humans; the configuration's figures. With
    ``replay_requests``, each robot episode's first request is also timed against a watching human's takeover by a
    replay with nothing honoured (``RequestReplayCallback``; the collection is unchanged).
    """
    fleet = Fleet(robots_env, humans)
    model = load_asking(model_path, fleet, seed)
    recorder = WaitRecorder()
    replays = RequestReplayCallback() if replay_requests else None
    n_steps = steps_per_robot * fleet.num_envs
    start = time.perf_counter()
    callbacks = recorder if replays is None else CallbackList([recorder, replays])
    _, callback = model._setup_learn(n_steps, callbacks, reset_num_timesteps=True)
    callback.on_training_start(locals(), globals())
    model.collect_rollouts(model.env, callback, n_steps)
    callback.on_training_end()
    seconds = time.perf_counter() - start
    statistics = fleet.statistics()
    buffer = model.episode_buffer
    expert_steps = int(buffer.interventions.sum())
    waits = recorder.distribution(fleet.requests)
    row = {
        "robots": fleet.num_envs,
        "humans": humans,
        "env_steps": fleet.steps,
        "episodes": fleet.episodes,
        "successes": fleet.successes,
        **statistics,
        "waiting_p50": float(np.median(waits)) if len(waits) else 0.0,
        "waiting_p90": float(np.quantile(waits, 0.9)) if len(waits) else 0.0,
        "waiting_max": float(waits.max()) if len(waits) else 0.0,
        "waiting_steps_recorded": int(waits.sum()),
        "abandoned_requests": recorder.abandoned,
        "requests_per_1k_steps": 1000.0 * fleet.requests / max(fleet.steps, 1),
        "expert_steps": expert_steps,
        "busy_human_steps": fleet.busy_human_steps,
        "successes_per_expert_step": fleet.successes / expert_steps if expert_steps else float("nan"),
        "successes_per_busy_human_step": fleet.successes / fleet.busy_human_steps if fleet.busy_human_steps else float("nan"),
        "buffer_episodes": buffer.n_episodes,
        "buffer_successes": int(buffer.successes.sum()),
        "threshold": model.uncertainty_threshold,
        "request_on": model.request_on,
        "risk_threshold": model.failure_risk_threshold if np.isfinite(model.failure_risk_threshold) else None,
        "collect_seconds": round(seconds, 1),
    }
    if replays is not None:
        row["request_timing"] = request_first(replays.timing)
        row["request_timing_online_only"] = request_first(replays.timing, online_only=True)
    # JSON has no NaN or infinity: an undefined figure (no episode ended, no human step) is null
    return {key: None if isinstance(value, float) and not np.isfinite(value) else value for key, value in row.items()}


def one_human(rows: list[dict[str, Any]], sweep_backend: str) -> list[tuple[float, float]]:
    """The (robots per human, waiting per request) of the 1-human rows; at a size run on both backends, the sweep's."""
    single: dict[float, tuple[float, float]] = {}
    for row in rows:
        if row["humans"] == 1 and (row["robots"] not in single or row["backend"] == sweep_backend):
            single[row["robots"]] = (row["robots_per_human"], row["waiting_steps_per_request"])
    return list(single.values())


def crossing(points: list[tuple[float, float]], limit: float) -> tuple[float | None, str]:
    """
    Where the waiting per request first passes ``limit``, linearly interpolated over (robots per human, wait) points,
    and a sentence saying it.
    """
    points = sorted(points)
    if not points:
        return None, "no 1-human configuration was measured"
    if points[0][1] > limit:
        x, y = points[0]
        return None, f"even {x:g} robots per human wait {y:.2f} steps per request, more than {limit:g}"
    for (x0, y0), (x1, y1) in zip(points, points[1:], strict=False):
        if y1 > limit:
            x = x0 + (limit - y0) * (x1 - x0) / (y1 - y0)
            where = f"between {x0:g} robots, {y0:.2f} steps, and {x1:g} robots, {y1:.2f} steps"
            return x, f"one human serves **{x:.1f} robots** before the waiting per request passes {limit:g} steps ({where})"
    x, y = points[-1]
    return None, f"one human serves at least {x:g} robots: the waiting per request stays <= {limit:g} steps ({y:.2f} at {x:g})"


def check_backends(rows: list[dict[str, Any]]) -> str:
    """A sentence comparing the configurations measured on both backends (same robots, humans and seed), if any."""
    keys = ("requests", "waiting_steps", "busy_human_steps", "expert_steps", "episodes", "successes")
    by_backend: dict[tuple, dict[str, dict[str, Any]]] = {}
    for row in rows:
        by_backend.setdefault((row["robots"], row["humans"], row["seed"]), {})[row["backend"]] = row
    pairs = {config: pair for config, pair in by_backend.items() if len(pair) == 2}
    if not pairs:
        return ""
    differing = [config for config, pair in pairs.items() if any(pair["ray"][key] != pair["dummy"][key] for key in keys)]
    names = ", ".join(f"{robots} robots / {humans} human(s) / seed {seed}" for robots, humans, seed in sorted(pairs))
    verdict = f"differ in {sorted(differing)}" if differing else "are identical"
    return f"RayVecEnv against DummyVecEnv ({names}): the {', '.join(keys)} {verdict}."


def mean_rows(rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """One row per (backend, robots, humans): the mean over seeds (and the standard deviation of the waiting)."""
    groups: dict[tuple, list[dict[str, Any]]] = {}
    for row in rows:
        groups.setdefault((row["backend"], row["robots"], row["humans"]), []).append(row)
    merged = []
    for (backend, robots, humans), group in groups.items():
        merged_row: dict[str, Any] = {"backend": backend, "robots": robots, "humans": humans, "n_seeds": len(group)}
        for key in group[0]:
            values = [row[key] for row in group if isinstance(row.get(key), (int, float)) and not isinstance(row[key], bool)]
            if key not in merged_row and values:
                merged_row[key] = float(np.mean(values))  # over the seeds where it is defined
        merged_row["waiting_std"] = float(np.std([row["waiting_steps_per_request"] for row in group]))
        merged.append(merged_row)
    return merged


COLUMNS = (
    ("backend", "backend", "{}"),
    ("robots", "robots", "{:g}"),
    ("humans", "humans", "{:g}"),
    ("robots_per_human", "robots / human", "{:g}"),
    ("requests", "requests", "{:g}"),
    ("waiting_steps_per_request", "waiting steps / request", "{:.2f}"),
    ("waiting_p90", "wait p90", "{:g}"),
    ("waiting_max", "wait max", "{:g}"),
    ("abandoned_requests", "abandoned in queue", "{:g}"),
    ("human_utilisation", "human utilisation", "{:.3f}"),
    ("successes_per_1k_steps", "successes / 1k env steps", "{:.2f}"),
    ("successes_per_expert_step", "successes / human step", "{:.4f}"),
    ("successes_per_busy_human_step", "successes / busy-human step", "{:.4f}"),
    ("success_rate", "success rate", "{:.3f}"),
    ("episodes", "episodes", "{:g}"),
    ("seconds", "wall-clock s", "{:.0f}"),
)


def table(rows: list[dict[str, Any]]) -> list[str]:
    lines = ["| " + " | ".join(title for _, title, _ in COLUMNS) + " |", "|" + "---|" * len(COLUMNS)]
    for row in rows:
        cells = []
        for key, _, form in COLUMNS:
            value = row.get(key)
            if key == "waiting_steps_per_request" and row.get("n_seeds", 1) > 1:
                cells.append(f"{value:.2f} ± {row['waiting_std']:.2f}")
            else:
                cells.append("—" if value is None or (isinstance(value, float) and np.isnan(value)) else form.format(value))
        lines.append("| " + " | ".join(cells) + " |")
    return lines


def plot(rows: list[dict[str, Any]], sweep_backend: str, limit: float, answer: float | None, output: str) -> pathlib.Path:
    figure, axes = plt.subplots(figsize=(6.4, 4.2))
    single = sorted(
        (row for row in rows if row["humans"] == 1 and row["backend"] == sweep_backend), key=lambda row: row["robots"]
    )
    if single:
        axes.errorbar(
            [row["robots_per_human"] for row in single],
            [row["waiting_steps_per_request"] for row in single],
            yerr=[row["waiting_std"] for row in single],
            fmt="o-",
            capsize=3,
            label=f"1 human, {single[0]['robots']:g}-{single[-1]['robots']:g} robots ({BACKENDS[sweep_backend]})",
        )
    big = max(row["robots"] for row in rows)
    pooled = sorted((row for row in rows if row["robots"] == big and row["backend"] == "ray"), key=lambda row: row["humans"])
    if pooled:
        axes.errorbar(
            [row["robots_per_human"] for row in pooled],
            [row["waiting_steps_per_request"] for row in pooled],
            yerr=[row["waiting_std"] for row in pooled],
            fmt="s--",
            capsize=3,
            label=f"{big} robots (RayVecEnv), 1/2/5/10 humans",
        )
        for row in pooled:
            axes.annotate(
                f"{row['humans']:g} h",
                (row["robots_per_human"], row["waiting_steps_per_request"]),
                textcoords="offset points",
                xytext=(4, -11),
                fontsize=8,
            )
    axes.axhline(limit, color="grey", linestyle=":", label=f"{limit:g} steps")
    if answer is not None:
        axes.axvline(answer, color="tab:red", linestyle=":", label=f"1 human: {answer:.1f} robots")
    axes.set_xscale("log")
    axes.set_xlabel("robots per human")
    axes.set_ylabel("waiting steps per request")
    n_seeds = max(int(row["n_seeds"]) for row in rows)
    spread = f", mean ± std over {n_seeds} seeds" if n_seeds > 1 else ""
    axes.set_title(f"RECAP requests in a fleet: waiting for a human{spread}", fontsize=10)
    axes.legend(fontsize=8)
    axes.grid(alpha=0.3)
    return save_figure(figure, output)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--env", default=ENV_ID, help="RecapReach-v0, or a Meta-World task's RecapMW-<task> (with --model)")
    parser.add_argument("--model", help="a saved RECAP model (requests); default: train one per seed here")
    parser.add_argument("--train-steps", type=int, default=20_000, help="env steps of the model trained without --model")
    parser.add_argument("--robots", type=int, default=100)
    parser.add_argument("--humans", type=int, nargs="+", default=[1, 2, 5, 10])
    parser.add_argument(
        "--sweep", type=int, nargs="*", default=[1, 2, 3, 4, 5, 6, 8, 10, 20, 50, 100], help="1-human fleet sizes"
    )
    parser.add_argument("--sweep-backend", choices=("dummy", "ray"), default="dummy")
    parser.add_argument("--backend", choices=("dummy", "ray"), default="ray", help="of the --robots fleet")
    parser.add_argument("--steps-per-robot", type=int, default=500)
    parser.add_argument("--seeds", type=int, nargs="+", default=[0])
    parser.add_argument("--envs-per-actor", type=int, default=10)
    parser.add_argument("--actor-cpus", type=float, default=0.1)
    parser.add_argument("--max-wait", type=float, default=5.0, help="the waiting per request a human's robots may reach")
    parser.add_argument("--replay-requests", action="store_true", help="time each first request by a replay")
    parser.add_argument("--output", help="append one JSON line per configuration to this file")
    parser.add_argument("--markdown", default="benchmarks/results/ray_fleet.md")
    parser.add_argument("--plot", default="docs/images/ray_fleet_waiting.png")
    args = parser.parse_args(argv)
    if args.env != ENV_ID and not (args.env.startswith("RecapMW-") and args.model):
        parser.error(f"--env {args.env}: RecapReach-v0, or RecapMW-<task> with a --model trained on it")
    th.set_num_threads(1)
    command = shlex.join(
        [pathlib.Path(sys.executable).name, *(sys.argv if argv is None else ["-m", "benchmarks.ray_fleet", *argv])]
    )

    configurations = [(args.backend, args.robots, humans) for humans in args.humans]
    configurations += [(args.sweep_backend, robots, 1) for robots in args.sweep]
    if any(backend == "ray" for backend, _, _ in configurations):
        ray = import_ray()
        ray.init(num_cpus=os.cpu_count(), include_dashboard=False, logging_level="WARNING")
    if args.output:
        pathlib.Path(args.output).parent.mkdir(parents=True, exist_ok=True)
    rows = []
    started = time.perf_counter()
    with tempfile.TemporaryDirectory() as folder:
        for seed in args.seeds:
            if args.model:
                model_path = pathlib.Path(args.model)
            else:
                train_start = time.perf_counter()
                model_path = train_model(args.train_steps, seed, pathlib.Path(folder) / f"recap_seed{seed}.zip")
                print(f"trained RECAP seed {seed}: {time.perf_counter() - train_start:.0f} s", flush=True)
            # one set of robots per (backend, size), reused by every human count (each run resets them, seeded)
            sizes = sorted({(backend, robots) for backend, robots, _ in configurations})
            for backend, robots in sizes:
                build_start = time.perf_counter()
                robots_env = make_robots(robots, seed, backend, args.envs_per_actor, args.actor_cpus, args.env)
                build_seconds = time.perf_counter() - build_start
                try:
                    for humans in sorted({h for b, r, h in configurations if (b, r) == (backend, robots)}):
                        config_start = time.perf_counter()
                        row = {"seed": seed, "backend": backend, "model": str(model_path) if args.model else "trained here"}
                        row |= {} if args.env == ENV_ID else {"env": args.env}  # the RecapReach rows before --env have none
                        row.update(measure(model_path, robots_env, humans, seed, args.steps_per_robot, args.replay_requests))
                        row["build_seconds"] = round(build_seconds, 1)
                        row["seconds"] = round(time.perf_counter() - config_start + build_seconds, 1)
                        build_seconds = 0.0  # the robots are built once per size
                        if backend == "ray":
                            row.update({f"ray_{key}": value for key, value in robots_env.unwrapped.statistics().items()})
                        report(row, args.output)
                        rows.append(row)
                finally:
                    robots_env.close()
    total_seconds = time.perf_counter() - started

    merged = mean_rows(rows)
    merged.sort(key=lambda row: (row["backend"] != args.backend or row["robots"] != args.robots, row["robots"], row["humans"]))
    answer, verdict = crossing(one_human(merged, args.sweep_backend), args.max_wait)
    if len(args.seeds) > 1:
        per_seed = [
            crossing(one_human([r for r in rows if r["seed"] == seed], args.sweep_backend), args.max_wait)[0]
            for seed in args.seeds
        ]
        verdict += "; per seed: " + ", ".join("—" if x is None else f"{x:.1f}" for x in per_seed)
    print(verdict.replace("**", ""), flush=True)
    plot_path = plot(merged, args.sweep_backend, args.max_wait, answer, args.plot)

    seeds = " ".join(str(seed) for seed in args.seeds)
    same = check_backends(rows)
    lines = [
        "# A large simulated fleet: robots per human (issue 19, item 4)",
        "",
        f"Command: `{command}`",
        "",
        f"{args.env}; RECAP ({'model ' + args.model if args.model else f'trained here, {args.train_steps} env steps'}), "
        f"`intervention='requests'`, its calibrated thresholds, no training during the measurement; "
        f"{args.steps_per_robot} env steps per robot; seed(s) {seeds}"
        f"{' (mean over seeds; waiting ± std)' if len(args.seeds) > 1 else ''}. "
        f"The {args.robots}-robot fleet runs on a {'RayVecEnv' if args.backend == 'ray' else 'DummyVecEnv'} "
        f"({args.envs_per_actor} robots per actor, {args.actor_cpus:g} CPU each) and is built once, then reset for each "
        f"human count; the 1-human sweep runs on a {'RayVecEnv' if args.sweep_backend == 'ray' else 'DummyVecEnv'}. "
        f"Total wall-clock {total_seconds:.0f} s on this machine (2 CPU cores, shared with other jobs).",
        "",
        *table(merged),
        "",
        f"**Answer:** {verdict}.",
        "",
        *([same, ""] if same else []),
        "Definitions: *waiting steps / request* is the Fleet's count (steps robots spent queued for a human, over the "
        "requests; the response delay after a human is granted is not waiting); *wait p90 / max* are over the requests "
        "(a request granted at once waits 0); *abandoned in queue*: requests whose episode ended while still queued "
        "(their wait is cut there). *Human utilisation*: the humans' busy fraction (busy from being granted until the "
        "hand-back or the episode end). *Successes / human step*: successes over the steps the expert controlled "
        "(the episode buffer's `interventions`, finished episodes); *busy-human step*: over the Fleet's busy human-steps. "
        "*Successes / 1k env steps* counts every robot step, waiting included. *Wall-clock*: loading the model, the reset "
        "and the collection; the first human count of a fleet size also pays for building its robots (Ray actors).",
        "",
        "With `--model`, every seed uses the same trained model; the seed sets the robots' starts and targets, the "
        "policy's sampling and the humans' noise.",
        "",
        f"![waiting against robots per human]({os.path.relpath(plot_path, pathlib.Path(args.markdown).parent)})",
        "",
    ]
    pathlib.Path(args.markdown).parent.mkdir(parents=True, exist_ok=True)
    pathlib.Path(args.markdown).write_text("\n".join(lines))
    print(f"wrote {args.markdown} and {plot_path}; {total_seconds:.0f} s", flush=True)


if __name__ == "__main__":
    main()
