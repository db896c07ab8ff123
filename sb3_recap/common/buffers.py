"""EpisodeBuffer: every collected episode, whole and append-only, saved as ``.npz`` without pickle."""

from __future__ import annotations

import pathlib
import zipfile
from dataclasses import dataclass
from typing import Any

import numpy as np

from sb3_recap.common.files import atomic_path
from sb3_recap.common.utils import check_bool, check_int, signals_deferred

FORMAT_NAME = "sb3_recap.EpisodeBuffer"
FORMAT_VERSION = 4  # 2 added the per-step "paused" flag, 3 "lapses"; older files read with them all False
READABLE_VERSIONS = (1, 2, 3, 4)
# the per-step flags each version added, and the version that added them
ADDED_STEP_FLAGS = {"paused": 2, "lapses": 3}
# Version 4 added each episode's final observation (the one after its last action, which datasets such as Minari's
# hold): one row per episode, NaN where it is not known (files of older versions, episodes built without one).
FINAL_OBSERVATIONS = "final_observations"
# and each request's reason (the wrapper's info["help_reason"]): one string per step that asked, in step order
HELP_REASONS = "help_reasons"
FINAL_OBSERVATIONS_SINCE = 4

STEP_FIELDS = (
    "observations",
    "actions",
    "rewards",
    "interventions",
    "attention",
    "help_requested",
    "paused",
    "distances",
    "lapses",
)
FLAG_FIELDS = ("interventions", "attention", "help_requested", "paused", "lapses")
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
SOURCES = (SOURCE_ROLLOUT, SOURCE_DEMONSTRATION)

# The dtype kind of every field as save writes it ("f" floating point, "iu" integer, "b" bool). Flags must be bool
# arrays: a float or string flag read with bool() would turn 0.1 or "False" into True.
FIELD_KINDS = {
    "observations": "f",
    "actions": "f",
    "rewards": "f",
    "interventions": "b",
    "attention": "b",
    "help_requested": "b",
    "paused": "b",
    "distances": "f",
    "lapses": "b",
    "episode_starts": "iu",
    "episode_lengths": "iu",
    "successes": "b",
    "truncations": "b",
    "sources": "iu",
    "iterations": "iu",
    "initial_distances": "f",
    FINAL_OBSERVATIONS: "f",
    HELP_REASONS: "U",
}
KIND_NAMES = {"f": "floating point", "iu": "integer", "b": "bool", "U": "string"}


@dataclass
class Episode:
    """One finished episode. ``actions`` are the actions actually executed (the expert's where it acted)."""

    observations: np.ndarray
    actions: np.ndarray
    rewards: np.ndarray
    interventions: np.ndarray
    attention: np.ndarray
    help_requested: np.ndarray
    success: bool
    truncated: bool
    source: int = SOURCE_ROLLOUT
    iteration: int = 0
    initial_distance: float = float("nan")
    distances: np.ndarray | None = None  # a task's oracle distance after each step (an extra); all NaN when None
    paused: np.ndarray | None = None  # the robot held still waiting for a human; all False when None
    lapses: np.ndarray | None = None  # the human's action was a lapse (an oracle, never a feature); all False when None
    final_observation: np.ndarray | None = None  # the observation after the last action; NaN (unknown) when None
    help_reasons: np.ndarray | None = None  # one reason per step of help_requested; "" (unknown) each when None

    def __post_init__(self) -> None:
        if self.distances is None:
            self.distances = np.full(len(self.actions), np.nan)
        if self.paused is None:
            self.paused = np.zeros(len(self.actions), dtype=bool)
        if self.lapses is None:
            self.lapses = np.zeros(len(self.actions), dtype=bool)
        if self.final_observation is None:
            width = np.shape(self.observations)[-1] if np.ndim(self.observations) == 2 else 0
            self.final_observation = np.full(width, np.nan, dtype=np.float32)
        if self.help_reasons is None:
            self.help_reasons = np.full(int(np.count_nonzero(self.help_requested)), "", dtype=np.str_)

    def __len__(self) -> int:
        return len(self.actions)


class EpisodeBuffer:
    """
    Whole episodes, append-only. Labels are not stored: they are derived from these facts each iteration.

    Per step: observation, executed action, env reward, whether the expert acted (``interventions``), whether a
    human attended (``attention``), whether the robot asked for help or held still waiting for a human
    (``help_requested``, ``paused``), the oracle ``distances`` after the step
    (NaN where the env gives none) and whether the human's action was a lapse (``lapses``; both metrics only,
    never a feature). Per episode: start, length, success, truncation,
    source, iteration, and the oracle distance at reset.

    :param observation_dim: size of a (flat) observation.
    :param action_dim: size of an action.
    """

    def __init__(self, observation_dim: int, action_dim: int):
        self.observation_dim = int(observation_dim)
        self.action_dim = int(action_dim)
        self._steps: dict[str, list[np.ndarray]] = {name: [] for name in STEP_FIELDS}
        self._episodes: dict[str, list] = {name: [] for name in EPISODE_FIELDS}
        self._final_observations: list[np.ndarray] = []
        self._help_reasons: list[np.ndarray] = []  # per episode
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
        check_bool("episode success", episode.success)
        check_bool("episode truncated", episode.truncated)
        source = episode.source
        if not isinstance(source, (int, np.integer)) or isinstance(source, bool) or source not in SOURCES:
            raise ValueError(f"episode source must be SOURCE_ROLLOUT or SOURCE_DEMONSTRATION {SOURCES}, got {source!r}")
        check_int("episode iteration", episode.iteration, minimum=0)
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
        final_observation = np.asarray(episode.final_observation, dtype=np.float32).reshape(-1)
        if final_observation.shape != (self.observation_dim,) or np.isinf(final_observation).any():
            raise ValueError(
                f"episode field 'final_observation' must be {self.observation_dim} float32 values, finite or NaN "
                f"(unknown), got shape {np.shape(episode.final_observation)}"
            )
        help_reasons = np.asarray(episode.help_reasons)
        n_requests = int(np.count_nonzero(np.asarray(episode.help_requested, dtype=bool)))
        if help_reasons.shape != (n_requests,) or (help_reasons.size and help_reasons.dtype.kind != "U"):
            raise ValueError(
                f"episode field 'help_reasons' must hold one string per step of help_requested ({n_requests}), got "
                f"{help_reasons.dtype} of shape {help_reasons.shape}"
            )
        help_reasons = help_reasons.astype(np.str_)
        dtypes: dict[str, Any] = dict.fromkeys(FLAG_FIELDS, bool)
        dtypes.update(observations=np.float32, actions=np.float32)
        steps = {name: np.asarray(getattr(episode, name), dtype=dtypes.get(name, np.float64)) for name in STEP_FIELDS}
        with signals_deferred():
            self._append(steps, episode, length, final_observation, help_reasons)

    def _append(
        self, steps: dict[str, np.ndarray], episode: Episode, length: int, final_observation: np.ndarray, reasons: np.ndarray
    ) -> None:
        for name in STEP_FIELDS:
            self._steps[name].append(steps[name])
        self._final_observations.append(final_observation)
        self._help_reasons.append(reasons)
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
        if name in STEP_FIELDS or name in EPISODE_FIELDS or name in (FINAL_OBSERVATIONS, HELP_REASONS):
            cache = self.__dict__["_cache"]
            if name not in cache:
                cache[name] = self._concatenate(name)
                if name in STEP_FIELDS and cache[name].size:
                    # keep one copy, not the parts and their concatenation: memory stays at the stored steps' size
                    self.__dict__["_steps"][name] = [cache[name]]
            return cache[name]
        raise AttributeError(f"{type(self).__name__!r} object has no attribute {name!r}")

    def _concatenate(self, name: str) -> np.ndarray:
        if name == FINAL_OBSERVATIONS:
            rows = self._final_observations
            return np.stack(rows) if rows else np.zeros((0, self.observation_dim), dtype=np.float32)
        if name == HELP_REASONS:
            return np.concatenate([np.zeros(0, dtype="<U1"), *self._help_reasons])
        if name in STEP_FIELDS:
            parts = self._steps[name]
            if parts:
                return np.concatenate(parts)
            width = {"observations": (self.observation_dim,), "actions": (self.action_dim,)}.get(name, ())
            dtype = bool if name in FLAG_FIELDS else np.float64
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
            final_observation=self.final_observations[index],
            help_reasons=self._help_reasons[index],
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
        subset._final_observations = list(self.final_observations[episodes])
        subset._help_reasons = [self._help_reasons[index] for index in episodes]
        subset._episodes["episode_starts"] = list(np.cumsum(lengths) - lengths)
        subset._n_steps = int(lengths.sum())
        return subset

    def episode_index(self) -> np.ndarray:
        """For every step, the index of its episode."""
        return np.repeat(np.arange(self.n_episodes), self.episode_lengths)

    def nbytes(self) -> int:
        """Memory held by the stored steps and episodes."""
        steps = sum(array.nbytes for parts in self._steps.values() for array in parts)
        reasons = sum(reasons.nbytes for reasons in self._help_reasons)
        return steps + reasons + (8 * len(EPISODE_FIELDS) + 4 * self.observation_dim) * len(self)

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
        arrays = {name: getattr(self, name) for name in STEP_FIELDS + EPISODE_FIELDS + (FINAL_OBSERVATIONS, HELP_REASONS)}
        arrays["format"] = np.array(FORMAT_NAME)
        arrays["version"] = np.array(FORMAT_VERSION)
        arrays["dims"] = np.array([self.observation_dim, self.action_dim])
        with atomic_path(path) as temporary, open(temporary, "wb") as file:
            np.savez(file, **arrays)  # to a file object: given a name, np.savez would append ".npz" to it
        return path

    @classmethod
    def load(cls, path: str | pathlib.Path) -> EpisodeBuffer:
        """
        Read a buffer written by :meth:`save` (``allow_pickle=False``), checking every field before anything is
        stored: the dtype and shape of each, finite observations, actions and rewards, episode lengths >= 1 that sum
        to the steps held, starts where the episode before ends, bool flags, known sources, iterations >= 0.

        :raises ValueError: naming the file (and the field, with what was expected and found), when it is not a
            readable, consistent sb3_recap episode buffer of a version this sb3_recap reads.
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
                _check_declared_sizes(path, archive)
                contents = {name: archive[name] for name in archive.files}
        except (OSError, ValueError, zipfile.BadZipFile, EOFError) as error:
            raise ValueError(f"{path} is not a readable .npz episode buffer ({error})") from error
        observation_dim, action_dim = _check_contents(path, contents)
        n_steps = len(contents["actions"])
        buffer = cls(observation_dim, action_dim)
        asked = contents["help_requested"].astype(np.int64)
        requests_per_episode = np.add.reduceat(asked, contents["episode_starts"]) if n_steps else []
        reasons = np.split(contents[HELP_REASONS], np.cumsum(requests_per_episode)[:-1]) if n_steps else []
        for start, length, success, truncated, source, iteration, initial_distance, final_observation, help_reasons in zip(
            *(contents[name] for name in EPISODE_FIELDS + (FINAL_OBSERVATIONS,)), reasons, strict=True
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
                    final_observation=final_observation,
                    help_reasons=help_reasons,
                )
            )
        return buffer


def _check_declared_sizes(path: pathlib.Path, archive: np.lib.npyio.NpzFile) -> None:
    """
    :raises ValueError: naming the file and the field whose ``.npy`` header declares more bytes than the member holds
        (a header can claim 10**12 rows): checked before numpy allocates the array.
    """
    for info in archive.zip.infolist():
        with archive.zip.open(info) as member:
            version = np.lib.format.read_magic(member)
            read_header = np.lib.format.read_array_header_1_0 if version == (1, 0) else np.lib.format.read_array_header_2_0
            shape, _, dtype = read_header(member)
            declared = int(np.prod(shape, dtype=object)) * dtype.itemsize  # Python integers: no overflow
            room = info.file_size - member.tell()
        if declared > room:
            name = info.filename.removesuffix(".npy")
            raise _invalid(path, name, f"declares shape {shape} of {dtype} ({declared:,} bytes) but holds {room:,} bytes")


def _describe(value: np.ndarray) -> str:
    shown = f", {value.tolist()!r}" if value.size <= 4 else ""
    return f"dtype {value.dtype}, shape {value.shape}{shown}"


def _invalid(path: pathlib.Path, name: str, problem: str) -> ValueError:
    return ValueError(f"{path} is not a valid episode buffer: field {name!r} {problem}")


def _check_contents(path: pathlib.Path, contents: dict[str, np.ndarray]) -> tuple[int, int]:
    """
    Check the arrays of an episode-buffer file (an older version's file gets the flags added since, all False, here).

    :return: the observation and action sizes.
    :raises ValueError: naming the file and the first field that is not as :meth:`EpisodeBuffer.save` writes it.
    """
    format_name = contents.get("format")
    if format_name is None or format_name.shape != () or format_name.dtype.kind != "U" or str(format_name) != FORMAT_NAME:
        found = "none" if format_name is None else _describe(format_name)
        raise ValueError(f"{path} is not an sb3_recap episode buffer (expected format {FORMAT_NAME!r}, found {found})")
    if "version" not in contents:
        raise ValueError(f"{path} lacks the fields ['version'] of an episode buffer")
    version = contents["version"]
    if version.shape != () or version.dtype.kind not in "iu":
        raise _invalid(path, "version", f"must be an integer scalar, found {_describe(version)}")
    if int(version) not in READABLE_VERSIONS:
        readable = READABLE_VERSIONS
        raise ValueError(f"{path} has episode-buffer version {int(version)}; this sb3_recap reads versions {readable}")
    expected_names = [
        name for name in STEP_FIELDS + EPISODE_FIELDS if name not in ADDED_STEP_FLAGS or version >= ADDED_STEP_FLAGS[name]
    ]
    if version >= FINAL_OBSERVATIONS_SINCE:
        expected_names += [FINAL_OBSERVATIONS, HELP_REASONS]
    missing = [name for name in [*expected_names, "dims"] if name not in contents]
    if missing:
        raise ValueError(f"{path} lacks the fields {missing} of an episode buffer")
    extra = sorted(set(contents) - {*expected_names, "dims", "format", "version"})
    if extra:
        raise ValueError(f"{path} holds fields {extra} that a version {int(version)} episode buffer does not have")
    dims = contents["dims"]
    if dims.shape != (2,) or dims.dtype.kind not in "iu" or np.any(dims < 1):
        raise _invalid(path, "dims", f"must be 2 integers >= 1 (observation and action sizes), found {_describe(dims)}")
    for name in expected_names:
        kinds = FIELD_KINDS[name]
        if contents[name].dtype.kind not in kinds:
            raise _invalid(path, name, f"has dtype {contents[name].dtype}, expected {KIND_NAMES[kinds]}")

    observation_dim, action_dim = (int(size) for size in dims)
    actions, lengths = contents["actions"], contents["episode_lengths"]
    n_steps = actions.shape[0] if actions.ndim else 0
    n_episodes = lengths.shape[0] if lengths.ndim else 0
    for name, added in ADDED_STEP_FLAGS.items():
        if version < added:
            contents[name] = np.zeros(n_steps, dtype=bool)
    if version < FINAL_OBSERVATIONS_SINCE:
        contents[FINAL_OBSERVATIONS] = np.full((n_episodes, observation_dim), np.nan, dtype=np.float32)
        contents[HELP_REASONS] = np.full(int(np.count_nonzero(contents["help_requested"])), "", dtype=np.str_)
    other_episode_fields = [name for name in EPISODE_FIELDS if name != "episode_lengths"]
    shapes = {
        "actions": ((n_steps, action_dim), "one row per step of the action size in 'dims'"),
        "observations": ((n_steps, observation_dim), "one row per step of 'actions', of the observation size in 'dims'"),
        **dict.fromkeys(STEP_FIELDS[2:], ((n_steps,), "one per step of 'actions'")),
        "episode_lengths": ((n_episodes,), "a flat array, one per episode"),
        **dict.fromkeys(other_episode_fields, ((n_episodes,), "one per episode of 'episode_lengths'")),
        FINAL_OBSERVATIONS: ((n_episodes, observation_dim), "one row per episode, of the observation size in 'dims'"),
        HELP_REASONS: ((int(np.count_nonzero(contents["help_requested"])),), "one string per step of 'help_requested'"),
    }
    for name, (shape, meaning) in shapes.items():
        if contents[name].shape != shape:
            raise _invalid(path, name, f"has shape {contents[name].shape}, expected {shape} ({meaning})")

    for name, stored in (("observations", np.float32), ("actions", np.float32), ("rewards", np.float64)):
        with np.errstate(over="ignore", invalid="ignore"):
            # checked as stored: a float64 1e300 in the file would load as a float32 inf
            finite = np.isfinite(contents[name].astype(stored))
        if not finite.all():
            step = int(np.argwhere(~finite)[0][0])
            bound = " within +-3.4e38 (float32, as stored)" if stored is np.float32 else ""
            raise _invalid(path, name, f"holds NaN or inf at step {step}, expected finite values{bound}")
    with np.errstate(over="ignore", invalid="ignore"):
        infinite = np.isinf(contents[FINAL_OBSERVATIONS].astype(np.float32))
    if infinite.any():
        episode = int(np.argwhere(infinite)[0][0])
        raise _invalid(path, FINAL_OBSERVATIONS, f"holds inf at episode {episode}, expected finite values or NaN (unknown)")
    if n_episodes and lengths.min() < 1:
        episode = int(np.argmax(lengths < 1))
        raise _invalid(path, "episode_lengths", f"gives episode {episode} {lengths[episode]} steps, expected lengths >= 1")
    total = sum(lengths.tolist())  # Python integers: a sum in int64 can wrap around to the right total
    if total != n_steps:
        raise _invalid(path, "episode_lengths", f"sums to {total} steps, expected the {n_steps} steps the file holds")
    lengths = lengths.astype(np.int64)  # every length now lies in [1, n_steps]
    expected_starts = np.cumsum(lengths) - lengths
    starts = contents["episode_starts"]
    if not np.array_equal(starts, expected_starts):
        episode = int(np.argmax(starts != expected_starts))
        raise _invalid(
            path,
            "episode_starts",
            f"starts episode {episode} at step {starts[episode]}, expected {expected_starts[episode]} "
            "(each episode starts where the one before it ends)",
        )
    sources = contents["sources"]
    if not np.isin(sources, SOURCES).all():
        episode = int(np.argmin(np.isin(sources, SOURCES)))
        raise _invalid(path, "sources", f"holds {sources[episode]} at episode {episode}, expected one of {SOURCES}")
    iterations = contents["iterations"]
    if n_episodes and iterations.min() < 0:
        episode = int(np.argmax(iterations < 0))
        raise _invalid(path, "iterations", f"holds {iterations[episode]} at episode {episode}, expected integers >= 0")
    # the same values as int64: uint64 starts plus int64 lengths would give float slice bounds
    contents["episode_starts"], contents["episode_lengths"] = expected_starts, lengths
    return observation_dim, action_dim
