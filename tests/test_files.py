"""atomic_path: the file is replaced whole or not at all, with open()'s permissions, and killed saves leave no debris."""

import multiprocessing
import os
import pathlib
import signal
import stat
import subprocess
import sys
import time

import numpy as np
import pytest

from sb3_recap.common.buffers import Episode, EpisodeBuffer
from sb3_recap.common.files import atomic_path


def test_success_replaces_the_file(tmp_path):
    path = tmp_path / "sub" / "out.txt"
    with atomic_path(path) as temporary:
        assert temporary.parent == path.parent and temporary != path
        temporary.write_text("new")
    assert path.read_text() == "new"
    assert os.listdir(path.parent) == ["out.txt"]


@pytest.mark.parametrize("error", [OSError("disk full"), KeyboardInterrupt()])
def test_failure_keeps_the_old_file_and_leaves_no_temporary(tmp_path, error):
    path = tmp_path / "out.txt"
    path.write_text("old")
    with pytest.raises(type(error)), atomic_path(path) as temporary:
        temporary.write_text("half")
        raise error
    assert path.read_text() == "old"
    assert os.listdir(tmp_path) == ["out.txt"]


def test_the_temporary_names_its_target_and_its_process(tmp_path):
    path = tmp_path / "out.txt"
    with atomic_path(path) as temporary:
        assert temporary.name.startswith(f".out.txt.tmp-{os.getpid()}-")
        temporary.write_text("new")


@pytest.mark.parametrize("umask", [0o022, 0o077, 0o002, 0o027])
def test_the_file_gets_the_permissions_open_would_give(tmp_path, umask):
    previous = os.umask(umask)
    try:
        with atomic_path(tmp_path / "out.txt") as temporary:
            temporary.write_text("new")
        with open(tmp_path / "reference.txt", "w") as file:
            file.write("new")
    finally:
        os.umask(previous)
    mode = stat.S_IMODE((tmp_path / "out.txt").stat().st_mode)
    assert mode == 0o666 & ~umask == stat.S_IMODE((tmp_path / "reference.txt").stat().st_mode)


def finished_process_id() -> int:
    process = subprocess.Popen([sys.executable, "-c", "pass"])
    process.wait()  # reaped: no process has this id any more
    return process.pid


def test_a_save_removes_the_temporaries_killed_saves_left(tmp_path):
    dead = finished_process_id()
    stale = [tmp_path / f".out.txt.tmp-{dead}-0123abcd", tmp_path / f".out.txt.tmp-{dead}-ffffffff"]
    running = tmp_path / f".out.txt.tmp-{os.getpid()}-00000000"  # this process might be writing it
    others = [tmp_path / f".other.txt.tmp-{dead}-0123abcd", tmp_path / "out.txt.tmp", tmp_path / ".out.txt.tmp-x-y"]
    for path in [*stale, running, *others]:
        path.write_text("half")
    with atomic_path(tmp_path / "out.txt") as temporary:
        temporary.write_text("new")
    assert sorted(os.listdir(tmp_path)) == sorted(path.name for path in [tmp_path / "out.txt", running, *others])


# -- killed while saving ------------------------------------------------------------------------------------------


def save_for_ever(buffer: EpisodeBuffer, path: pathlib.Path) -> None:
    while True:
        buffer.save(path)


def temporaries(folder: pathlib.Path, pid: int | None = None) -> list[str]:
    prefix = ".episodes.npz.tmp-" + ("" if pid is None else f"{pid}-")
    return [name for name in os.listdir(folder) if name.startswith(prefix)]


def test_saves_killed_20_times_leave_no_debris(tmp_path):
    """
    A child saves an episode buffer over and over and is SIGKILLed at varied moments of a save, 20 times: each new
    save removes what the killed ones left, and after one normal save the folder holds the file alone, loadable, with
    the umask's permissions.
    """
    rng = np.random.default_rng(0)
    buffer = EpisodeBuffer(observation_dim=50, action_dim=2)  # about 4 MB: a save takes a while
    for _ in range(20):
        buffer.add(
            Episode(
                observations=rng.normal(size=(1000, 50)),
                actions=rng.normal(size=(1000, 2)),
                rewards=rng.normal(size=1000),
                interventions=np.zeros(1000, dtype=bool),
                attention=np.zeros(1000, dtype=bool),
                help_requested=np.zeros(1000, dtype=bool),
                distances=np.zeros(1000),
                success=False,
                truncated=True,
            )
        )
    path = tmp_path / "episodes.npz"
    context = multiprocessing.get_context("fork")  # no interpreter start-up per child: 20 of them stay quick
    previous_umask = os.umask(0o027)
    left_behind = []
    try:
        for kill in range(20):
            child = context.Process(target=save_for_ever, args=(buffer, path), daemon=True)
            child.start()
            for _ in range(10_000):  # until this child is writing its own temporary (a bound, not a time limit)
                if temporaries(tmp_path, child.pid) or not child.is_alive():
                    break
                time.sleep(0.0005)
            time.sleep((kill % 5) * 0.002)  # then at varied moments of the save: at once up to 8 ms in
            os.kill(child.pid, signal.SIGKILL)
            child.join()
            assert child.exitcode == -signal.SIGKILL
            # each save removed the temporaries of the children killed before: at most the last one's is there
            assert set(temporaries(tmp_path)) <= set(temporaries(tmp_path, child.pid)), os.listdir(tmp_path)
            left_behind.append(len(temporaries(tmp_path)))
        buffer.save(path)  # one normal save
    finally:
        os.umask(previous_umask)
    print(f"{sum(left_behind)} of 20 killed saves left a temporary; after one normal save: {os.listdir(tmp_path)}")
    assert sum(left_behind) >= 1  # the kills did land in the middle of saves, so the clean-up was exercised
    assert os.listdir(tmp_path) == ["episodes.npz"]  # no stray files
    assert stat.S_IMODE(path.stat().st_mode) == 0o666 & ~0o027
    assert EpisodeBuffer.load(path).n_steps == 20_000
