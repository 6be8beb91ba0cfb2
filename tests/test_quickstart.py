"""Smoke test: `stars quickstart --budget tiny` runs the whole pipeline into one folder."""

import json

import pytest

from stars.cli import main


@pytest.mark.slow
def test_quickstart_tiny(tmp_path, capsys):
    pytest.importorskip("sim.generate")
    out = tmp_path / "qs"
    out.mkdir()
    mine = out / "mine.txt"
    mine.write_text("not the quickstart's\n")
    stamp = mine.stat().st_mtime_ns
    argv = ["quickstart", "--out", str(out), "--budget", "tiny", "--no-progress", "--threads", "1"]
    # a folder holding a file the quickstart did not write: refused, unless --force
    assert main(argv) == 2
    assert "stars did not write" in capsys.readouterr().err
    assert main([*argv, "--force"]) == 0
    printed = capsys.readouterr().out
    assert str((out / "report").resolve()) in printed
    report = (out / "report" / "report.md").read_text()
    # the report's opening summary (chance levels, best rows, caveats) is printed at the end
    summary = report[report.index("## Summary"):report.index("## Protocol")].strip()
    assert summary in printed and "Caveats (found automatically)" in summary
    for method in ("STARS-Ho", "STARS-He", "Weighted random", "MLP (raw)", "Random encoder (He)"):
        assert method in report
    res = json.loads((out / "report" / "results.json").read_text())
    assert [t["name"] for t in res["tasks"]] == ["cause", "competence", "surprise", "intention"]
    assert (out / "runs" / "tiny-he" / "checkpoints").is_dir()
    # what it wrote beside the user's file, which is untouched
    assert mine.read_text() == "not the quickstart's\n" and mine.stat().st_mtime_ns == stamp
    assert {"synthetic.h5", "runs", "report", "mine.txt"} <= {p.name for p in out.iterdir()}
    # a second run into the folder of an earlier quickstart is refused (exit 2) unless --force
    mine.unlink()
    assert main(argv) == 2
    assert "earlier `stars quickstart`" in capsys.readouterr().err
