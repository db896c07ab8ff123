"""
One failed episode on one time axis (issue 42): the value, the failure risk, the ensemble's disagreement, the
ceiling's P(fail), the human's lapses, the robot's requests and the failure point.

A saved RECAP run with requests (``metaworld_probe.py --intervention requests --save RUN``) collects ``--episodes``
episodes of ``--env`` as ``learn`` does, its requests answered by the lapsing human (``MetaWorldExpert``, seeded by
the env's reset seed; the run's human budget is not applied, so every request is answered), with no training. Every
step keeps the simulator's state. The first failed episode that has both a request and a lapse is drawn (else the
first failed one with a request, else the first failed one; the JSON says which). On it:
- the value ensemble's mean (as steps to success), its failure-bin risk and its disagreement (the members'
  variance, the seed's signal), each step;
- the ceiling, every ``--every``-th step: the share of ``--rollouts`` copies, put in that state and played on to the
  time limit by the same policy alone, that fail (``failure_ceiling.py``'s estimate);
- the steps the human controlled, its lapses, the steps the robot asked at, and the failure point (the step the
  value calls closest to success, ``labeling.failure_points`` with the run's smoothing).

    MUJOCO_GL=egl python -m benchmarks.failure_episode RUN --env RecapMW-pick-place-v3 \\
        --output docs/images/metaworld_failure_episode.png --output-json benchmarks/results/metaworld_failure_episode.json
"""

from __future__ import annotations

import argparse
import json
import pathlib
from typing import Any

import gymnasium as gym
import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import torch as th  # noqa: E402
from stable_baselines3.common.callbacks import BaseCallback  # noqa: E402
from stable_baselines3.common.env_util import make_vec_env  # noqa: E402

import sb3_recap  # noqa: E402, F401  (registers RecapMW-<task>)
from benchmarks.failure_ceiling import failure_share, make_copies, run_seed, scores  # noqa: E402
from benchmarks.ray_fleet import human_of, load_asking  # noqa: E402
from sb3_recap import RECAP  # noqa: E402
from sb3_recap.common.utils import episode_success  # noqa: E402
from sb3_recap.common.wrappers import InterventionWrapper  # noqa: E402
from sb3_recap.plots import save_figure  # noqa: E402
from sb3_recap.recap.labeling import failure_points  # noqa: E402

FLAGS = ("intervention", "lapse", "help_requested")


class EpisodeRecorder(BaseCallback):
    """
    Each episode of a one-env collection: per step the wrapper's snapshot (simulator state and observation) and the
    step's flags; stops the collection once ``n_episodes`` have ended.
    """

    def __init__(self, n_episodes: int):
        super().__init__()
        self.n_episodes = n_episodes
        self.episodes: list[dict[str, Any]] = []
        self._current: dict[str, list] = {}

    def _start_episode(self) -> None:
        self._current = {"snapshots": [self.training_env.env_method("snapshot")[0]], **{flag: [] for flag in FLAGS}}

    def _on_training_start(self) -> None:
        self._start_episode()

    def _on_step(self) -> bool:
        if self.locals.get("demonstration", False):
            return True
        (info,), (done,) = self.locals["infos"], self.locals["dones"]
        for flag in FLAGS:
            self._current[flag].append(bool(info.get(flag, False)))
        if not done:
            self._current["snapshots"].append(self.training_env.env_method("snapshot")[0])
            return True
        episode = {key: np.array(values) for key, values in self._current.items() if key != "snapshots"}
        self.episodes.append({**episode, "snapshots": self._current["snapshots"], "success": episode_success(info)})
        self._start_episode()  # the env has reset: this is the next episode's first state
        return len(self.episodes) < self.n_episodes


def collect(model_path: pathlib.Path, env_id: str, n_episodes: int, seed: int) -> tuple[RECAP, list[dict]]:
    """``n_episodes`` episodes collected by the saved model as ``learn`` collects them, its requests answered."""
    env = make_vec_env(env_id, n_envs=1, seed=seed, wrapper_class=InterventionWrapper, wrapper_kwargs=human_of(env_id))
    model = load_asking(model_path, env, seed)  # every request answered, whatever the run had left of its budget
    if model.intervention != "requests":
        raise ValueError(f"{model_path} was trained with intervention={model.intervention!r}: it needs a requests run")
    recorder = EpisodeRecorder(n_episodes)
    horizon = env.get_attr("spec")[0].max_episode_steps
    _, callback = model._setup_learn(n_episodes * horizon, recorder, reset_num_timesteps=True)
    callback.on_training_start(locals(), globals())
    model.collect_rollouts(model.env, callback, n_episodes * horizon)
    callback.on_training_end()
    return model, recorder.episodes


def pick(episodes: list[dict]) -> tuple[int, str]:
    """The first failed episode with a request and a lapse, else with a request, else any failed one."""
    for reason, wanted in (
        ("failed, asked, lapsed", lambda e: e["help_requested"].any() and e["lapse"].any()),
        ("failed, asked", lambda e: e["help_requested"].any()),
        ("failed", lambda e: True),
    ):
        for index, episode in enumerate(episodes):
            if not episode["success"] and wanted(episode):
                return index, reason
    raise SystemExit(f"none of the {len(episodes)} episodes failed: collect more (--episodes)")


def trace(model: RECAP, episode: dict, env_id: str, rollouts: int, every: int, seed: int) -> dict[str, Any]:
    """The episode's signals per step, its ceiling every ``every``-th step and its failure point."""
    if model.collection_guidance is not None:
        model.policy.guidance = model.collection_guidance
    limit = gym.spec(env_id).max_episode_steps
    steps_of_bin = -model.critics.bin_values.cpu().numpy() * model.max_episode_steps
    observations = np.array([snapshot["observation"] for snapshot in episode["snapshots"]], dtype=np.float32)
    per_step = [scores(model, observation, limit - step, steps_of_bin) for step, observation in enumerate(observations)]
    risk, novelty, _, value = (np.array(column) for column in zip(*per_step, strict=True))
    copies = make_copies(env_id, rollouts, seed)
    th.manual_seed(seed)
    ceiling_steps = np.arange(0, len(observations), every)
    ceiling = [
        failure_share(model, episode["snapshots"][step]["state"], observations[step], copies, limit - int(step))
        for step in ceiling_steps
    ]
    point = failure_points(value, np.array([0]), np.array([len(value)]), model.failure_point_smoothing)[0]
    return {
        "steps_to_success": (-value * model.max_episode_steps).tolist(),
        "risk": risk.tolist(),
        "disagreement": novelty.tolist(),
        "ceiling_steps": ceiling_steps.tolist(),
        "ceiling": ceiling,
        "failure_point": int(point),
        "human_steps": np.flatnonzero(episode["intervention"]).tolist(),
        "lapse_steps": np.flatnonzero(episode["lapse"]).tolist(),
        "request_steps": np.flatnonzero(episode["help_requested"]).tolist(),
        "length": len(value),
    }


def spans(steps: list[int]) -> list[tuple[int, int]]:
    """Runs of consecutive steps as (first, last + 1)."""
    runs: list[tuple[int, int]] = []
    for step in steps:
        if runs and step == runs[-1][1]:
            runs[-1] = (runs[-1][0], step + 1)
        else:
            runs.append((step, step + 1))
    return runs


def plot(figures: dict[str, Any], title: str, output: pathlib.Path) -> pathlib.Path:
    """Two panels on one step axis: steps to success above; risk, disagreement and the ceiling's P(fail) below."""
    figure, (upper, lower) = plt.subplots(2, 1, figsize=(8, 5.5), sharex=True)
    steps = np.arange(figures["length"])
    upper.plot(steps, figures["steps_to_success"], color="tab:blue", label="value: steps to success")
    upper.set_ylabel("steps to success")
    lower.plot(steps, figures["risk"], color="tab:red", label="value's failure risk")
    disagreement = np.asarray(figures["disagreement"])
    scaled = disagreement / disagreement.max() if disagreement.max() > 0 else disagreement
    lower.plot(steps, scaled, color="tab:purple", label="ensemble disagreement (÷ its max)")
    lower.plot(figures["ceiling_steps"], figures["ceiling"], "k.-", label="ceiling: P(fail), the policy alone from here")
    lower.set_ylabel("probability / score")
    lower.set_ylim(-0.02, 1.02)
    lower.set_xlabel("step of the episode")
    for axis in (upper, lower):
        for index, (first, last) in enumerate(spans(figures["human_steps"])):
            axis.axvspan(first, last, color="tab:green", alpha=0.15, label="human in control" if index == 0 else None)
        for index, (first, last) in enumerate(spans(figures["lapse_steps"])):
            axis.axvspan(first, last, color="tab:orange", alpha=0.45, label="the human's lapse" if index == 0 else None)
        for index, step in enumerate(figures["request_steps"]):
            axis.axvline(step, color="tab:green", linestyle="--", label="the robot asks" if index == 0 else None)
        axis.axvline(figures["failure_point"], color="black", linestyle=":", label="failure point")
    upper.legend(fontsize=7, loc="best")
    lower.legend(fontsize=7, loc="best")
    upper.set_title(title, fontsize=9)
    return save_figure(figure, output)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("run", type=pathlib.Path, help="a saved RECAP run with requests (its model.zip)")
    parser.add_argument("--env", default="RecapMW-pick-place-v3", help="the Meta-World env id the run learnt on")
    parser.add_argument("--model", default="model.zip", help="the policy, as a path within the run folder")
    parser.add_argument("--episodes", type=int, default=30, help="episodes collected to draw the failed one from")
    parser.add_argument("--rollouts", type=int, default=32, help="copies played on from each state of the ceiling")
    parser.add_argument("--every", type=int, default=2, help="the ceiling at every N-th step")
    parser.add_argument("--seed", type=int, default=30_000, help="the collection's seed: seed + the run's seed")
    parser.add_argument("--output", type=pathlib.Path, default=pathlib.Path("docs/images/metaworld_failure_episode.png"))
    parser.add_argument("--output-json", type=pathlib.Path, help="write the plotted figures here")
    args = parser.parse_args(argv)
    for name in ("episodes", "rollouts", "every"):
        if getattr(args, name) <= 0:
            parser.error(f"--{name} must be a positive integer, got {getattr(args, name)}")
    if not args.env.startswith("RecapMW-"):
        parser.error(f"--env must be a Meta-World env id, RecapMW-<task> (its human lapses), got {args.env!r}")
    seed = args.seed + run_seed(args.run)
    model, episodes = collect(args.run / args.model, args.env, args.episodes, seed)
    index, reason = pick(episodes)
    figures = trace(model, episodes[index], args.env, args.rollouts, args.every, seed)
    failed = sum(not episode["success"] for episode in episodes)
    record = {"run": str(args.run), "model": args.model, "env": args.env, "seed": seed, "episodes": len(episodes)}
    asked = sum(bool(episode["help_requested"].any()) for episode in episodes)
    record |= {"failed_episodes": failed, "episodes_with_a_request": asked, "episode": index, "drawn_as": reason}
    record |= {"rollouts": args.rollouts}
    record |= {"every": args.every, **figures}
    title = f"{args.env}, {args.run.name}: episode {index} of {len(episodes)} ({reason}), {args.rollouts} copies a state"
    print(plot(figures, title, args.output))
    if args.output_json:
        args.output_json.parent.mkdir(parents=True, exist_ok=True)
        args.output_json.write_text(json.dumps(record) + "\n")


if __name__ == "__main__":
    main()
