"""EpisodeBuffer (sb3_recap/common/buffers.py): filling, reading, and .npz files that survive crashes and refuse bad input."""

import functools
import os
import pathlib
import signal
import tempfile
import warnings
import zipfile

import numpy as np
import pytest
from hypothesis import event, given, settings
from hypothesis import strategies as st

from sb3_recap.common.buffers import (
    EPISODE_FIELDS,
    FIELD_KINDS,
    FORMAT_NAME,
    FORMAT_VERSION,
    READABLE_VERSIONS,
    SOURCE_DEMONSTRATION,
    SOURCE_ROLLOUT,
    STEP_FIELDS,
    Episode,
    EpisodeBuffer,
)

OBS_DIM, ACT_DIM = 3, 2


def make_episode(rng, length, success=False, truncated=False, source=SOURCE_ROLLOUT, iteration=0, nan_distances=False):
    return Episode(
        observations=rng.normal(size=(length, OBS_DIM)).astype(np.float32),
        actions=rng.uniform(-1, 1, size=(length, ACT_DIM)).astype(np.float32),
        rewards=rng.normal(size=length),
        interventions=rng.random(length) < 0.3,
        attention=rng.random(length) < 0.5,
        help_requested=rng.random(length) < 0.2,
        distances=np.full(length, np.nan) if nan_distances else rng.uniform(0, 1, size=length),
        success=success,
        truncated=truncated,
        source=source,
        iteration=iteration,
    )


def make_episodes(seed=0):
    rng = np.random.default_rng(seed)
    return [
        make_episode(rng, 3, success=True, iteration=0),
        make_episode(rng, 5, truncated=True, iteration=1, nan_distances=True),
        make_episode(rng, 2, source=SOURCE_DEMONSTRATION, success=True, iteration=2),
    ]


def filled_buffer(seed=0):
    buffer = EpisodeBuffer(OBS_DIM, ACT_DIM)
    for episode in make_episodes(seed):
        buffer.add(episode)
    return buffer


def assert_episodes_equal(stored, original):
    """Same steps and the same per-episode facts."""
    for name in STEP_FIELDS:
        np.testing.assert_array_equal(getattr(stored, name), getattr(original, name), err_msg=name)
    facts = ("success", "truncated", "source", "iteration")
    assert [getattr(stored, fact) for fact in facts] == [getattr(original, fact) for fact in facts]


def assert_buffers_equal(a, b):
    assert (a.observation_dim, a.action_dim) == (b.observation_dim, b.action_dim)
    assert (a.n_episodes, a.n_steps) == (b.n_episodes, b.n_steps)
    for name in STEP_FIELDS + EPISODE_FIELDS:
        left, right = getattr(a, name), getattr(b, name)
        assert left.dtype == right.dtype, name
        assert left.shape == right.shape, name
        np.testing.assert_array_equal(left, right, err_msg=name)  # NaN == NaN here


def test_source_constants_differ():
    assert SOURCE_ROLLOUT != SOURCE_DEMONSTRATION


# -- filling and reading ------------------------------------------------------------------------------------------


def test_concatenated_arrays():
    episodes = make_episodes()
    buffer = filled_buffer()
    assert len(buffer) == buffer.n_episodes == 3
    assert buffer.n_steps == 10
    np.testing.assert_array_equal(buffer.observations, np.concatenate([e.observations for e in episodes]))
    np.testing.assert_array_equal(buffer.actions, np.concatenate([e.actions for e in episodes]))
    np.testing.assert_array_equal(buffer.rewards, np.concatenate([e.rewards for e in episodes]))
    np.testing.assert_array_equal(buffer.interventions, np.concatenate([e.interventions for e in episodes]))
    np.testing.assert_array_equal(buffer.attention, np.concatenate([e.attention for e in episodes]))
    np.testing.assert_array_equal(buffer.help_requested, np.concatenate([e.help_requested for e in episodes]))
    np.testing.assert_array_equal(buffer.distances, np.concatenate([e.distances for e in episodes]))
    assert buffer.observations.shape == (10, OBS_DIM) and buffer.observations.dtype == np.float32
    assert buffer.actions.shape == (10, ACT_DIM) and buffer.actions.dtype == np.float32
    assert buffer.interventions.dtype == bool
    np.testing.assert_array_equal(buffer.episode_starts, [0, 3, 8])
    np.testing.assert_array_equal(buffer.episode_lengths, [3, 5, 2])
    np.testing.assert_array_equal(buffer.successes, [True, False, True])
    np.testing.assert_array_equal(buffer.truncations, [False, True, False])
    np.testing.assert_array_equal(buffer.sources, [SOURCE_ROLLOUT, SOURCE_ROLLOUT, SOURCE_DEMONSTRATION])
    np.testing.assert_array_equal(buffer.iterations, [0, 1, 2])
    assert buffer.successes.dtype == bool and buffer.truncations.dtype == bool
    np.testing.assert_array_equal(buffer.episode_index(), [0, 0, 0, 1, 1, 1, 1, 1, 2, 2])


def test_arrays_follow_new_episodes():
    rng = np.random.default_rng(1)
    buffer = EpisodeBuffer(OBS_DIM, ACT_DIM)
    first = make_episode(rng, 4)
    buffer.add(first)
    assert buffer.observations.shape == (4, OBS_DIM)  # builds the cached array
    second = make_episode(rng, 2, success=True)
    buffer.add(second)
    assert buffer.observations.shape == (6, OBS_DIM)
    np.testing.assert_array_equal(buffer.observations[4:], second.observations)
    np.testing.assert_array_equal(buffer.successes, [False, True])
    np.testing.assert_array_equal(buffer.episode_index(), [0, 0, 0, 0, 1, 1])


def test_empty_buffer():
    buffer = EpisodeBuffer(OBS_DIM, ACT_DIM)
    assert len(buffer) == 0 and buffer.n_steps == 0
    assert buffer.observations.shape == (0, OBS_DIM)
    assert buffer.actions.shape == (0, ACT_DIM)
    assert buffer.rewards.shape == (0,)
    assert buffer.interventions.dtype == bool
    assert buffer.episode_lengths.shape == (0,)
    assert buffer.episode_index().shape == (0,)


@pytest.mark.parametrize("index", [0, 1, 2, -1])
def test_episode_round_trip(index):
    episodes = make_episodes()
    buffer = filled_buffer()
    original, stored = episodes[index], buffer.episode(index)
    assert isinstance(stored, Episode)
    assert len(stored) == len(original)
    assert_episodes_equal(stored, original)


def test_add_casts_dtypes():
    rng = np.random.default_rng(2)
    episode = make_episode(rng, 3)
    episode.observations = episode.observations.astype(np.float64) + 1e-9
    episode.interventions = episode.interventions.astype(np.int64)
    buffer = EpisodeBuffer(OBS_DIM, ACT_DIM)
    buffer.add(episode)
    assert buffer.observations.dtype == np.float32
    np.testing.assert_array_equal(buffer.observations, episode.observations.astype(np.float32))
    assert buffer.interventions.dtype == bool
    np.testing.assert_array_equal(buffer.interventions, episode.interventions.astype(bool))


def test_unknown_attribute_raises_attribute_error():
    with pytest.raises(AttributeError):
        _ = EpisodeBuffer(OBS_DIM, ACT_DIM).not_a_field


def test_nbytes_counts_steps():
    buffer = filled_buffer()
    step_bytes = 10 * (OBS_DIM * 4 + ACT_DIM * 4 + 8 + 5 * 1 + 8)  # five bool flags per step
    reason_bytes = 4 * int(buffer.help_requested.sum())  # an empty reason per request: one UCS-4 character each
    episode_bytes = (8 * len(EPISODE_FIELDS) + 4 * OBS_DIM) * 3  # and a final observation each
    assert buffer.nbytes() == step_bytes + reason_bytes + episode_bytes


@pytest.mark.parametrize("episodes", [[0, 1, 2], [2, 0], [1], []])
def test_subset_copies_the_chosen_episodes(episodes):
    buffer = filled_buffer()
    subset = buffer.subset(np.array(episodes, dtype=np.int64))
    assert subset.n_episodes == len(episodes)
    assert subset.n_steps == int(sum(buffer.episode_lengths[i] for i in episodes))
    for new_index, old_index in enumerate(episodes):
        assert_episodes_equal(subset.episode(new_index), buffer.episode(old_index))
    subset.add(make_episodes(1)[0])  # a subset is a buffer like any other
    assert subset.n_episodes == len(episodes) + 1
    assert buffer.n_episodes == 3  # and the original is untouched


@pytest.mark.parametrize("episodes", [[3], [-1], [[0, 1]]])
def test_subset_rejects_bad_indices(episodes):
    with pytest.raises(IndexError, match="episode indices"):
        filled_buffer().subset(np.array(episodes))


def test_reading_keeps_one_copy_of_the_steps():
    """Reading buffer.observations must not leave the appended parts and their concatenation both in memory."""
    import tracemalloc

    rng = np.random.default_rng(0)
    tracemalloc.start()
    buffer = EpisodeBuffer(OBS_DIM, ACT_DIM)
    for _ in range(200):
        buffer.add(make_episode(rng, 100))
    for name in STEP_FIELDS:
        getattr(buffer, name)
    buffer.add(make_episode(rng, 100))
    _ = buffer.observations  # a second concatenation after growth
    held, _ = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    assert held < 1.25 * buffer.nbytes(), (held, buffer.nbytes())


# -- refusing bad episodes ----------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("field", "value"),
    [
        ("observations", np.zeros((4, OBS_DIM + 1))),
        ("observations", np.zeros((3, OBS_DIM))),
        ("observations", np.zeros(4 * OBS_DIM)),
        ("actions", np.zeros((4, ACT_DIM - 1))),
        ("rewards", np.zeros(3)),
        ("rewards", np.zeros((4, 1))),
        ("interventions", np.zeros(5, dtype=bool)),
        ("attention", np.zeros(3, dtype=bool)),
        ("help_requested", np.zeros((4, 2), dtype=bool)),
        ("distances", np.zeros(2)),
    ],
)
def test_add_rejects_shape_mismatch(field, value):
    episode = make_episode(np.random.default_rng(3), 4)
    setattr(episode, field, value)
    buffer = EpisodeBuffer(OBS_DIM, ACT_DIM)
    with pytest.raises(ValueError, match=field):
        buffer.add(episode)
    assert len(buffer) == 0 and buffer.n_steps == 0


def test_add_rejects_actions_longer_than_the_other_fields():
    # the episode's length is that of its actions: every other field then disagrees
    episode = make_episode(np.random.default_rng(3), 4)
    episode.actions = np.zeros((5, ACT_DIM))
    buffer = EpisodeBuffer(OBS_DIM, ACT_DIM)
    with pytest.raises(ValueError, match="shape"):
        buffer.add(episode)
    assert len(buffer) == 0 and buffer.n_steps == 0


@pytest.mark.parametrize("field", ["observations", "actions", "rewards"])
@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_add_rejects_non_finite(field, bad):
    episode = make_episode(np.random.default_rng(4), 4)
    value = np.array(getattr(episode, field), dtype=np.float64)
    value.flat[2] = bad
    setattr(episode, field, value)
    buffer = EpisodeBuffer(OBS_DIM, ACT_DIM)
    with pytest.raises(ValueError, match=field):
        buffer.add(episode)
    assert len(buffer) == 0 and buffer.n_steps == 0


@pytest.mark.parametrize(
    ("fact", "value", "message"),
    [
        ("success", "False", "episode success must be a bool"),
        ("success", 0.1, "episode success must be a bool"),
        ("success", 1, "episode success must be a bool"),
        ("truncated", "True", "episode truncated must be a bool"),
        ("source", 7, "episode source"),
        ("source", -3, "episode source"),
        ("source", 1.0, "episode source"),
        ("iteration", -1, "episode iteration"),
        ("iteration", 2.0, "episode iteration"),
    ],
)
def test_add_rejects_bad_episode_facts(fact, value, message):
    episode = make_episode(np.random.default_rng(3), 4)
    setattr(episode, fact, value)
    buffer = EpisodeBuffer(OBS_DIM, ACT_DIM)
    with pytest.raises(ValueError, match=message):
        buffer.add(episode)
    assert len(buffer) == 0


def test_add_accepts_numpy_bools():
    episode = make_episode(np.random.default_rng(3), 4)
    episode.success, episode.truncated = np.bool_(True), np.bool_(False)
    buffer = EpisodeBuffer(OBS_DIM, ACT_DIM)
    buffer.add(episode)
    assert buffer.successes.tolist() == [True] and buffer.truncations.tolist() == [False]


def test_add_accepts_nan_distances():
    buffer = EpisodeBuffer(OBS_DIM, ACT_DIM)
    buffer.add(make_episode(np.random.default_rng(5), 3, nan_distances=True))
    assert np.all(np.isnan(buffer.distances))


def test_distances_are_an_extra_an_episode_may_leave_out(tmp_path):
    """A task without an oracle distance builds its episodes without one; the buffer keeps NaN, saved and loaded."""
    episode = make_episode(np.random.default_rng(6), 4)
    episode = Episode(**{**vars(episode), "distances": None})
    assert episode.distances.shape == (4,) and np.all(np.isnan(episode.distances))
    buffer = EpisodeBuffer(OBS_DIM, ACT_DIM)
    buffer.add(episode)
    buffer.save(tmp_path / "episodes")
    assert np.all(np.isnan(EpisodeBuffer.load(tmp_path / "episodes.npz").distances))


def test_add_rejects_zero_length_episode():
    episode = Episode(
        observations=np.zeros((0, OBS_DIM)),
        actions=np.zeros((0, ACT_DIM)),
        rewards=np.zeros(0),
        interventions=np.zeros(0, dtype=bool),
        attention=np.zeros(0, dtype=bool),
        help_requested=np.zeros(0, dtype=bool),
        distances=np.zeros(0),
        success=False,
        truncated=False,
    )
    buffer = EpisodeBuffer(OBS_DIM, ACT_DIM)
    with pytest.raises(ValueError):
        buffer.add(episode)
    assert len(buffer) == 0


# -- files --------------------------------------------------------------------------------------------------------


def test_save_load_round_trip(tmp_path):
    buffer = filled_buffer()
    path = buffer.save(tmp_path / "buffer.npz")
    assert path == tmp_path / "buffer.npz" and path.exists()
    assert_buffers_equal(EpisodeBuffer.load(path), buffer)


def test_save_load_empty_buffer(tmp_path):
    buffer = EpisodeBuffer(OBS_DIM, ACT_DIM)
    loaded = EpisodeBuffer.load(buffer.save(tmp_path / "empty"))
    assert_buffers_equal(loaded, buffer)


def test_saved_file_needs_no_pickle(tmp_path):
    buffer = filled_buffer()
    path = buffer.save(tmp_path / "buffer.npz")
    with np.load(path, allow_pickle=False) as archive:
        assert set(STEP_FIELDS + EPISODE_FIELDS) <= set(archive.files)
        assert int(archive["version"]) == FORMAT_VERSION
        np.testing.assert_array_equal(archive["dims"], [OBS_DIM, ACT_DIM])
        for name in STEP_FIELDS + EPISODE_FIELDS:
            np.testing.assert_array_equal(archive[name], getattr(buffer, name), err_msg=name)


@pytest.mark.parametrize(
    ("name", "written"), [("buffer", "buffer.npz"), ("buffer.data", "buffer.data.npz"), ("b.npz", "b.npz")]
)
def test_npz_suffix_added(tmp_path, name, written):
    buffer = filled_buffer()
    path = buffer.save(tmp_path / name)
    assert path == tmp_path / written
    assert sorted(os.listdir(tmp_path)) == [written]
    # loading works by either name
    assert_buffers_equal(EpisodeBuffer.load(tmp_path / name), buffer)
    assert_buffers_equal(EpisodeBuffer.load(path), buffer)


def test_save_creates_parent_folders(tmp_path):
    path = filled_buffer().save(tmp_path / "a" / "b" / "buffer")
    assert path == tmp_path / "a" / "b" / "buffer.npz" and path.exists()


def test_save_overwrites(tmp_path):
    path = tmp_path / "buffer.npz"
    filled_buffer(seed=0).save(path)
    newer = filled_buffer(seed=1)
    newer.save(path)
    assert_buffers_equal(EpisodeBuffer.load(path), newer)
    assert os.listdir(tmp_path) == ["buffer.npz"]


def fail_in_savez(monkeypatch, error):
    original = np.savez

    def savez(file, **arrays):
        original(file, **{name: arrays[name] for name in list(arrays)[:3]})  # half the archive reaches the disk
        raise error

    monkeypatch.setattr(np, "savez", savez)


def fail_in_fsync(monkeypatch, error):
    def fsync(fd):
        raise error

    monkeypatch.setattr(os, "fsync", fsync)


def fail_in_replace(monkeypatch, error):
    def replace(source, destination):
        raise error

    monkeypatch.setattr(os, "replace", replace)


@pytest.mark.parametrize("inject", [fail_in_savez, fail_in_fsync, fail_in_replace])
@pytest.mark.parametrize("error", [OSError("disk full"), KeyboardInterrupt()])
def test_atomic_save_keeps_the_good_file(tmp_path, monkeypatch, inject, error):
    path = tmp_path / "buffer.npz"
    good = filled_buffer(seed=0)
    good.save(path)
    good_bytes = path.read_bytes()
    bigger = filled_buffer(seed=1)
    bigger.add(make_episode(np.random.default_rng(9), 7))
    inject(monkeypatch, error)
    with pytest.raises(type(error)):
        bigger.save(path)
    monkeypatch.undo()
    assert path.read_bytes() == good_bytes
    assert os.listdir(tmp_path) == ["buffer.npz"]  # no temporary file left behind
    assert_buffers_equal(EpisodeBuffer.load(path), good)
    # and the next save goes through
    bigger.save(path)
    assert_buffers_equal(EpisodeBuffer.load(path), bigger)


@pytest.mark.parametrize("inject", [fail_in_savez, fail_in_fsync, fail_in_replace])
def test_failed_first_save_leaves_nothing(tmp_path, monkeypatch, inject):
    inject(monkeypatch, OSError("disk full"))
    with pytest.raises(OSError):
        filled_buffer().save(tmp_path / "buffer.npz")
    monkeypatch.undo()
    assert os.listdir(tmp_path) == []


def good_contents(tmp_path):
    path = filled_buffer().save(tmp_path / "good.npz")
    with np.load(path, allow_pickle=False) as archive:
        return {name: archive[name] for name in archive.files}


def write_truncated(tmp_path, path):
    data = filled_buffer().save(tmp_path / "good.npz").read_bytes()
    path.write_bytes(data[: len(data) // 2])


def write_random_bytes(tmp_path, path):
    path.write_bytes(np.random.default_rng(0).integers(0, 256, size=4096, dtype=np.uint8).tobytes())


def write_empty(tmp_path, path):
    path.write_bytes(b"")


def write_other_keys(tmp_path, path):
    np.savez(path, weights=np.zeros(3), step=np.array(5))


def write_wrong_version(tmp_path, path):
    contents = good_contents(tmp_path)
    contents["version"] = np.array(999)
    np.savez(path, **contents)


def write_missing_field(tmp_path, path):
    contents = good_contents(tmp_path)
    del contents["observations"]
    np.savez(path, **contents)


def write_missing_version(tmp_path, path):
    contents = good_contents(tmp_path)
    del contents["version"]
    np.savez(path, **contents)


def write_inconsistent_lengths(tmp_path, path):
    contents = good_contents(tmp_path)
    contents["episode_lengths"] = contents["episode_lengths"] + 1
    np.savez(path, **contents)


def write_pickled_field(tmp_path, path):
    contents = good_contents(tmp_path)
    contents["rewards"] = np.array([{"a": 1}, None], dtype=object)
    np.savez(path, **contents)


def write_npy(tmp_path, path):
    with open(path, "wb") as file:
        np.save(file, np.zeros(3))


def write_zip_of_text(tmp_path, path):
    with zipfile.ZipFile(path, "w") as archive:
        archive.writestr("notes.txt", "not an array")


@pytest.mark.parametrize(
    "writer",
    [
        write_truncated,
        write_random_bytes,
        write_empty,
        write_other_keys,
        write_wrong_version,
        write_missing_field,
        write_missing_version,
        write_inconsistent_lengths,
        write_pickled_field,
        write_npy,
        write_zip_of_text,
    ],
)
def test_load_rejects_bad_files(tmp_path, writer):
    path = tmp_path / "bad.npz"
    writer(tmp_path, path)
    with pytest.raises(ValueError) as info:
        EpisodeBuffer.load(path)
    assert str(path) in str(info.value)


# -- a manipulated file never loads --------------------------------------------------------------------------------
# The buffer of filled_buffer(): 3 episodes of 3, 5 and 2 steps (starts 0, 3, 8), 10 steps.

WRAPS_TO_10 = [6148914691236517210, 6148914691236517210, 6148914691236517206]  # sum 2**64 + 10: int64 wraps to 10


@functools.cache
def valid_contents():
    with tempfile.TemporaryDirectory() as folder:
        path = filled_buffer().save(pathlib.Path(folder) / "good.npz")
        with np.load(path, allow_pickle=False) as archive:
            return {name: archive[name] for name in archive.files}


def replaced(name, value):
    def corrupt(contents):
        contents[name] = np.asarray(value)

    return corrupt


def retyped(name, dtype):
    def corrupt(contents):
        contents[name] = contents[name].astype(dtype)

    return corrupt


def with_entry(name, index, value):
    def corrupt(contents):
        contents[name] = contents[name].copy()
        contents[name][index] = value

    return corrupt


def removed(name):
    def corrupt(contents):
        del contents[name]

    return corrupt


def version_1_with_paused(contents):
    contents["version"] = np.array(1)


# (corruption, the field the error must name)
CORRUPTIONS = {
    "starts all 0": (replaced("episode_starts", [0, 0, 0]), "episode_starts"),
    "starts reversed": (replaced("episode_starts", [8, 3, 0]), "episode_starts"),
    "starts shifted": (replaced("episode_starts", [0, 4, 8]), "episode_starts"),
    "starts as floats": (retyped("episode_starts", np.float64), "episode_starts"),
    "starts one short": (replaced("episode_starts", [0, 3]), "episode_starts"),
    "lengths overflow int64 to the right sum": (replaced("episode_lengths", WRAPS_TO_10), "episode_lengths"),
    "negative length, right sum": (replaced("episode_lengths", [3, -1, 8]), "episode_lengths"),
    "zero length": (replaced("episode_lengths", [3, 0, 7]), "episode_lengths"),
    "lengths as floats": (retyped("episode_lengths", np.float64), "episode_lengths"),
    "lengths swapped": (replaced("episode_lengths", [5, 3, 2]), "episode_starts"),
    "lengths 2-d": (replaced("episode_lengths", [[3], [5], [2]]), "episode_lengths"),
    "lengths too long": (replaced("episode_lengths", [3, 5, 3]), "episode_lengths"),
    "successes as strings": (replaced("successes", ["False", "True", "False"]), "successes"),
    "successes as 0.1": (replaced("successes", [0.1, 0.0, 1.0]), "successes"),
    "successes as 0/1": (retyped("successes", np.int64), "successes"),
    "successes short": (replaced("successes", [True, False]), "successes"),
    "truncations as uint8": (retyped("truncations", np.uint8), "truncations"),
    "interventions as ints": (retyped("interventions", np.int64), "interventions"),
    "attention as floats": (retyped("attention", np.float64), "attention"),
    "help_requested as strings": (retyped("help_requested", "<U5"), "help_requested"),
    "paused as ints": (retyped("paused", np.int8), "paused"),
    "source 7": (with_entry("sources", 1, 7), "sources"),
    "source -3": (with_entry("sources", 0, -3), "sources"),
    "sources as floats": (retyped("sources", np.float64), "sources"),
    "iterations as floats": (retyped("iterations", np.float64), "iterations"),
    "negative iteration": (with_entry("iterations", 2, -1), "iterations"),
    "observations as strings": (retyped("observations", "<U8"), "observations"),
    "observations NaN": (with_entry("observations", (4, 1), np.nan), "observations"),
    "observations inf": (with_entry("observations", (9, 2), np.inf), "observations"),
    "observations too wide": (replaced("observations", np.zeros((10, OBS_DIM + 1), np.float32)), "observations"),
    "observations one row more": (replaced("observations", np.zeros((11, OBS_DIM), np.float32)), "observations"),
    "actions NaN": (with_entry("actions", (0, 0), np.nan), "actions"),
    "actions flat": (replaced("actions", np.zeros(10 * ACT_DIM, np.float32)), "actions"),
    "rewards NaN": (with_entry("rewards", 3, np.nan), "rewards"),
    "rewards -inf": (with_entry("rewards", 7, -np.inf), "rewards"),
    "rewards as bools": (retyped("rewards", bool), "rewards"),
    "rewards short": (replaced("rewards", np.zeros(9)), "rewards"),
    "distances as strings": (retyped("distances", "<U4"), "distances"),
    "initial distances as ints": (replaced("initial_distances", [1, 2, 3]), "initial_distances"),
    "initial distances short": (replaced("initial_distances", [0.5, 0.5]), "initial_distances"),
    "version as an array": (replaced("version", [FORMAT_VERSION]), "version"),
    "version as a float": (replaced("version", float(FORMAT_VERSION)), "version"),
    "version as a string": (replaced("version", str(FORMAT_VERSION)), "version"),
    "version 0": (replaced("version", 0), "version"),
    "version 1 with paused flags": (version_1_with_paused, "paused"),
    "dims wrong": (replaced("dims", [OBS_DIM + 1, ACT_DIM]), "dims"),
    "dims three": (replaced("dims", [OBS_DIM, ACT_DIM, 1]), "dims"),
    "dims floats": (replaced("dims", [float(OBS_DIM), float(ACT_DIM)]), "dims"),
    "dims zero": (replaced("dims", [0, ACT_DIM]), "dims"),
    "another format": (replaced("format", "other.Buffer"), "format"),
    "format as an array": (replaced("format", [FORMAT_NAME]), "format"),
    "no starts": (removed("episode_starts"), "episode_starts"),
    "no successes": (removed("successes"), "successes"),
    "no dims": (removed("dims"), "dims"),
    "an extra field": (replaced("labels", np.zeros(10)), "labels"),
}


def load_corrupted(folder, contents):
    """Write ``contents`` as an episode-buffer file in ``folder``; the ValueError its load gives."""
    path = pathlib.Path(folder) / "corrupted.npz"
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # writing object arrays, casting NaN: the corruption is the point
        np.savez(path, **contents)
    with pytest.raises(ValueError) as error:
        EpisodeBuffer.load(path)  # never loads: pytest.raises fails the test if it does
    message = str(error.value)
    assert str(path) in message, message
    return message


@pytest.mark.parametrize("name", list(CORRUPTIONS))
def test_load_rejects_a_manipulated_file_naming_it_and_the_field(tmp_path, name):
    corrupt, field = CORRUPTIONS[name]
    contents = dict(valid_contents())
    corrupt(contents)
    message = load_corrupted(tmp_path, contents)
    assert repr(field) in message or field in message, message


def test_the_corruptions_start_from_a_file_that_loads(tmp_path):
    path = tmp_path / "good.npz"
    np.savez(path, **valid_contents())
    assert_buffers_equal(EpisodeBuffer.load(path), filled_buffer())


def test_a_negative_length_message_does_not_contradict_itself(tmp_path):
    contents = dict(valid_contents())
    contents["episode_lengths"] = np.array([3, -1, 8])
    message = load_corrupted(tmp_path, contents)
    assert "episode 1 -1 steps" in message and "sums to" not in message


def test_load_accepts_unsigned_integers(tmp_path):
    """Any integer dtype holds starts, lengths, sources and iterations: the values are what is checked."""
    contents = dict(valid_contents())
    for name in ("episode_starts", "episode_lengths", "sources", "iterations", "dims"):
        contents[name] = contents[name].astype(np.uint64)
    np.savez(tmp_path / "unsigned.npz", **contents)
    assert_buffers_equal(EpisodeBuffer.load(tmp_path / "unsigned.npz"), filled_buffer())


INT64 = st.integers(-(2**63), 2**63 - 1)
NONZERO_INT64 = st.integers(-(2**63), -1) | st.integers(1, 2**63 - 1)
DTYPES = [np.float64, np.float32, np.int64, np.int8, np.uint8, np.bool_, np.complex128, np.dtype("<U6"), np.dtype("S6")]
KINDS = {**FIELD_KINDS, "format": "U", "version": "iu", "dims": "iu"}


def wrap_int64(value):
    return (value + 2**63) % 2**64 - 2**63


def draw_corruption(data, contents, field):
    """
    Corrupt ``field`` of ``contents`` in place, in a way no valid file has; return the fields an error may name.
    """
    value = contents[field]
    operators = ["retype", "resize", "add an axis", "remove"]
    operators += {
        "observations": ["non-finite"],
        "actions": ["non-finite"],
        "rewards": ["non-finite"],
        "episode_lengths": ["change one", "move steps between two"],
        "episode_starts": ["shift one"],
        "sources": ["unknown source"],
        "iterations": ["negative iteration"],
        "version": ["unknown version"],
        "dims": ["change one"],
        "format": ["another name"],
    }.get(field, [])
    operator = data.draw(st.sampled_from(operators), label="operator")
    event(f"{field}: {operator}")
    names = {field}
    if operator == "retype":
        dtype = data.draw(st.sampled_from([dtype for dtype in DTYPES if np.dtype(dtype).kind not in KINDS[field]]))
        with warnings.catch_warnings(), np.errstate(all="ignore"):
            warnings.simplefilter("ignore")
            try:
                contents[field] = value.astype(dtype)
            except ValueError:  # a string that is no number
                contents[field] = np.zeros(value.shape, dtype)
    elif operator == "resize":
        if value.ndim == 0:
            contents[field] = np.repeat(value, data.draw(st.sampled_from([0, 1, 2])))
        else:
            change = data.draw(st.integers(-len(value), -1) | st.integers(1, 3), label="rows added")
            contents[field] = (
                value[: len(value) + change] if change < 0 else np.concatenate([value, value[:1].repeat(change, 0)])
            )
        # a step or episode count read from this field makes the other fields of its kind the wrong length
        names |= {"actions", "observations", "episode_lengths"}
    elif operator == "add an axis":
        contents[field] = value[..., np.newaxis]
        names |= {"observations", "episode_lengths"}
    elif operator == "remove":
        del contents[field]
    elif operator == "non-finite":
        index = tuple(data.draw(st.integers(0, size - 1)) for size in value.shape)
        contents[field] = value.copy()
        contents[field][index] = data.draw(st.sampled_from([np.nan, np.inf, -np.inf]))
    elif operator in ("change one", "shift one", "unknown source", "negative iteration"):
        index = data.draw(st.integers(0, len(value) - 1), label="index")
        new = {
            "change one": INT64.filter(lambda x: x != value[index]),
            "shift one": NONZERO_INT64.map(lambda shift: wrap_int64(int(value[index]) + shift)),
            "unknown source": INT64.filter(lambda x: x not in (SOURCE_ROLLOUT, SOURCE_DEMONSTRATION)),
            "negative iteration": st.integers(-(2**63), -1),
        }[operator]
        contents[field] = value.astype(np.int64)
        contents[field][index] = data.draw(new, label="value")
        names |= {"observations", "actions"} if field == "dims" else set()
    elif operator == "move steps between two":
        # the int64 sum stays the same (wrapping around where it must): only the lengths and starts say it is wrong
        first, second = data.draw(st.lists(st.integers(0, len(value) - 1), min_size=2, max_size=2, unique=True))
        moved = data.draw(NONZERO_INT64, label="steps moved")
        contents[field] = value.copy()
        contents[field][first] = wrap_int64(int(value[first]) + moved)
        contents[field][second] = wrap_int64(int(value[second]) - moved)
        names.add("episode_starts")
    elif operator == "unknown version":
        contents[field] = np.array(data.draw(INT64.filter(lambda x: x not in READABLE_VERSIONS)))
    elif operator == "another name":
        contents[field] = np.array(data.draw(st.text(max_size=30).filter(lambda name: name != FORMAT_NAME)))
    return names


@settings(max_examples=400, deadline=None)
@given(data=st.data())
def test_load_rejects_every_corruption_of_a_field(data):
    contents = dict(valid_contents())
    fields = sorted(contents) + ["an extra field"]
    field = data.draw(st.sampled_from(fields), label="field")
    if field == "an extra field":
        name = data.draw(st.text("abcdefghijklmnopqrstuvwxyz_", min_size=1, max_size=12).filter(lambda x: x not in contents))
        event("an extra field")
        contents[name] = np.zeros(3)
        names = {name}
    else:
        names = draw_corruption(data, contents, field)
    with tempfile.TemporaryDirectory() as folder:
        message = load_corrupted(folder, contents)
    assert any(name in message for name in names), (names, message)


def test_load_wrong_version_says_which(tmp_path):
    path = tmp_path / "bad.npz"
    write_wrong_version(tmp_path, path)
    with pytest.raises(ValueError, match="999"):
        EpisodeBuffer.load(path)


def test_load_missing_file(tmp_path):
    with pytest.raises(FileNotFoundError):
        EpisodeBuffer.load(tmp_path / "nothing.npz")


@pytest.mark.parametrize(
    "version, absent",
    [
        (1, ("paused", "lapses", "final_observations", "help_reasons")),
        (2, ("lapses", "final_observations", "help_reasons")),
        (3, ("final_observations", "help_reasons")),
    ],
)
def test_an_older_file_without_the_later_fields_loads(tmp_path, version, absent):
    buffer = filled_buffer()
    path = buffer.save(tmp_path / "current.npz")
    with np.load(path, allow_pickle=False) as archive:
        contents = {name: archive[name] for name in archive.files if name not in absent}
    contents["version"] = np.array(version)
    np.savez(tmp_path / "old.npz", **contents)
    loaded = EpisodeBuffer.load(tmp_path / "old.npz")
    assert loaded.n_steps == buffer.n_steps
    for name in absent:
        if name == "final_observations":  # not known: NaN, one row per episode
            assert loaded.final_observations.shape == (buffer.n_episodes, OBS_DIM)
            assert np.isnan(loaded.final_observations).all()
        elif name == "help_reasons":  # not known: "", one per request
            assert list(loaded.help_reasons) == [""] * int(buffer.help_requested.sum())
        else:
            assert not getattr(loaded, name).any()
    np.testing.assert_array_equal(loaded.observations, buffer.observations)


def test_a_version_2_file_with_lapses_is_refused(tmp_path):
    path = filled_buffer().save(tmp_path / "current.npz")
    with np.load(path, allow_pickle=False) as archive:
        contents = {name: archive[name] for name in archive.files}
    contents["version"] = np.array(2)
    np.savez(tmp_path / "old.npz", **contents)
    with pytest.raises(ValueError, match="lapses"):
        EpisodeBuffer.load(tmp_path / "old.npz")


def test_lapses_round_trip(tmp_path):
    buffer = filled_buffer()
    episode = buffer.episode(0)
    episode.lapses = np.arange(len(episode)) % 3 == 0
    buffer.add(episode)
    loaded = EpisodeBuffer.load(buffer.save(tmp_path / "lapses.npz"))
    np.testing.assert_array_equal(loaded.lapses, buffer.lapses)
    assert loaded.lapses.sum() == episode.lapses.sum() > 0


# -- interrupts while an episode is appended ----------------------------------------------------------------------


@pytest.mark.parametrize("number", [signal.SIGINT, signal.SIGTERM])
def test_a_signal_during_add_arrives_after_the_whole_episode_is_in(monkeypatch, number):
    buffer = filled_buffer()
    append = buffer._append

    def append_with_a_signal_half_way(*arguments):
        signal.raise_signal(number)  # the handler runs now, in this thread, before the episode is appended
        append(*arguments)

    monkeypatch.setattr(buffer, "_append", append_with_a_signal_half_way)

    def interrupt(_number, _frame):
        raise KeyboardInterrupt

    # set both here: a test run started in the background may have been handed SIGINT ignored
    previous = {name: signal.signal(name, interrupt) for name in (signal.SIGINT, signal.SIGTERM)}
    try:
        with pytest.raises(KeyboardInterrupt):
            buffer.add(make_episodes(1)[0])
        assert signal.getsignal(number) is interrupt  # the handlers are back
    finally:
        for name, handler in previous.items():
            signal.signal(name, handler)
    assert buffer.n_episodes == 4 and buffer.n_steps == 13  # stored whole, then interrupted
    assert buffer.episode_lengths.sum() == len(buffer.actions)


def test_add_without_signals_leaves_the_handlers_alone():
    before = signal.getsignal(signal.SIGINT), signal.getsignal(signal.SIGTERM)
    filled_buffer()
    assert (signal.getsignal(signal.SIGINT), signal.getsignal(signal.SIGTERM)) == before


# -- final observations (version 4) ---------------------------------------------------------------------------------


def test_final_observations_round_trip_and_follow_subsets(tmp_path):
    buffer = EpisodeBuffer(OBS_DIM, ACT_DIM)
    episodes = make_episodes(3)
    episodes[0].final_observation = np.arange(OBS_DIM, dtype=np.float32)
    episodes[2].final_observation = -np.arange(OBS_DIM, dtype=np.float32)
    for episode in episodes:  # the middle one has none: NaN
        buffer.add(episode)
    loaded = EpisodeBuffer.load(buffer.save(tmp_path / "episodes"))
    np.testing.assert_array_equal(loaded.final_observations, buffer.final_observations)
    assert np.isnan(loaded.final_observations[1]).all() and loaded.final_observations.dtype == np.float32
    np.testing.assert_array_equal(loaded.subset(np.array([2, 0])).final_observations, buffer.final_observations[[2, 0]])
    np.testing.assert_array_equal(loaded.episode(2).final_observation, episodes[2].final_observation)


@pytest.mark.parametrize("final_observation", [np.zeros(OBS_DIM + 1), np.full(OBS_DIM, np.inf), np.zeros((2, OBS_DIM))])
def test_a_bad_final_observation_is_refused(final_observation):
    episode = make_episodes(1)[0]
    episode.final_observation = final_observation
    with pytest.raises(ValueError, match="final_observation"):
        EpisodeBuffer(OBS_DIM, ACT_DIM).add(episode)


@pytest.mark.parametrize("bad", ["inf", "shape", "dtype"])
def test_a_file_with_bad_final_observations_is_named(tmp_path, bad):
    path = filled_buffer().save(tmp_path / "current.npz")
    with np.load(path, allow_pickle=False) as archive:
        contents = {name: archive[name] for name in archive.files}
    rows = contents["final_observations"]
    contents["final_observations"] = {
        "inf": np.full_like(rows, np.inf),
        "shape": rows[:, :-1],
        "dtype": np.zeros(rows.shape, dtype=np.int64),
    }[bad]
    np.savez(tmp_path / "bad.npz", **contents)
    with pytest.raises(ValueError, match="final_observations"):
        EpisodeBuffer.load(tmp_path / "bad.npz")


def episodes_with_requests() -> list[Episode]:
    """make_episodes' three, asking on every other step (the second episode's first step too)."""
    episodes = make_episodes(5)
    for episode in episodes:
        episode.help_requested = np.arange(len(episode)) % 2 == 0
        episode.help_reasons = None
        episode.__post_init__()
    return episodes


def test_request_reasons_round_trip_episode_by_episode(tmp_path):
    buffer = EpisodeBuffer(OBS_DIM, ACT_DIM)
    episodes = episodes_with_requests()
    for index, episode in enumerate(episodes):
        n_requests = int(episode.help_requested.sum())
        episode.help_reasons = np.array([f"episode {index} request {k}" for k in range(n_requests)])
        buffer.add(episode)
    assert buffer.help_requested.sum() >= 2  # the test has requests to keep
    loaded = EpisodeBuffer.load(buffer.save(tmp_path / "episodes"))
    np.testing.assert_array_equal(loaded.help_reasons, buffer.help_reasons)
    for index, episode in enumerate(episodes):
        np.testing.assert_array_equal(loaded.episode(index).help_reasons, episode.help_reasons)
    np.testing.assert_array_equal(loaded.subset(np.array([2])).help_reasons, episodes[2].help_reasons)


@pytest.mark.parametrize("reasons", [lambda n: np.array(["x"] * (n + 1)), lambda n: np.zeros(n)])
def test_reasons_that_do_not_match_the_requests_are_refused(reasons):
    episode = episodes_with_requests()[0]
    episode.help_reasons = reasons(int(episode.help_requested.sum()))
    with pytest.raises(ValueError, match="help_reasons"):
        EpisodeBuffer(OBS_DIM, ACT_DIM).add(episode)


@pytest.mark.parametrize("bad", ["count", "dtype"])
def test_a_file_with_bad_request_reasons_is_named(tmp_path, bad):
    buffer = EpisodeBuffer(OBS_DIM, ACT_DIM)
    for episode in episodes_with_requests():
        buffer.add(episode)
    path = buffer.save(tmp_path / "current.npz")
    with np.load(path, allow_pickle=False) as archive:
        contents = {name: archive[name] for name in archive.files}
    reasons = contents["help_reasons"]
    assert len(reasons) > 0
    contents["help_reasons"] = np.append(reasons, "one too many") if bad == "count" else np.zeros(len(reasons) + 1)
    np.savez(tmp_path / "bad.npz", **contents)
    with pytest.raises(ValueError, match="help_reasons"):
        EpisodeBuffer.load(tmp_path / "bad.npz")
