"""Reports that explain themselves (issue 15, item 4): the chance level, the opening summary's
caveats on hand-built results, one colour per method across reports, bands clipped to [0, 1]."""

from __future__ import annotations

import json

import numpy as np
import pytest
from sklearn.metrics import f1_score

from evaluation.chance import chance_level
from evaluation.report import summarise, write_report
from evaluation.results import Results
from evaluation.tasks import Task

CAUSE = Task("cause", "node", ("avoid", "follow", "yield"))
INTENTION = Task("intention", "graph", ("low", "high"))
PAIR = Task("same_group", "pair", ("no", "yes"))


# --------------------------------------------------------------------------- chance level

def _labels(counts):
    return np.repeat(np.arange(len(counts)), counts)


@pytest.mark.parametrize("counts, subset", [([50, 30, 20], None), ([90, 6, 4], None), ([10, 10, 80], (0, 1)),
                                            ([70, 20, 10], (1, 2))])
def test_macro_chance_is_the_best_constant_or_stratified_guess(counts, subset):
    task = Task("t", "node", ("a", "b", "c"), subset)
    y = _labels(counts)
    labels = list(range(3)) if subset is None else list(subset)
    # constant guesses, scored by scikit-learn
    const = max(f1_score(y, np.full_like(y, k), labels=labels, average="macro", zero_division=0)
                for k in range(3))
    # the stratified guess (class c with the items' share), its expected macro F1 by simulation
    rng = np.random.default_rng(0)
    p = np.asarray(counts) / sum(counts)
    big = np.repeat(y, 40)  # many items: the ratio of expectations is the expectation
    strat = np.mean([f1_score(big, rng.choice(3, size=big.size, p=p), labels=labels, average="macro",
                              zero_division=0) for _ in range(20)])
    assert chance_level(task, counts) == pytest.approx(max(const, strat), abs=3e-3)


def test_binary_and_ap_chance():
    y = _labels([80, 20])
    assert chance_level(INTENTION, [80, 20]) == pytest.approx(f1_score(y, np.ones_like(y)))
    assert chance_level(PAIR, [955, 45]) == pytest.approx(0.045)
    assert chance_level(INTENTION, [0, 0]) is None


# --------------------------------------------------------------------------- hand-built results

FR = [0.1, 1.0]


def _rows(res, method, task, metric, values, pretrain=None):
    """``values[f][s]``: one row per fraction and seed."""
    if method not in res.methods:
        res.methods.append(method)
    for f, frac in enumerate(FR):
        for s, v in enumerate(values[f]):
            res.rows.append(dict(method=method, task=task, metric=metric, fraction=frac, seed=s, value=float(v),
                                 **({} if pretrain is None else {"pretrain_seed": pretrain})))


def _interval(res, method, task, metric, frac, lo, hi):
    res.intervals.append(dict(method=method, task=task, metric=metric, fold="", fraction=frac, lo=lo, hi=hi,
                              units="groups", n_units=20))


def _counts(res, task, all_counts, train, val, test):
    res.class_counts[task] = {"all": all_counts, "folds": {"": {"train": train, "val": val, "test": test}}}


def troubled() -> Results:
    """A baseline above STARS, a random encoder within noise then above, a 98% class, a split
    without a class."""
    res = Results(fractions=FR, tasks=[CAUSE, INTENTION])
    _rows(res, "STARS-He", "cause", "macro_f1", [[0.60, 0.64], [0.83, 0.83]])
    _rows(res, "MLP (raw)", "cause", "macro_f1", [[0.50, 0.52], [0.975, 0.975]])
    _rows(res, "Random encoder (He)", "cause", "macro_f1", [[0.61, 0.61], [0.95, 0.95]])
    _rows(res, "Weighted random", "cause", "macro_f1", [[0.33, 0.34], [0.33, 0.33]])
    _interval(res, "STARS-He", "cause", "macro_f1", 1.0, 0.80, 0.85)
    _interval(res, "MLP (raw)", "cause", "macro_f1", 1.0, 0.95, 0.99)
    _interval(res, "Random encoder (He)", "cause", "macro_f1", 1.0, 0.92, 0.97)
    res.random_of = {"Random encoder (He)": "STARS-He"}
    _counts(res, "cause", [400, 350, 250], [320, 280, 200], [40, 35, 25], [40, 35, 25])
    for m in ("STARS-He", "Weighted random"):
        _rows(res, m, "intention", "f1", [[0.02, 0.02], [0.03, 0.03]])
    _counts(res, "intention", [980, 20], [784, 16], [98, 0], [98, 4])
    res.finish()
    return res


def clean() -> Results:
    """STARS above every baseline and far above its random encoder; balanced classes everywhere."""
    res = Results(fractions=FR, tasks=[CAUSE])
    _rows(res, "STARS-He", "cause", "macro_f1", [[0.80, 0.80], [0.90, 0.90]])
    _rows(res, "MLP (raw)", "cause", "macro_f1", [[0.50, 0.52], [0.70, 0.70]])
    _rows(res, "Random encoder (He)", "cause", "macro_f1", [[0.40, 0.40], [0.50, 0.50]])
    res.random_of = {"Random encoder (He)": "STARS-He"}
    for m, lo, hi in (("STARS-He", 0.85, 0.95), ("Random encoder (He)", 0.45, 0.55)):
        _interval(res, m, "cause", "macro_f1", 1.0, lo, hi)
    _counts(res, "cause", [400, 350, 250], [320, 280, 200], [40, 35, 25], [40, 35, 25])
    res.finish()
    return res


def _write(res, path):
    write_report(res, path, "hand-built", "stars evaluate ...", {}, "hand-built", plots=False)
    return (path / "report.md").read_text(), json.loads((path / "results.json").read_text())


def test_caveats_on_a_troubled_report(tmp_path):
    md, js = _write(troubled(), tmp_path / "r")
    summary = md[md.index("## Summary"):md.index("## Protocol")]
    kinds = {(c["kind"], c["task"]) for c in js["caveats"]}
    assert kinds >= {("baseline-above", "cause"), ("random-within-noise", "cause"), ("dominant-class", "intention"),
                     ("missing-classes", "intention"), ("at-chance", "intention")}
    # the baseline and STARS named, with the gap at its largest (100%: 0.975 vs 0.830)
    assert "MLP (raw) 0.975 vs STARS-He 0.830 (+0.145; their 95% intervals do not overlap)" in summary
    above = next(c for c in js["caveats"] if c["kind"] == "baseline-above")
    assert above["fractions"] == [1.0] and above["gap"] == pytest.approx(0.145)
    # within noise at 10% (gap -0.010, seed std 0.02), above beyond noise at 100% (intervals apart)
    rnd = next(c for c in js["caveats"] if c["kind"] == "random-within-noise")
    assert rnd["within"] == [0.1] and rnd["above"] == [1.0]
    assert "within noise of STARS-He at 10%" in summary and "100% (0.950 vs 0.830)" in summary
    assert "class 'low' holds 98.0% of the task's 1000 items" in summary
    assert "the validation split has no item of 'high'" in summary
    # chance: cause's test shares 0.40/0.35/0.25 (stratified 1/3); intention's F1 of 'high' on 4 of 102
    assert js["chance"]["cause"] == pytest.approx(1 / 3)
    assert js["chance"]["intention"] == pytest.approx(2 * (4 / 102) / (1 + 4 / 102))
    assert "| cause | macro F1 | 0.333 |" in summary


def test_no_caveat_on_a_clean_report(tmp_path):
    md, js = _write(clean(), tmp_path / "r")
    assert js["caveats"] == []
    assert "none of the checks fired" in md[md.index("## Summary"):md.index("## Protocol")]


def test_pretraining_seed_std_counts_as_noise():
    """Means 0.05 apart with no interval and no label-seed spread: apart for one run, within noise
    once the std over pretraining seeds is 0.05."""
    from evaluation.caveats import TaskView, random_within_noise

    base = dict(task=CAUSE, fractions=[1.0], mean={"STARS-He": np.array([0.80]), "Random encoder (He)":
                                                      np.array([0.75])},
                std={"STARS-He": np.array([0.0]), "Random encoder (He)": np.array([0.0])})
    pair = {"Random encoder (He)": "STARS-He"}
    assert random_within_noise(TaskView(**base), pair) == []
    found = random_within_noise(TaskView(**base, pretrain_std={"STARS-He": np.array([0.05])}), pair)
    assert found[0]["within"] == [1.0] and "std over pretraining seeds" in found[0]["text"]


# --------------------------------------------------------------------------- plots

def _figure(res):
    from evaluation.plots import efficiency_figure
    from evaluation.report import _lookup

    look = _lookup(summarise(res), None)
    return efficiency_figure(res, res.tasks[0], look, chance=res.chance.get(res.tasks[0].name))


def _colours(fig):
    return {ln.get_label(): ln.get_color() for ln in fig.axes[0].lines}


def test_one_colour_per_method_across_reports():
    import matplotlib.pyplot as plt

    from evaluation.style import FAMILIES, SPARE, method_style

    a = Results(fractions=FR, tasks=[CAUSE])
    for m in ("STARS-He", "MLP (raw)", "Weighted random"):
        _rows(a, m, "cause", "macro_f1", [[0.5, 0.6], [0.7, 0.7]])
    b = Results(fractions=FR, tasks=[CAUSE])
    for m in ("Random encoder (He)", "Weighted random", "STARS-Ho", "Autoencoder (no graph)", "STARS-He",
              "Someone's model", "Random forest (raw)", "Linear (raw)", "Supervised end-to-end (He)"):
        _rows(b, m, "cause", "macro_f1", [[0.5, 0.6], [0.7, 0.7]])
    ca, cb = _colours(_figure(a)), _colours(_figure(b))
    plt.close("all")
    for m in set(ca) & set(cb):
        assert ca[m] == cb[m], m
    families = {prefix: colour for prefix, _, colour in FAMILIES}
    assert cb["STARS-He"] == families["STARS-He"] and cb["STARS-Ho"] == families["STARS-Ho"]
    fam_cols = [cb[m] for m in cb if m != "Someone's model"]
    assert len(set(fam_cols)) == len(fam_cols)  # every family its own colour
    # an unknown name: a spare colour (none of a family's), the same in another report and process
    assert cb["Someone's model"] in SPARE and cb["Someone's model"] not in families.values()
    assert method_style("Someone's model")["color"] == cb["Someone's model"]
    # variants of one family share its colour and differ in line style
    he, robot = method_style("STARS-He"), method_style("STARS-He (robot only)")
    assert he["color"] == robot["color"] and he["linestyle"] != robot["linestyle"]


def test_bands_clipped_and_chance_line():
    import matplotlib.pyplot as plt

    res = Results(fractions=FR, tasks=[CAUSE])
    # mean -+ std: 0.3 - 0.42 below 0, and 0.7 + 0.42 above 1
    _rows(res, "STARS-He", "cause", "macro_f1", [[0.0, 0.0, 0.9], [1.0, 1.0, 0.1]])
    res.chance = {"cause": 0.3333}
    fig = _figure(res)
    ax = fig.axes[0]
    ys = np.concatenate([p.vertices[:, 1] for c in ax.collections for p in c.get_paths()])
    assert ys.min() == pytest.approx(0.0) and ys.max() == pytest.approx(1.0)
    chance = [ln for ln in ax.lines if ln.get_label().startswith("chance")]
    assert len(chance) == 1 and np.allclose(chance[0].get_ydata(), 0.3333)
    plt.close(fig)
