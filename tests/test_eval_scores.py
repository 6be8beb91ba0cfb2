"""Scores that mean what they say (issue 14): classes missing from the test split, a label
constant within groups under leave-one-group-out, repeated stratified group k-fold, and the
bootstrap intervals of every headline."""

from __future__ import annotations

import json

import numpy as np
import pytest
from sklearn.metrics import average_precision_score, f1_score

from evaluation.bootstrap import headline_values, interval, task_rng, unit_draws, weighted_ap
from evaluation.experiment import Experiment, run_experiment
from evaluation.metrics import task_metrics
from evaluation.protocols import kfold_folds, stratified_group_folds
from evaluation.tasks import Items, Task
from stars.cli import main
from stars.record import DatasetInfo, Scenario
from stars.store import write_store

MOODS = ("calm", "rush", "wander")
SPEED = {0: 0.5, 1: 1.6, 2: 1.0}


def scene_info(steps=8) -> DatasetInfo:
    return DatasetInfo(name="scenes", node_label_vocabs={"cause": ("toward", "away")},
                       graph_label_vocabs={"mood": MOODS}, rate=2.5, window_steps=steps)


def scene_scenarios(groups=9, per_group=24, steps=8, seed=0) -> list[Scenario]:
    """``groups`` scenes of ``per_group`` windows; the graph label ``mood`` is the scene's (one
    per scene, ``groups / 3`` scenes per mood) and sets the pedestrians' speed; the node label
    ``cause`` varies within a window."""
    out = []
    for g in range(groups):
        mood = g % 3
        for w in range(per_group):
            rng = np.random.default_rng(np.random.SeedSequence([seed, g, w]))
            n = 4
            t = np.arange(steps) * 0.4
            tracks = np.zeros((n, steps, 3), np.float32)
            tracks[0, :, 0] = 0.8 * t
            cause = np.full(n, -1)
            for i in range(1, n):
                c = int(rng.integers(0, 2))
                cause[i] = c
                start = rng.uniform(-5, 5, 2)
                d = -start / (np.linalg.norm(start) + 1e-6) * (1 if c == 0 else -1)
                v = d * SPEED[mood] * rng.uniform(0.9, 1.1)
                tracks[i, :, :2] = start + v * t[:, None] + rng.normal(0, 0.02, (steps, 2))
                tracks[i, :, 2] = np.arctan2(v[1], v[0])
            tau = np.ones(n, np.int64)
            tau[0] = 0
            out.append(Scenario(tau=tau, tracks=tracks, valid=np.ones((n, steps), bool),
                                node_labels={"cause": cause}, graph_labels={"mood": mood},
                                group=f"scene{g}", rate=2.5))
    return out


@pytest.fixture(scope="module")
def scenes(tmp_path_factory):
    d = tmp_path_factory.mktemp("scenes")
    return d, write_store(d / "scenes.h5", scene_info(), scene_scenarios(), seed=0)


def _exp(store, **kw):
    base = dict(data=str(store), tasks=["mood"], fractions=[1.0], seeds=2,
                baselines=["weighted-random", "raw-linear"], latent_plots=False, bootstrap=200)
    return Experiment(**{**base, **kw})


def _rows(res, metric, fold=None, method="Linear (raw)"):
    return [r for r in res.rows if r["method"] == method and r["metric"] == metric and r.get("fold") == fold]


def test_default_split_missing_classes_is_noted_with_the_present_class_macro_f1(scenes, tmp_path):
    d, store = scenes
    from stars.store import Store

    with Store(store) as s:
        test_groups = sorted({s.groups[i] for i in s.indices("test")})
    assert len(test_groups) == 1  # 9 scenes at 0.8/0.1/0.1: one test scene, one mood of three
    res = run_experiment(_exp(store), progress=False)
    note = [n for n in res.notes if n.startswith("mood: the test split holds")]
    assert len(note) == 1 and "1 of the 3 classes" in note[0] and "at most 0.333" in note[0]
    full, present = _rows(res, "macro_f1"), _rows(res, "macro_f1_present")
    assert len(full) == len(present) == 2
    # a class without test items has F1 0, so the full macro F1 is the present one times k / C
    for a, b in zip(full, present, strict=True):
        assert a["value"] == pytest.approx(b["value"] / 3)
    # the report shows both, and the headline's interval
    assert main(["evaluate", "--data", str(store), "--tasks", "mood", "--fractions", "1", "--seeds", "1",
                 "--baselines", "weighted-random", "raw-linear", "--bootstrap", "100", "--no-progress",
                 "--out", str(tmp_path / "rep")]) == 0
    md = (tmp_path / "rep" / "report.md").read_text()
    assert "Macro F1 over the classes present" in md and "macro_f1_present" in md
    # one test scene: no interval, and the report says why
    assert "No bootstrap interval: the scored items come from one group" in md
    assert json.loads((tmp_path / "rep" / "results.json").read_text())["intervals"] == []


def test_leave_one_group_out_of_a_label_constant_within_groups_takes_the_pooled_headline(scenes):
    _, store = scenes
    res = run_experiment(_exp(store, protocol="leave-one-group-out", tasks=["mood", "cause"]), progress=False)
    assert res.headline == {"mood": "pooled", "cause": "mean"}
    # no mean over folds of one class each; the note says why
    assert _rows(res, "macro_f1", "mean") == []
    assert any(n.startswith("mood: 9 of the 9 held-out groups hold one class only") for n in res.notes)
    # the pooled headline is the macro F1 of the concatenated out-of-fold predictions (sklearn)
    parts = res.oof[("Linear (raw)", "mood")]
    y = np.concatenate([p[0].y_test for p in parts])
    pred = np.concatenate([p[1] for p in parts], axis=-1)  # [S, F, n]
    for r in _rows(res, "macro_f1", "pooled"):
        s = [0, 1].index(r["seed"])
        assert r["value"] == pytest.approx(f1_score(y, pred[s, 0], labels=[0, 1, 2], average="macro",
                                                    zero_division=0))
    ci = [i for i in res.intervals if i["task"] == "mood" and i["method"] == "Linear (raw)"]
    assert [(i["fold"], i["n_units"]) for i in ci] == [("pooled", 9)] and ci[0]["lo"] <= ci[0]["hi"]
    # a label that varies within groups keeps the mean over groups as its headline
    mean = [i for i in res.intervals if i["task"] == "cause" and i["fold"] == "mean"]
    assert mean and all(i["n_units"] == 9 for i in mean)


def test_kfold_pools_each_repetition_and_every_item_is_tested_once_per_repetition(scenes, tmp_path):
    _, store = scenes
    res = run_experiment(_exp(store, protocol="kfold", folds=3, repeats=2), progress=False)
    assert res.headline == {"mood": "pooled"} and len(res.folds["mood"]) == 6
    parts = res.oof[("Linear (raw)", "mood")]
    for rep in (0, 1):
        ps = [p for p in parts if p[0].repeat == rep]
        test = np.concatenate([p[0].test for p in ps])
        assert sorted(test) == list(range(len(ps[0][0].items.y)))  # a partition of the items
        for p in ps:  # no group on both sides of a fold
            it = p[0].items
            assert not set(it.group[p[0].test]) & set(it.group[np.r_[p[0].train, p[0].val]])
        y = ps[0][0].items.y[test]
        pred = np.concatenate([p[1] for p in ps], axis=-1)
        got = [r for r in _rows(res, "macro_f1", "pooled") if r["repeat"] == rep]
        assert [r["value"] for r in got] == pytest.approx(
            [f1_score(y, pred[s, 0], labels=[0, 1, 2], average="macro", zero_division=0) for s in range(2)])
    # stratified: each fold of three scenes holds one scene of each mood, so the mean exists too
    assert len(_rows(res, "macro_f1", "mean")) == 2
    # through the command line: CSV columns, the report's headline
    assert main(["evaluate", "--data", str(store), "--tasks", "mood", "--protocol", "kfold", "--folds", "3",
                 "--repeats", "2", "--fractions", "1", "--seeds", "1", "--baselines", "weighted-random",
                 "--bootstrap", "50", "--no-progress", "--out", str(tmp_path / "k")]) == 0
    csv = (tmp_path / "k" / "results.csv").read_text().splitlines()
    assert csv[0] == "method,task,fold,repeat,metric,fraction,seed,value"
    md = (tmp_path / "k" / "report.md").read_text()
    assert "Headline: pooled: per repetition" in md and "3 folds x 2 repetitions" in md


def test_kfold_refuses_fewer_groups_than_folds():
    from stars.errors import UserError

    t = Task("g", "graph", ("a", "b"))
    items = Items(t, np.arange(6), np.full(6, -1), np.array([0, 1] * 3), np.full(6, "train"),
                  group=np.array(list("aabbcc")))
    with pytest.raises(UserError, match="needs items in 4 groups at least; they are in 3 .*--folds 3"):
        kfold_folds(items, (1.0,), [0], 0.2, k=4, repeats=1)


def test_stratified_group_folds_deal_every_class_to_every_fold():
    cls = np.repeat([0, 1, 2], [5, 7, 3])
    for r in range(5):
        f = stratified_group_folds(cls, 3, np.random.default_rng(r))
        sizes = np.bincount(f, minlength=3)
        assert sizes.max() - sizes.min() <= 1
        for c in range(3):
            assert set(f[cls == c]) == {0, 1, 2}  # >= 3 groups of each class: all folds
    a = stratified_group_folds(cls, 3, np.random.default_rng(7))
    assert np.array_equal(a, stratified_group_folds(cls, 3, np.random.default_rng(7)))


def _materialised(units, counts_row):
    """Item indices of one resample, each item repeated as often as its unit was drawn."""
    names, idx = np.unique(units, return_inverse=True)
    return np.concatenate([np.flatnonzero(idx == u).repeat(int(c)) for u, c in enumerate(counts_row)])


@pytest.mark.parametrize("kind", ["macro", "subset", "binary", "pair-units", "pair-items"])
def test_weighted_bootstrap_metrics_equal_the_metrics_of_the_materialised_resample(kind):
    rng = np.random.default_rng(3)
    n, S, F = 60, 2, 3
    task = {"macro": Task("t", "node", ("a", "b", "c", "d")),
            "subset": Task("t", "node", ("a", "b", "c", "d"), subset=(0, 2)),
            "binary": Task("t", "graph", ("no", "yes")),
            "pair-units": Task("t", "pair", ("no", "yes")),
            "pair-items": Task("t", "pair", ("no", "yes"))}[kind]
    C = len(task.classes)
    y = rng.integers(0, C, n)
    preds = np.where(rng.random((S, F, n)) < 0.6, y, rng.integers(0, C, (S, F, n)))
    scores = np.round(rng.random((S, F, n)), 1)  # ties on purpose
    units = np.array([f"g{k}" for k in rng.integers(0, 12, n)])
    unit, counts = unit_draws(units, 8, np.random.default_rng(0))
    if kind.startswith("pair"):
        got = weighted_ap(y, scores, unit, counts, path=kind[5:])
    else:
        got = headline_values(task, y, preds, unit, counts, scores)
    for b in range(8):
        idx = _materialised(units, counts[b])
        for s in range(S):
            for f in range(F):
                if kind.startswith("pair"):
                    want = (average_precision_score(y[idx] == 1, scores[s, f, idx])
                            if (y[idx] == 1).any() else np.nan)
                else:
                    want = task_metrics(y[idx], preds[s, f, idx], task.classes, task.binary,
                                        task.subset)[task.headline]
                np.testing.assert_allclose(got[b, s, f], want, rtol=1e-12, atol=1e-12)


def test_interval_is_the_percentile_of_the_seed_mean_over_resamples_and_seeded():
    rng = np.random.default_rng(1)
    task = Task("cause", "node", ("a", "b", "c"))
    y = rng.integers(0, 3, 80)
    preds = np.where(rng.random((3, 2, 80)) < 0.7, y, rng.integers(0, 3, (3, 2, 80)))
    units = np.array([f"w{k // 4}" for k in range(80)])  # 20 windows of 4 items
    lo, hi, n_units = interval(task, y, preds, units, 300)
    assert n_units == 20
    unit, counts = unit_draws(units, 300, task_rng("cause"))
    by_hand = np.array([[np.mean([task_metrics(y[_materialised(units, c)], preds[s, f, _materialised(units, c)],
                                               task.classes, False)["macro_f1"] for s in range(3)])
                         for f in range(2)] for c in counts])
    np.testing.assert_allclose(lo, np.percentile(by_hand, 2.5, axis=0), rtol=1e-12)
    np.testing.assert_allclose(hi, np.percentile(by_hand, 97.5, axis=0), rtol=1e-12)
    point = task_metrics(y, preds, task.classes, False)["macro_f1"].mean(axis=0)
    assert (lo <= point).all() and (point <= hi).all()
    again = interval(task, y, preds, units, 300)
    assert np.array_equal(lo, again[0]) and np.array_equal(hi, again[1])
    # a perfect predictor: a point interval at 1
    lo1, hi1, _ = interval(task, y, np.broadcast_to(y, (3, 2, 80)), units, 100)
    assert (lo1 == 1).all() and (hi1 == 1).all()
