"""``stars import csv``, ``stars info`` and ``stars merge`` end to end, and their errors."""

import h5py
import numpy as np
import pytest

from stars import cli
from stars.commands import importer
from stars.store import Store


def make_csv(path, groups=4, agents=3, seconds=10, rate=2.0):
    """Agents walking straight lines at ``rate`` Hz; agent 0 of every group is the robot."""
    rows = ["group,time,agent,x,y,type,label_act"]
    for g in range(groups):
        for k in range(int(seconds * rate) + 1):
            t = k / rate
            for a in range(agents):
                kind = "robot" if a == 0 else "human"
                act = "" if a == 0 else ("walk" if (a + g) % 2 else "wait")
                rows.append(f"scene{g},{t:.2f},{a},{0.5 * t + a:.3f},{a * 1.5 - g:.3f},{kind},{act}")
    path.write_text("\n".join(rows) + "\n")
    return path


def run(capsys, *argv):
    rc = cli.main([str(a) for a in argv])
    out = capsys.readouterr()
    return rc, out.out, out.err


def test_import_info_merge(tmp_path, capsys):
    csv = make_csv(tmp_path / "walk.csv")
    out = tmp_path / "walk.h5"
    rc, stdout, err = run(capsys, "import", "csv", csv, "--out", out, "--window", 4, "--rate", 5, "--stride", 2,
                          "--split-seed", 3)
    assert rc == 0, err
    # 10 s at 5 Hz = 51 grid steps; 20-step windows every 10 steps: starts 0, 10, 20, 30 -> 4 per group
    assert "wrote 16 windows (4 groups" in stdout and str(out) in stdout
    with Store(out) as st:
        assert len(st) == 16 and st.info.window_steps == 20 and st.info.rate == 5.0
        assert st[0].tau.tolist() == [0, 1, 1] and st[0].meta["agents"] == ["0", "1", "2"]
        by_group = {}
        for g, s in zip(st.groups, st.splits, strict=True):
            assert by_group.setdefault(g, s) == s
    rc, stdout, _ = run(capsys, "info", out)
    assert rc == 0
    assert "16 windows, 4 groups" in stdout and "min 3, median 3, max 3" in stdout
    assert "node label 'act': wait" in stdout and "walk" in stdout
    for line in ("train", "val", "test"):
        assert line in stdout
    # merge two imports of the same dataset: windows in input order
    rc, _, err = run(capsys, "merge", out, out, "--out", tmp_path / "twice.h5")
    assert rc == 0, err
    with Store(tmp_path / "twice.h5") as st, Store(out) as one:
        assert len(st) == 32 and st[16].equals(one[0])


def test_import_with_ego_and_k(tmp_path, capsys):
    csv = make_csv(tmp_path / "walk.csv", agents=5)
    out = tmp_path / "k.h5"
    rc, _, err = run(capsys, "import", "csv", csv, "--out", out, "--window", 4, "--rate", 5, "--ego", 2, "--k", 2)
    assert rc == 0, err
    with Store(out) as st:
        assert set(st.num_agents.tolist()) == {3}
        assert st[0].meta["agents"] == ["2", "1", "3"]  # ego first, then the two nearest (1.5 m away)


def test_user_split_column(tmp_path, capsys):
    csv = make_csv(tmp_path / "walk.csv", groups=3)
    lines = csv.read_text().splitlines()
    split = {"scene0": "test", "scene1": "train", "scene2": "val"}
    lines = [lines[0] + ",split"] + [ln + "," + split[ln.split(",")[0]] for ln in lines[1:]]
    csv.write_text("\n".join(lines) + "\n")
    rc, _, err = run(capsys, "import", "csv", csv, "--out", tmp_path / "s.h5", "--window", 4, "--rate", 5)
    assert rc == 0, err
    with Store(tmp_path / "s.h5") as st:
        assert [split[g] for g in st.groups] == st.splits.tolist()


def one_line_exit_2(rc, err, *words):
    assert rc == 2 and err.count("\n") == 1 and "Traceback" not in err, err
    for w in words:
        assert w in err, err


@pytest.mark.parametrize("case", ["missing", "columns", "coords", "type", "alone"])
def test_import_errors(tmp_path, capsys, case):
    csv = tmp_path / "bad.csv"
    if case == "columns":
        csv.write_text("group,time,x\ng,0,1\n")
        words = ["bad.csv", "agent", "y"]
    elif case == "coords":
        csv.write_text("group,time,agent,x,y\ng,0,a,0,0\ng,0,b,NaN,0\n")
        words = ["bad.csv", "line 3", "'x'"]
    elif case == "type":
        csv.write_text("group,time,agent,x,y,type\ng,0,a,0,0,robot\ng,0,b,0,0,dog\n")
        words = ["bad.csv", "line 3", "'dog'"]
    elif case == "alone":
        make_csv(csv, agents=1)
        words = ["bad.csv", "scene0", "two agents"]
    else:
        words = ["bad.csv", "not found"]
    out = tmp_path / "out.h5"
    rc, _, err = run(capsys, "import", "csv", csv, "--out", out, "--window", 4, "--rate", 5)
    one_line_exit_2(rc, err, *words)
    assert not out.exists() and not [p for p in tmp_path.iterdir() if p.suffix == ".tmp"]


def test_info_refuses_other_schema_and_missing_file(tmp_path, capsys):
    other = tmp_path / "other.h5"
    with h5py.File(other, "w") as h5:
        h5.attrs["schema"] = "someone.else"
        h5["x"] = np.arange(2)
    rc, _, err = run(capsys, "info", other)
    one_line_exit_2(rc, err, "other.h5", "not a STARS store")
    rc, _, err = run(capsys, "info", tmp_path / "none.h5")
    one_line_exit_2(rc, err, "none.h5", "not found")
    rc, _, err = run(capsys, "merge", other, "--out", tmp_path / "m.h5")
    one_line_exit_2(rc, err, "other.h5")


def test_unavailable_format(monkeypatch, capsys, tmp_path):
    monkeypatch.setitem(importer.FORMATS, "fancy", ("stars.datasets.no_such_module", "x"))
    rc, _, err = run(capsys, "import", "fancy", "whatever", "--out", tmp_path / "x.h5")
    one_line_exit_2(rc, err, "'fancy' is not available")
