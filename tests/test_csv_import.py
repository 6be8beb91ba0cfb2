"""Cutting tracks into windows (hand-computed cases) and the STARS CSV format."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from stars.datasets.csv import load_csv
from stars.datasets.table import Observations, Recording
from stars.datasets.windows import WindowSpec, cut_windows
from stars.errors import UserError
from stars.record import DatasetInfo

INFO = DatasetInfo(name="unit", node_label_vocabs={"act": ("a", "b")}, graph_label_vocabs={"mood": ("calm", "rush")})


def table(*agents):
    """Rows of (agent, times, xs, ys[, headings]) -> column arrays."""
    cols = {"agent": [], "time": [], "x": [], "y": [], "heading": []}
    for a in agents:
        name, t, x, y = a[:4]
        h = a[4] if len(a) > 4 else np.full(len(t), np.nan)
        cols["agent"] += [name] * len(t)
        for k, v in zip(("time", "x", "y", "heading"), (t, x, y, h), strict=True):
            cols[k] += list(np.asarray(v, float))
    return {k: np.asarray(v) for k, v in cols.items()}


def windows(agent, time, x, y, tau, spec, heading=None, node_labels=None, graph_labels=None):
    """The scenarios :func:`cut_windows` makes of one group's rows (``meta["agents"]``: node ids)."""
    table = Observations(recordings=[Recording(group="g", source="test")], recording=np.zeros(len(time), int),
                         agent=agent, time=time, x=x, y=y, tau=tau, heading=heading,
                         node_labels=node_labels or {}, graph_labels=graph_labels or {}, robot_code=INFO.robot_code)
    out = []
    for w in cut_windows(table, spec):
        w.scenario.meta = {"agents": w.agents}
        out.append(w.scenario.validate(INFO))
    return out


def cut(cols, spec, tau=None, **kw):
    tau = np.zeros(len(cols["time"]), int) + 1 if tau is None else tau
    return windows(cols["agent"], cols["time"], cols["x"], cols["y"], tau, spec, heading=cols["heading"], **kw)


def test_linear_positions_shortest_arc_headings_and_window_grid():
    t = np.arange(11.0)  # 1 Hz for 10 s
    cols = table(("a", t, t, 0 * t, np.full(11, math.radians(170))),
                 ("b", t, 0 * t, 2 * t, np.where(t % 2 == 0, math.radians(170), math.radians(-170))))
    ws = cut(cols, WindowSpec(duration=4, rate=2, stride=2))
    # grid 0, 0.5, ..., 10 (21 steps); windows of 8 steps every 4 steps fit at 0, 2, 4, 6 s
    assert [w.t0 for w in ws] == [0.0, 2.0, 4.0, 6.0]
    w = ws[1]
    np.testing.assert_allclose(w.tracks[0, :, 0], 2 + 0.5 * np.arange(8), atol=1e-6)
    np.testing.assert_allclose(w.tracks[1, :, 1], 4 + np.arange(8), atol=1e-6)
    # halfway between 170 and -170 degrees along the shortest arc is 180 degrees, not 0
    assert abs(abs(w.tracks[1, 1, 2]) - math.pi) < 1e-5
    assert w.valid.all() and w.meta["agents"] == ["a", "b"] and w.rate == 2.0


def test_never_interpolates_across_a_gap():
    t = np.r_[0:4, 7:11].astype(float)  # b missing between 3 s and 7 s
    full = np.arange(11.0)
    cols = table(("a", full, full, 0 * full), ("b", t, 0 * t, t))
    (w,) = cut(cols, WindowSpec(duration=10, rate=1, stride=10))
    np.testing.assert_array_equal(w.valid[1], [1, 1, 1, 1, 0, 0, 0, 1, 1, 1])
    assert (w.tracks[1, 4:7] == 0).all()
    # an explicit tolerance of 5 s bridges it linearly
    (w,) = cut(cols, WindowSpec(duration=10, rate=1, stride=10, max_gap=5))
    assert w.valid.all()
    np.testing.assert_allclose(w.tracks[1, :, 1], np.arange(10), atol=1e-6)


def test_headings_from_motion_hold_while_standing():
    t = np.arange(8.0)
    x = np.r_[0, 1, 2, 2, 2, 2, 2, 2]  # walks +x then stands
    y = np.r_[0, 0, 0, 0, 1, 2, 2, 2]  # then walks +y then stands
    cols = table(("a", t, x, y), ("b", t, 0 * t - 5, 0 * t))
    (w,) = cut(cols, WindowSpec(duration=8, rate=1, stride=8))
    np.testing.assert_allclose(w.tracks[0, :, 2], [0, 0, 0, 0, math.pi / 2, math.pi / 2, math.pi / 2, math.pi / 2],
                               atol=1e-6)
    assert (w.tracks[1, :, 2] == 0).all()  # never moves: heading 0


def test_ego_keeps_k_nearest_first():
    t = np.arange(5.0)
    cols = table(("far", t, 0 * t + 9, 0 * t), ("ego", t, 0 * t, 0 * t), ("near", t, 0 * t + 1, 0 * t),
                 ("mid", t, 0 * t, 0 * t + 3), ("gone", np.array([10.0]), np.array([0.0]), np.array([0.0])))
    (w,) = cut(cols, WindowSpec(duration=5, rate=1, stride=5, ego="ego", k=2, ego_as_robot=True))
    assert w.meta["agents"] == ["ego", "near", "mid"]
    assert w.tau.tolist() == [INFO.robot_code, 1, 1]
    (w,) = cut(cols, WindowSpec(duration=5, rate=1, stride=5, ego="ego"))
    assert w.meta["agents"] == ["ego", "near", "mid", "far"] and w.tau[0] == 1
    with pytest.raises(UserError, match="needs an ego"):
        WindowSpec(duration=5, rate=1, stride=5, k=3)


def test_windows_need_two_agents_together_and_robot_first():
    t = np.arange(0, 4.0)
    cols = table(("h", t, t, t), ("r", t + 4, t, t))
    tau = np.r_[np.ones(4), np.zeros(4)].astype(int)
    # the window at 2 s holds h (2, 3 s) and r (4, 5 s) but never together: dropped with the rest
    assert cut(cols, WindowSpec(duration=4, rate=1, stride=2), tau=tau) == []
    cols = table(("h", t, t, t), ("r", t + 4, t, t), ("h2", t + 4, t + 1, t))
    tau = np.r_[np.ones(4), np.zeros(4), np.ones(4)].astype(int)
    ws = cut(cols, WindowSpec(duration=4, rate=1, stride=2), tau=tau)
    assert [w.t0 for w in ws] == [2.0, 4.0]  # the window at 0 s has h alone
    assert ws[0].meta["agents"] == ["r", "h", "h2"] and ws[0].tau.tolist() == [0, 1, 1]
    assert ws[1].meta["agents"] == ["r", "h2"]


def test_labels_are_the_mode_over_valid_steps():
    t = np.arange(6.0)
    cols = table(("a", t, t, 0 * t), ("b", t, 0 * t, t))
    act = np.r_[[0, 1, 1, 1, 0, -1], [-1] * 6]
    mood = np.r_[[1, 1, 0, 0, 0, 0], [0] * 6]
    (w,) = cut(cols, WindowSpec(duration=6, rate=1, stride=6), node_labels={"act": act}, graph_labels={"mood": mood})
    assert w.node_labels["act"].tolist() == [1, -1]
    assert w.graph_labels["mood"] == 0


def write_csv(path, text):
    path.write_text(text.strip() + "\n")
    return path


CSV = """
scene,time,agent,x,y,type,label_act,graph_mood
s1,0.0,r,0,0,robot,,calm
s1,0.0,p,1,0,human,walk,calm
s1,1.0,r,1,0,robot,,calm
s1,1.0,p,2,0,human,walk,calm
s1,2.0,r,2,0,robot,,calm
s1,2.0,p,3,0,human,stop,calm
s2,0.0,r,0,0,robot,,rush
s2,0.0,p,0,1,human,stop,rush
s2,1.0,r,0,1,robot,,rush
s2,1.0,p,0,2,human,stop,rush
s2,2.0,r,0,2,robot,,rush
s2,2.0,p,0,3,human,stop,rush
"""


def test_csv_vocabularies_and_windows(tmp_path):
    path = write_csv(tmp_path / "walk.csv", CSV)
    info, windows, splits = load_csv(path, WindowSpec(duration=2, rate=2, stride=1))
    assert info.name == "walk" and info.node_label_vocabs == {"act": ("stop", "walk")}
    assert info.graph_label_vocabs == {"mood": ("calm", "rush")} and splits is None
    ws = list(windows)
    assert [(w.group, w.t0) for w in ws] == [("s1", 0.0), ("s2", 0.0)]
    assert ws[0].node_labels["act"].tolist() == [-1, 1] and ws[1].graph_labels["mood"] == 1
    assert ws[0].tau.tolist() == [0, 1] and ws[0].num_steps == 4


@pytest.mark.parametrize("text, match", [
    ("group,time,x,y\ng,0,0,0\n", r"missing column\(s\) agent"),
    ("time,agent,x,y\n0,a,0,0\n", r"missing column\(s\) group \(or scene\)"),
    ("group,time,agent,x,y\ng,0,a,0,0\ng,0,b,oops,0\n", r"line 3: column 'x': 'oops' is not a number"),
    ("group,time,agent,x,y\ng,0,a,0,0\ng,0,b,1,nan\n", r"line 3: column 'y': 'nan' is not a finite number"),
    ("group,time,agent,x,y\ng,0,a,0,0\ng,0,b,1,\n", r"line 3: column 'y': '' is not a number"),
    ("group,time,agent,x,y,type\ng,0,a,0,0,robot\ng,0,b,1,0,cyclist\n", r"line 3: unknown agent type 'cyclist'"),
    ("group,time,agent,x,y\ng,0,a,0,0\ng,0,b\n", r"line 3: 3 fields"),
])
def test_csv_errors_name_file_and_line(tmp_path, text, match):
    path = write_csv(tmp_path / "bad.csv", text)
    with pytest.raises(UserError, match=match) as e:
        info, windows, _ = load_csv(path, WindowSpec(duration=1, rate=1, stride=1))
        list(windows)
    assert str(path) in str(e.value)


def test_csv_group_with_one_agent_fails_or_is_skipped(tmp_path):
    text = CSV + "s3,0.0,r,0,0,robot,,calm\ns3,1.0,r,0,0,robot,,calm\ns3,2.0,r,0,0,robot,,calm\n"
    path = write_csv(tmp_path / "one.csv", text)
    _, windows, _ = load_csv(path, WindowSpec(duration=2, rate=2, stride=1))
    with pytest.raises(UserError, match="group 's3': no window of 2 s has two agents"):
        list(windows)
    _, windows, _ = load_csv(path, WindowSpec(duration=2, rate=2, stride=1), skip_empty_groups=True)
    assert [w.group for w in windows] == ["s1", "s2"]


def test_csv_missing_file(tmp_path):
    with pytest.raises(UserError, match="nope.csv: file not found"):
        load_csv(tmp_path / "nope.csv", WindowSpec(duration=2, rate=2, stride=1))


@settings(max_examples=25, deadline=None)
@given(st.integers(2, 6), st.integers(4, 12), st.integers(0, 10**6))
def test_native_rate_reproduces_observations(n, t, seed):
    """Cut at the recording's own rate, a window is the observations: valid where observed."""
    rng = np.random.default_rng(seed)
    seen = rng.random((n, t)) > 0.3
    seen[:2] = True
    xy = rng.normal(size=(n, t, 2))
    h = rng.uniform(-np.pi, np.pi, size=(n, t))
    a, k = np.nonzero(seen)
    times = 10.0 + k * 0.5
    ws = windows(a, times, xy[a, k, 0], xy[a, k, 1], np.ones(a.size, int),
                 WindowSpec(duration=t * 0.5, rate=2, stride=100, max_gap=0.6), heading=h[a, k])
    assert len(ws) == 1
    w = ws[0]
    assert w.t0 == 10.0
    # an agent without a single observation is not in the table, so not in the window
    keep = seen.any(1)
    seen, xy, h = seen[keep], xy[keep], h[keep]
    np.testing.assert_array_equal(w.valid, seen)
    np.testing.assert_allclose(w.tracks[..., :2][seen], xy[seen], atol=1e-5)
    np.testing.assert_allclose(np.cos(w.tracks[..., 2][seen] - h[seen]), 1.0, atol=1e-6)
