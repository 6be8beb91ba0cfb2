"""Smoke test: `stars quickstart --budget tiny` runs the whole pipeline into one folder."""

import json

import pytest

from stars.cli import main


@pytest.mark.slow
def test_quickstart_tiny(tmp_path, capsys):
    pytest.importorskip("sim.generate")
    out = tmp_path / "qs"
    assert main(["quickstart", "--out", str(out), "--budget", "tiny", "--no-progress"]) == 0
    printed = capsys.readouterr().out
    assert str((out / "report").resolve()) in printed
    report = (out / "report" / "report.md").read_text()
    for method in ("STARS-Ho", "STARS-He", "Weighted random", "MLP (raw)", "Random encoder (He)"):
        assert method in report
    res = json.loads((out / "report" / "results.json").read_text())
    assert [t["name"] for t in res["tasks"]] == ["cause", "competence", "surprise", "intention"]
    assert (out / "runs" / "tiny-he" / "checkpoints").is_dir()
    # a second run into a non-empty folder is refused (exit 2) unless --force
    assert main(["quickstart", "--out", str(out), "--budget", "tiny", "--no-progress"]) == 2
