"""Atomic file writes: a crash or an interrupt while writing never leaves a truncated file in place of a good one."""

from __future__ import annotations

import contextlib
import glob
import os
import pathlib
import secrets
from collections.abc import Callable, Iterator

from sb3_recap.common.utils import signals_deferred

TEMPORARY_INFIX = ".tmp-"  # a temporary of "model.zip" is ".model.zip.tmp-<pid>-<random>", beside it


def temporary_name(path: pathlib.Path) -> pathlib.Path:
    """A fresh temporary path for ``path``: hidden, in its folder, naming the target and the writing process."""
    return path.with_name(f".{path.name}{TEMPORARY_INFIX}{os.getpid()}-{secrets.token_hex(4)}")


def stale_temporaries(path: pathlib.Path) -> list[pathlib.Path]:
    """
    Temporaries of ``path`` that no running process is writing: left by a process killed while saving (SIGKILL, a
    power cut), which ran no clean-up.
    """
    stale = []
    for candidate in path.parent.glob(glob.escape(f".{path.name}{TEMPORARY_INFIX}") + "*"):
        pid = candidate.name[len(f".{path.name}{TEMPORARY_INFIX}") :].split("-")[0]
        if pid.isdigit() and not _running(int(pid)):
            stale.append(candidate)
    return stale


def _running(pid: int) -> bool:
    if os.name != "posix":
        return True  # no signal-0 probe elsewhere (on Windows os.kill would end the process): keep the file
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True  # another user's process
    return True


def save_atomically(save: Callable[[pathlib.Path], None], path: str | pathlib.Path) -> None:
    """
    An SB3 ``save(path)`` written atomically: ``.zip`` appended as SB3 does, then ``save`` writes a temporary file in
    the same folder that is flushed and renamed over the path (:func:`atomic_path`).
    """
    final = pathlib.Path(path)
    if final.suffix == "":
        final = final.with_suffix(".zip")
    with atomic_path(final) as temporary:
        save(temporary)  # the temporary's ".tmp-..." suffix keeps SB3 from adding .zip


@contextlib.contextmanager
def atomic_path(path: str | pathlib.Path) -> Iterator[pathlib.Path]:
    """
    A temporary path in the same folder as ``path`` to write the file to. When the block ends normally the file is
    flushed to disk and renamed over ``path``; if it raises (KeyboardInterrupt included) the temporary is removed
    and ``path`` keeps what it held. Temporaries of ``path`` left by killed processes are removed first. The file
    gets the permissions ``open()`` would give a new file (0o666 less the umask).

    Ctrl-C and SIGTERM are held until the file is in place (:func:`~sb3_recap.common.utils.signals_deferred`): an
    interrupt never costs the save in progress.

    :param path: the file to write; its folder is created if missing.
    """
    with signals_deferred():
        yield from _atomic_path(path)


def _atomic_path(path: str | pathlib.Path) -> Iterator[pathlib.Path]:
    path = pathlib.Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    for stale in stale_temporaries(path):
        with contextlib.suppress(FileNotFoundError):  # another save to the same path removed it first
            stale.unlink()
    while True:
        temporary = temporary_name(path)
        try:
            # created as open() creates a file, mode 0o666 less the umask (mkstemp would make it 0o600)
            os.close(os.open(temporary, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666))
            break
        except FileExistsError:
            continue
    try:
        yield temporary
        with open(temporary, "rb+") as file:
            os.fsync(file.fileno())
        os.replace(temporary, path)
    finally:
        if temporary.exists():
            temporary.unlink()
