"""The CLI shell: help, version, unknown verbs, and the user-error contract (exit 2, one line)."""

import subprocess
import sys

import pytest

from stars import cli
from stars.errors import UserError


def test_help_lists_every_verb(capsys):
    assert cli.main([]) == 0
    out = capsys.readouterr().out
    for verb in cli.VERBS:
        assert verb in out


def test_unknown_verb_exits_2(capsys):
    with pytest.raises(SystemExit) as e:
        cli.main(["no-such-verb"])
    assert e.value.code == 2


def test_user_error_is_one_line_exit_2(monkeypatch, capsys, tmp_path):
    import types

    mod = types.ModuleType("fake_verb")
    mod.add_arguments = lambda p: p.add_argument("path")

    def run(args):
        raise UserError(f"{args.path}: file not found")

    mod.run = run
    monkeypatch.setitem(sys.modules, "fake_verb", mod)
    monkeypatch.setitem(cli.VERBS, "info", ("fake_verb", "x"))
    rc = cli.main(["info", str(tmp_path / "missing.h5")])
    err = capsys.readouterr().err
    assert rc == 2
    assert err.count("\n") == 1 and "missing.h5: file not found" in err and "Traceback" not in err


def test_import_stars_stays_light():
    code = "import sys, stars; print(any(m in sys.modules for m in ('torch', 'sim', 'evaluation', 'pymunk')))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"


def test_console_script_version():
    out = subprocess.run([sys.executable, "-m", "stars.cli", "--version"], capture_output=True, text=True)
    assert out.returncode == 0 and out.stdout.startswith("stars ")


def test_sigterm_cleans_up_like_ctrl_c(tmp_path):
    """SIGTERM (what schedulers and torchrun send) leaves no partial or temporary file."""
    import os
    import signal
    import subprocess
    import sys
    import time

    out = tmp_path / "out"
    out.mkdir()
    proc = subprocess.Popen(
        [sys.executable, "-m", "stars.cli", "generate", "--out", str(out / "x.h5"), "--count", "20000",
         "--workers", "1", "--seed", "0"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, env={**os.environ, "OMP_NUM_THREADS": "1"})
    # wait for the store's temporary file: the handler is installed before the verb starts, and
    # the writer is then mid-stream (progress lines come only every 30 s off a terminal)
    deadline = time.time() + 120
    os.set_blocking(proc.stderr.fileno(), False)
    err = b""
    while time.time() < deadline and not any(out.iterdir()) and proc.poll() is None:
        time.sleep(0.05)
        err += proc.stderr.read() or b""
    time.sleep(0.5)
    assert proc.poll() is None, "generate ended before it could be interrupted"
    proc.send_signal(signal.SIGTERM)
    proc.wait(timeout=60)
    os.set_blocking(proc.stderr.fileno(), True)
    err += proc.stderr.read()
    assert proc.returncode == 143, err.decode()[-500:]
    assert b"terminated; no partial output was kept" in err
    assert b"Traceback" not in err
    assert list(out.iterdir()) == []


def test_verbs_other_than_pretrain_refuse_torchrun(monkeypatch, capsys, tmp_path):
    from stars.cli import main

    monkeypatch.setenv("WORLD_SIZE", "2")
    monkeypatch.setenv("RANK", "0")
    assert main(["generate", "--out", str(tmp_path / "x.h5"), "--count", "2"]) == 2
    assert "only `pretrain` runs under torchrun" in capsys.readouterr().err
    assert not (tmp_path / "x.h5").exists()
    monkeypatch.setenv("RANK", "1")  # the other ranks exit 2 too, silently
    assert main(["generate", "--out", str(tmp_path / "x.h5"), "--count", "2"]) == 2
    assert capsys.readouterr().err == ""


# --------------------------------------------------------------------------- OS errors

def _fake_verb(monkeypatch, run):
    import types

    mod = types.ModuleType("fake_verb")
    mod.add_arguments = lambda p: p.add_argument("path")
    mod.run = run
    monkeypatch.setitem(sys.modules, "fake_verb", mod)
    monkeypatch.setitem(cli.VERBS, "info", ("fake_verb", "x"))


H5_WRITE_FAILED = ("Can't decrement id ref count (file write failed: time = Wed Dec 16 03:06:46 2026\n, "
                   "filename = '/data/.g.h5.stars-tmp-0a1b2c3d-77-abcdefgh', file descriptor = 3, errno = 27, "
                   "error message = 'File too large', buf = 0x559df849e650, total write size = 42)")


@pytest.mark.parametrize("error, line", [
    (PermissionError(13, "Permission denied", "/ro/x.h5"), "/ro/x.h5: Permission denied"),
    (IsADirectoryError(21, "is a folder; expected a file name", "out"), "out: is a folder; expected a file name"),
    (OSError(28, "No space left on device", "/d/.x.h5.stars-tmp-0a1b2c3d-77-abcdefgh"),
     "/d/x.h5: No space left on device"),
    (OSError(2, "No such file or directory", "/d/.eval-scratch-abcdefgh/latents/a.png"),
     "/d: No such file or directory"),
    (OSError(21, "Is a directory", "a.rrd", "a.rrd"), "a.rrd: Is a directory"),
    (FileExistsError(17, "File exists", "runs/x"), "runs/x: File exists"),
    # h5py: the path and errno only inside the message
    (OSError(13, "Unable to synchronously create file (unable to open file: name = '/ro/.e.h5.stars-tmp-"
                 "0a1b2c3d-9-abcdefgh', errno = 13, error message = 'Permission denied', flags = 13)"),
     "/ro/e.h5: Permission denied"),
    (RuntimeError(H5_WRITE_FAILED), "/data/g.h5: File too large"),
])
def test_os_errors_are_one_line_naming_the_path(monkeypatch, capsys, error, line):
    def run(args):
        raise error

    _fake_verb(monkeypatch, run)
    assert cli.main(["info", "x"]) == 2
    err = capsys.readouterr().err
    assert err == f"stars info: error: {line}\n"


def test_other_runtime_errors_are_not_hidden(monkeypatch):
    def run(args):
        raise RuntimeError("a bug")

    _fake_verb(monkeypatch, run)
    with pytest.raises(RuntimeError, match="a bug"):
        cli.main(["info", "x"])


# --------------------------------------------------------------------------- stars clean

def _dead_pid() -> int:
    p = subprocess.Popen([sys.executable, "-c", "pass"])
    p.wait()
    return p.pid


def test_clean_removes_only_stale_temporaries_of_ours(tmp_path, capsys):
    import os
    import time

    from stars.io import host_tag

    host, dead = host_tag(), _dead_pid()
    run = tmp_path / "runs" / "a" / "checkpoints"
    run.mkdir(parents=True)
    stale_file = run / f".best.pt.stars-tmp-{host}-{dead}-abcdefgh"
    stale_dir = tmp_path / f".report.stars-tmp-{host}-{dead}-abcdefgh"
    live = tmp_path / f".x.h5.stars-tmp-{host}-{os.getpid()}-abcdefgh"
    remote = tmp_path / f".y.h5.stars-tmp-00000000-{dead}-abcdefgh"
    old_scratch = tmp_path / ".eval-scratch-abcd1234"
    new_legacy = tmp_path / ".z.h5.abcd1234.tmp"
    user = [tmp_path / "notes.tmp", tmp_path / ".x.h5.backup", run / "best.pt", tmp_path / ".eval-scratch-mine"]
    for p in (stale_file, live, remote, new_legacy, *user):
        p.write_text("x")
    stale_dir.mkdir()
    (stale_dir / "report.md").write_text("x")
    old_scratch.mkdir()
    (old_scratch / "latents").mkdir()
    two_days_ago = time.time() - 48 * 3600
    for p in (old_scratch / "latents", old_scratch):
        os.utime(p, (two_days_ago, two_days_ago))
    (tmp_path / ".w.h5.stars-tmp-00000000-1-abcdefgh").symlink_to(run / "best.pt")  # links are never ours

    assert cli.main(["clean", str(tmp_path), "--dry-run"]) == 0
    out = capsys.readouterr().out
    assert out.count("would remove") == 4  # three and the summary
    assert stale_file.exists() and stale_dir.exists() and old_scratch.exists()

    assert cli.main(["clean", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    assert "removed 3 stale temporaries" in out and "kept 3 in use or recent" in out
    for gone in (stale_file, stale_dir, old_scratch):
        assert not gone.exists(), gone
    for kept in (live, remote, new_legacy, *user):
        assert kept.exists(), kept
    assert (tmp_path / ".w.h5.stars-tmp-00000000-1-abcdefgh").is_symlink()
    # an hour limit of 0 removes what cannot be checked from here, still nothing else
    assert cli.main(["clean", str(tmp_path), "--older-than", "0"]) == 0
    assert not remote.exists() and not new_legacy.exists() and live.exists()
    assert all(p.exists() for p in user)
