"""`generate` and `import` refuse to replace an existing output without `--force`, and even with
it replace only a store stars wrote; `import --no-progress` is quiet."""

from __future__ import annotations

import os

import pytest

from stars.cli import main


def _csv(path):
    rows = ["group,time,agent,x,y"]
    for g in range(3):
        for a in range(2):
            rows += [f"s{g},{0.2 * k:.1f},p{a},{0.1 * k * (a + 1):.2f},{a}" for k in range(30)]
    path.write_text("\n".join(rows) + "\n")
    return path


def _argv(kind, tmp_path, out):
    if kind == "generate":
        return ["generate", "--out", str(out), "--count", "3", "--seed", "1", "--no-progress"]
    return ["import", "csv", str(_csv(tmp_path / "in.csv")), "--out", str(out), "--window", "4", "--no-progress"]


def _state(p):
    return p.read_bytes(), os.stat(p).st_mtime_ns


@pytest.mark.parametrize("kind", ["generate", "import"])
def test_existing_store_needs_force_and_other_files_are_never_replaced(kind, tmp_path, capsys):
    out = tmp_path / "s.h5"
    assert main(_argv(kind, tmp_path, out)) == 0
    before = _state(out)
    capsys.readouterr()
    assert main(_argv(kind, tmp_path, out)) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--force" in err[0] and "Traceback" not in err[0]
    assert _state(out) == before
    assert main(_argv(kind, tmp_path, out) + ["--force"]) == 0  # our own store: replaced
    capsys.readouterr()  # (split warnings of the run)
    mine = tmp_path / "mine.h5"
    mine.write_bytes(b"not a store of stars")
    before = _state(mine)
    assert main(_argv(kind, tmp_path, mine) + ["--force"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "not replaced" in err[-1]
    assert _state(mine) == before


def test_import_no_progress_writes_no_bar(tmp_path, capsys):
    assert main(_argv("import", tmp_path, tmp_path / "q.h5")) == 0
    err = capsys.readouterr().err
    assert "\r" not in err and "window/s" not in err and "writing" not in err


def test_generate_stratify_puts_every_class_in_every_split(tmp_path, capsys):
    import numpy as np

    from stars.store import Store

    out = tmp_path / "g.h5"
    assert main(["generate", "--out", str(out), "--count", "60", "--seed", "3", "--no-progress",
                 "--stratify", "competence"]) == 0
    with Store(out) as st:
        comp = st.graph_label_array("competence")
        splits = st.splits
        for s in ("train", "val", "test"):
            assert set(np.unique(comp[splits == s]).tolist()) == {0, 1}, s
    again = tmp_path / "again.h5"
    assert main(["generate", "--out", str(again), "--count", "60", "--seed", "3", "--no-progress",
                 "--stratify", "competence"]) == 0
    assert out.read_bytes() == again.read_bytes()
    capsys.readouterr()
    assert main(["generate", "--out", str(tmp_path / "s.h5"), "--count", "60", "--index-range", "0:30",
                 "--stratify", "competence", "--no-progress"]) == 2
    assert "--stratify" in capsys.readouterr().err


def test_merge_refuses_an_existing_out_without_force(tmp_path, capsys):
    a = tmp_path / "a.h5"
    assert main(_argv("generate", tmp_path, a)) == 0
    out = tmp_path / "m.h5"
    assert main(["merge", str(a), "--out", str(out), "--no-progress"]) == 0
    before = _state(out)
    capsys.readouterr()
    assert main(["merge", str(a), "--out", str(out), "--no-progress"]) == 2
    assert "--force" in capsys.readouterr().err and _state(out) == before
    assert main(["merge", str(a), "--out", str(out), "--no-progress", "--force"]) == 0
