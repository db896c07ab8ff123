"""
Saving and loading: what a saved model's zip must hold before SB3 unpickles it, read from its JSON part alone, and
the episode file's name beside it (pure functions of the files), and :class:`EpisodeFiles`, the save and load of
:class:`~sb3_recap.common.episodic.EpisodicAlgorithm` built on them.
"""

from __future__ import annotations

import inspect
import json
import pathlib
import warnings
import zipfile
from collections.abc import Iterable
from typing import Any, TypeVar

import numpy as np
import torch as th
from stable_baselines3.common.base_class import maybe_make_env
from stable_baselines3.common.type_aliases import GymEnv

from sb3_recap.common.buffers import SOURCE_DEMONSTRATION, EpisodeBuffer
from sb3_recap.common.files import save_atomically

SelfEpisodeFiles = TypeVar("SelfEpisodeFiles", bound="EpisodeFiles")

# constructor arguments a zip does not hold under their own name: objects passed again at load, and SB3's renamed one
UNSAVED_ARGUMENTS = ("self", "policy", "env", "expert", "demonstrations", "device", "_init_setup_model", "stats_window_size")


def saved_arguments(algorithm: type[Any]) -> dict[str, Any]:
    """
    The constructor's settings as a zip holds them, each with its default: its keywords, with each group of
    ``argument_groups`` (``critic_kwargs``, ...) replaced by the group's keys, the attributes a model saves.
    """
    groups: dict[str, dict[str, Any]] = getattr(algorithm, "argument_groups", {})
    parameters = inspect.signature(algorithm.__init__).parameters
    arguments = {key: parameter.default for key, parameter in parameters.items() if key not in groups}
    for keys in groups.values():
        arguments.update(keys)
    return arguments


def check_saved_model(path: pathlib.Path, algorithm: type[Any], given: Iterable[str]) -> set[str]:
    """
    Read the zip's JSON part (no unpickling); say what is wrong if it is not a whole ``algorithm`` model (its parts
    and SB3's keys), and warn, naming the defaults used, for each constructor argument it lacks: those ``given`` to
    load() and those added since models were first saved excepted. Returns the saved keys.
    """
    name = algorithm.__name__
    try:
        with zipfile.ZipFile(path) as archive:
            data = json.loads(archive.read("data"))
            names = set(archive.namelist())
    except (zipfile.BadZipFile, KeyError, ValueError, OSError) as error:
        raise ValueError(f"{path} is not a whole saved model (expected a zip written by {name}.save): {error}") from error
    if not isinstance(data, dict):
        raise ValueError(f"{path} is not a saved {name} model: its 'data' is a JSON {type(data).__name__}, expected an object")
    if not set(algorithm.saved_parts) <= names:
        policy_class = data.get("policy_class")
        saved_by = policy_class.get("__module__", "?") if isinstance(policy_class, dict) else "an unknown library"
        raise ValueError(
            f"{path} is not a {name} model: it has no {sorted(set(algorithm.saved_parts) - names)} "
            f"(its policy comes from {saved_by}); load it with its own algorithm"
        )
    missing = [key for key in ("policy_class", "observation_space", "action_space") if key not in data]
    if missing:
        raise ValueError(f"{path} is not a whole saved {name} model: its 'data' lacks {missing}, which SB3's load needs")
    known = {*UNSAVED_ARGUMENTS, *data, *given, *algorithm.added_since_first_save}
    defaulted = {key: default for key, default in saved_arguments(algorithm).items() if key not in known}
    if defaulted:
        # SB3's save(exclude=...) leaves arguments out on purpose, so this is a warning, not an error
        warnings.warn(
            f"{path} does not hold {sorted(defaulted)}: loading it with today's defaults "
            f"{', '.join(f'{key}={value!r}' for key, value in defaulted.items())}. Pass load(path, key=value) to choose",
            stacklevel=3,
        )
    return set(data)


def npz_path(path: str | pathlib.Path) -> pathlib.Path:
    """SB3's replay-buffer name for the episode file: a ``.pkl`` path is written and read as ``.npz`` (no pickle)."""
    path = pathlib.Path(path)
    return path.with_suffix(".npz") if path.suffix == ".pkl" else path


class EpisodeFiles:
    """
    Saving and loading of :class:`~sb3_recap.common.episodic.EpisodicAlgorithm` (a mixin, before SB3's
    ``BaseAlgorithm``): SB3's save, written atomically, and its load after the checks above; the episodes in their own
    ``.npz`` file beside the zip, under SB3's replay-buffer names too.
    """

    def _excluded_save_params(self) -> list[str]:
        return [
            *super()._excluded_save_params(),
            "episode_buffer",
            "expert",
            "demonstrations",  # a dataset object need not pickle; once imported its episodes are in the episode file
            "_in_progress",
            "_rng",
            "last_labels",
            "last_values",
            "last_relabelled",
            "_human_busy",
            "_waiting_for_human",
            "_chunk_state",
        ]

    def _get_torch_save_params(self) -> tuple[list[str], list[str]]:
        return ["policy", "policy.optimizer"], []

    def save_episode_buffer(self, path: str | pathlib.Path) -> pathlib.Path:
        """Save every collected episode as ``.npz`` (no pickle, atomic write)."""
        assert self.episode_buffer is not None
        return self.episode_buffer.save(path)

    def load_episode_buffer(self, path: str | pathlib.Path) -> None:
        """Replace the episode buffer with one saved by :meth:`save_episode_buffer`."""
        buffer = EpisodeBuffer.load(path)
        expected = (int(np.prod(self.observation_space.shape)), int(np.prod(self.action_space.shape)))
        if (buffer.observation_dim, buffer.action_dim) != expected:
            raise ValueError(
                f"{path} holds episodes with observation/action sizes {(buffer.observation_dim, buffer.action_dim)}, "
                f"this model uses {expected}"
            )
        self.episode_buffer = buffer
        self.demonstrations_collected = self.demonstrations_collected or bool(np.any(buffer.sources == SOURCE_DEMONSTRATION))
        self.demonstrations_imported = True  # the file holds every episode the run had, imported ones included

    # SB3's replay-buffer names, so that CheckpointCallback(save_replay_buffer=True) and the zoo's --save-replay-buffer
    # keep the episodes too. Nothing is pickled: a ".pkl" path is written as ".npz".
    @property
    def replay_buffer(self) -> EpisodeBuffer | None:
        """The episode buffer, under SB3's name."""
        return self.episode_buffer

    def save_replay_buffer(self, path: str | pathlib.Path) -> pathlib.Path:
        """The episode buffer as ``.npz`` (SB3's name; a ``.pkl`` suffix becomes ``.npz``)."""
        return self.save_episode_buffer(npz_path(path))

    def load_replay_buffer(self, path: str | pathlib.Path, truncate_last_traj: bool = True) -> None:
        """Load an episode buffer saved by :meth:`save_replay_buffer` (a ``.pkl`` name is read as ``.npz``)."""
        self.load_episode_buffer(npz_path(path))

    def save(
        self,
        path: str | pathlib.Path | Any,
        exclude: Iterable[str] | None = None,
        include: Iterable[str] | None = None,
    ) -> None:
        """
        SB3's save, written atomically: to a temporary file in the same folder, flushed to disk, then renamed, so a
        crash while saving never leaves a truncated zip in place of a good one. File objects are written directly.
        """
        if not isinstance(path, (str, pathlib.Path)):
            super().save(path, exclude, include)
            return
        save_atomically(lambda temporary: super(EpisodeFiles, self).save(temporary, exclude, include), path)

    @classmethod
    def load(  # type: ignore[override]
        cls: type[SelfEpisodeFiles],
        path: str | pathlib.Path | Any,
        env: GymEnv | None = None,
        device: th.device | str = "auto",
        custom_objects: dict[str, Any] | None = None,
        print_system_info: bool = False,
        force_reset: bool = True,
        **kwargs: Any,
    ) -> SelfEpisodeFiles:
        """
        SB3's load, after checking that the file is there, is a whole zip and holds a model of this algorithm (a clear error
        naming the file otherwise). As with SB3, the zip's data is unpickled: load only files from a trusted source.
        """
        if isinstance(path, (str, pathlib.Path)):
            candidates = [pathlib.Path(path), pathlib.Path(f"{path}.zip")]
            found = next((candidate for candidate in candidates if candidate.is_file()), None)
            if found is None:
                raise FileNotFoundError(f"no saved {cls.__name__} model at {path} (nor {path}.zip)")
            saved = check_saved_model(found, cls, kwargs)
            path = found
        else:
            saved = None
        # The env is set after the model is whole, as set_env does it, so that it gets the human around it as it would
        # from the constructor: SB3's load would only wrap it in a DummyVecEnv.
        model = super().load(path, None, device, custom_objects, print_system_info, force_reset, **kwargs)
        for name, value in cls.added_since_first_save.items():
            if saved is not None and name not in saved and name not in kwargs:
                setattr(model, name, value)  # saved before the argument existed: not the new default
        if env is not None:
            env = model._wrap_env(model._prepare_env(maybe_make_env(env, model.verbose)), model.verbose)
            model.n_envs = env.num_envs  # as SB3's load: a saved model may go on with another number of envs
            model.set_env(env, force_reset=force_reset)
            if model.seed is not None:
                # SB3 would seed the env (and the random streams) with the run's own seed again, so that a continued
                # run replays the layouts it started with; seed + steps so far continues it on fresh ones, still seeded
                model.set_random_seed((model.seed + model.num_timesteps) % 2**32)  # numpy seeds stay below 2**32
        return model
