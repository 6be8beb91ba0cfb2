"""Atomic writes: all or nothing, ordinary permissions."""

import os
import stat

import pytest

from stars.io import atomic_path, write_json_atomic


def test_atomic_write_publishes_with_umask_permissions(tmp_path):
    path = write_json_atomic(tmp_path / "a.json", {"x": 1})
    assert path.read_text().strip().startswith("{")
    mode = stat.S_IMODE(os.stat(path).st_mode)
    umask = os.umask(0)
    os.umask(umask)
    assert mode == 0o666 & ~umask
    assert [p.name for p in tmp_path.iterdir()] == ["a.json"]


def test_interrupted_write_keeps_previous_and_leaves_nothing(tmp_path):
    path = tmp_path / "out.txt"
    path.write_text("old")
    with pytest.raises(KeyboardInterrupt):
        with atomic_path(path) as tmp:
            with open(tmp, "w") as f:
                f.write("half")
            raise KeyboardInterrupt
    assert path.read_text() == "old"
    assert [p.name for p in tmp_path.iterdir()] == ["out.txt"]
