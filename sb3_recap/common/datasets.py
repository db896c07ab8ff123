"""
Episodes from Minari datasets (https://minari.farama.org) or saved episode files (:func:`episodes_from`), the layout
:func:`sb3_recap.datasets.to_minari` writes. Minari is an optional extra (``pip install sb3_recap[datasets]``).

Minari holds one more observation than actions per episode (the one after the last action) and one more info than
actions (the reset's first). Each step ``t``'s facts are in ``infos[...][t + 1]``, the info its action returned, and
``infos[...][0]`` holds the defaults below. What this project records and nobody else does, per step:

- ``actor``: who acted, 0 the robot, 1 the human, 2 nobody (the robot held still, waiting for the human);
- ``attention`` (a human watched), ``help_requested`` and ``help_reason`` (UTF-8 bytes), ``lapse`` (the scripted
  human's lapse, an oracle), ``distance`` (the env's oracle distance, NaN where it has none);
- ``label`` (1 positive, 0 negative, -1 discarded, -2 not labelled), ``advantage`` and ``value`` (NaN where unknown)
  and ``failure_point`` (this step is K of its failed episode), from the exporting model's value ensemble;
- ``is_success``, True at the last step of a successful episode (what RECAP needs of any dataset), and the episode's
  ``source`` (0 collected by the robot, 1 a demonstration), ``iteration`` and ``initial_distance`` (the oracle
  distance at its reset) at every step.
"""

from __future__ import annotations

import pathlib
from typing import Any

import gymnasium as gym
import numpy as np

from sb3_recap.common.buffers import SOURCE_DEMONSTRATION, SOURCES, Episode, EpisodeBuffer

ACTOR_ROBOT, ACTOR_HUMAN, ACTOR_PAUSED = 0, 1, 2
NOT_LABELLED = -2
METADATA_KEY = "sb3_recap"  # the run's description, a JSON string in the dataset's metadata
# what to_minari writes in infos[...][0], the reset's entry
RESET_INFO = {
    "actor": ACTOR_ROBOT,
    "attention": False,
    "help_requested": False,
    "help_reason": b"",
    "lapse": False,
    "distance": np.nan,
    "label": NOT_LABELLED,
    "advantage": np.nan,
    "value": np.nan,
    "failure_point": False,
}


def minari_module() -> Any:
    """Minari, or an ImportError saying how to install it."""
    try:
        import minari
    except ImportError as error:
        raise ImportError("Minari datasets need minari: pip install 'sb3_recap[datasets]'") from error
    return minari


def _info(infos: dict[str, np.ndarray], name: str, length: int, default: Any, dtype: Any) -> np.ndarray:
    """Step ``t``'s ``infos[name][t + 1]``, or ``default`` at every step where the dataset does not have it."""
    if name not in infos:
        return np.full(length, default, dtype=dtype)
    values = np.asarray(infos[name])
    if values.shape[:1] != (length + 1,):
        raise ValueError(
            f"infos[{name!r}] has {values.shape[:1]} entries, expected one per step plus the reset's ({length + 1})"
        )
    return values[1:].astype(dtype)


def episodes_from(
    dataset: Any,
    observation_space: gym.spaces.Space | None = None,
    action_space: gym.spaces.Space | None = None,
    env_id: str | None = None,
) -> EpisodeBuffer:
    """
    The episodes of a Minari dataset (an id or a ``MinariDataset``) or a saved episode file, as an
    :class:`~sb3_recap.common.buffers.EpisodeBuffer`, checked as strictly as a loaded episode file. Episodes of a
    dataset sb3_recap did not write are demonstrations by the human, every step the human's.

    :param observation_space: the learner's; a dataset of other spaces is refused, naming both.
    :param action_space: the learner's.
    :param env_id: the learner's env id; a Minari dataset recorded on another env is refused.
    :raises ValueError: naming what is wrong: other spaces, an episode without ``infos["is_success"]`` at its last
        step (RECAP's value is steps-to-success: it needs each episode's outcome), a corrupt dataset.
    """
    if isinstance(dataset, (str, pathlib.Path)) and str(dataset).endswith(".npz"):
        buffer = EpisodeBuffer.load(dataset)
        _check_sizes(buffer.observation_dim, buffer.action_dim, observation_space, action_space, str(dataset))
        return buffer
    minari = minari_module()
    name = (
        str(dataset)
        if isinstance(dataset, (str, pathlib.Path))
        else getattr(getattr(dataset, "spec", None), "dataset_id", "dataset")
    )
    try:
        loaded = minari.load_dataset(str(dataset)) if isinstance(dataset, (str, pathlib.Path)) else dataset
        _check_spaces(loaded, observation_space, action_space, name)
        recorded_on = getattr(getattr(loaded.spec, "env_spec", None), "id", None)
        if env_id is not None and recorded_on is not None and recorded_on != env_id:
            raise ValueError(f"Minari dataset {name!r} was recorded on {recorded_on}, the learner's env is {env_id}")
        buffer = EpisodeBuffer(int(np.prod(loaded.observation_space.shape)), int(np.prod(loaded.action_space.shape)))
        for episode in loaded.iterate_episodes():
            buffer.add(_episode(episode, name))
    except (OSError, KeyError) as error:  # h5py and pyarrow raise these on a damaged file
        raise ValueError(f"Minari dataset {name!r} cannot be read ({type(error).__name__}: {error})") from error
    if buffer.n_episodes == 0:
        raise ValueError(f"Minari dataset {name!r} holds no episodes")
    return buffer


def _check_sizes(observation_dim: int, action_dim: int, observation_space: Any, action_space: Any, name: str) -> None:
    wanted = (
        None if observation_space is None else int(np.prod(observation_space.shape)),
        None if action_space is None else int(np.prod(action_space.shape)),
    )
    if wanted[0] not in (None, observation_dim) or wanted[1] not in (None, action_dim):
        raise ValueError(
            f"{name}: its episodes have observations of size {observation_dim} and actions of size {action_dim}, "
            f"the learner's env {wanted[0]} and {wanted[1]}"
        )


def _check_spaces(loaded: Any, observation_space: Any, action_space: Any, name: str) -> None:
    for what, theirs, ours in (
        ("observation", loaded.observation_space, observation_space),
        ("action", loaded.action_space, action_space),
    ):
        if not isinstance(theirs, gym.spaces.Box) or len(theirs.shape) != 1:
            raise ValueError(f"Minari dataset {name!r} has a {what} space {theirs}; sb3_recap takes flat Box spaces")
        if ours is not None and (
            theirs.shape != ours.shape or not np.allclose(theirs.low, ours.low) or not np.allclose(theirs.high, ours.high)
        ):
            raise ValueError(f"Minari dataset {name!r} has the {what} space {theirs}, the learner's env has {ours}")


def _episode(episode: Any, name: str) -> Episode:
    actions = np.asarray(episode.actions, dtype=np.float32)
    length = len(actions)
    observations = np.asarray(episode.observations)
    if observations.shape[:1] != (length + 1,):
        raise ValueError(
            f"Minari dataset {name!r}, episode {episode.id}: {observations.shape[0]} observations for {length} actions, "
            "expected one more (the one after the last action)"
        )
    infos = episode.infos or {}
    if "is_success" not in infos:
        raise ValueError(
            f"Minari dataset {name!r}, episode {episode.id}, has no infos['is_success']: RECAP's value is steps-to-success "
            "and needs each episode's outcome, True in infos['is_success'] at the last step of a successful episode"
        )
    if np.asarray(infos["is_success"]).dtype != bool:  # a float 0.3 or a string would read as True
        raise ValueError(
            f"Minari dataset {name!r}, episode {episode.id}: infos['is_success'] is {np.asarray(infos['is_success']).dtype}, "
            "expected bool"
        )
    success = _info(infos, "is_success", length, False, bool)[-1]
    actor = _info(infos, "actor", length, ACTOR_HUMAN, np.int8)
    help_requested = _info(infos, "help_requested", length, False, bool)
    reasons = _info(infos, "help_reason", length, b"", np.bytes_)[help_requested]
    source = _info(infos, "source", length, SOURCE_DEMONSTRATION, np.int64)
    if not np.isin(source, SOURCES).all():
        raise ValueError(f"Minari dataset {name!r}, episode {episode.id}: infos['source'] holds {source}, expected {SOURCES}")
    return Episode(
        observations=observations[:-1].astype(np.float32),
        actions=actions,
        rewards=np.asarray(episode.rewards, dtype=np.float64),
        interventions=actor == ACTOR_HUMAN,
        attention=_info(infos, "attention", length, True, bool),
        help_requested=help_requested,
        paused=actor == ACTOR_PAUSED,
        distances=_info(infos, "distance", length, np.nan, np.float64),
        lapses=_info(infos, "lapse", length, False, bool),
        success=bool(success),
        truncated=bool(np.asarray(episode.truncations)[-1]),
        source=int(source[0]),
        iteration=int(_info(infos, "iteration", length, 0, np.int64)[0]),
        initial_distance=float(_info(infos, "initial_distance", length, np.nan, np.float64)[0]),
        final_observation=observations[-1].astype(np.float32),
        help_reasons=np.char.decode(reasons.astype(np.bytes_), "utf-8").astype(np.str_),
    )
