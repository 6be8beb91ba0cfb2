"""NavWareSet importer: both CSV layouts on rows written here, errors, and the shipped data
against the dataset authors' published robot metrics (skipped when the data is absent)."""

from __future__ import annotations

import csv
import math
from pathlib import Path

import numpy as np
import pytest

from stars.cli import main
from stars.commands.datadir import missing_data_message, real_dir
from stars.datasets import navwareset as nv
from stars.datasets import navwareset_metrics as nm
from stars.datasets.grid import to_grid
from stars.datasets.table import Observations, Recording, recording_rows
from stars.datasets.windows import WindowSpec, cut_windows
from stars.labels import robot_metrics
from stars.record import Scenario
from stars.vocab import ACTIONS

NAV = real_dir("navwareset")
needs_data = pytest.mark.skipif(NAV is None, reason=missing_data_message("navwareset"))

T0 = 1_730_817_548_102_506_496  # a real NavWareSet start time (ns)
LABELS = [(1, "frontal_approach", "hsr", "compliant"), (6, "circular_crossing", "jackal", "non_compliant")]


def write_labels(root: Path, rows=LABELS):
    with open(root / "scene_labels.csv", "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["scene", "scenario", "robot", "behaviour"])
        w.writerows(rows)


def f1_name(scene, col, t):
    return f"track_scene{scene}_col{col}_from_{t[0]}_to_{t[-1]}.csv"


def write_format1(root: Path, scene: int, rows: list[tuple], header=nv.FORMAT1, name=None) -> Path:
    """rows: (timestamp_ns, x, y, column, robot_x, robot_y, yaw)."""
    d = root / f"{scene:02d}_poses"
    d.mkdir(exist_ok=True)
    cols = sorted({r[3] for r in rows})
    p = d / (name or f1_name(scene, cols[0], [rows[0][0], rows[-1][0]]))
    with open(p, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(header)
        for r in rows:
            w.writerow([r[nv.FORMAT1.index(h)] for h in header])
    return p


def walking_rows(n=21, col=1, dt_ns=100_000_000):
    """A person walking +x at 1 m/s past a robot standing at (5, 0) facing -x (yaw = pi)."""
    return [(T0 + k * dt_ns, round(0.1 * k, 6), 0.0, col, 5.0, 0.0, math.pi) for k in range(n)]


def write_format2(root: Path, scene: int, times, robot, people, name=None) -> Path:
    """people: [P, S, 2] with NaN for an empty cell."""
    d = root / f"{scene:02d}_poses"
    d.mkdir(exist_ok=True)
    p = d / (name or f"track_scene{scene}_all_from_{times[0]}_to_{times[-1]}.csv")
    with open(p, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["timestamp", "robot_x", "robot_y", "robot_yaw_rad"]
                   + [c for k in range(1, len(people) + 1) for c in (f"x{k}", f"y{k}")])
        for s, t in enumerate(times):
            cells = []
            for person in people:
                cells += ["" if np.isnan(v) else repr(float(v)) for v in person[s]]
            w.writerow([t, *map(float, robot[s]), *cells])
    return p


# --------------------------------------------------------------------------- helpers


def one_agent_grid(t, x, y, h, rate, max_gap=0.5):
    """One agent's rows on its grid (the importers' resampling): ``(tracks [K, 3], valid [K])``."""
    table = Observations(recordings=[Recording("g", "test")], recording=np.zeros(len(t), int), agent=["a"] * len(t),
                         time=t, x=x, y=y, tau=np.ones(len(t), int), heading=h)
    tracks, valid = to_grid(table, recording_rows(table)[0], rate, max_gap).dense()
    return tracks[0], valid[0]


def test_resampling_interpolates_jittered_samples_and_never_bridges_gaps():
    t = np.array([0.0, 0.09, 0.21, 0.3])
    out, ok = one_agent_grid(t, 2 * t, -t, np.zeros(4), 10.0)      # linear motion: exact at any time
    assert ok.all() and out.shape == (4, 3)
    np.testing.assert_allclose(out[:, 0], [0.0, 0.2, 0.4, 0.6], atol=1e-6)
    np.testing.assert_allclose(out[:, 1], [0.0, -0.1, -0.2, -0.3], atol=1e-6)
    t = np.array([0.0, 0.1, 0.9, 1.0])
    out, ok = one_agent_grid(t, np.zeros(4), np.zeros(4), np.zeros(4), 10.0, max_gap=0.5)
    assert ok.tolist() == [True, True] + [False] * 7 + [True, True]


def test_resampled_heading_takes_the_short_way_round():
    out, _ = one_agent_grid(np.array([0.0, 0.2]), np.zeros(2), np.zeros(2),
                            np.array([math.pi - 0.1, -math.pi + 0.1]), 10.0)
    assert abs(abs(out[1, 2]) - math.pi) < 1e-6                     # through pi, not through 0


def test_windows_cover_the_track_end_aligned_and_padded():
    spec = WindowSpec(duration=40, rate=1, stride=20, align_end=True, pad=True, keep_absent=True)

    def starts(steps):
        t = np.arange(float(steps))
        table = Observations(recordings=[Recording("g", "test")], recording=np.zeros(2 * steps, int),
                             agent=["a"] * steps + ["b"] * steps, time=np.r_[t, t], x=np.r_[t, t],
                             y=np.r_[0 * t, 0 * t + 1], tau=np.ones(2 * steps, int))
        return [(w.start, w.scenario.valid) for w in cut_windows(table, spec)]

    assert [s for s, _ in starts(100)] == [0, 20, 40, 60]
    assert [s for s, _ in starts(101)] == [0, 20, 40, 60, 61]        # tail window
    ((s, valid),) = starts(30)                                       # padded window
    assert s == 0 and valid.shape == (2, 40) and valid[:, :30].all() and not valid[:, 30:].any()


# --------------------------------------------------------------------------- formats


def test_format1_robot_as_recorded_person_heading_from_motion(tmp_path):
    write_labels(tmp_path)
    write_format1(tmp_path, 1, walking_rows())
    info, scen, report = nv.load(tmp_path, rate=5.0, window=2.0, stride=1.0, labels=False)
    assert report["format1"] == 1 and report["format2"] == 0
    # 2 s at 5 Hz = 11 steps; windows of 10 steps: start 0, plus one aligned to the end.
    assert [s.meta["start_step"] for s in scen] == [0, 1]
    s = scen[0]
    assert s.tau.tolist() == [info.robot_code, info.type_code("human")]
    np.testing.assert_allclose(s.tracks[1, :, 0], 0.2 * np.arange(10), atol=1e-5)
    np.testing.assert_allclose(s.tracks[1, :, 2], 0.0, atol=1e-6)    # walks along +x
    np.testing.assert_allclose(np.abs(s.tracks[0, :, 2]), math.pi, atol=1e-6)
    np.testing.assert_allclose(s.tracks[0, :, :2], [[5.0, 0.0]] * 10, atol=1e-6)
    assert s.graph_labels == {"behaviour": 0, "scenario": nv.SCENARIOS.index("frontal_approach"),
                              "robot_model": nv.ROBOTS.index("hsr")}
    assert s.group == "scene01" and s.rate == 5.0 and s.t0 == 0.0
    assert scen[1].t0 == pytest.approx(0.2)
    assert info.graph_label_vocabs["behaviour"] == ("compliant", "non_compliant")


def test_format1_several_participants_in_one_file(tmp_path):
    write_labels(tmp_path)
    rows = []
    for r in walking_rows(11):
        rows.append(r)
        rows.append((r[0], 1.0, 2.0, 3, *r[4:]))                    # participant 3 stands
    write_format1(tmp_path, 1, rows)
    _, scen, _ = nv.load(tmp_path, rate=10.0, window=1.0, stride=1.0, labels=False)
    s = scen[0]
    assert s.num_agents == 3 and s.meta["participants"] == [1, 3]
    np.testing.assert_allclose(s.tracks[2, :, :2], [[1.0, 2.0]] * 10, atol=1e-6)
    np.testing.assert_allclose(s.tracks[1, :, 0], 0.1 * np.arange(10), atol=1e-5)


def test_format2_empty_cell_is_unseen_and_short_dropouts_are_interpolated(tmp_path):
    write_labels(tmp_path)
    times = [T0 + k * 100_000_000 for k in range(20)]
    robot = np.array([[0.1 * k, 0.0, 0.0] for k in range(20)])
    people = np.zeros((2, 20, 2))
    people[0, :, 0] = 3.0
    people[1, :, 1] = np.arange(20) * 0.1
    people[1, 5] = np.nan                                           # one missing sample: bridged
    people[1, 10:18] = np.nan                                       # 0.9 s missing: not bridged
    write_format2(tmp_path, 6, times, robot, people)
    info, scen, report = nv.load(tmp_path, rate=10.0, window=2.0, stride=2.0, labels=False)
    assert report["format2"] == 1 and len(scen) == 1
    s = scen[0]
    assert s.num_agents == 3 and s.graph_labels["behaviour"] == 1   # non_compliant
    assert s.valid[1].all()
    assert s.valid[2, 5] and s.tracks[2, 5, 1] == pytest.approx(0.5)
    assert not s.valid[2, 10:18].any() and s.valid[2, 18:].all()
    np.testing.assert_allclose(s.tracks[0, :, 0], 0.1 * np.arange(20), atol=1e-5)


def test_duplicate_participant_in_all_file_is_kept_once(tmp_path):
    write_labels(tmp_path)
    times = [T0 + k * 100_000_000 for k in range(21)]
    robot = np.array([[5.0, 0.0, math.pi]] * 21)
    people = np.zeros((2, 21, 2))
    people[0, :, 0] = 0.1 * np.arange(21)
    people[1, :, 0] = 1.0
    write_format2(tmp_path, 6, times, robot, people)
    dup = write_format1(tmp_path, 6, walking_rows(21, col=1))      # participant 1 again
    again = write_format1(tmp_path, 6, walking_rows(21, col=1), name=f1_name(6, 1, [T0, T0 + 1]))
    kept, dropped = nv.deduplicate([nv.read_track(p) for p in nv.find_tracks(tmp_path)])
    assert [t.kind for t in kept] == ["all"]
    assert sorted(p.name for p, _ in dropped) == sorted([dup.name, again.name])
    # a per-participant file of another time span is not a duplicate
    later = [(r[0] + 60 * 10**9, *r[1:]) for r in walking_rows(21, col=1)]
    write_format1(tmp_path, 6, later)
    kept, dropped = nv.deduplicate([nv.read_track(p) for p in nv.find_tracks(tmp_path)])
    assert sorted(t.kind for t in kept) == ["all", "col"] and len(dropped) == 2


def test_published_metric_rules_on_a_hand_computed_track():
    # Robot drives 10 m along x at 1 m/s (10 Hz); a person stands 0.5 m off its path at x = 5.
    x = np.linspace(0.0, 10.0, 101)
    tracks = np.zeros((2, 101, 3))
    tracks[0, :, 0] = x
    tracks[1, :, :2] = [5.0, 0.5]
    m = robot_metrics(tracks, np.ones((2, 101), bool), 0, 10.0)
    assert m["path_length"] == pytest.approx(10.0) and m["duration"] == pytest.approx(10.0)
    # clearance = d - 0.4 < 0.5  <=>  d < 0.9  <=>  |x - 5| < sqrt(0.81 - 0.25) = 0.748: x = 4.3 .. 5.7
    assert m["psc_violation_pct"] == pytest.approx(100 * 15 / 101)
    assert m["min_clearance"] == pytest.approx(0.1)


def test_a_track_where_nobody_is_seen_has_no_psc_but_counts_as_0_in_the_published_mean():
    x = np.linspace(0.0, 10.0, 101)
    tracks = np.zeros((2, 101, 3))
    tracks[0, :, 0] = x
    tracks[1, :, :2] = [5.0, 0.5]
    seen = np.ones((2, 101), bool)
    nobody = seen.copy()
    nobody[1] = False
    m = robot_metrics(tracks, nobody, 0, 10.0)
    assert math.isnan(m["psc_violation_pct"]) and math.isnan(m["min_clearance"])    # undefined, not 0
    # The notebook sets such a track's PSC to 0 and keeps it in the group's mean, and leaves its
    # minimum distance out of the DHmin mean: two tracks, one with the person, one without.
    meta = {"track_steps": 101, "start_step": 0}
    labels = {"scenario": 0, "robot_model": 0, "behaviour": 0}
    wins = [Scenario(tau=[0, 1], tracks=tracks, valid=v, graph_labels=labels, rate=10.0,
                     meta={"source": src, **meta}) for src, v in (("a.csv", seen), ("b.csv", nobody))]
    g = nm.group_metrics(wins)[(0, 0, 0)]
    assert g["tracks"] == 2
    assert g["PSC"] == pytest.approx(100 * 15 / 101 / 2)
    assert g["DHmin"] == pytest.approx(0.1)
    assert g["PLavg"] == pytest.approx(10.0) and g["Vavg"] == pytest.approx(1.0)


def test_stitched_windows_give_back_the_track_resampled_linearly(tmp_path):
    write_labels(tmp_path)
    rows = [(T0 + k * 100_000_000 + (k % 3) * 7_000_000, 0.05 * k, 0.01 * k * k, 1, 5.0 - 0.03 * k, 0.0, 3.0)
            for k in range(137)]
    write_format1(tmp_path, 1, rows)
    _, scen, _ = nv.load(tmp_path, rate=5.0, window=8.0, stride=4.0, labels=False)
    assert len(scen) > 1
    (tr, ok, _, _), = nm.stitch(scen).values()
    t = np.array([(r[0] - T0) * 1e-9 for r in rows])
    grid = np.arange(ok.shape[1]) / 5.0
    assert ok.shape[1] == int(t[-1] * 5) + 1 and ok.all()
    # numpy's own linear interpolation of the rows at the grid times, for robot and person
    np.testing.assert_allclose(tr[0, :, 0], np.interp(grid, t, [r[4] for r in rows]), atol=1e-5)
    np.testing.assert_allclose(tr[1, :, 0], np.interp(grid, t, [r[1] for r in rows]), atol=1e-5)
    np.testing.assert_allclose(tr[1, :, 1], np.interp(grid, t, [r[2] for r in rows]), atol=1e-5)
    np.testing.assert_allclose(tr[0, :, 2], 3.0, atol=1e-6)


# --------------------------------------------------------------------------- errors (exit 2)


def _import(tmp_path, capsys, *extra):
    rc = main(["import", "navwareset", str(tmp_path), "--out", str(tmp_path / "o.h5"), "--no-labels", *extra])
    return rc, capsys.readouterr().err


def test_missing_column_exits_2_naming_file_and_line(tmp_path, capsys):
    write_labels(tmp_path)
    p = write_format1(tmp_path, 1, walking_rows(), header=nv.FORMAT1[:-1])
    rc, err = _import(tmp_path, capsys)
    assert rc == 2 and f"{p.name}:1: missing column" in err and "robot_yaw_rad" in err
    assert not (tmp_path / "o.h5").exists()


def test_scene_absent_from_label_table_exits_2(tmp_path, capsys):
    write_labels(tmp_path)
    p = write_format1(tmp_path, 7, walking_rows())
    rc, err = _import(tmp_path, capsys)
    assert rc == 2 and p.name in err and "scene 7" in err and "scene_labels.csv" in err


def test_unreadable_timestamp_exits_2_naming_the_line(tmp_path, capsys):
    write_labels(tmp_path)
    rows = walking_rows()
    rows[2] = ("17308175482O2484480", *rows[2][1:])                 # a letter O in the number
    p = write_format1(tmp_path, 1, rows, name=f1_name(1, 1, [T0, T0 + 2]))
    rc, err = _import(tmp_path, capsys)
    assert rc == 2 and f"{p.name}:4: column 'timestamp'" in err


def test_timestamps_going_back_exit_2(tmp_path, capsys):
    write_labels(tmp_path)
    rows = walking_rows()
    rows[5], rows[6] = rows[6], rows[5]
    p = write_format1(tmp_path, 1, rows)
    rc, err = _import(tmp_path, capsys)
    assert rc == 2 and f"{p.name}:8: timestamp" in err


def test_cli_writes_a_store_split_by_scene(tmp_path, capsys):
    from stars.store import Store

    write_labels(tmp_path, LABELS + [(s, "blind_corner", "hsr", "compliant") for s in (3, 10, 17, 24)])
    for scene in (1, 3, 10, 17, 24):
        write_format1(tmp_path, scene, walking_rows(101))
    rc = main(["import", "navwareset", str(tmp_path), "--out", str(tmp_path / "o.h5")])
    out = capsys.readouterr().out
    assert rc == 0 and "o.h5" in out
    with Store(tmp_path / "o.h5") as st:
        scen = [st[i] for i in range(len(st))]
        splits = st.splits
        assert st.info.node_label_vocabs["observed"] == ACTIONS
    by_group = {}
    for s, sp in zip(scen, splits, strict=True):
        by_group.setdefault(s.group, set()).add(str(sp))
    assert len(by_group) == 5 and all(len(v) == 1 for v in by_group.values())


def test_stratified_split_puts_every_scenario_and_behaviour_in_every_split(tmp_path, capsys):
    from stars.store import Store

    labels, scene = [], 1
    for sc in ("frontal_approach", "blind_corner"):
        for bh in nv.BEHAVIOURS:
            for _ in range(4):
                labels.append((scene, sc, "hsr", bh))
                scene += 1
    write_labels(tmp_path, labels)
    for s, *_ in labels:
        write_format1(tmp_path, s, walking_rows(41))
    for extra, strat in (([], True), (["--stratify", "none"], False)):
        assert main(["import", "navwareset", str(tmp_path), "--out", str(tmp_path / "s.h5"), "--no-labels", "--force",
                     *extra]) == 0
        with Store(tmp_path / "s.h5") as st:
            cells = {}
            for i in range(len(st)):
                w = st[i]
                key = (w.graph_labels["scenario"], w.graph_labels["behaviour"])
                cells.setdefault(str(st.splits[i]), {}).setdefault(key, set()).add(w.group)
        if strat:
            for split in ("train", "val", "test"):
                assert len(cells[split]) == 4, (split, cells)         # all 2 x 2 cells present
    capsys.readouterr()


# --------------------------------------------------------------------------- the shipped data


@pytest.fixture(scope="module")
def shipped():
    if NAV is None:
        pytest.skip(missing_data_message("navwareset"))
    return nv.load(NAV, labels=False)


@needs_data
def test_every_shipped_file_is_read(shipped):
    info, scen, report = shipped
    files = nv.find_tracks(NAV)
    assert report["files"] == len(files) > 500
    assert report["format1"] > 0 and report["format2"] > 0
    assert report["dropped"] == []                                  # the shipped copy has no duplicates
    assert {s.meta["source"] for s in scen} == {str(p.relative_to(NAV)) for p in files}


@needs_data
def test_recomputed_robot_metrics_within_10_percent_of_published(shipped, tmp_path):
    from stars.store import Store, write_store

    info, scen, _ = shipped
    write_store(tmp_path / "nav.h5", info, scen)
    with Store(tmp_path / "nav.h5") as st:
        back = [st[i] for i in range(len(st))]
    rows = nm.compare(back, NAV / "NavWareSet_Quantitative_Analysis_Results.csv")
    assert len(rows) == 20 and all(r["tracks"] > 0 for r in rows)
    worst = {(r["scenario"], r["robot"], r["behaviour"], m): abs(r[m + "_rel_err"])
             for r in rows for m in nm.METRICS}
    bad = {k: v for k, v in worst.items() if not v < 0.10}
    assert not bad, bad


@needs_data
def test_recorded_robot_yaw_agrees_with_its_motion(shipped):
    _, scen, _ = shipped
    errs = []
    for s in scen:
        r, v = s.tracks[0], s.valid[0]
        d = np.diff(r[:, :2], axis=0)
        moving = (np.hypot(*d.T) * s.rate > 0.2) & v[1:] & v[:-1]
        e = np.angle(np.exp(1j * (np.arctan2(d[:, 1], d[:, 0]) - r[1:, 2])))
        errs.append(e[moving])
    e = np.abs(np.concatenate(errs))
    assert (e < np.radians(30)).mean() > 0.95


@needs_data
def test_cli_on_two_real_scenes(tmp_path, capsys):
    from stars.store import Store

    rc = main(["import", "navwareset", str(NAV), "--out", str(tmp_path / "two.h5"), "--scenes", "1,6"])
    assert rc == 0, capsys.readouterr().err
    with Store(tmp_path / "two.h5") as st:
        scen = [st[i] for i in range(len(st))]
    assert {s.group for s in scen} == {"scene01", "scene06"}
    assert {s.meta["format"] for s in scen} == {1, 2}
    obs = np.concatenate([s.node_labels["observed"][1:] for s in scen])
    assert (obs >= 0).mean() > 0.5                                   # the labeller read most people
    assert all((s.node_labels["observed"][0] == -1) for s in scen)  # never the robot


@needs_data
def test_shipped_default_stratification_equals_the_old_per_pair_rule(shipped):
    """The one stratification path (stars.splits) gives the shipped data the splits of the
    importer's former per-(scenario, behaviour) loop, for a few seeds and fractions."""
    from stars.splits import Stratifier, resolve_labels
    from stars.store import assign_splits

    info, scen, _ = shipped
    groups = np.array([s.group for s in scen])
    keys = np.array([str((s.graph_labels["scenario"], s.graph_labels["behaviour"])) for s in scen])
    labels = resolve_labels(info, nv.STRATIFY_DEFAULT, nv.STRATIFY_ALIASES)
    for seed, fractions in ((0, (0.8, 0.1, 0.1)), (3, (0.8, 0.1, 0.1)), (7, (0.6, 0.2, 0.2))):
        old = np.empty(len(scen), dtype="<U5")
        for k in sorted(set(keys.tolist())):
            m = keys == k
            old[m] = assign_splits(groups[m], fractions=fractions, seed=seed)
        assert Stratifier(info, labels, fractions, seed).splits_of(scen).tolist() == old.tolist()
