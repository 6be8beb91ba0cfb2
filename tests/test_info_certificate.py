"""`stars info --certificate` prints the context certificate of every node task."""

from __future__ import annotations

from stars.cli import main


def test_info_prints_a_certificate_row_per_node_task(tmp_path, capsys):
    path = tmp_path / "s.h5"
    assert main(["generate", "--out", str(path), "--count", "40", "--seed", "2", "--no-progress"]) == 0
    capsys.readouterr()
    assert main(["info", str(path), "--certificate", "--certificate-windows", "40"]) == 0
    out = capsys.readouterr().out
    table = out[out.index("context certificate"):].splitlines()
    rows = [r for r in table if r.startswith("| ") and not r.startswith("| task") and "---" not in r]
    assert sorted(r.split("|")[1].strip() for r in rows) == ["cause", "observed"]


def test_bad_certificate_window_count_is_one_line(tmp_path, capsys):
    assert main(["info", str(tmp_path / "none.h5"), "--certificate-windows", "0"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--certificate-windows" in err[0]
