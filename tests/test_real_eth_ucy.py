"""ETH/UCY importer: both copies on rows written here, ego policies, group pair labels,
errors, and facts about the shipped recordings (skipped when the data is absent)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from stars.cli import main
from stars.commands.datadir import missing_data_message, real_dir
from stars.datasets import eth_ucy as eu
from stars.datasets.grid import to_grid
from stars.datasets.table import recording_rows
from stars.errors import UserError
from stars.vocab import SAME_GROUP

REAL = real_dir()
FOUR = real_dir("eth_ucy")
OPENTRAJ = real_dir("opentraj_ethucy")
needs_data = pytest.mark.skipif(FOUR is None or OPENTRAJ is None,
                                reason=missing_data_message("eth_ucy"))


def write_four(path: Path, rows):
    """rows: (frame, id, x, y)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("".join(f"{f:.1f}\t{i:.1f}\t{x}\t{y}\n" for f, i, x, y in rows))
    return path


def write_obsmat(folder: Path, rows, groups: str | None = None):
    """rows: (frame, id, x, y); velocities written as zero."""
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "obsmat.txt").write_text("".join(
        f"   {f:.7e}   {i:.7e}   {x:.7e}   0.0000000e+00   {y:.7e}   0.0   0.0   0.0\n" for f, i, x, y in rows))
    if groups is not None:
        (folder / "groups.txt").write_text(groups)
    return folder / "obsmat.txt"


def line_rows(n_steps=25, step=10, ys=(0.0, 1.0, 2.0), speed=1.0):
    """People walking side by side along +x (one per y), annotated every ``step`` frames."""
    return [(k * step, i + 1, round(speed * 0.4 * k, 6), y) for k in range(n_steps) for i, y in enumerate(ys)]


# --------------------------------------------------------------------------- readers


def test_four_column_reader_grid_and_counts(tmp_path):
    rows = line_rows(5) + [(20, 9, 5.0, 5.0)]
    sc = eu.read_four_column(write_four(tmp_path / "crowds_zara01.txt", rows))
    assert sc.scene == "zara01" and sc.copy == "4col" and sc.frame_step == 10
    np.testing.assert_allclose(sc.times, 0.4 * np.arange(5))
    assert sc.people_per_frame().tolist() == [3, 3, 4, 3, 3]
    assert sc.ids.tolist() == [1, 2, 3, 9]
    np.testing.assert_allclose(sc.xy[0, :, 0], 0.4 * np.arange(5))


def test_opentraj_grid_restarting_at_another_phase_after_a_gap(tmp_path):
    # 6 frames per 0.4 s; after the gap the annotations continue at frames 40, 46 (40 is not on
    # the first grid 0, 6, 12, ...): times follow the frame ids, the gap is never bridged.
    rows = [(f, 1, 0.1 * f, 0.0) for f in (0, 6, 12, 40, 46)] + [(f, 2, 0.0, 1.0) for f in (0, 6, 12)]
    sc = eu.read_obsmat(write_obsmat(tmp_path / "seq_eth", rows))
    assert sc.frame_step == 6 and sc.scene == "eth"
    np.testing.assert_allclose(sc.times, np.array([0, 6, 12, 40, 46]) / 6 * 0.4)
    table = eu.to_table([sc])
    tracks, valid = to_grid(table, recording_rows(table)[0], 2.5, table.recordings[0].max_gap).dense()
    t = np.arange(valid.shape[1]) * 0.4
    assert valid[0, t <= 0.8 + 1e-9].all() and not valid[0, (t > 0.8 + 1e-9) & (t < 40 / 6 * 0.4 - 1e-9)].any()
    # positions on the new phase are interpolated between the two annotations
    k = np.flatnonzero(valid[0] & (t > 2.0))
    np.testing.assert_allclose(tracks[0, k, 0], 0.1 * (t[k] / 0.4 * 6), atol=1e-5)


def test_groups_file_gives_pair_labels_for_every_pair(tmp_path):
    rows = line_rows(25, ys=(0.0, 1.0, 2.0, 3.0))
    write_obsmat(tmp_path / "zara01", rows, groups="1 2\n\n4\n")
    info, scen, _ = eu.load(tmp_path, rate=2.5, window=8.0, stride=8.0, ego="each", labels=False)
    assert info.pair_label_vocabs[SAME_GROUP] == ("no", "yes")
    for s in scen:
        ids = s.meta["ids"]
        lab = s.pair_labels[SAME_GROUP]
        for a in range(len(ids)):
            for b in range(len(ids)):
                want = -1 if a == b else int({ids[a], ids[b]} == {1, 2})
                assert lab[a, b] == want
    # 25 steps, windows of 20: at 0 and one aligned to the end; one window per person in each
    assert sorted((s.meta["start_step"], s.meta["ego_id"]) for s in scen) == [(a, i) for a in (0, 5) for i in (1, 2, 3, 4)]


def test_pair_items_lists_each_labelled_pair_once(tmp_path):
    write_obsmat(tmp_path / "zara01", line_rows(20, ys=(0.0, 1.0, 2.0)), groups="3 1\n")
    _, scen, _ = eu.load(tmp_path, rate=2.5, window=8.0, stride=8.0, ego="central", labels=False)
    items = eu.pair_items(scen)
    ids = scen[0].meta["ids"]
    pairs = {(ids[i], ids[j]): int(lab) for i, j, lab in zip(items["i"], items["j"], items["label"], strict=True)}
    assert (items["i"] < items["j"]).all() and (items["window"] == 0).all()
    assert len(pairs) == 3
    assert {frozenset(k): v for k, v in pairs.items()} == {frozenset({1, 3}): 1, frozenset({1, 2}): 0, frozenset({2, 3}): 0}


def test_four_column_copy_has_no_group_labels(tmp_path):
    write_four(tmp_path / "students001.txt", line_rows(25))
    _, scen, _ = eu.load(tmp_path, rate=2.5, window=8.0, stride=8.0, labels=False)
    assert all((s.pair_labels[SAME_GROUP] == -1).all() for s in scen)
    assert eu.pair_items(scen)["label"].size == 0


def test_ego_policies_and_k_nearest(tmp_path):
    write_four(tmp_path / "uni_examples.txt", line_rows(20, ys=(0.0, 1.0, 2.0, 3.5, 7.0)))  # one window
    kw = dict(rate=2.5, window=8.0, stride=8.0, labels=False)
    _, central, _ = eu.load(tmp_path, ego="central", **kw)
    # centroid y = 2.7: person at y = 2 (id 3) is the closest on average
    assert [s.meta["ego_id"] for s in central] == [3]
    assert central[0].meta["ids"] == [3, 2, 4, 1, 5]                 # then by distance: 1, 1.5, 2, 5
    assert central[0].tau.tolist() == [0, 1, 1, 1, 1]
    _, each, _ = eu.load(tmp_path, ego="each", **kw)
    assert sorted(s.meta["ego_id"] for s in each) == [1, 2, 3, 4, 5]
    _, near, _ = eu.load(tmp_path, ego="each", k=2, **kw)
    assert all(s.num_agents == 3 for s in near)
    assert next(s for s in near if s.meta["ego_id"] == 5).meta["ids"] == [5, 4, 3]
    r1 = [s.meta["ego_id"] for s in eu.load(tmp_path, ego="random", seed=1, **kw)[1]]
    assert r1 == [s.meta["ego_id"] for s in eu.load(tmp_path, ego="random", seed=1, **kw)[1]]
    drawn = {eu.load(tmp_path, ego="random", seed=s, **kw)[1][0].meta["ego_id"] for s in range(12)}
    assert len(drawn) > 1 and drawn <= {1, 2, 3, 4, 5}


def test_ego_must_be_seen_throughout_the_window(tmp_path):
    rows = line_rows(20, ys=(0.0,)) + [(k * 10, 2, 0.4 * k, 1.0) for k in range(5, 20)]
    write_four(tmp_path / "biwi_hotel.txt", rows)
    _, scen, _ = eu.load(tmp_path, rate=2.5, window=8.0, stride=8.0, ego="each", labels=False)
    assert [s.meta["ego_id"] for s in scen] == [1]
    assert not scen[0].valid[1, :5].any() and scen[0].valid[1, 5:].all()


def test_max_windows_keeps_a_seeded_subset(tmp_path):
    write_four(tmp_path / "crowds_zara02.txt", line_rows(100))
    kw = dict(rate=2.5, window=4.0, stride=0.4, ego="each", labels=False)
    full = eu.load(tmp_path, max_windows=None, **kw)[1]
    a = eu.load(tmp_path, max_windows=10, seed=3, **kw)[1]
    b = eu.load(tmp_path, max_windows=10, seed=3, **kw)[1]
    keys = [(s.t0, s.meta["ego_id"]) for s in full]
    ka = [(s.t0, s.meta["ego_id"]) for s in a]
    assert len(a) == 10 and ka == [(s.t0, s.meta["ego_id"]) for s in b]
    assert ka == sorted(ka, key=keys.index) and set(ka) <= set(keys)


def test_both_copies_of_a_scene_share_the_split_group(tmp_path):
    write_four(tmp_path / "eth_ucy" / "biwi_eth.txt", line_rows(25))
    write_obsmat(tmp_path / "opentraj" / "ETH" / "seq_eth", line_rows(25, step=6), groups="1 2\n")
    assert [c for c, _ in eu.find_recordings(tmp_path, "auto")] == ["opentraj"]
    _, scen, _ = eu.load(tmp_path, rate=2.5, window=8.0, stride=8.0, copy="both", labels=False)
    assert {s.meta["copy"] for s in scen} == {"4col", "opentraj"} and {s.group for s in scen} == {"eth"}


def test_same_seed_same_bytes(tmp_path):
    write_four(tmp_path / "in" / "crowds_zara02.txt", line_rows(60, ys=(0.0, 1.0, 2.0, 4.0)))
    outs = []
    for name in ("a.h5", "b.h5"):
        rc = main(["import", "eth-ucy", str(tmp_path / "in"), "--out", str(tmp_path / name),
                   "--ego", "random", "--seed", "5", "--max-windows", "3", "--stride", "0.4"])
        assert rc == 0
        outs.append((tmp_path / name).read_bytes())
    assert outs[0] == outs[1]


# --------------------------------------------------------------------------- errors


def test_non_numeric_cell_names_file_and_line(tmp_path):
    p = tmp_path / "students003.txt"
    p.write_text("0\t1\t1.0\t2.0\n10\t1\tx1.4\t2.0\n")
    with pytest.raises(UserError, match=r"students003\.txt:2: cannot read 'x1\.4'"):
        eu.read_four_column(p)


def test_short_row_and_duplicate_person_name_the_line(tmp_path):
    p = tmp_path / "a.txt"
    p.write_text("0 1 1.0 2.0\n10 1 1.0\n")
    with pytest.raises(UserError, match=r"a\.txt:2: expected at least 4 columns"):
        eu.read_four_column(p)
    p.write_text("0 1 1.0 2.0\n10 1 1.0 2.0\n10 1 1.5 2.0\n")
    with pytest.raises(UserError, match=r"a\.txt:3: person 1 appears twice in frame 10"):
        eu.read_four_column(p)


def test_group_member_unknown_to_obsmat_names_the_line(tmp_path):
    write_obsmat(tmp_path / "zara02", line_rows(5), groups="1 2\n3 77\n")
    with pytest.raises(UserError, match=r"groups\.txt:2: person id\(s\) \[77\]"):
        eu.read_obsmat(tmp_path / "zara02" / "obsmat.txt")


def test_cli_exit_codes(tmp_path, capsys):
    write_four(tmp_path / "ok" / "crowds_zara03.txt", line_rows(50))
    rc = main(["import", "eth-ucy", str(tmp_path / "ok"), "--out", str(tmp_path / "o.h5")])
    assert rc == 0 and "o.h5" in capsys.readouterr().out
    (tmp_path / "bad").mkdir()
    (tmp_path / "bad" / "b.txt").write_text("0 1 1 1\nten 2 1 1\n")
    rc = main(["import", "eth-ucy", str(tmp_path / "bad"), "--out", str(tmp_path / "b.h5")])
    assert rc == 2 and "b.txt:2" in capsys.readouterr().err and not (tmp_path / "b.h5").exists()


# --------------------------------------------------------------------------- the shipped data


@needs_data
def test_every_shipped_recording_is_read_with_its_frame_step():
    found = eu.find_recordings(REAL, "both")
    assert sorted(p.stem for c, p in found if c == "4col") == sorted(eu.FOUR_COLUMN_SCENES)
    assert sorted(p.parent.name for c, p in found if c == "opentraj") == sorted(eu.OPENTRAJ_SCENES)
    for c, p in found:
        sc = eu.read_recording(c, p)
        want = 6 if p.parent.name == "seq_eth" else 10          # README: ETH ids step by 6, else 10
        assert sc.frame_step == want, p
        # each person's consecutive annotations are one step (0.4 s) apart, bar rare dropouts
        gaps = np.concatenate([np.diff(sc.frames[v]) for v in sc.valid])
        assert (gaps == sc.frame_step).mean() > 0.999, p
        if c == "opentraj":
            assert sc.groups and all(len(g) >= 2 for g in sc.groups)


@needs_data
def test_recorded_velocities_confirm_the_2_5_hz_step():
    # OpenTraj's velocity columns (m/s) were derived by the dataset authors: they must match
    # the displacement over one annotation step divided by 0.4 s.
    for c, p in eu.find_recordings(OPENTRAJ, "opentraj"):
        sc = eu.read_recording(c, p)
        one = sc.valid[:, 1:] & sc.valid[:, :-1] & np.isclose(np.diff(sc.times), 0.4)[None]
        fd = np.linalg.norm((sc.xy[:, 1:] - sc.xy[:, :-1])[one], axis=1) / 0.4
        rec = np.linalg.norm(sc.velocity[:, :-1][one], axis=1)
        moving = fd > 0.2
        assert abs(np.median(rec[moving] / fd[moving]) - 1) < 0.03, p
        assert 0.4 < np.median(fd) < 2.0, p                          # a walking pace in m/s


@needs_data
def test_people_per_frame():
    s001 = eu.read_four_column(FOUR / "students001.txt")
    assert s001.people_per_frame().max() == 75                        # README: up to 75 in a frame


@needs_data
def test_four_column_eth_steps_10_video_frames_of_the_6_frame_0_4_s_annotations():
    # The 4-column biwi_eth keeps ETH's video frame ids but samples every 10 frames, the
    # original (OpenTraj seq_eth) every 6 = 0.4 s (confirmed by its velocity columns above).
    four = eu.read_four_column(FOUR / "biwi_eth.txt")
    ot = eu.read_obsmat(OPENTRAJ / "ETH" / "seq_eth" / "obsmat.txt")
    for pid in (1, 2, 50, 200):
        i, j = list(four.ids).index(pid), list(ot.ids).index(pid)
        f4, fo = four.frames[four.valid[i]], ot.frames[ot.valid[j]]
        inside = (f4 >= fo[0]) & (f4 <= fo[-1])
        for ax in (0, 1):
            at = np.interp(f4[inside], fo, ot.xy[j, ot.valid[j], ax])
            assert np.abs(four.xy[i, four.valid[i], ax][inside] - at).max() < 0.05, pid
    assert four.step_seconds == pytest.approx(0.4 * 10 / 6)
    # with that step both copies walk at the same pace
    def pace(sc):
        one = sc.valid[:, 1:] & sc.valid[:, :-1] & (np.diff(sc.frames) == sc.frame_step)[None]
        return np.median(np.linalg.norm((sc.xy[:, 1:] - sc.xy[:, :-1])[one], axis=1)) / sc.step_seconds
    assert pace(four) == pytest.approx(pace(ot), rel=0.05)


@needs_data
def test_import_one_real_scene_with_groups(tmp_path, capsys):
    from stars.store import Store

    rc = main(["import", "eth-ucy", str(OPENTRAJ), "--out", str(tmp_path / "z.h5"), "--scenes", "zara01"])
    assert rc == 0, capsys.readouterr().err
    with Store(tmp_path / "z.h5") as st:
        scen = [st[i] for i in range(len(st))]
    assert scen and all(s.num_agents <= 31 and s.group == "zara01" for s in scen)
    assert all(s.valid[0].all() for s in scen)                         # the ego is seen throughout
    lab = np.concatenate([s.pair_labels[SAME_GROUP][~np.eye(s.num_agents, dtype=bool)] for s in scen])
    assert set(np.unique(lab)) == {0, 1}
    assert all(np.array_equal(s.pair_labels[SAME_GROUP], s.pair_labels[SAME_GROUP].T) for s in scen)
    obs = np.concatenate([s.node_labels["observed"][1:] for s in scen])
    assert (obs >= 0).mean() > 0.5


@needs_data
def test_annotated_groups_walk_closer_and_more_alike_than_other_pairs():
    # groups.txt marks people walking together: their distance and velocity difference over a
    # window must be well below those of the other pairs of the same windows.
    _, scen, _ = eu.load(OPENTRAJ, ego="central", stride=8.0, labels=False, scenes=["zara01", "hotel"])
    dist = {0: [], 1: []}
    dvel = {0: [], 1: []}
    for s in scen:
        lab = s.pair_labels[SAME_GROUP]
        i, j = np.nonzero(np.triu(lab >= 0, 1))
        both = s.valid[i] & s.valid[j]
        both[:, 0] = False
        keep = both.sum(axis=1) >= 5
        xy = s.tracks[..., :2]
        vel = np.diff(xy, axis=1, prepend=xy[:, :1]) * s.rate
        d = np.linalg.norm(xy[i] - xy[j], axis=-1)
        dv = np.linalg.norm(vel[i] - vel[j], axis=-1)
        for a, b, k, lb in zip(np.where(both, d, 0).sum(1) / np.maximum(both.sum(1), 1),
                               np.where(both, dv, 0).sum(1) / np.maximum(both.sum(1), 1),
                               keep, lab[i, j], strict=True):
            if k:
                dist[int(lb)].append(a)
                dvel[int(lb)].append(b)
    assert len(dist[1]) > 20
    assert np.median(dist[1]) < 0.5 * np.median(dist[0])
    assert np.median(dvel[1]) < 0.5 * np.median(dvel[0])
