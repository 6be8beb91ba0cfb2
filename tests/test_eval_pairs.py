"""Pair tasks (e.g. ETH/UCY's same_group): items, pair readouts, AP, leave-one-group-out, CLI."""

import itertools
import json

import numpy as np
import pytest
import torch

from evaluation.metrics import average_precision
from evaluation.pairs import pooled_edges, pre_mp, raw_pooled, zcat, zsym
from evaluation.protocols import logo_folds
from evaluation.tasks import LabelTable, parse_task, task_items
from evaluation.testing import PAIR_VOCAB, pair_info, pair_scenarios
from stars.cli import main
from stars.errors import UserError
from stars.graph import edge_features
from stars.record import Scenario
from stars.store import Store, write_store

torch.set_num_threads(1)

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
    assert task.level == "pair" and task.headline == "ap" and task.classes == PAIR_VOCAB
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
    # a store with one group per window: leave-one-group-out is refused, with the numbers
    rc = main(["evaluate", "--data", str(toy), "--tasks", "cause", "--protocol", "leave-one-group-out",
               "--baselines", "weighted-random", "--out", str(tmp_path / "r"), "--no-progress"])
    err = capsys.readouterr().err
    assert rc == 2 and str(toy) in err and "12 groups" in err and "median" in err
    assert "--protocol split" in err and "Traceback" not in err
    assert not (tmp_path / "r").exists()


@pytest.fixture
def progress_bars(monkeypatch):
    """The experiment's progress bars, each counting its steps (to check they reach 100%)."""
    import evaluation.experiment as ex

    bars = []

    class Counting(ex.Progress):
        def __init__(self, total, enabled):
            super().__init__(total, enabled)
            self.total, self.steps = total, 0
            bars.append(self)

        def step(self, what):
            super().step(what)
            self.steps += 1

    monkeypatch.setattr(ex, "Progress", Counting)
    return bars


def test_cli_smoke_leave_one_group_out(pair_store, progress_bars):
    from stars.train import pretrain

    bars = progress_bars
    d, path, _ = pair_store
    run = pretrain([str(path)], "tiny-ho", d / "run-ho", epochs=1, progress=False)
    out = d / "rep"
    rc = main(["evaluate", "--run", str(run), "--data", str(path), "--tasks", "same_group", "observed",
               "--protocol", "leave-one-group-out", "--fractions", "0.5", "1", "--seeds", "2",
               "--baselines", "weighted-random", "random-forest", "raw-linear", "--ablations", "robot",
               "--no-progress", "--out", str(out)])
    assert rc == 0
    # the bar ends at 100%: every (method, fold) and every skipped baseline stepped once
    assert bars[-1].steps == bars[-1].total
    res = json.loads((out / "results.json").read_text())
    methods = set(res["methods"])
    assert {"STARS-Ho [z_i||z_j]", "STARS-Ho [z_i+z_j||abs(z_i-z_j)]", "STARS-Ho pre-MP edge",
            "Raw pooled edge features", "Weighted random", "STARS-Ho"} <= methods
    assert res["folds"]["same_group"] == ["scene0", "scene1", "scene2"]
    rows = [r for r in res["rows"] if r["task"] == "same_group"]
    assert {r["fold"] for r in rows} == {"scene0", "scene1", "scene2", "mean", "pooled"}
    assert {"ap", "f1"} <= {r["metric"] for r in rows}
    # the mean rows are the mean over the folds
    pick = [r["value"] for r in rows if r["method"] == "STARS-Ho pre-MP edge" and r["metric"] == "ap"
            and r["fraction"] == 1.0 and r["seed"] == 0]
    assert len(pick) == 5  # three groups, the mean, the pooled figure
    folds_ = [r["value"] for r in rows if r["method"] == "STARS-Ho pre-MP edge" and r["metric"] == "ap"
              and r["fraction"] == 1.0 and r["seed"] == 0 and r["fold"] not in ("mean", "pooled")]
    mean_ = [r["value"] for r in rows if r["method"] == "STARS-Ho pre-MP edge" and r["metric"] == "ap"
             and r["fraction"] == 1.0 and r["seed"] == 0 and r["fold"] == "mean"]
    assert mean_[0] == pytest.approx(np.mean(folds_))
    pooled = [r for r in rows if r["fold"] == "pooled" and r["method"] == "Raw pooled edge features"]
    assert {r["metric"] for r in pooled} >= {"ap", "f1"}
    report = (out / "report.md").read_text()
    assert "same_group (average precision of 'yes')" in report
    assert "| STARS-Ho [z_i\\|\\|z_j] |" in report and "scene0 F1 / AP" in report
    assert "pooled F1 / AP" in report and "inner validation share" in report
    assert "validation split" not in report and "Transfer" not in report
    # the notes say what was skipped for the pair task, and why the latent space is absent
    assert "Ablations (robot only): node and graph tasks only" in report
    assert "Latent space (projections, silhouette, k-NN): skipped under leave-one-group-out" in report
    assert "## Latent space" not in report and not (out / "latents").exists()
    assert (out / "results.csv").read_text().splitlines()[0] == "method,task,fold,metric,fraction,seed,value"

    # the same through an experiment file, on a store of another dataset (transfer, flagged)
    other = write_store(d / "other.h5", pair_info(name="other"), pair_scenarios(30, seed=1), seed=0)
    exp = d / "groups.toml"
    exp.write_text(f'name = "groups"\ndata = "{other}"\nruns = ["{run}"]\ntasks = ["same_group"]\n'
                   'fractions = [1.0]\nseeds = 1\nbaselines = ["weighted-random", "mlp"]\n'
                   'pair_readouts = ["zsym", "raw"]\nprotocol = "leave-one-group-out"\nlatent_plots = false\n'
                   'allow_transfer = true\n')
    rc = main(["evaluate", "--experiment", str(exp), "--out", str(d / "rep2"), "--no-progress"])
    assert rc == 0
    assert bars[-1].steps == bars[-1].total
    report2 = (d / "rep2" / "report.md").read_text()
    assert "probed on dataset 'other'; STARS-Ho was pretrained on 'pairs'" in report2
    assert "MLP (raw): node and graph tasks only" in report2
    res2 = json.loads((d / "rep2" / "results.json").read_text())
    assert set(res2["methods"]) == {"STARS-Ho [z_i+z_j||abs(z_i-z_j)]", "Raw pooled edge features",
                                    "Weighted random"}
    assert (d / "rep2" / "plots" / "same_group.png").stat().st_size > 0


def _node_items(groups, windows, y):
    from evaluation.tasks import Items, Task

    task = Task("n", "node", ("a", "b"))
    n = len(y)
    return Items(task, np.asarray(windows), np.ones(n, np.int64), np.asarray(y), np.full(n, "train"),
                 group=np.asarray(groups))


def test_leave_one_group_out_refuses_folds_too_small_to_score():
    from evaluation.protocols import LOGO_MAX_GROUPS, LOGO_MIN_MEDIAN_TEST

    # one group per window, 1-6 items each (a generated store): the median fold is below the floor
    scen = pair_scenarios(30, groups=30)
    items = task_items(LabelTable.from_scenarios(pair_info(), scen, ["train"] * 30),
                       parse_task("same_group", pair_info()), check_splits=False)
    med = np.median(np.unique(items.group, return_counts=True)[1])
    assert med < LOGO_MIN_MEDIAN_TEST
    with pytest.raises(UserError, match=f"x.h5: task 'same_group'.* 30 groups with a median of {med:g} "
                                        ".*--protocol split"):
        logo_folds(items, (1.0,), [0], 0.2, where="x.h5")
    # large folds but more groups than the cap
    k = LOGO_MAX_GROUPS + 1
    g = np.repeat([f"s{i:02d}" for i in range(k)], LOGO_MIN_MEDIAN_TEST)
    w = np.arange(g.size) // 5
    y = np.arange(g.size) % 2
    with pytest.raises(UserError, match=f"{k} groups"):
        logo_folds(_node_items(g, w, y), (1.0,), [0], 0.2)
    folds, _ = logo_folds(_node_items(g, w, y), (1.0,), [0], 0.2, max_groups=k)
    assert len(folds) == k


def test_leave_one_group_out_skip_reasons_are_the_real_ones():
    # group A: 25 items in one window; group B: 25 items over 5 windows; group C has no items
    g = np.array(["A"] * 25 + ["B"] * 25)
    w = np.r_[np.zeros(25, int), 1 + np.arange(25) // 5]
    y = np.arange(50) % 2
    folds, notes = logo_folds(_node_items(g, w, y), (1.0,), [0], 0.2, all_groups=["A", "B", "C"])
    assert [td.fold for td in folds] == ["A"]
    assert any("'B' not scored" in n and "1 window" in n and "inner validation" in n
               and "one class" not in n for n in notes)
    assert any("no labelled item" in n and "C" in n for n in notes)
    # one class in the training groups (and windows enough): that reason, not the window one
    w2 = np.arange(50) // 5
    y2 = np.where(g == "A", 1, 0)
    y2[[25, 30]] = 1  # B has positives in two windows: one is in A's fold's training side
    folds, notes = logo_folds(_node_items(g, w2, y2), (1.0,), [0], 0.2)
    assert [td.fold for td in folds] == ["A"]
    b_note = [n for n in notes if "'B'" in n][0]
    assert "one class only" in b_note and "window" not in b_note


def _fake_logo_results(folds_y, folds_pred, folds_score=None, task=None):
    """Results with one method scored fold by fold on hand-made predictions ``[1, 1, n]``."""
    from evaluation.results import Results, TaskData
    from evaluation.tasks import Items, Task

    task = task or Task("g", "graph", ("no", "yes"))
    y = np.concatenate(folds_y)
    names = [f"grp{k}" for k in range(len(folds_y))]
    group = np.repeat(names, [len(a) for a in folds_y])
    items = Items(task, np.arange(len(y)), np.full(len(y), -1), y, np.full(len(y), "train"), group=group)
    res = Results(fractions=[1.0], tasks=[task])
    res.folds[task.name] = names
    off = 0
    for k, yk in enumerate(folds_y):
        test = np.arange(off, off + len(yk))
        off += len(yk)
        td = TaskData(task, items, np.zeros(0, int), np.zeros(0, int), test, np.zeros((1, 0), int), 1,
                      fold=names[k])
        sc = None if folds_score is None else np.asarray(folds_score[k], float)[None, None]
        res.add("M", td, np.asarray(folds_pred[k])[None, None], [0], sc)
        if k:  # a second method misses the first fold: no pooled row for it
            res.add("partial", td, np.asarray(folds_pred[k])[None, None], [0], sc)
    res.add_pooled()
    res.add_fold_means()
    return res


def test_pooled_scores_the_concatenated_out_of_fold_predictions():
    from sklearn.metrics import average_precision_score

    from evaluation.tasks import Task

    res = _fake_logo_results([[1, 0], [0, 1]], [[1, 0], [0, 0]])

    def val(method, fold, metric="f1"):
        return [r["value"] for r in res.rows if r["method"] == method and r.get("fold") == fold
                and r["metric"] == metric]
    # by hand: fold F1 1 and 0, mean 0.5; pooled y = 1 0 0 1, pred = 1 0 0 0: tp 1, fn 1 -> 2/3
    assert val("M", "grp0") == [1.0] and val("M", "grp1") == [0.0]
    assert val("M", "mean") == [0.5] and val("M", "pooled") == [pytest.approx(2 / 3)]
    assert val("partial", "pooled") == [] and val("partial", "mean") == [0.0]
    # pair task: the pooled AP is the AP of the concatenated scores
    pair = Task("p", "pair", ("no", "yes"))
    ys, ss = [[1, 0], [0, 1]], [[0.9, 0.2], [0.95, 0.3]]
    res = _fake_logo_results(ys, [[1, 0], [1, 0]], ss, task=pair)
    ap = {r["fold"]: r["value"] for r in res.rows if r["method"] == "M" and r["metric"] == "ap"}
    assert ap["grp0"] == 1.0 and ap["grp1"] == 0.5 and ap["mean"] == 0.75
    assert ap["pooled"] == pytest.approx(7 / 12)  # ranks: 0.95 (no), 0.9 (yes), 0.3 (yes)
    assert ap["pooled"] == pytest.approx(average_precision_score(sum(ys, []), sum(ss, [])))


def test_report_under_leave_one_group_out_says_what_it_did():
    from evaluation.report import TRANSPOSE_GROUPS, render_markdown, summarise

    k = TRANSPOSE_GROUPS + 1
    ys = [[1, 0, 1]] * k
    res = _fake_logo_results(ys, [[1, 0, 0]] * k)
    res.methods = ["M"]
    res.extra.update(protocol="leave-one-group-out", inner_val_fraction=0.2,
                     transfer={"probed": "eth", "runs": {"M": ["synthetic"]}})
    md = render_markdown(res, summarise(res), "t", "cmd", {}, "store", None)
    assert "inner validation share (0.2" in md and "training groups' windows" in md
    assert "validation split" not in md
    assert "probed on dataset 'eth'" in md and "M was pretrained on 'synthetic'" in md
    # more groups than TRANSPOSE_GROUPS: groups are the rows, then the mean and the pooled figure
    assert "| Held-out group | M |" in md
    assert f"| grp{k - 1} | 0.667 |" in md and "| **mean** | 0.667 |" in md and "| **pooled** | 0.667 |" in md
    # few groups: methods are the rows, with mean and pooled columns
    res = _fake_logo_results([[1, 0], [0, 1]], [[1, 0], [0, 0]])
    md = render_markdown(res, summarise(res), "t", "cmd", {}, "store", None)
    assert "| Method | grp0 | grp1 | mean | pooled |" in md and "| M | 1.000 | 0.000 | 0.500 | 0.667 |" in md
    assert "early stopping on the validation split" in md  # no protocol recorded: the store's split


def test_pair_readouts_without_a_run_are_noted(pair_store, progress_bars):
    bars = progress_bars
    d, path, _ = pair_store
    # the store's split, baselines that skip (no run, pair task, node task): the bar still ends at 100%
    rc = main(["evaluate", "--data", str(path), "--tasks", "same_group", "observed", "--fractions", "1",
               "--seeds", "1", "--baselines", "weighted-random", "random-encoder", "random-forest",
               "raw-linear", "--no-progress", "--out", str(d / "rep-split")])
    assert rc == 0 and bars[-1].steps == bars[-1].total
    out = d / "rep-norun"
    rc = main(["evaluate", "--data", str(path), "--tasks", "same_group", "--protocol", "leave-one-group-out",
               "--pair-readouts", "zcat", "raw", "--baselines", "weighted-random", "--fractions", "1",
               "--seeds", "1", "--no-progress", "--out", str(out)])
    assert rc == 0
    res = json.loads((out / "results.json").read_text())
    assert set(res["methods"]) == {"Raw pooled edge features", "Weighted random"}
    report = (out / "report.md").read_text()
    assert "Pair readouts zcat: no run given (--run)" in report
