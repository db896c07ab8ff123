"""
Episodes as Minari datasets (https://minari.farama.org): every collected episode out (:func:`to_minari`),
demonstrations in (:func:`episodes_from`, and ``demonstrations=`` of RECAP, HG-DAgger and SACfD). The layout of
each step's ``infos`` is :mod:`sb3_recap.common.datasets`'. From a saved run (a folder with ``model.zip`` and
``episodes.npz``, as metaworld_probe.py's ``--save`` or the zoo's ``--save-replay-buffer`` leave it):

    python -m sb3_recap.datasets export RUN_DIR DATASET_ID --env ENV_ID [--algo recap]
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import pathlib
import subprocess
from typing import Any

import gymnasium as gym
import numpy as np

from sb3_recap.common.buffers import EpisodeBuffer
from sb3_recap.common.datasets import (
    ACTOR_HUMAN,
    ACTOR_PAUSED,
    ACTOR_ROBOT,
    METADATA_KEY,
    NOT_LABELLED,
    RESET_INFO,
    episodes_from,
    minari_module,
)
from sb3_recap.recap import labeling

__all__ = ["episodes_from", "to_minari"]
ALGORITHMS = {"recap": "RECAP", "hg_dagger": "HGDAgger"}  # the ones that keep an episode buffer


def _source_commit() -> str:
    """The checkout's git commit where sb3_recap runs from one, else its version."""
    from sb3_recap import __version__  # noqa: PLC0415  (the package root imports this module's neighbours)

    try:
        found = subprocess.run(
            ["git", "rev-parse", "HEAD"], cwd=pathlib.Path(__file__).parent, capture_output=True, text=True, check=True
        )
    except (OSError, subprocess.CalledProcessError):
        return __version__
    return found.stdout.strip()


def _step_facts(model: Any, buffer: EpisodeBuffer) -> dict[str, np.ndarray]:
    """Labels, advantages, values and failure points of every step, from ``model``'s value ensemble where it has one."""
    n = buffer.n_steps
    facts = {
        "label": np.full(n, NOT_LABELLED, dtype=np.int8),
        "advantage": np.full(n, np.nan, dtype=np.float32),
        "value": np.full(n, np.nan, dtype=np.float32),
        "failure_point": np.zeros(n, dtype=bool),
    }
    critics = getattr(model, "critics", None)
    if critics is None or not callable(getattr(model, "compute_labels", None)):
        return facts
    values = critics.values(buffer.observations)[0]
    advantages, labels, _ = model.compute_labels(values, model.value_targets(buffer), buffer)
    k = labeling.failure_points(values, buffer.episode_starts, buffer.episode_lengths, model.failure_point_smoothing)
    failed = ~buffer.successes
    facts["failure_point"][(buffer.episode_starts + k)[failed]] = True
    facts.update(label=labels.astype(np.int8), advantage=advantages.astype(np.float32), value=values.astype(np.float32))
    return facts


def _describe_human(expert: Any) -> dict[str, Any]:
    """The expert's class and its plain settings (noise, lapse rate...), what a reader of the dataset can use."""
    settings = {name: value for name, value in vars(expert).items() if isinstance(value, (bool, int, float, str))}
    return {"class": f"{type(expert).__module__}.{type(expert).__qualname__}", **settings}


def _run_description(model: Any) -> dict[str, Any]:
    if model is None:
        return {"algorithm": None, "sb3_recap": _source_commit()}
    expert = getattr(model, "expert", None)
    return {
        "algorithm": type(model).__name__,
        "seed": getattr(model, "seed", None),
        "num_timesteps": int(getattr(model, "num_timesteps", 0)),
        "intervention": getattr(model, "intervention", None),
        "human": None if expert is None else _describe_human(expert),
        "sb3_recap": _source_commit(),
    }


def _buffer_of(source: Any) -> tuple[EpisodeBuffer, Any]:
    if isinstance(source, (str, pathlib.Path)):
        return EpisodeBuffer.load(source), None
    if isinstance(source, EpisodeBuffer):
        return source, None
    buffer = getattr(source, "episode_buffer", None)
    if not isinstance(buffer, EpisodeBuffer):
        raise TypeError(f"to_minari takes a model, an EpisodeBuffer or an episode file, got {type(source).__name__}")
    return buffer, source


def _env_of(env: str | gym.Env | None, model: Any) -> gym.Env:
    if env is None:
        vec_env = getattr(model, "env", None)
        spec = vec_env.get_attr("spec", indices=[0])[0] if vec_env is not None else None
        if spec is None:
            raise ValueError("to_minari needs the env the episodes came from: pass env=<env id>")
        # the env as registered: the human's wrapper around it is the run's, not the task's
        env = dataclasses.replace(spec, additional_wrappers=())
    return gym.make(env) if isinstance(env, (str, gym.envs.registration.EnvSpec)) else env


def to_minari(
    source: Any,
    dataset_id: str,
    env: str | gym.Env | None = None,
    description: str | None = None,
    author: str | None = None,
    author_email: str | None = None,
    code_permalink: str | None = None,
    data_format: str | None = None,
) -> Any:
    """
    Write every episode of ``source`` as a Minari dataset, with what sb3_recap knows of each step in its ``infos``
    (:mod:`sb3_recap.common.datasets`) and a description of the run (algorithm, seed, commit, human) in its metadata.

    :param source: a model (its episode buffer, labelled by its value ensemble where it has one), an
        :class:`~sb3_recap.common.buffers.EpisodeBuffer`, or the path of a saved episode file.
    :param dataset_id: Minari's ``[namespace/]name-v<version>``.
    :param env: the env id (or env) the episodes came from; default: the model's env.
    :param description: the dataset's description; default: the run's, as JSON.
    :param author: Minari's metadata.
    :param author_email: Minari's metadata.
    :param code_permalink: Minari's metadata.
    :param data_format: Minari's storage format (``"hdf5"``, ``"arrow"``); default: Minari's.
    :return: the new ``minari.MinariDataset``.
    """
    minari = minari_module()
    from minari.data_collector import EpisodeBuffer as MinariEpisode  # noqa: PLC0415  (an optional extra)

    buffer, model = _buffer_of(source)
    if buffer.n_episodes == 0:
        raise ValueError("to_minari: the buffer holds no episodes, and a Minari dataset needs at least one")
    unknown = np.isnan(buffer.final_observations).any(axis=1)
    if unknown.any():
        raise ValueError(
            f"to_minari: {int(unknown.sum())} of {buffer.n_episodes} episodes lack the observation after their last "
            "action (saved before episode-buffer version 4), and a Minari episode needs it"
        )
    made = _env_of(env, model)
    observation_space, action_space = made.observation_space, made.action_space
    if observation_space.shape != (buffer.observation_dim,) or action_space.shape != (buffer.action_dim,):
        raise ValueError(
            f"to_minari: the episodes have observations of size {buffer.observation_dim} and actions of size "
            f"{buffer.action_dim}; env {made.spec.id if made.spec else made} has {observation_space.shape} and "
            f"{action_space.shape}"
        )

    reasons = np.full(buffer.n_steps, "", dtype=buffer.help_reasons.dtype if buffer.help_reasons.size else "<U1")
    reasons[buffer.help_requested] = buffer.help_reasons
    step_infos = {
        "actor": np.select([buffer.interventions, buffer.paused], [ACTOR_HUMAN, ACTOR_PAUSED], ACTOR_ROBOT).astype(np.int8),
        "attention": buffer.attention,
        "help_requested": buffer.help_requested,
        "help_reason": np.char.encode(reasons, "utf-8"),
        "lapse": buffer.lapses,
        "distance": buffer.distances,
        **_step_facts(model, buffer),
    }
    episodes = []
    for index, (start, length) in enumerate(zip(buffer.episode_starts, buffer.episode_lengths, strict=True)):
        steps = slice(int(start), int(start + length))
        infos = {
            name: np.concatenate([np.array([RESET_INFO[name]], dtype=array.dtype), array[steps]])
            for name, array in step_infos.items()
        }
        infos["is_success"] = np.r_[np.zeros(length, dtype=bool), bool(buffer.successes[index])]
        infos["source"] = np.full(length + 1, buffer.sources[index], dtype=np.int8)
        infos["iteration"] = np.full(length + 1, buffer.iterations[index], dtype=np.int64)
        infos["initial_distance"] = np.full(length + 1, buffer.initial_distances[index], dtype=np.float64)
        truncated = bool(buffer.truncations[index])
        last = np.r_[np.zeros(length - 1, dtype=bool), True]
        episodes.append(
            MinariEpisode(
                id=index,
                observations=np.concatenate([buffer.observations[steps], buffer.final_observations[index][None]]).astype(
                    observation_space.dtype
                ),
                actions=buffer.actions[steps].astype(action_space.dtype),
                rewards=buffer.rewards[steps],
                terminations=last & (not truncated),
                truncations=last & truncated,
                infos=infos,
            )
        )
    run = _run_description(model)
    dataset = minari.create_dataset_from_buffers(
        dataset_id,
        episodes,
        env=made.spec,
        observation_space=observation_space,
        action_space=action_space,
        algorithm_name=run["algorithm"] or "sb3_recap",
        author=author,
        author_email=author_email,
        code_permalink=code_permalink,
        description=description or f"sb3_recap episodes: {json.dumps(run)}",
        data_format=data_format,
    )
    dataset.storage.update_metadata({METADATA_KEY: json.dumps(run)})
    if made is not env:  # made here only to read its spaces and spec
        made.close()
    return dataset


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(prog="python -m sb3_recap.datasets", description=__doc__)
    commands = parser.add_subparsers(dest="command", required=True)
    export = commands.add_parser("export", help="a saved run's episodes as a Minari dataset")
    export.add_argument("run", help="a folder with model.zip and episodes.npz (or an episode file)")
    export.add_argument("dataset_id", help="Minari's [namespace/]name-v<version>")
    export.add_argument("--env", required=True, help="the env id the run's episodes came from")
    export.add_argument("--algo", choices=sorted(ALGORITHMS), default="recap", help="the saved model's algorithm")
    export.add_argument("--description")
    args = parser.parse_args(argv)
    run = pathlib.Path(args.run)
    source: Any = run
    if run.is_dir():
        import sb3_recap  # noqa: PLC0415  (the algorithms, only for a saved run)

        source = getattr(sb3_recap, ALGORITHMS[args.algo]).load(run / "model.zip", device="cpu")
        source.load_episode_buffer(run / "episodes.npz")
    dataset = to_minari(source, args.dataset_id, env=args.env, description=args.description)
    print(f"wrote {args.dataset_id}: {dataset.total_episodes} episodes, {dataset.total_steps} steps")


if __name__ == "__main__":
    main()
