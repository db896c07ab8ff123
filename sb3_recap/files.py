"""Atomic file writes: a crash or an interrupt while writing never leaves a truncated file in place of a good one."""

from __future__ import annotations

import contextlib
import os
import pathlib
import tempfile
from collections.abc import Iterator


@contextlib.contextmanager
def atomic_path(path: str | pathlib.Path) -> Iterator[pathlib.Path]:
    """
    A temporary path in the same folder as ``path`` to write the file to. When the block ends normally the file is
    flushed to disk and renamed over ``path``; if it raises (KeyboardInterrupt included) the temporary is removed
    and ``path`` keeps what it held.

    :param path: the file to write; its folder is created if missing.
    """
    path = pathlib.Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    handle, name = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    os.close(handle)
    temporary = pathlib.Path(name)
    try:
        yield temporary
        with open(temporary, "rb+") as file:
            os.fsync(file.fileno())
        os.replace(temporary, path)
    finally:
        if temporary.exists():
            temporary.unlink()
