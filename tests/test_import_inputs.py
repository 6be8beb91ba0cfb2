"""Importers on awkward and bad inputs: memory by rows (not by time span), one-line errors
naming file and line, CSV friction (ignored columns, windows too long, skipped groups, unknown
ego) and the data location resolved on the command line (issues 14 and 16)."""

from __future__ import annotations

import numpy as np
import pytest

from stars.cli import main
from stars.datasets import eth_ucy as eu
from stars.datasets.csv import load_csv
from stars.datasets.grid import to_grid
from stars.datasets.table import Observations, Recording, recording_rows
from stars.datasets.windows import WindowSpec
from stars.errors import UserError


def two_walkers(times, stray=None):
    lines = ["group,time,agent,x,y,label_act"]
    for t in times:
        lines += [f"g,{t!r},a,{0.5 * t:.4f},0,walk", f"g,{t!r},b,{0.5 * t:.4f},1,stand"]
    if stray is not None:
        lines.append(f"g,{stray!r},a,0,0,walk")
    return "\n".join(lines) + "\n"


def run(capsys, *argv):
    rc = main([str(a) for a in argv])
    out = capsys.readouterr()
    return rc, out.out, out.err


def one_line_error(err):
    lines = [ln for ln in err.replace("\r", "\n").splitlines() if ln.strip() and "window/s" not in ln
             and not ln.startswith("warning:")]
    assert len(lines) == 1 and "Traceback" not in err, err
    return lines[0]


# --------------------------------------------------------------------------- memory grows with rows


def test_a_stray_row_far_away_adds_one_grid_step_not_the_span(tmp_path):
    times = [round(0.1 * k, 1) for k in range(30)]
    (tmp_path / "a.csv").write_text(two_walkers(times))
    (tmp_path / "b.csv").write_text(two_walkers(times, stray=1e6))
    spec = WindowSpec(duration=1, rate=5, stride=1)
    plain = list(load_csv(tmp_path / "a.csv", spec)[1])
    stray = list(load_csv(tmp_path / "b.csv", spec)[1])
    assert len(plain) == len(stray) == 3                                     # 15 steps: windows at 0, 1, 2 s
    for p, s in zip(plain, stray, strict=True):
        s.meta["source"] = p.meta["source"]
        assert p.equals(s)
    table = Observations(recordings=[Recording("g", "b.csv")], recording=np.zeros(61, int),
                         agent=["a", "b"] * 30 + ["a"], time=np.r_[np.repeat(times, 2), 1e6],
                         x=np.zeros(61), y=np.zeros(61), tau=np.ones(61, int))
    g = to_grid(table, recording_rows(table)[0], 5.0, max_gap=0.15)
    assert g.num_steps == 5_000_001                                          # the span ...
    assert g.step.size == 2 * 15 + 1                                         # ... but 31 steps held


def test_nanosecond_times_are_refused_in_one_line_naming_the_range(tmp_path, capsys):
    t0 = 1_730_817_548_102_506_496
    (tmp_path / "ns.csv").write_text(two_walkers([t0 + k * 100_000_000 for k in range(30)]))
    rc, _, err = run(capsys, "import", "csv", tmp_path / "ns.csv", "--out", tmp_path / "o.h5")
    line = one_line_error(err)
    assert rc == 2 and "ns.csv: group 'g'" in line and "1.73082e+18" in line and "are the times in seconds?" in line
    assert not (tmp_path / "o.h5").exists()


def test_the_grid_budget_is_refused_naming_the_time_range():
    t = np.arange(60) * 0.1
    table = Observations(recordings=[Recording("g", "x.csv")], recording=np.zeros(60, int), agent=["a"] * 60,
                         time=t, x=t, y=t, tau=np.ones(60, int))
    with pytest.raises(UserError, match=r"x\.csv: group 'g': the 5 Hz grid over times 0 \.\. 5\.9 s .* budget of 10"):
        to_grid(table, recording_rows(table)[0], 5.0, max_gap=0.15, budget=10)


def test_an_eth_frame_id_of_1e12_costs_one_row(tmp_path):
    rows = [f"{10 * k:.1f}\t{i + 1:.1f}\t{0.4 * k:.4f}\t{float(i):.4f}" for k in range(60) for i in range(3)]
    (tmp_path / "a").mkdir()
    (tmp_path / "b").mkdir()
    (tmp_path / "a" / "crowds_zara02.txt").write_text("\n".join(rows) + "\n")
    (tmp_path / "b" / "crowds_zara02.txt").write_text("\n".join(rows + ["1000000000000.0\t1.0\t0.0\t0.0"]) + "\n")
    kw = dict(rate=5.0, window=4.0, stride=4.0, labels=False)
    _, plain, _ = eu.load(tmp_path / "a", **kw)
    _, far, _ = eu.load(tmp_path / "b", **kw)
    # the strided windows are the same; only the one aligned to the (now distant) end is gone
    strided = [s for s in plain if s.meta["start_step"] % 20 == 0]
    assert len(far) == len(strided) > 0 and all(a.equals(b) for a, b in zip(strided, far, strict=True))


# --------------------------------------------------------------------------- one-line errors


def test_duplicate_observation_names_the_agent_plainly_and_both_lines(tmp_path, capsys):
    (tmp_path / "d.csv").write_text("group,time,agent,x,y\ng,0,p1,0,0\ng,0,p2,1,0\ng,1,p1,0,0\ng,1,p1,0,1\n")
    rc, _, err = run(capsys, "import", "csv", tmp_path / "d.csv", "--out", tmp_path / "o.h5", "--window", 1)
    line = one_line_error(err)
    assert rc == 2 and "d.csv: line 5: agent 'p1' has two observations at time 1 (also line 4)" in line
    assert "np.str_" not in line


def test_a_nul_byte_in_a_label_cell_is_refused_not_a_class(tmp_path, capsys):
    (tmp_path / "n.csv").write_text("group,time,agent,x,y,label_act\ng,0,a,0,0,walk\ng,0,b,1,0,wa\x00lk\n")
    rc, _, err = run(capsys, "import", "csv", tmp_path / "n.csv", "--out", tmp_path / "o.h5")
    assert rc == 2 and "n.csv: line 3: column 'label_act': a NUL byte" in one_line_error(err)


@pytest.mark.parametrize("fmt, option", [("csv", "--split-seed"), ("navwareset", "--seed"), ("eth-ucy", "--seed")])
def test_negative_seeds_are_one_line_errors(tmp_path, capsys, fmt, option):
    (tmp_path / "x.csv").write_text(two_walkers([0.0, 1.0]))
    src = tmp_path / "x.csv" if fmt == "csv" else tmp_path
    rc, _, err = run(capsys, "import", fmt, src, "--out", tmp_path / "o.h5", option, -1)
    assert rc == 2 and f"{option}: must be a non-negative integer, got -1" in one_line_error(err)


# --------------------------------------------------------------------------- CSV friction (issue 14)


def test_ignored_columns_are_named_with_the_prefix_hint(tmp_path, capsys):
    text = two_walkers([0.0, 0.5, 1.0]).replace("label_act", "interaction")
    (tmp_path / "i.csv").write_text(text)
    rc, _, err = run(capsys, "import", "csv", tmp_path / "i.csv", "--out", tmp_path / "o.h5", "--window", 1)
    assert rc == 0
    assert "ignored column(s) 'interaction'" in err and "'label_interaction' or 'graph_interaction'" in err


def test_a_window_longer_than_the_data_suggests_one_that_fits(tmp_path, capsys):
    (tmp_path / "s.csv").write_text(two_walkers([round(0.2 * k, 1) for k in range(16)]))   # 3 s of data
    rc, _, err = run(capsys, "import", "csv", tmp_path / "s.csv", "--out", tmp_path / "o.h5")
    line = one_line_error(err)
    # 3 s at 5 Hz is 16 grid steps, fewer than the 40 of the default 8 s window: 16 / 5 = 3.2 s fits
    assert rc == 2 and "lasts 3 s, 16 steps at 5 Hz, fewer than the window's 40: --window 3.2 fits it" in line
    assert main(["import", "csv", str(tmp_path / "s.csv"), "--out", str(tmp_path / "o.h5"), "--window", "3.2"]) == 0


def test_skipped_groups_are_named_and_a_vanished_class_is_warned(tmp_path, capsys):
    long = two_walkers([round(0.2 * k, 1) for k in range(11)])
    short = two_walkers([0.0, 0.2]).replace("g,", "h,").replace("stand", "sit").split("\n", 1)[1]
    (tmp_path / "k.csv").write_text(long + short)
    rc, _, err = run(capsys, "import", "csv", tmp_path / "k.csv", "--out", tmp_path / "o.h5", "--window", 2,
                     "--skip-empty-groups")
    assert rc == 0
    assert "skipped 1 group(s) that give no window: h" in err
    assert "node label 'act': class(es) 'sit' in no window" in err


def test_no_window_at_all_says_why(tmp_path, capsys):
    (tmp_path / "z.csv").write_text(two_walkers([0.0, 0.2, 0.4]))
    rc, _, err = run(capsys, "import", "csv", tmp_path / "z.csv", "--out", tmp_path / "o.h5", "--skip-empty-groups")
    line = one_line_error(err)
    assert rc == 2 and "no window to write: none of the 1 group(s) gives a window of 8 s" in line
    assert "--window 0.6 fits it" in line and not (tmp_path / "o.h5").exists()


def test_an_unknown_ego_is_no_such_agent(tmp_path, capsys):
    (tmp_path / "e.csv").write_text(two_walkers([0.0, 0.5, 1.0]))
    rc, _, err = run(capsys, "import", "csv", tmp_path / "e.csv", "--out", tmp_path / "o.h5", "--ego", "veh1")
    assert rc == 2 and "--ego 'veh1': no such agent (agents: a, b)" in one_line_error(err)


# --------------------------------------------------------------------------- where the data lives


def test_real_data_folder_defaults_to_the_shared_data_on_the_command_line(tmp_path, capsys, monkeypatch):
    monkeypatch.setenv("STARS_DATA_DIR", str(tmp_path / "nowhere"))
    rc, _, err = run(capsys, "import", "eth-ucy", "--out", tmp_path / "o.h5", "--scenes", "nosuch", "--no-labels")
    line = one_line_error(err)
    # without data beside the checkout it says where it looked; with it, it read it
    assert rc == 2 and ("real data real not found: set $STARS_DATA_DIR" in line or "['nosuch'] not among" in line)
    data = tmp_path / "data" / "real" / "eth_ucy"
    data.mkdir(parents=True)
    rows = [f"{10 * k:.1f}\t{i + 1:.1f}\t{0.4 * k:.4f}\t{float(i):.4f}" for k in range(30) for i in range(2)]
    (data / "crowds_zara02.txt").write_text("\n".join(rows) + "\n")
    monkeypatch.setenv("STARS_DATA_DIR", str(tmp_path / "data"))
    rc, out, err = run(capsys, "import", "eth-ucy", "--out", tmp_path / "o.h5", "--no-labels")
    assert rc == 0, err
    assert str(data / "crowds_zara02.txt") in out


# --------------------------------------------------------------------------- numeric options (issue 16 item 7)


BAD_NUMBERS = [
    (fmt, option, value, why)
    for fmt in ("csv", "navwareset", "eth-ucy")
    for option, value, why in (("--window", "-2", "must be a positive number of seconds"),
                               ("--window", "0", "must be a positive number of seconds"),
                               ("--window", "nan", "must be a positive number of seconds"),
                               ("--rate", "0", "must be a positive number of Hz"),
                               ("--rate", "inf", "must be a positive number of Hz"),
                               ("--stride", "nan", "must be a positive number of seconds"),
                               ("--stride", "-1", "must be a positive number of seconds"),
                               ("--rate", "0.1", "a window needs at least 2"))
] + [("csv", "--max-gap", v, "--max-gap: must be a positive number of seconds") for v in ("0", "-1", "nan")] \
  + [("csv", "--k", v, "--k: must be an integer of at least 1") for v in ("0", "-3")] \
  + [("eth-ucy", "--k", "0", "--k: must be an integer of at least 1"),
     ("eth-ucy", "--max-windows", "-3", "--max-windows: must be a non-negative integer, got -3")]


@pytest.mark.parametrize("fmt, option, value, why", BAD_NUMBERS)
def test_bad_numeric_options_are_one_line_errors(pipeline_inputs, tmp_path, capsys, fmt, option, value, why):
    src = {"csv": pipeline_inputs / "crowd.csv", "navwareset": pipeline_inputs / "navwareset", "eth-ucy": pipeline_inputs / "eth_ucy"}[fmt]
    rc, _, err = run(capsys, "import", fmt, src, "--out", tmp_path / "o.h5", f"{option}={value}")
    line = one_line_error(err)
    assert rc == 2 and why in line and (option in line or option == "--rate"), line
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("fmt", ["navwareset", "eth-ucy"])
def test_a_padded_window_over_the_budget_is_one_line(pipeline_inputs, tmp_path, capsys, fmt):
    # a recording shorter than the window gives one padded window of T steps: 1e9 s would be
    # 5e9 steps per agent; refused by the agent-step budget instead of a numpy MemoryError
    src = pipeline_inputs / ("navwareset" if fmt == "navwareset" else "eth_ucy")
    rc, _, err = run(capsys, "import", fmt, src, "--out", tmp_path / "o.h5", "--window", "1e9")
    assert rc == 2 and "over the budget of 1e+07; use a shorter --window" in one_line_error(err)
    assert list(tmp_path.iterdir()) == []
