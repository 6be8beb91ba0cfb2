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
