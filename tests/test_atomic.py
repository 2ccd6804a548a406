"""navbench.atomic.write_atomically: the one way files are written (store, datasets, truth cache, figures)."""

from __future__ import annotations

import os

import pytest

from navbench.atomic import write_atomically


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def test_a_written_file_gets_the_permissions_open_would_give(tmp_path):
    path = write_atomically(tmp_path / "sub" / "f.json", lambda tmp: open(tmp, "w").write("{}"))
    assert path.read_text() == "{}"
    assert oct(path.stat().st_mode & 0o777) == oct(0o666 & ~_umask())  # mkstemp alone would give 0o600
    assert [p.name for p in path.parent.iterdir()] == ["f.json"]  # no temporary file left


def test_a_failed_write_leaves_the_old_file_and_no_temporary(tmp_path):
    path = tmp_path / "f.txt"
    path.write_text("old")

    def fails(tmp):
        open(tmp, "w").write("half")
        raise RuntimeError("disk full")

    with pytest.raises(RuntimeError, match="disk full"):
        write_atomically(path, fails)
    assert path.read_text() == "old" and [p.name for p in tmp_path.iterdir()] == ["f.txt"]
