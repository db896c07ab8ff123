"""EpisodeBuffer: every collected episode, whole and append-only, saved as ``.npz`` without pickle."""

from __future__ import annotations

import contextlib
import pathlib
import signal
import threading
import zipfile
from collections.abc import Iterator
from dataclasses import dataclass
from typing import Any

import numpy as np

from sb3_recap.files import atomic_path

FORMAT_NAME = "sb3_recap.EpisodeBuffer"
FORMAT_VERSION = 2  # 2 added the per-step "paused" flag; version 1 files read with paused all False
READABLE_VERSIONS = (1, 2)

STEP_FIELDS = ("observations", "actions", "rewards", "interventions", "attention", "help_requested", "paused", "distances")
EPISODE_FIELDS = (
    "episode_starts",
    "episode_lengths",
    "successes",
    "truncations",
    "sources",
    "iterations",
    "initial_distances",
)
# Where an episode came from: collected by the robot (with any corrections) or a full demonstration.
SOURCE_ROLLOUT = 0
SOURCE_DEMONSTRATION = 1


@dataclass
class Episode:
    """One finished episode. ``actions`` are the actions actually executed (the expert's where it acted)."""

    observations: np.ndarray
    actions: np.ndarray
    rewards: np.ndarray
    interventions: np.ndarray
    attention: np.ndarray
    help_requested: np.ndarray
    distances: np.ndarray
    success: bool
    truncated: bool
    source: int = SOURCE_ROLLOUT
    iteration: int = 0
    initial_distance: float = float("nan")
    paused: np.ndarray | None = None  # the robot held still waiting for a human; all False when None

    def __post_init__(self) -> None:
        if self.paused is None:
            self.paused = np.zeros(len(self.actions), dtype=bool)

    def __len__(self) -> int:
        return len(self.actions)


@contextlib.contextmanager
def signals_deferred() -> Iterator[None]:
    """
    Hold SIGINT and SIGTERM back (main thread) while the block runs; one that arrived is delivered right after.

    Python handlers, not a signal mask: a process-directed signal may be delivered to any thread that does not block
    it (torch's workers), so a mask on the main thread alone does not hold it back, and a mask left set by an
    interrupt at the wrong moment would hold it back for good.
    """
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    arrived: list[int] = []

    def hold(number: int, _frame: Any) -> None:
        arrived.append(number)

    previous = {number: signal.signal(number, hold) for number in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield
    finally:
        for number, handler in previous.items():
            signal.signal(number, signal.SIG_DFL if handler is None else handler)  # None: a handler set outside Python
        for number in dict.fromkeys(arrived):
            signal.raise_signal(number)


class EpisodeBuffer:
    """
    Whole episodes, append-only. Labels are not stored: they are derived from these facts each iteration.

    Per step: observation, executed action, env reward, whether the expert acted (``interventions``), whether a
    human attended (``attention``), whether the robot asked for help or held still waiting for a human
    (``help_requested``, ``paused``), and the oracle ``distances`` after the step
    (NaN where the env gives none; metrics only, never a feature). Per episode: start, length, success, truncation,
    source, iteration, and the oracle distance at reset.

    :param observation_dim: size of a (flat) observation.
    :param action_dim: size of an action.
    """

    def __init__(self, observation_dim: int, action_dim: int):
        self.observation_dim = int(observation_dim)
        self.action_dim = int(action_dim)
        self._steps: dict[str, list[np.ndarray]] = {name: [] for name in STEP_FIELDS}
        self._episodes: dict[str, list] = {name: [] for name in EPISODE_FIELDS}
        self._n_steps = 0
        self._cache: dict[str, np.ndarray] = {}

    # -- filling ----------------------------------------------------------------------------------------------

    def add(self, episode: Episode) -> None:
        """
        Append one finished episode (checked for shapes and finite values). Ctrl-C or SIGTERM arriving while it is
        appended takes effect once it is in: the buffer never holds part of an episode.
        """
        length = len(episode)
        if length == 0:
            raise ValueError("cannot store an episode with no steps")
        expected = {
            "observations": (length, self.observation_dim),
            "actions": (length, self.action_dim),
            **dict.fromkeys(STEP_FIELDS[2:], (length,)),
        }
        for name, shape in expected.items():
            value = np.asarray(getattr(episode, name))
            if value.shape != shape:
                raise ValueError(f"episode field {name!r} has shape {value.shape}, expected {shape}")
        for name in ("observations", "actions", "rewards"):
            if not np.all(np.isfinite(getattr(episode, name))):
                raise ValueError(f"episode field {name!r} contains NaN or inf; refusing to store it")
        dtypes = {"interventions": bool, "attention": bool, "help_requested": bool, "paused": bool}
        dtypes.update(observations=np.float32, actions=np.float32)
        steps = {name: np.asarray(getattr(episode, name), dtype=dtypes.get(name, np.float64)) for name in STEP_FIELDS}
        with signals_deferred():
            self._append(steps, episode, length)

    def _append(self, steps: dict[str, np.ndarray], episode: Episode, length: int) -> None:
        for name in STEP_FIELDS:
            self._steps[name].append(steps[name])
        self._episodes["episode_starts"].append(self._n_steps)
        self._episodes["episode_lengths"].append(length)
        self._episodes["successes"].append(bool(episode.success))
        self._episodes["truncations"].append(bool(episode.truncated))
        self._episodes["sources"].append(int(episode.source))
        self._episodes["iterations"].append(int(episode.iteration))
        self._episodes["initial_distances"].append(float(episode.initial_distance))
        self._n_steps += length
        self._cache.clear()

    # -- reading ----------------------------------------------------------------------------------------------

    @property
    def n_episodes(self) -> int:
        return len(self._episodes["episode_lengths"])

    @property
    def n_steps(self) -> int:
        return self._n_steps

    def __len__(self) -> int:
        return self.n_episodes

    def __getattr__(self, name: str) -> np.ndarray:
        # Concatenated per-step and per-episode arrays, built once per change: buffer.observations, buffer.successes...
        if name in STEP_FIELDS or name in EPISODE_FIELDS:
            cache = self.__dict__["_cache"]
            if name not in cache:
                cache[name] = self._concatenate(name)
                if name in STEP_FIELDS and cache[name].size:
                    # keep one copy, not the parts and their concatenation: memory stays at the stored steps' size
                    self.__dict__["_steps"][name] = [cache[name]]
            return cache[name]
        raise AttributeError(f"{type(self).__name__!r} object has no attribute {name!r}")

    def _concatenate(self, name: str) -> np.ndarray:
        if name in STEP_FIELDS:
            parts = self._steps[name]
            if parts:
                return np.concatenate(parts)
            width = {"observations": (self.observation_dim,), "actions": (self.action_dim,)}.get(name, ())
            dtype = bool if name in ("interventions", "attention", "help_requested", "paused") else np.float64
            return np.zeros((0, *width), dtype=np.float32 if width else dtype)
        dtype = {"successes": bool, "truncations": bool, "initial_distances": np.float64}.get(name, np.int64)
        return np.asarray(self._episodes[name], dtype=dtype)

    def episode(self, index: int) -> Episode:
        """The ``index``-th stored episode."""
        start, length = int(self.episode_starts[index]), int(self.episode_lengths[index])
        steps = {name: getattr(self, name)[start : start + length] for name in STEP_FIELDS}
        return Episode(
            **steps,
            success=bool(self.successes[index]),
            truncated=bool(self.truncations[index]),
            source=int(self.sources[index]),
            iteration=int(self.iterations[index]),
            initial_distance=float(self.initial_distances[index]),
        )

    def subset(self, episodes: np.ndarray) -> EpisodeBuffer:
        """
        A new buffer holding copies of the given episodes, in the order given.

        :param episodes: indices of stored episodes.
        """
        episodes = np.asarray(episodes, dtype=np.int64)
        if episodes.ndim != 1 or np.any((episodes < 0) | (episodes >= self.n_episodes)):
            raise IndexError(f"episode indices must be a flat array in [0, {self.n_episodes}), got {episodes!r}")
        starts, lengths = self.episode_starts[episodes], self.episode_lengths[episodes]
        # every step of the chosen episodes, episode after episode
        steps = np.repeat(starts - np.cumsum(lengths) + lengths, lengths) + np.arange(int(lengths.sum()))
        subset = type(self)(self.observation_dim, self.action_dim)
        if len(steps):
            subset._steps = {name: [getattr(self, name)[steps]] for name in STEP_FIELDS}
        subset._episodes = {name: list(getattr(self, name)[episodes]) for name in EPISODE_FIELDS}
        subset._episodes["episode_starts"] = list(np.cumsum(lengths) - lengths)
        subset._n_steps = int(lengths.sum())
        return subset

    def episode_index(self) -> np.ndarray:
        """For every step, the index of its episode."""
        return np.repeat(np.arange(self.n_episodes), self.episode_lengths)

    def nbytes(self) -> int:
        """Memory held by the stored steps and episodes."""
        return sum(array.nbytes for parts in self._steps.values() for array in parts) + 8 * len(EPISODE_FIELDS) * len(self)

    # -- files ------------------------------------------------------------------------------------------------

    def save(self, path: str | pathlib.Path) -> pathlib.Path:
        """
        Write the buffer as ``.npz`` (no pickle), atomically: a temporary file in the same folder, flushed to disk,
        then renamed over ``path``, so a crash never leaves a truncated file in place of a good one.

        :param path: file path; ``.npz`` is appended if missing.
        :return: the path written.
        """
        path = pathlib.Path(path)
        if path.suffix != ".npz":
            path = path.with_name(path.name + ".npz")
        arrays = {name: getattr(self, name) for name in STEP_FIELDS + EPISODE_FIELDS}
        arrays["format"] = np.array(FORMAT_NAME)
        arrays["version"] = np.array(FORMAT_VERSION)
        arrays["dims"] = np.array([self.observation_dim, self.action_dim])
        with atomic_path(path) as temporary, open(temporary, "wb") as file:
            np.savez(file, **arrays)  # to a file object: given a name, np.savez would append ".npz" to it
        return path

    @classmethod
    def load(cls, path: str | pathlib.Path) -> EpisodeBuffer:
        """
        Read a buffer written by :meth:`save` (``allow_pickle=False``).

        :raises ValueError: naming the file, when it is not a readable sb3_recap episode buffer of this version.
        """
        path = pathlib.Path(path)
        if not path.exists() and path.with_name(path.name + ".npz").exists():
            path = path.with_name(path.name + ".npz")
        try:
            archive = np.load(path, allow_pickle=False)
        except FileNotFoundError:
            raise
        except (OSError, ValueError, zipfile.BadZipFile, EOFError) as error:
            raise ValueError(f"{path} is not a readable .npz episode buffer ({error})") from error
        if not isinstance(archive, np.lib.npyio.NpzFile):
            raise ValueError(f"{path} holds a single array, not an .npz episode buffer")
        try:
            with archive:
                contents = {name: archive[name] for name in archive.files}
        except (OSError, ValueError, zipfile.BadZipFile, EOFError) as error:
            raise ValueError(f"{path} is not a readable .npz episode buffer ({error})") from error
        if str(contents.get("format", "")) != FORMAT_NAME:
            raise ValueError(f"{path} is not an sb3_recap episode buffer (expected format {FORMAT_NAME!r})")
        if "version" not in contents:
            raise ValueError(f"{path} lacks the fields ['version'] of an episode buffer")
        version = int(contents["version"])
        if version not in READABLE_VERSIONS:
            raise ValueError(f"{path} has episode-buffer version {version}; this sb3_recap reads versions {READABLE_VERSIONS}")
        if version == 1 and "actions" in contents:
            contents["paused"] = np.zeros(len(contents["actions"]), dtype=bool)
        missing = [name for name in STEP_FIELDS + EPISODE_FIELDS + ("dims",) if name not in contents]
        if missing:
            raise ValueError(f"{path} lacks the fields {missing} of an episode buffer")
        buffer = cls(*(int(x) for x in contents["dims"]))
        lengths = contents["episode_lengths"]
        if lengths.sum() != len(contents["actions"]) or np.any(lengths < 1):
            n_steps = len(contents["actions"])
            raise ValueError(f"{path} is inconsistent: episode lengths sum to {lengths.sum()}, but it holds {n_steps} steps")
        for start, length, success, truncated, source, iteration, initial_distance in zip(
            contents["episode_starts"], lengths, *(contents[name] for name in EPISODE_FIELDS[2:]), strict=True
        ):
            steps = {name: contents[name][start : start + length] for name in STEP_FIELDS}
            buffer.add(
                Episode(
                    **steps,
                    success=success,
                    truncated=truncated,
                    source=source,
                    iteration=iteration,
                    initial_distance=initial_distance,
                )
            )
        return buffer
