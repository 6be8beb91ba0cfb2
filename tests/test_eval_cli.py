"""CLI hygiene of `stars evaluate` and `stars quickstart` (issue 15, items 5 and 6): progress
through stars.progress (no carriage return off a terminal, --no-progress), --threads, defaults in
--help, and the quickstart's folder under .gitignore."""

from __future__ import annotations

import json
import shutil
import subprocess
from pathlib import Path

import pytest
import torch

from evaluation.testing import write_toy_store
from stars.cli import build_parser, main

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def toy(tmp_path_factory):
    from stars.train import pretrain

    torch.set_num_threads(1)
    d = tmp_path_factory.mktemp("evalcli")
    store = write_toy_store(d / "toy.h5", num=40)
    run = pretrain([str(store)], "tiny-ho", d / "run", epochs=1, progress=False)
    return d, store, run


def _argv(store, run, out, *extra):
    return ["evaluate", "--run", str(run), "--data", str(store), "--seeds", "1", "--fractions", "1",
            "--baselines", "weighted-random", "--tasks", "fast", "--bootstrap", "0", "--no-plots",
            "--out", str(out), *extra]


def test_progress_is_lines_off_a_terminal(toy, capsys, monkeypatch):
    import stars.progress

    d, store, run = toy
    monkeypatch.setattr(stars.progress, "LINE_INTERVAL_S", 0.0)  # a line per step
    assert main(_argv(store, run, d / "p1")) == 0
    err = capsys.readouterr().err
    assert "evaluate: " in err and " step" in err
    assert "\r" not in err  # captured stderr is no terminal: plain lines, no redraws
    assert main(_argv(store, run, d / "p2", "--no-progress")) == 0
    assert "evaluate: " not in capsys.readouterr().err


def test_threads(toy, capsys, monkeypatch):
    d, store, run = toy
    before = torch.get_num_threads()
    try:
        assert main(_argv(store, run, d / "t1", "--no-progress", "--threads", "2")) == 0
        assert torch.get_num_threads() == 2
        monkeypatch.setenv("STARS_EVAL_THREADS", "3")
        assert main(_argv(store, run, d / "t2", "--no-progress")) == 0  # no --threads: the environment's
        assert torch.get_num_threads() == 3
        capsys.readouterr()
        assert main(_argv(store, run, d / "t3", "--no-progress", "--threads", "0")) == 2
        err = capsys.readouterr().err
        assert "--threads 0" in err and err.count("\n") == 1 and not (d / "t3").exists()
    finally:
        torch.set_num_threads(before)


def _verb_parser(verb):
    import importlib

    from stars.cli import VERBS

    _, subs = build_parser()
    importlib.import_module(VERBS[verb][0]).add_arguments(subs[verb])
    return subs[verb]


@pytest.mark.parametrize("verb", ["evaluate", "quickstart"])
def test_help_shows_every_default(verb):
    p = _verb_parser(verb)
    for a in p._actions:
        if a.dest != "help":
            assert a.help and "default" in a.help, f"stars {verb} {a.option_strings}: no default in --help"
    text = p.format_help()
    if verb == "evaluate":
        from evaluation.subsets import DEFAULT_FRACTIONS

        assert list(DEFAULT_FRACTIONS) == [0.01, 0.05, 0.1, 0.25, 0.5, 1.0]
        assert "(default: 0.01 0.05 0.1 0.25 0.5 1)" in " ".join(text.split())
    else:
        assert "(default: out/quickstart" in " ".join(text.split())


def test_quickstart_folder_is_documented_and_ignored():
    from stars.commands.quickstart import DEFAULT_OUT

    assert _verb_parser("quickstart").get_default("out") == DEFAULT_OUT == "out/quickstart"
    assert "out/quickstart" in (ROOT / "docs" / "evaluation.md").read_text()
    git = shutil.which("git")
    if git is None or subprocess.run([git, "-C", str(ROOT), "rev-parse"], capture_output=True).returncode:
        pytest.skip("not a git checkout")
    for path in ("out/quickstart/synthetic.h5", "out/quickstart/report/report.md", "out/quickstart/runs/cpu-he/config.json"):
        r = subprocess.run([git, "-C", str(ROOT), "check-ignore", "-q", "--no-index", path])
        assert r.returncode == 0, f"{path} is not ignored by .gitignore"


def test_quickstart_threads_refused(capsys, tmp_path):
    assert main(["quickstart", "--out", str(tmp_path / "q"), "--threads", "0", "--no-progress"]) == 2
    assert "--threads 0" in capsys.readouterr().err and not (tmp_path / "q").exists()


def test_the_report_carries_the_context_certificate_of_node_tasks(tmp_path):
    """On by default for node tasks (the same rows as `stars info --certificate` gives), off with
    --no-certificate; graph tasks get none."""
    from evaluation.certificate import certificate
    from sim.generate import GenerateConfig, generate_store
    from stars.cli import main

    store = generate_store(GenerateConfig(out=tmp_path / "g.h5", count=40, seed=2, progress=False)).path
    base = ["evaluate", "--data", str(store), "--fractions", "1.0", "--seeds", "1", "--baselines",
            "weighted-random", "--no-plots", "--no-progress"]
    assert main([*base, "--tasks", "cause", "intention", "--out", str(tmp_path / "r")]) == 0
    res = json.loads((tmp_path / "r" / "results.json").read_text())
    rows = res["extra"]["certificate"]
    assert [r["task"] for r in rows] == ["cause"]
    want = certificate(store, tasks=["cause"], max_windows=3000, seed=0)[0]
    assert rows[0]["local_f1"] == pytest.approx(want.local_f1) and rows[0]["whole_f1"] == pytest.approx(want.whole_f1)
    assert "## Context certificate" in (tmp_path / "r" / "report.md").read_text()
    assert main([*base, "--tasks", "cause", "--no-certificate", "--out", str(tmp_path / "s")]) == 0
    assert "certificate" not in json.loads((tmp_path / "s" / "results.json").read_text())["extra"]
    assert "## Context certificate" not in (tmp_path / "s" / "report.md").read_text()
