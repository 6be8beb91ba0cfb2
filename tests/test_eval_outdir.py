"""`--out` never costs a user a file: evaluate (and the owned-folder rules of stars.outdir) keep
every file they did not write, bytes and modification times, with or without --force."""

from __future__ import annotations

import hashlib
import json
import os

import pytest
import torch

from evaluation.testing import write_toy_store
from stars.cli import main
from stars.errors import UserError
from stars.outdir import MARKER, OutDir, read_marker

torch.set_num_threads(1)


def snapshot(folder) -> dict[str, tuple]:
    """Every file and folder under ``folder``: content digest, mtime (ns) and mode."""
    out = {}
    for root, dirs, files in os.walk(folder):
        for name in dirs + files:
            p = os.path.join(root, name)
            st = os.lstat(p)
            digest = None
            if os.path.isfile(p):
                with open(p, "rb") as fh:
                    digest = hashlib.sha256(fh.read()).hexdigest()
            out[os.path.relpath(p, folder)] = (digest, st.st_mtime_ns if digest else None, st.st_mode)
    return out


@pytest.fixture(scope="module")
def toy(tmp_path_factory):
    from stars.train import pretrain

    d = tmp_path_factory.mktemp("outdir")
    data = d / "data"
    data.mkdir()
    store = write_toy_store(data / "toy.h5", num=40)
    (data / "README.txt").write_text("my recordings\n")
    run = pretrain([str(store)], "tiny-he", d / "runs" / "he", epochs=1, progress=False)
    return d, store, run


def _evaluate(store, run, out, *extra, seeds="1"):
    return main(["evaluate", "--run", str(run), "--data", str(store), "--seeds", seeds, "--fractions", "1",
                 "--baselines", "weighted-random", "--no-plots", "--no-progress", "--out", str(out), *extra])


@pytest.mark.parametrize("which", ["run", "data"])
def test_out_at_a_run_or_data_folder_keeps_every_file(toy, which, capsys):
    _, store, run = toy
    target = run if which == "run" else store.parent
    before = snapshot(target)
    assert len(before) >= 2
    # refused without --force: one line, nothing written
    assert _evaluate(store, run, target) == 2
    err = capsys.readouterr().err
    # a data folder holds the user's files; a run folder pretrain's (listed in its marker)
    why = "stars did not write" if which == "data" else "the output of `stars pretrain`"
    assert why in err and "--force" in err and "Traceback" not in err
    assert err.count("\n") == 1 and snapshot(target) == before
    # with --force the report goes beside them; every file of theirs is unchanged
    assert _evaluate(store, run, target, "--force") == 0
    after = snapshot(target)
    assert {k: v for k, v in after.items() if k in before and k != MARKER} == \
        {k: v for k, v in before.items() if k != MARKER}  # the marker gains the report's entries
    added = {k.split(os.sep)[0] for k in set(after) - set(before)}
    assert added - {MARKER} == {"report.md", "results.csv", "results.json"}  # --no-plots: no plots/
    assert {n for n, w in read_marker(target).items() if w == "evaluate"} == added - {MARKER}
    # a second report (other numbers) replaces the first, and still nothing else
    first = (target / "results.csv").read_bytes()
    assert _evaluate(store, run, target, "--force", seeds="2") == 0
    assert (target / "results.csv").read_bytes() != first
    again = snapshot(target)
    assert {k: v for k, v in again.items() if k in before and k != MARKER} == \
        {k: v for k, v in before.items() if k != MARKER}
    assert {k.split(os.sep)[0] for k in set(again) - set(before)} == added


def test_a_report_folder_is_replaced_but_what_the_user_added_stays(toy, tmp_path):
    _, store, run = toy
    out = tmp_path / "rep"
    assert _evaluate(store, run, out) == 0  # a new folder
    assert _evaluate(store, run, out, seeds="2") == 0  # its own earlier report: no --force needed
    (out / "my-notes.txt").write_text("keep me\n")
    assert _evaluate(store, run, out) == 2  # now it holds a file stars did not write
    notes = snapshot(out)["my-notes.txt"]
    assert _evaluate(store, run, out, "--force") == 0
    assert snapshot(out)["my-notes.txt"] == notes
    assert json.loads((out / "results.json").read_text())["config"]["seeds"] == 1


def test_a_file_of_the_same_name_is_never_overwritten(toy, tmp_path, capsys):
    _, store, run = toy
    out = tmp_path / "mine"
    out.mkdir()
    (out / "report.md").write_text("my own report\n")
    before = snapshot(out)
    assert _evaluate(store, run, out, "--force") == 2
    err = capsys.readouterr().err
    assert "report.md" in err and "not replaced" in err and snapshot(out) == before
    # --out naming a file
    f = tmp_path / "file.txt"
    f.write_text("x")
    assert _evaluate(store, run, f, "--force") == 2
    assert "not a folder" in capsys.readouterr().err and f.read_text() == "x"


def test_predictions_follow_the_same_rule(tmp_path, capsys):
    p = tmp_path / "vlm.csv"
    p.write_text("prediction,reference\navoid,avoid\nfollow,avoid\n")
    out = tmp_path / "o"
    out.mkdir()
    (out / "keep.txt").write_text("k")
    assert main(["evaluate", "--predictions", str(p), "--out", str(out)]) == 2
    assert main(["evaluate", "--predictions", str(p), "--out", str(out), "--force"]) == 0
    assert (out / "keep.txt").read_text() == "k" and (out / "predictions_scores.csv").exists()


def test_outdir_rules(tmp_path):
    d = tmp_path / "q"
    od = OutDir(d, "quickstart", keep_own=True)
    od.check()  # missing: fine
    od.claim("a.h5", "runs")
    (d / "a.h5").write_text("1")
    (d / "runs").mkdir()
    (d / "runs" / "x").write_text("2")
    with pytest.raises(UserError, match="earlier `stars quickstart`"):
        OutDir(d, "quickstart", keep_own=True).check()
    (d / "user.txt").write_text("u")
    with pytest.raises(UserError, match="stars did not write"):
        OutDir(d, "quickstart", keep_own=True, force=False).check()
    forced = OutDir(d, "quickstart", force=True, keep_own=True)
    forced.check()
    with pytest.raises(UserError, match="user.txt"):
        forced.claim("user.txt")
    assert sorted(forced.clear_own()) == ["a.h5", "runs"]
    assert sorted(os.listdir(d)) == [MARKER, "user.txt"] and read_marker(d) == {}
    # another writer's entries are not this writer's to replace
    OutDir(d, "tune", force=True).claim("best.json")
    (d / "best.json").write_text("{}")
    with pytest.raises(UserError, match="`stars tune` wrote it"):
        OutDir(d, "quickstart", force=True).claim("best.json")
    # a corrupt marker vouches for nothing
    (d / MARKER).write_text("{not json")
    assert read_marker(d) == {}
    with pytest.raises(UserError, match="stars did not write"):
        OutDir(d, "tune").check()


def test_publish_merges_entry_by_entry_beside_other_files(tmp_path):
    d = tmp_path / "r"
    d.mkdir()
    (d / "theirs").mkdir()
    (d / "theirs" / "f").write_text("t")
    before = snapshot(d)
    od = OutDir(d, "evaluate", force=True)
    for k, names in enumerate((("a", "b"), ("a",))):
        staged = od.staging()
        for n in names:
            (staged / n).write_text(str(k))
        od.publish(staged)
        assert not staged.exists()
    assert sorted(os.listdir(d)) == [MARKER, "a", "theirs"]  # "b" was this writer's and is stale
    assert (d / "a").read_text() == "1" and read_marker(d) == {"a": "evaluate"}
    assert {k: v for k, v in snapshot(d).items() if k in before} == before
    assert not [n for n in os.listdir(tmp_path) if n.startswith(".")]  # no temporary left
