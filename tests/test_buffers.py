"""EpisodeBuffer (sb3_recap/buffers.py): filling, reading, and .npz files that survive crashes and refuse bad input."""

import os
import signal
import zipfile

import numpy as np
import pytest

from sb3_recap.buffers import (
    EPISODE_FIELDS,
    FORMAT_VERSION,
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
    step_bytes = 10 * (OBS_DIM * 4 + ACT_DIM * 4 + 8 + 4 * 1 + 8)  # four bool flags per step
    assert buffer.nbytes() == step_bytes + 8 * len(EPISODE_FIELDS) * 3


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


def test_add_accepts_nan_distances():
    buffer = EpisodeBuffer(OBS_DIM, ACT_DIM)
    buffer.add(make_episode(np.random.default_rng(5), 3, nan_distances=True))
    assert np.all(np.isnan(buffer.distances))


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


def test_load_wrong_version_says_which(tmp_path):
    path = tmp_path / "bad.npz"
    write_wrong_version(tmp_path, path)
    with pytest.raises(ValueError, match="999"):
        EpisodeBuffer.load(path)


def test_load_missing_file(tmp_path):
    with pytest.raises(FileNotFoundError):
        EpisodeBuffer.load(tmp_path / "nothing.npz")


def test_version_1_file_without_paused_flags_loads(tmp_path):
    buffer = filled_buffer()
    path = buffer.save(tmp_path / "current.npz")
    with np.load(path, allow_pickle=False) as archive:
        contents = {name: archive[name] for name in archive.files if name != "paused"}
    contents["version"] = np.array(1)
    np.savez(tmp_path / "old.npz", **contents)
    loaded = EpisodeBuffer.load(tmp_path / "old.npz")
    assert loaded.n_steps == buffer.n_steps and not loaded.paused.any()
    np.testing.assert_array_equal(loaded.observations, buffer.observations)


# -- interrupts while an episode is appended ----------------------------------------------------------------------


@pytest.mark.parametrize("number", [signal.SIGINT, signal.SIGTERM])
def test_a_signal_during_add_arrives_after_the_whole_episode_is_in(monkeypatch, number):
    buffer = filled_buffer()
    append = buffer._append

    def append_with_a_signal_half_way(steps, episode, length):
        signal.raise_signal(number)  # the handler runs now, in this thread, before the episode is appended
        append(steps, episode, length)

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
