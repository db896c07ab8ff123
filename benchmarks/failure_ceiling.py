"""
How well can any signal foresee "this episode fails from here"? A Monte Carlo ceiling (issues 16 and 42, a diagnosis).

A saved run's policy plays ``--episodes`` fresh episodes of ``--env`` as ``learn`` collects them (actions sampled at
``collection_guidance``, no human). At every ``--every``-th step the simulator's whole state is kept
(``get_simulation_state``: RecapReach-v0's arm, servos and target; a Meta-World task's MuJoCo state, layout and
task attributes). Then, from each kept state of every failed episode and of ``--successes`` successful ones drawn at
random, ``--rollouts`` copies of the env are put in that state and played on to the time limit by the same policy,
with their own sampled actions (and, on RecapReach, their own pushes). The share that fail estimates
P(fail | state, step): no predictor that knows the state and the clock can do better on these episodes. Drawing the
successful episodes at random keeps each class's scores unbiased, and an AUROC reads only those, so the ceiling's
cost follows the failures, not the episodes.

Beside the ceiling, on the same held-out states, the run's own signals as ``learn`` would score them online:
``risk`` (the value's failure-bin probability), ``novelty`` (the ensemble's disagreement, the seed's signal),
``progress`` (steps lost over the last ``progress_window`` steps by the value's steps-to-success; the lowest score
before a full window, as in the calibration), ``either`` (the higher of risk's and novelty's rank among the states:
ThriftyDAgger's "novel or risky" as one score), and two that know the clock: ``risk_time_left`` (the value's
probability that the steps to success are at least the steps left) and the step itself. Each one's AUROC for the
episode's outcome, over the first 30 steps and over every kept step.

The estimate uses a finite number of copies, and its noise lowers its AUROC: on RecapReach, 16 copies gave 0.78 and
0.90 where 64 gave 0.91 and 0.95 (seed 0).

    python -m benchmarks.failure_ceiling logs/study5/main/RECAP_both/seed_0 --episodes 1000 --rollouts 64
    python -m benchmarks.failure_ceiling RUN --env RecapMW-pick-place-v3 --episodes 100 --successes 20 --rollouts 32
    python -m benchmarks.failure_ceiling RUN --env RecapMW-pick-place-v3 --model checkpoints/model_10000_steps.zip

``--model`` picks the policy within each run folder: an early one from ``metaworld_probe.py --checkpoint-every``.
"""

from __future__ import annotations

import argparse
import json
import pathlib
from typing import Any

import gymnasium as gym
import numpy as np
import torch as th

import sb3_recap  # noqa: F401  (registers RecapReach-v0 and RecapMW-<task>)
from sb3_recap import RECAP
from sb3_recap.recap.metrics import auroc, steps_lost

EARLY_STEPS = 30
SCORES = ("ceiling", "risk", "novelty", "progress", "either", "risk_time_left", "clock")


def act(model: RECAP, observations: np.ndarray) -> np.ndarray:
    """The policy's sampled actions, as ``collect_rollouts`` draws them."""
    with th.no_grad():
        actions = model.policy(th.as_tensor(observations, dtype=th.float32)).cpu().numpy()
    return np.clip(actions, model.action_space.low, model.action_space.high)


def scores(
    model: RECAP, observation: np.ndarray, steps_left: int, steps_of_bin: np.ndarray
) -> tuple[float, float, float, float]:
    """
    One forward of the value ensemble for one observation: the risk (the members' mean failure-bin probability),
    novelty (the variance of the members' values), ``risk_time_left`` (the mean probability that the steps to
    success are at least ``steps_left``) and the members' mean value.
    """
    with th.no_grad():
        probabilities = th.softmax(model.critics(th.as_tensor(observation[None], dtype=th.float32)), dim=-1)[:, 0]
    probabilities = probabilities.cpu().numpy()  # (members, bins)
    members = probabilities @ model.critics.bin_values.cpu().numpy()
    mean = probabilities.mean(axis=0)
    return float(mean[0]), float(members.var()), float(mean[steps_of_bin >= steps_left].sum()), float(members.mean())


def failure_share(model: RECAP, state: Any, observation: np.ndarray, copies: list[gym.Env], steps_left: int) -> float:
    """The share of ``copies``, each put in the simulator ``state`` whose observation is ``observation``, that fail
    within ``steps_left`` steps."""
    for copy in copies:
        copy.set_simulation_state(state)
    observations = np.repeat(np.asarray(observation, dtype=np.float32)[None], len(copies), axis=0)
    running, failed = np.ones(len(copies), dtype=bool), np.zeros(len(copies), dtype=bool)
    for _ in range(steps_left):
        indices = np.flatnonzero(running)
        if not len(indices):
            break
        actions = act(model, observations[indices])
        for index, action in zip(indices, actions, strict=True):
            observations[index], _, terminated, _, info = copies[index].step(action)
            if terminated:
                running[index], failed[index] = False, not info["is_success"]
    failed |= running  # still running at the time limit: a time-out
    return float(failed.mean())


def make_copies(env_id: str, n_copies: int, seed: int) -> list[gym.Env]:
    """``n_copies`` bare simulators of ``env_id`` for :func:`failure_share`, each reset once with its own seed."""
    copies = []
    for index in range(n_copies):
        copy = gym.make(env_id).unwrapped
        copy.reset(seed=seed * 1000 + index + 1)  # each copy its own pushes (RecapReach)
        copies.append(copy)
    return copies


def play(model: RECAP, env: gym.Env, every: int) -> tuple[list[dict], bool]:
    """
    One episode of the policy alone: at every ``every``-th step, the simulator state, the observation and the
    run's online scores of it (progress from every step's value, as ``RECAP.steps_lost`` keeps it).
    """
    limit, window = env.spec.max_episode_steps, model.progress_window
    steps_of_bin = -model.critics.bin_values.cpu().numpy() * model.max_episode_steps
    lowest_progress = -float(model.max_episode_steps + window + 1)  # no full window yet: it cannot ask
    observation, _ = env.reset()
    kept, steps_to_success, done, step, success = [], [], False, 0, False
    while not done:
        risk, novelty, time_left, value = scores(model, observation, limit - step, steps_of_bin)
        steps_to_success.append(-value * model.max_episode_steps)
        if step % every == 0:
            progress = (
                float(steps_lost(steps_to_success[-1 - window], steps_to_success[-1], window))
                if len(steps_to_success) > window
                else lowest_progress
            )
            kept.append(
                dict(
                    step=step,
                    state=env.unwrapped.get_simulation_state(),
                    observation=observation.copy(),
                    risk=risk,
                    novelty=novelty,
                    progress=progress,
                    risk_time_left=time_left,
                )
            )
        observation, _, terminated, truncated, info = env.step(act(model, observation[None])[0])
        done, success, step = terminated or truncated, bool(info["is_success"]), step + 1
    return kept, success


def measure(
    run: pathlib.Path,
    env_id: str,
    n_episodes: int,
    n_rollouts: int,
    every: int,
    seed: int,
    n_successes: int | None = None,
    model_name: str = "model.zip",
) -> dict[str, np.ndarray]:
    """
    Per kept step of every failed episode and of ``n_successes`` successful ones drawn at random (None: all): the
    Monte Carlo failure share (NaN without copies), every score of :data:`SCORES` and whether the episode failed.
    """
    model = RECAP.load(run / model_name, device="cpu")
    if model.collection_guidance is not None:
        model.policy.guidance = model.collection_guidance
    th.manual_seed(seed)
    env = gym.make(env_id)
    env.reset(seed=seed)
    episodes = [play(model, env, every) for _ in range(n_episodes)]
    failed = [index for index, (_, success) in enumerate(episodes) if not success]
    succeeded = [index for index, (_, success) in enumerate(episodes) if success]
    if n_successes is not None and n_successes < len(succeeded):
        succeeded = sorted(np.random.default_rng(seed).choice(succeeded, n_successes, replace=False).tolist())
    copies = make_copies(env_id, n_rollouts, seed)
    limit = env.spec.max_episode_steps
    rows: dict[str, list] = {key: [] for key in ("step", "ceiling", "risk", "novelty", "progress", "risk_time_left", "fails")}
    for index in sorted(failed + succeeded):
        kept, success = episodes[index]
        for point in kept:
            share = (
                failure_share(model, point["state"], point["observation"], copies, limit - point["step"])
                if copies
                else float("nan")
            )
            rows["ceiling"].append(share)
            for key in ("step", "risk", "novelty", "progress", "risk_time_left"):
                rows[key].append(point[key])
            rows["fails"].append(not success)
    measured = {key: np.array(values) for key, values in rows.items()}
    return {
        **measured,
        "either": either(measured["risk"], measured["novelty"]),
        "clock": measured["step"].astype(np.float64),
        "episodes": np.array([len(episodes), len(failed), len(succeeded)]),
    }


def either(risk: np.ndarray, novelty: np.ndarray) -> np.ndarray:
    """Novel or risky as one score: the higher of the two scores' ranks among the states (in [0, 1])."""
    if not len(risk):
        return np.zeros(0)

    def rank(values: np.ndarray) -> np.ndarray:
        return np.argsort(np.argsort(values, kind="mergesort"), kind="mergesort") / max(len(values) - 1, 1)

    return np.maximum(rank(risk), rank(novelty))


def aurocs(rows: dict) -> dict[str, float]:
    """Each score's AUROC for "fails from here", over the first 30 steps and over every step sampled."""
    figures = {}
    for band, mask in (("early", rows["step"] < EARLY_STEPS), ("all", np.ones(len(rows["step"]), dtype=bool))):
        for score in SCORES:  # the ceiling is NaN without copies (--rollouts 0)
            values = rows[score][mask]
            figures[f"{score}_{band}"] = auroc(values, rows["fails"][mask]) if np.isfinite(values).all() else float("nan")
        figures[f"states_{band}"] = int(mask.sum())
        figures[f"failing_states_{band}"] = int(rows["fails"][mask].sum())
    return figures


def run_seed(run: pathlib.Path) -> int:
    """The run's seed: its study record's, else the one its model was built with."""
    record = run / "record.json"
    if record.exists():
        return int(json.loads(record.read_text())["seed"])
    return int(RECAP.load(run / "model.zip", device="cpu").seed)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("runs", nargs="+", type=pathlib.Path, help="run folders with a model.zip")
    parser.add_argument("--env", default="RecapReach-v0", help="the env id the runs learnt on")
    parser.add_argument("--model", default="model.zip", help="the policy, as a path within each run folder")
    parser.add_argument("--episodes", type=int, default=1000)
    parser.add_argument("--successes", type=int, help="successful episodes given the ceiling, drawn at random (all)")
    parser.add_argument("--rollouts", type=int, default=64, help="copies played on from each state (0: no ceiling)")
    parser.add_argument("--every", type=int, default=5, help="sample every N-th step of each episode")
    parser.add_argument("--seed", type=int, default=20_000, help="episode seeds: seed + the run's seed")
    parser.add_argument("--output-json", type=pathlib.Path, help="append one row per run")
    args = parser.parse_args(argv)
    for name in ("episodes", "every"):
        if getattr(args, name) <= 0:
            parser.error(f"--{name} must be a positive integer, got {getattr(args, name)}")
    for name in ("rollouts", "successes"):
        if getattr(args, name) is not None and getattr(args, name) < 0:
            parser.error(f"--{name} must be >= 0, got {getattr(args, name)}")
    names = " | ".join(SCORES)
    print(f"| run | states (failing), first 30 steps | {names} | states (failing), all | {names} |")
    print("|---|---|" + "---|" * len(SCORES) + "---|" + "---|" * len(SCORES))
    for run in args.runs:
        seed = run_seed(run)
        rows = measure(run, args.env, args.episodes, args.rollouts, args.every, args.seed + seed, args.successes, args.model)
        figures = aurocs(rows)
        cells = [f"{figures['states_early']} ({figures['failing_states_early']})"]
        cells += [f"{figures[f'{score}_early']:.3f}" for score in SCORES]
        cells += [f"{figures['states_all']} ({figures['failing_states_all']})"]
        cells += [f"{figures[f'{score}_all']:.3f}" for score in SCORES]
        print(f"| {run} | " + " | ".join(cells) + " |", flush=True)
        if args.output_json:
            n_episodes, n_failed, n_with_ceiling = rows["episodes"].tolist()
            row = {"run": str(run), "model": args.model, "env": args.env, "seed": seed, "episodes": n_episodes}
            row |= {"rollouts": args.rollouts, "every": args.every}
            row |= {"failed_episodes": n_failed, "successful_episodes_scored": n_with_ceiling, **figures}
            with args.output_json.open("a") as file:
                file.write(json.dumps(row) + "\n")


if __name__ == "__main__":
    main()
