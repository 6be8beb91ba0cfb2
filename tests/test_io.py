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


# --------------------------------------------------------------------------- temporary names

def _dead_pid() -> int:
    """The id of a process that has exited (and been reaped)."""
    import subprocess
    import sys

    p = subprocess.Popen([sys.executable, "-c", "pass"])
    p.wait()
    return p.pid


def test_temporary_names_say_whose_they_are(tmp_path):
    from stars.io import host_tag, parse_temporary, target_name

    seen = []
    with atomic_path(tmp_path / "store.h5") as tmp:
        seen.append(os.path.basename(tmp))
    t = parse_temporary(seen[0])
    assert t is not None and not t.legacy
    assert (t.target, t.host, t.pid) == ("store.h5", host_tag(), os.getpid())
    assert t.stale() is False  # this process is alive
    assert target_name(tmp_path / seen[0] / "plots" / "a.png") == str(tmp_path / "store.h5" / "plots" / "a.png")
    # the names STARS used before are recognised by their exact shape, and nothing else is
    assert parse_temporary(".store.h5.k3j_9zqa.tmp").legacy
    assert parse_temporary(".eval-scratch-abcdefgh").target is None
    for name in ("store.h5", ".store.h5", "store.h5.tmp", ".store.h5.toolongrandom.tmp", "notes.stars-tmp",
                 ".a.stars-tmp-zzzzzzzz-1-abcdefgh", ".eval-scratch-abc"):
        assert parse_temporary(name) is None, name


def test_a_new_write_removes_only_stale_temporaries_of_its_target(tmp_path):
    from stars.io import host_tag

    host, dead = host_tag(), _dead_pid()
    stale = tmp_path / f".out.txt.stars-tmp-{host}-{dead}-abcdefgh"
    stale_dir = tmp_path / f".out.txt.stars-tmp-{host}-{dead}-abcdefg2"
    live = tmp_path / f".out.txt.stars-tmp-{host}-{os.getpid()}-abcdefgh"
    other_host = tmp_path / f".out.txt.stars-tmp-00000000-{dead}-abcdefgh"
    other_target = tmp_path / f".other.txt.stars-tmp-{host}-{dead}-abcdefgh"
    user = tmp_path / ".out.txt.backup"
    for p in (stale, live, other_host, other_target, user):
        p.write_text("x")
    stale_dir.mkdir()
    (stale_dir / "inside").write_text("x")
    write_json_atomic(tmp_path / "out.txt", {"a": 1})
    assert not stale.exists() and not stale_dir.exists()
    assert all(p.exists() for p in (live, other_host, other_target, user))


def test_out_that_is_a_folder_or_under_a_file_is_an_os_error_naming_it(tmp_path):
    (tmp_path / "d").mkdir()
    (tmp_path / "f").write_text("keep")
    with pytest.raises(IsADirectoryError) as e:
        write_json_atomic(tmp_path / "d", {})
    assert e.value.filename == str(tmp_path / "d")
    with pytest.raises(NotADirectoryError):
        write_json_atomic(tmp_path / "f" / "x.json", {})
    assert (tmp_path / "f").read_text() == "keep"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["d", "f"]


def test_failed_write_names_the_target_not_the_temporary(tmp_path, monkeypatch):
    import errno

    def full(self, *a, **k):
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr("pathlib.Path.write_text", full)
    with pytest.raises(OSError) as e:
        from stars.io import write_text_atomic

        write_text_atomic(tmp_path / "a.txt", "x")
    assert e.value.errno == errno.ENOSPC and e.value.filename == str(tmp_path / "a.txt")
    assert list(tmp_path.iterdir()) == []


# --------------------------------------------------------------------------- HDF5 writes

def _fill_disk_after(monkeypatch, budget: int, most: int = 1 << 30):
    """Make every write past ``budget`` bytes fail as a full disk does (and write at most
    ``most`` bytes per call, as a kernel may)."""
    import errno

    import stars.io as sio

    state = {"left": budget}

    def pwrite(fd, data, offset):
        if state["left"] <= 0:
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        n = min(len(data), state["left"], most)
        state["left"] -= n
        return os.pwrite(fd, bytes(data[:n]), offset)  # short writes too, as a filling disk gives

    monkeypatch.setattr(sio, "_pwrite", pwrite)


@pytest.mark.parametrize("budget", [0, 3000, 60000])
def test_full_disk_during_an_hdf5_write_is_one_os_error_and_no_file(tmp_path, monkeypatch, budget):
    import errno

    import h5py
    import numpy as np

    from stars.io import atomic_h5

    path = tmp_path / "x.h5"
    path.write_bytes(b"previous")
    open_files = len(h5py.h5f.get_obj_ids(types=h5py.h5f.OBJ_FILE))
    _fill_disk_after(monkeypatch, budget)
    with pytest.raises(OSError) as e:
        with atomic_h5(path) as h5:
            h5.create_dataset("a", data=np.arange(200_000.0), chunks=(4096,), compression="gzip")
            h5.attrs["note"] = "x" * 1000
    assert e.value.errno == errno.ENOSPC and e.value.filename == str(path)
    assert path.read_bytes() == b"previous"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["x.h5"]
    # HDF5 closed the file: nothing is left for the library to flush (and crash on) at exit
    assert len(h5py.h5f.get_obj_ids(types=h5py.h5f.OBJ_FILE)) == open_files


def test_hdf5_write_that_fits_is_an_ordinary_readable_file(tmp_path, monkeypatch):
    import h5py
    import numpy as np

    from stars.io import atomic_h5, current_umask

    _fill_disk_after(monkeypatch, 10**9, most=1000)  # short writes are completed, not lost
    with atomic_h5(tmp_path / "x.h5", libver="earliest") as h5:
        h5.create_dataset("a", data=np.arange(100_000.0), chunks=(4096,), compression="gzip")
    mode = stat.S_IMODE(os.stat(tmp_path / "x.h5").st_mode)
    assert mode == 0o666 & ~current_umask()
    with h5py.File(tmp_path / "x.h5", "r") as h5:
        np.testing.assert_array_equal(h5["a"][()], np.arange(100_000.0))
