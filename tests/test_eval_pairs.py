"""Pair tasks (e.g. ETH/UCY's same_group): items, pair readouts, AP, leave-one-group-out, CLI."""

import itertools
import json

import numpy as np
import pytest
import torch

from evaluation.experiment import logo_folds
from evaluation.metrics import average_precision
from evaluation.pairs import pooled_edges, pre_mp, raw_pooled, zcat, zsym
from evaluation.tasks import LabelTable, parse_task, task_items
from stars.cli import main
from stars.errors import UserError
from stars.graph import edge_features
from stars.record import DatasetInfo, Scenario
from stars.store import Store, write_store

torch.set_num_threads(1)

VOCAB = ("no", "yes")


def pair_info(name="pairs", steps=8):
    return DatasetInfo(name=name, pair_label_vocabs={"same_group": VOCAB},
                       node_label_vocabs={"observed": ("a", "b")}, rate=2.5, window_steps=steps)


def pair_scenarios(num, steps=8, groups=3, seed=0):
    """Windows of 4-6 people; some walk in twos (same velocity, side by side): label ``yes``.

    Pairs with the robot (node 0) and a few random pairs are unlabelled (-1) in both directions;
    in some windows only the direction i > j is labelled (the label is symmetric).
    """
    out = []
    for w in range(num):
        rng = np.random.default_rng(np.random.SeedSequence([seed, w]))
        n = int(rng.integers(4, 7))
        t = np.arange(steps)[None, :, None] * 0.4
        member = rng.integers(0, 3, n)  # social group id per person
        member[0] = -1
        vel = rng.normal(0, 0.8, (3, 2))[np.maximum(member, 0)]
        start = rng.uniform(-4, 4, (n, 2))
        start[member >= 0] = rng.uniform(-4, 4, (3, 2))[member[member >= 0]] + rng.normal(0, 0.4, (int((member >= 0).sum()), 2))
        xy = start[:, None] + vel[:, None] * t + rng.normal(0, 0.02, (n, steps, 2))
        tracks = np.concatenate([xy, np.arctan2(vel[:, 1], vel[:, 0])[:, None, None].repeat(steps, 1)], -1)
        valid = rng.random((n, steps)) > 0.15
        valid[:, 0] = True
        lab = (member[:, None] == member[None, :]).astype(np.int64)
        lab[0, :] = lab[:, 0] = -1
        np.fill_diagonal(lab, -1)
        drop = np.triu(rng.random((n, n)) < 0.15, 1)
        lab[drop | drop.T] = -1
        if w % 4 == 1:  # only the lower triangle given
            lab[np.triu_indices(n, 1)] = -1
        tau = np.ones(n, np.int64)
        tau[0] = 0
        obs = rng.integers(0, 2, n)
        obs[0] = -1
        out.append(Scenario(tau=tau, tracks=tracks, valid=valid, pair_labels={"same_group": lab},
                            node_labels={"observed": obs}, group=f"scene{w % groups}", rate=2.5))
    return out


def expected_pairs(scenarios):
    """Brute force: every labelled unordered pair once, from either direction."""
    out = set()
    for w, s in enumerate(scenarios):
        lab = s.pair_labels["same_group"]
        for i, j in itertools.combinations(range(s.num_agents), 2):
            y = lab[i, j] if lab[i, j] >= 0 else lab[j, i]
            if y >= 0:
                out.add((w, i, j, int(y)))
    return out


@pytest.fixture(scope="module")
def pair_store(tmp_path_factory):
    d = tmp_path_factory.mktemp("pairs")
    scen = pair_scenarios(30)
    path = write_store(d / "pairs.h5", pair_info(), scen, seed=0)
    return d, path, scen


def test_items_are_the_labelled_unordered_pairs_once(pair_store):
    _, path, scen = pair_store
    with Store(path) as s:
        task = parse_task("same_group", s.info)
        items = task_items(LabelTable.from_store(s), task, check_splits=False)
        groups = s.groups
    assert task.level == "pair" and task.headline == "ap" and task.classes == VOCAB
    got = list(zip(items.window.tolist(), items.node.tolist(), items.node2.tolist(), items.y.tolist(),
                   strict=True))
    assert len(got) == len(set(got))  # once each
    assert set(got) == expected_pairs(scen)
    assert (items.node < items.node2).all()
    assert (items.group == groups[items.window]).all()
    # the in-memory table agrees with the store's
    mem = task_items(LabelTable.from_scenarios(pair_info(), scen, ["train"] * len(scen)), task,
                     check_splits=False)
    assert set(zip(mem.window.tolist(), mem.node.tolist(), mem.node2.tolist(), mem.y.tolist(),
                   strict=True)) == set(got)
    # node tasks are unchanged: no second node
    with Store(path) as s:
        node_items = task_items(LabelTable.from_store(s), parse_task("observed", s.info), check_splits=False)
    assert node_items.node2 is None and (node_items.node > 0).all()


def test_asymmetric_pair_label_is_refused():
    info = pair_info()
    lab = np.full((3, 3), -1)
    lab[1, 2], lab[2, 1] = 1, 0
    sc = Scenario(tau=[0, 1, 1], tracks=np.zeros((3, 2, 3)), valid=np.ones((3, 2), bool),
                  pair_labels={"same_group": lab}, group="g")
    with pytest.raises(UserError, match="not symmetric.*window 0, \\(1, 2\\)"):
        LabelTable.from_scenarios(info, [sc], ["train"])


def test_z_readouts_are_the_hand_concatenations():
    rng = np.random.default_rng(0)
    mu = rng.normal(size=(7, 3)).astype(np.float32)
    window = np.array([0, 0, 0, 1, 1, 1, 1])
    node = np.array([0, 1, 2, 0, 1, 2, 3])
    iw, i, j = np.array([1, 0, 1]), np.array([0, 1, 2]), np.array([3, 2, 3])
    row = {(w, n): k for k, (w, n) in enumerate(zip(window, node, strict=True))}
    for k in range(3):
        zi, zj = mu[row[(iw[k], i[k])]], mu[row[(iw[k], j[k])]]
        np.testing.assert_array_equal(zcat(mu, window, node, iw, i, j)[k], np.r_[zi, zj])
        np.testing.assert_allclose(zsym(mu, window, node, iw, i, j)[k], np.r_[zi + zj, np.abs(zi - zj)])
    # zsym is order-free, zcat is not
    np.testing.assert_allclose(zsym(mu, window, node, iw, j, i), zsym(mu, window, node, iw, i, j))
    assert not np.allclose(zcat(mu, window, node, iw, j, i), zcat(mu, window, node, iw, i, j))


def test_pre_mp_is_the_mean_of_both_directions_present():
    emb = np.arange(12, dtype=np.float32).reshape(6, 2)
    pw = np.array([0, 0, 1, 1, 1, 2])
    pi = np.array([0, 1, 0, 2, 1, 0])
    pj = np.array([1, 0, 2, 0, 2, 1])
    # (0: 0,1) both directions; (1: 0,2) both; (1: 1,2) only (1,2); (2: 0,1) only (0,1); (2: 1,2) none
    x = pre_mp(emb, pw, pi, pj, np.array([0, 1, 1, 2, 2]), np.array([0, 0, 1, 0, 1]), np.array([1, 2, 2, 1, 2]))
    np.testing.assert_allclose(x, [(emb[0] + emb[1]) / 2, (emb[2] + emb[3]) / 2, emb[4], emb[5], [0, 0]])


def test_raw_pooled_equals_a_direct_computation(pair_store):
    _, path, scen = pair_store
    with Store(path) as s:
        items = task_items(LabelTable.from_store(s), parse_task("same_group", s.info), check_splits=False)
        x = raw_pooled(s, items.window, items.node, items.node2)
    assert x.shape == (len(items.y), 16)
    for k in range(0, len(items.y), 7):
        sc = scen[items.window[k]]
        f, m = edge_features(sc.tracks, sc.valid)
        a, b = items.node[k], items.node2[k]
        steps_ab = [t for t in range(sc.num_steps) if sc.valid[a, t] and sc.valid[b, t]]
        assert all(m[a, b, t] and m[b, a, t] for t in steps_ab)
        want = np.r_[np.mean([f[a, b, t] for t in steps_ab], 0), np.mean([f[b, a, t] for t in steps_ab], 0)]
        np.testing.assert_allclose(x[k], want, rtol=1e-5, atol=1e-6)
    # a pair never valid together pools to zeros
    valid = np.array([[True, False], [False, True]])
    np.testing.assert_array_equal(pooled_edges(np.zeros((2, 2, 3)), valid), np.zeros((2, 2, 8)))


def test_average_precision_matches_sklearn():
    from sklearn.metrics import average_precision_score

    y = np.array([0, 1, 0, 0, 1, 1, 0, 0])
    s = np.array([0.1, 0.9, 0.35, 0.35, 0.35, 0.8, 0.2, 0.05])
    # by hand: thresholds 0.9 (P=1, R=1/3), 0.8 (P=1, R=2/3), 0.35 (P=3/5, R=1)
    assert average_precision(y, s) == pytest.approx(1 / 3 + 1 / 3 + (1 / 3) * 3 / 5)
    assert average_precision(y, s) == pytest.approx(average_precision_score(y, s))
    rng = np.random.default_rng(1)
    yy = rng.integers(0, 2, 50)
    ss = rng.integers(0, 6, (2, 3, 50)) / 5  # leading axes and many ties
    want = np.array([[average_precision_score(yy, r) for r in block] for block in ss])
    np.testing.assert_allclose(average_precision(yy, ss), want)
    assert np.isnan(average_precision(np.zeros(4), np.ones(4)))


def test_leave_one_group_out_never_trains_on_the_held_out_group(pair_store):
    _, path, _ = pair_store
    with Store(path) as s:
        table = LabelTable.from_store(s)
        for name in ("same_group", "observed"):
            items = task_items(table, parse_task(name, s.info), check_splits=False)
            folds, notes = logo_folds(items, (0.5, 1.0), [0, 1], 0.2)
            assert sorted(td.fold for td in folds) == sorted(set(items.group)) and not notes
            for td in folds:
                held = items.group == td.fold
                assert set(td.test) == set(np.flatnonzero(held))
                assert not held[td.train].any() and not held[td.val].any()
                assert not set(td.train) & set(td.val)
                assert len(td.train) + len(td.val) + len(td.test) == len(items.y)
                # windows are not split between training and validation
                assert not set(items.window[td.train]) & set(items.window[td.val])
                assert td.levels.shape == (2, len(td.train))
    # a group without a positive is not scored, and said so
    items = task_items(table, parse_task("same_group", table.info), check_splits=False)
    items.y = np.where(items.group == "scene1", 0, items.y)
    folds, notes = logo_folds(items, (1.0,), [0], 0.2)
    assert "scene1" not in [td.fold for td in folds] and "scene1" in notes[0]


def test_pair_task_errors_name_task_and_store(pair_store, tmp_path, capsys):
    from evaluation.testing import write_toy_store

    toy = write_toy_store(tmp_path / "toy.h5", num=12)
    rc = main(["evaluate", "--data", str(toy), "--tasks", "same_group", "--baselines", "weighted-random",
               "--out", str(tmp_path / "r"), "--no-progress"])
    err = capsys.readouterr().err
    assert rc == 2 and "'same_group'" in err and str(toy) in err and "no pair labels" in err
    _, path, _ = pair_store
    rc = main(["evaluate", "--data", str(path), "--tasks", "same_team", "--baselines", "weighted-random",
               "--out", str(tmp_path / "r"), "--no-progress"])
    err = capsys.readouterr().err
    assert rc == 2 and "'same_team'" in err and "same_group" in err and str(path) in err
    rc = main(["evaluate", "--data", str(path), "--tasks", "same_group", "--pair-readouts", "zdiff",
               "--out", str(tmp_path / "r"), "--no-progress"])
    err = capsys.readouterr().err
    assert rc == 2 and "zdiff" in err
    assert not (tmp_path / "r").exists()


def test_cli_smoke_leave_one_group_out(pair_store):
    from stars.train import pretrain

    d, path, _ = pair_store
    run = pretrain([str(path)], "tiny-ho", d / "run-ho", epochs=1, progress=False)
    out = d / "rep"
    rc = main(["evaluate", "--run", str(run), "--data", str(path), "--tasks", "same_group", "observed",
               "--protocol", "leave-one-group-out", "--fractions", "0.5", "1", "--seeds", "2",
               "--baselines", "weighted-random", "--no-plots", "--no-progress", "--out", str(out)])
    assert rc == 0
    res = json.loads((out / "results.json").read_text())
    methods = set(res["methods"])
    assert {"STARS-Ho [z_i||z_j]", "STARS-Ho [z_i+z_j||abs(z_i-z_j)]", "STARS-Ho pre-MP edge",
            "Raw pooled edge features", "Weighted random", "STARS-Ho"} <= methods
    assert res["folds"]["same_group"] == ["scene0", "scene1", "scene2"]
    rows = [r for r in res["rows"] if r["task"] == "same_group"]
    assert {r["fold"] for r in rows} == {"scene0", "scene1", "scene2", "mean"}
    assert {"ap", "f1"} <= {r["metric"] for r in rows}
    # the mean rows are the mean over the folds
    pick = [r["value"] for r in rows if r["method"] == "STARS-Ho pre-MP edge" and r["metric"] == "ap"
            and r["fraction"] == 1.0 and r["seed"] == 0]
    assert len(pick) == 4
    folds_ = [r["value"] for r in rows if r["method"] == "STARS-Ho pre-MP edge" and r["metric"] == "ap"
              and r["fraction"] == 1.0 and r["seed"] == 0 and r["fold"] != "mean"]
    mean_ = [r["value"] for r in rows if r["method"] == "STARS-Ho pre-MP edge" and r["metric"] == "ap"
             and r["fraction"] == 1.0 and r["seed"] == 0 and r["fold"] == "mean"]
    assert mean_[0] == pytest.approx(np.mean(folds_))
    report = (out / "report.md").read_text()
    assert "same_group (average precision of 'yes')" in report
    assert "| STARS-Ho [z_i\\|\\|z_j] |" in report and "scene0 F1 / AP" in report
    assert (out / "results.csv").read_text().splitlines()[0] == "method,task,fold,metric,fraction,seed,value"

    # the same through an experiment file
    exp = d / "groups.toml"
    exp.write_text(f'name = "groups"\ndata = "{path}"\nruns = ["{run}"]\ntasks = ["same_group"]\n'
                   'fractions = [1.0]\nseeds = 1\nbaselines = ["weighted-random"]\n'
                   'pair_readouts = ["zsym", "raw"]\nprotocol = "leave-one-group-out"\nlatent_plots = false\n')
    rc = main(["evaluate", "--experiment", str(exp), "--out", str(d / "rep2"), "--no-progress"])
    assert rc == 0
    res2 = json.loads((d / "rep2" / "results.json").read_text())
    assert set(res2["methods"]) == {"STARS-Ho [z_i+z_j||abs(z_i-z_j)]", "Raw pooled edge features",
                                    "Weighted random"}
    assert (d / "rep2" / "plots" / "same_group.png").stat().st_size > 0
