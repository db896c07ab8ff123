"""atomic_path: the file is replaced whole or not at all."""

import os

import pytest

from sb3_recap.files import atomic_path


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
