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
        [sys.executable, "-m", "stars.cli", "generate", "--out", str(out / "x.h5"), "--count", "2000",
         "--workers", "1", "--seed", "0"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, env={**os.environ, "OMP_NUM_THREADS": "1"})
    # wait for the progress bar: the handler is installed before the verb starts
    deadline = time.time() + 120
    os.set_blocking(proc.stderr.fileno(), False)
    err = b""
    while time.time() < deadline and b"%" not in err and proc.poll() is None:
        time.sleep(0.2)
        err += proc.stderr.read() or b""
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
