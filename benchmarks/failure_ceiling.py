"""
How well can any signal foresee "this episode fails from here"? A Monte Carlo ceiling (issue 16, a diagnosis).

A saved run's policy plays ``--episodes`` episodes as ``learn`` collects them (actions sampled at
``collection_guidance``). At every ``--every``-th step of each, the simulator's state is copied into ``--rollouts``
fresh copies of the env (``RecapReachEnv.get_simulation_state``: joint positions and velocities, the servos, the
target), and the steps left. Each copy is played on to the time limit by the same policy, with its own pushes and
action noise. The share that fail estimates P(fail | state, step). No predictor that knows the state and the clock
can do better on these episodes. The observation holds the state (the servos' targets are set afresh from it at
every step), not the clock: the ceiling is what a trigger that also counts its steps could reach. Its AUROC for the
episode's own outcome from that step (the event "this episode fails from here", on the robot's steps) is set beside
the AUROC on the same states of the run's risk (the failure-bin probability), its novelty, and two scores that know
the clock, as the robot could: ``risk_time_left`` (the value's probability that the steps to success are at least
the steps left, ``request_signals.py``'s) and the step itself: over the first 30 steps (the issue's early bar,
0.85) and over every step sampled (its bar, 0.92).

The estimate uses a finite number of copies, and its noise lowers its AUROC: 16 copies gave 0.78 and 0.90 where 64
gave 0.91 and 0.95 (seed 0). The policy is the run's final one, on fresh episodes, not the changing policies of
training; its failures are rare (1–2% of the episodes), so ``--episodes`` must be large.

    python -m benchmarks.failure_ceiling logs/study5/main/RECAP_both/seed_0 --episodes 1000 --rollouts 64
"""

from __future__ import annotations

import argparse
import json
import pathlib

import gymnasium as gym
import numpy as np
import torch as th

import sb3_recap  # noqa: F401  (registers RecapReach-v0)
from sb3_recap import RECAP
from sb3_recap.envs.reach import RecapReachEnv
from sb3_recap.recap.metrics import auroc

EARLY_STEPS = 30
SCORES = ("ceiling", "risk", "novelty", "risk_time_left", "clock")


def copy_state(source: RecapReachEnv, target: RecapReachEnv) -> None:
    """Put ``target`` in ``source``'s simulator state (the arm, the servos, the target and the solver's warm start)."""
    target.set_simulation_state(source.get_simulation_state())


def act(model: RECAP, observations: np.ndarray) -> np.ndarray:
    """The policy's sampled actions, as ``collect_rollouts`` draws them."""
    with th.no_grad():
        actions = model.policy(th.as_tensor(observations, dtype=th.float32)).cpu().numpy()
    return np.clip(actions, model.action_space.low, model.action_space.high)


def scores(model: RECAP, observation: np.ndarray, steps_left: int, steps_of_bin: np.ndarray) -> tuple[float, float, float]:
    """
    One forward of the value ensemble for one observation: the risk (the members' mean failure-bin probability),
    novelty (the variance of the members' values) and ``risk_time_left`` (the mean probability that the steps to
    success are at least ``steps_left``).
    """
    with th.no_grad():
        probabilities = th.softmax(model.critics(th.as_tensor(observation[None], dtype=th.float32)), dim=-1)[:, 0]
    probabilities = probabilities.cpu().numpy()  # (members, bins)
    members = probabilities @ model.critics.bin_values.cpu().numpy()
    mean = probabilities.mean(axis=0)
    return float(mean[0]), float(members.var()), float(mean[steps_of_bin >= steps_left].sum())


def failure_share(model: RECAP, source: RecapReachEnv, copies: list[RecapReachEnv], steps_left: int) -> float:
    """The share of ``copies``, each started in ``source``'s state, that fail within ``steps_left`` steps."""
    for copy in copies:
        copy_state(source, copy)
    observations = np.stack([copy._get_obs() for copy in copies])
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


def measure(run: pathlib.Path, n_episodes: int, n_rollouts: int, every: int, seed: int) -> dict:
    """
    Per sampled step of every episode: the Monte Carlo failure share (NaN without copies), every score of
    :data:`SCORES` and whether the episode failed.
    """
    model = RECAP.load(run / "model.zip", device="cpu")
    if model.collection_guidance is not None:
        model.policy.guidance = model.collection_guidance
    th.manual_seed(seed)
    env = gym.make("RecapReach-v0")
    limit = env.spec.max_episode_steps
    copies = []
    for index in range(n_rollouts):
        copy = gym.make("RecapReach-v0").unwrapped
        copy.reset(seed=seed * 1000 + index + 1)  # each copy its own pushes
        copies.append(copy)
    env.reset(seed=seed)
    steps_of_bin = -model.critics.bin_values.cpu().numpy() * model.max_episode_steps
    rows = {"step": [], "ceiling": [], "risk": [], "novelty": [], "risk_time_left": [], "fails": []}
    for _ in range(n_episodes):
        observation, _ = env.reset()
        episode_rows, done, step, success = [], False, 0, False
        while not done:
            if step % every == 0:
                risk, novelty, time_left = scores(model, observation, limit - step, steps_of_bin)
                share = failure_share(model, env.unwrapped, copies, limit - step) if copies else float("nan")
                episode_rows.append((step, share, risk, novelty, time_left))
            observation, _, terminated, truncated, info = env.step(act(model, observation[None])[0])
            done, success, step = terminated or truncated, bool(info["is_success"]), step + 1
        for step_row in episode_rows:
            for key, value in zip(("step", "ceiling", "risk", "novelty", "risk_time_left"), step_row, strict=True):
                rows[key].append(value)
            rows["fails"].append(not success)
    rows = {key: np.array(values) for key, values in rows.items()}
    return {**rows, "clock": rows["step"].astype(np.float64)}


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


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("runs", nargs="+", type=pathlib.Path, help="run folders with a model.zip")
    parser.add_argument("--episodes", type=int, default=1000)
    parser.add_argument("--rollouts", type=int, default=64, help="copies played on from each state (0: no ceiling)")
    parser.add_argument("--every", type=int, default=5, help="sample every N-th step of each episode")
    parser.add_argument("--seed", type=int, default=20_000, help="episode seeds: seed + the run's seed")
    parser.add_argument("--output-json", type=pathlib.Path, help="append one row per run")
    args = parser.parse_args(argv)
    scores = " | ".join(SCORES)
    print(f"| run | states (failing), first 30 steps | {scores} | states (failing), all | {scores} |")
    print("|---|---|" + "---|" * len(SCORES) + "---|" + "---|" * len(SCORES))
    for run in args.runs:
        run_seed = int(json.loads((run / "record.json").read_text())["seed"])
        rows = measure(run, args.episodes, args.rollouts, args.every, args.seed + run_seed)
        figures = aurocs(rows)
        cells = [f"{figures['states_early']} ({figures['failing_states_early']})"]
        cells += [f"{figures[f'{score}_early']:.3f}" for score in SCORES]
        cells += [f"{figures['states_all']} ({figures['failing_states_all']})"]
        cells += [f"{figures[f'{score}_all']:.3f}" for score in SCORES]
        print(f"| {run} | " + " | ".join(cells) + " |", flush=True)
        if args.output_json:
            row = {"run": str(run), "seed": run_seed, "episodes": args.episodes, "rollouts": args.rollouts, **figures}
            with args.output_json.open("a") as file:
                file.write(json.dumps(row) + "\n")


if __name__ == "__main__":
    main()
