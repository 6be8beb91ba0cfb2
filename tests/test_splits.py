"""Stratified group splits (stars.splits): hand-computed cases, properties over random groups,
the NavWareSet rule it replaces, ``--stratify`` on every importer and the split warnings."""

from __future__ import annotations

import hashlib
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from stars.cli import main
from stars.errors import UserError
from stars.record import DatasetInfo
from stars.splits import (
    Label,
    group_classes,
    missing_classes,
    resolve_labels,
    split_class_report,
    stratified_group_splits,
)
from stars.store import SPLITS, Store, assign_splits


def by_group(groups, splits):
    out: dict[str, set] = {}
    for g, s in zip(groups, splits, strict=True):
        out.setdefault(str(g), set()).add(str(s))
    return out


def old_navwareset_rule(groups, keys, fractions, seed):
    """The NavWareSet importer's stratification before stars.splits (kept here as the reference):
    ``assign_splits`` over each stratum's windows, one seed for all."""
    groups, keys = np.asarray(groups), np.array([str(k) for k in keys])
    out = np.empty(len(groups), dtype="<U5")
    for k in sorted(set(keys.tolist())):
        m = keys == k
        out[m] = assign_splits(groups[m], fractions=tuple(fractions), seed=seed)
    return out


# --------------------------------------------------------------------------- the rule, by hand


def test_five_classes_of_three_groups_put_one_group_of_each_class_in_each_split():
    groups = [f"s{i:02d}" for i in range(15)]
    labels = [i % 5 for i in range(15)]
    plain = assign_splits(groups, seed=0)
    assert sorted(plain.tolist()).count("test") == 1       # 12/2/1 groups: test holds one class
    out = stratified_group_splits(groups, labels, seed=0)
    for c in range(5):
        assert sorted(s for s, y in zip(out, labels, strict=True) if y == c) == ["test", "train", "val"]


def test_classes_too_small_are_pooled_and_follow_the_fractions():
    # 5 classes of 2 groups: no class can be in every split; the 10 groups are split as one
    # pool, i.e. exactly as the unstratified split (8/1/1), not 10/0/0 class by class.
    groups = [f"s{i}" for i in range(10)]
    labels = [i // 2 for i in range(10)]
    out = stratified_group_splits(groups, labels, seed=4)
    assert out.tolist() == assign_splits(groups, seed=4).tolist()
    assert sorted(out.tolist()).count("train") == 8


def test_a_group_with_several_classes_counts_as_its_rarest():
    # windows: group a holds classes {0, 1}, b {0}, c {0}, d {1, 2}, e {} (unlabelled)
    groups = np.array(["a", "a", "b", "c", "d", "d", "e"])
    labels = [np.array([0]), np.array([1, -1]), np.array([0, 0]), np.array([0]), np.array([1]), np.array([2]),
              np.array([-1])]
    names, inv = np.unique(groups, return_inverse=True)
    win = np.repeat(np.arange(7), [len(x) for x in labels])
    cls = np.concatenate(labels)
    keep = cls >= 0
    # class 0 is held by 3 groups, class 1 by 2 (a, d), class 2 by 1 (d)
    assert group_classes(inv, names.size, win[keep], cls[keep]).tolist() == [1, 0, 0, 2, -1]


def test_missing_classes_names_the_classes_a_split_lacks():
    splits = ["train", "train", "val", "test", "test"]
    labels = [0, 1, 0, 0, -1]
    assert missing_classes(splits, labels, ("calm", "rush")) == {"val": ["rush"], "test": ["rush"]}
    # per-window items (node labels): the test split holds both classes here
    items = [np.array([0]), np.array([1]), np.array([0, -1]), np.array([1, 0]), np.array([-1])]
    assert missing_classes(splits, items, ("calm", "rush")) == {"val": ["rush"]}
    # a split with no window is not reported
    assert missing_classes(["train", "test"], [0, 1], ("a", "b")) == {"train": ["b"], "test": ["a"]}


def test_fractions_are_checked():
    with pytest.raises(UserError):
        stratified_group_splits(["a"], [0], fractions=(1, -1, 0))


# --------------------------------------------------------------------------- properties


@st.composite
def grouped_labels(draw):
    n_groups = draw(st.integers(1, 30))
    n_classes = draw(st.integers(1, 6))
    group_class = draw(st.lists(st.integers(-1, n_classes - 1), min_size=n_groups, max_size=n_groups))
    sizes = draw(st.lists(st.integers(1, 4), min_size=n_groups, max_size=n_groups))
    groups = np.repeat([f"g{k}" for k in range(n_groups)], sizes)
    labels = np.repeat(group_class, sizes)
    perm = draw(st.permutations(range(len(groups))))
    fractions = draw(st.sampled_from([(0.8, 0.1, 0.1), (0.6, 0.2, 0.2), (0.5, 0.5, 0.0), (1, 1, 1)]))
    seed = draw(st.integers(0, 2**31))
    return groups[list(perm)], labels[list(perm)], fractions, seed


@given(grouped_labels())
def test_groups_never_straddle_and_classes_with_enough_groups_reach_every_split(case):
    groups, labels, fractions, seed = case
    out = stratified_group_splits(groups, labels, fractions, seed)
    assert set(out.tolist()) <= set(SPLITS)
    assert all(len(s) == 1 for s in by_group(groups, out).values())     # one split per group
    wanted = [s for s, f in zip(SPLITS, fractions, strict=True) if f > 0]
    per_group = {g: next(iter(s)) for g, s in by_group(groups, out).items()}
    klass = {str(g): int(y) for g, y in zip(groups, labels, strict=True)}
    for c in set(klass.values()):
        members = [g for g in per_group if klass[g] == c]
        got = [per_group[g] for g in members]
        if len(members) >= len(wanted):
            assert set(got) == set(wanted)                              # val and test hold it
        assert set(got) <= set(wanted)                                  # a zero share gets nothing
    # deterministic, and a function of the set of (group, class), not of the window order
    assert out.tolist() == stratified_group_splits(groups, labels, fractions, seed).tolist()
    rev = stratified_group_splits(groups[::-1], labels[::-1], fractions, seed)
    assert rev[::-1].tolist() == out.tolist()


@given(st.lists(st.integers(3, 6), min_size=1, max_size=8), st.integers(0, 1000),
       st.sampled_from([(0.8, 0.1, 0.1), (0.7, 0.15, 0.15)]))
def test_equals_the_old_navwareset_rule_when_every_stratum_has_three_groups(sizes, seed, fractions):
    groups, keys = [], []
    for k, n in enumerate(sizes):
        for i in range(n):
            groups += [f"scene{k:02d}{i:02d}"] * 2          # two windows per scene
            keys += [(k % 3, k // 3)] * 2                    # a (scenario, behaviour) pair
    codes = [a * 3 + b for a, b in keys]
    assert (stratified_group_splits(groups, codes, fractions, seed).tolist()
            == old_navwareset_rule(groups, keys, fractions, seed).tolist())


# --------------------------------------------------------------------------- label names


INFO = DatasetInfo(name="t", node_label_vocabs={"act": ("a", "b"), "mood": ("x",)},
                   graph_label_vocabs={"mood": ("calm", "rush"), "kind": ("k0", "k1", "k2")},
                   pair_label_vocabs={"same_group": ("no", "yes")})


def test_stratify_names_resolve_to_store_labels():
    assert resolve_labels(INFO, "kind") == (Label("graph", "kind"),)
    assert resolve_labels(INFO, "graph_mood") == (Label("graph", "mood"),)
    assert resolve_labels(INFO, "label_mood") == (Label("node", "mood"),)
    assert resolve_labels(INFO, "same_group") == (Label("pair", "same_group"),)
    assert resolve_labels(INFO, "kind,graph_mood") == (Label("graph", "kind"), Label("graph", "mood"))
    assert resolve_labels(INFO, "none") == () and resolve_labels(INFO, None) == ()
    assert resolve_labels(INFO, "kb", aliases={"kb": "kind,graph_mood"}) == (Label("graph", "kind"), Label("graph", "mood"))
    for bad, why in (("mood", "several levels"), ("nope", "no label 'nope'"), ("kind,act", "only graph labels"),
                     ("kind,kind", "named twice")):
        with pytest.raises(UserError, match=why):
            resolve_labels(INFO, bad, csv=True)


# --------------------------------------------------------------------------- the CSV importer


def scenes_csv(path: Path, classes_per_scene, node=False):
    """One scene per entry: a robot and a person walking 3 s at 5 Hz, the scene's class as a
    graph label (and, with ``node``, as the person's node label)."""
    lines = ["group,time,agent,x,y,type,graph_kind" + (",label_act" if node else "")]
    for s, c in enumerate(classes_per_scene):
        for k in range(16):
            t = 0.2 * k
            lines.append(f"scene{s:02d},{t:.1f},r,{t:.2f},0,robot,k{c}" + ("," if node else ""))
            lines.append(f"scene{s:02d},{t:.1f},p,{t:.2f},1,human,k{c}" + (f",a{c}" if node else ""))
    path.write_text("\n".join(lines) + "\n")


def run(capsys, *argv):
    rc = main([str(a) for a in argv])
    out = capsys.readouterr()
    return rc, out.out, out.err


def warnings(err):
    return [ln for ln in err.replace("\r", "\n").splitlines() if ln.startswith("warning:")]


def test_csv_stratify_puts_every_class_in_val_and_test_and_warns_without(tmp_path, capsys):
    classes = [s % 5 for s in range(15)]            # 15 scenes, one class per scene, 3 scenes a class
    scenes_csv(tmp_path / "s.csv", classes)
    plain, strat = tmp_path / "plain.h5", tmp_path / "strat.h5"
    rc, _, err = run(capsys, "import", "csv", tmp_path / "s.csv", "--out", plain, "--window", 2)
    assert rc == 0
    with Store(plain) as s:
        kind = s.graph_label_array("kind")
        gaps = missing_classes(s.splits, kind, s.info.graph_label_vocabs["kind"])
    assert gaps and "test" in gaps                          # the default split misses classes
    w = warnings(err)
    assert len(w) == len(gaps) and all("graph label 'kind'" in ln and "--stratify graph_kind" in ln for ln in w)
    assert any("split 'test' lacks" in ln for ln in w)
    rc, out, err = run(capsys, "import", "csv", tmp_path / "s.csv", "--out", strat, "--window", 2,
                       "--stratify", "graph_kind")
    assert rc == 0 and "stratified by graph_kind" in out and warnings(err) == []
    with Store(strat) as s:
        kind, splits, groups = s.graph_label_array("kind"), s.splits, s.groups
        assert split_class_report(s) == []
    assert all(len(v) == 1 for v in by_group(groups, splits).values())
    for split in SPLITS:
        assert set(kind[splits == split].tolist()) == set(range(5))
    # same seed, same bytes; the bare name is the same label
    again = tmp_path / "again.h5"
    assert run(capsys, "import", "csv", tmp_path / "s.csv", "--out", again, "--window", 2, "--stratify", "kind")[0] == 0
    assert hashlib.sha256(again.read_bytes()).digest() == hashlib.sha256(strat.read_bytes()).digest()


def test_csv_stratify_by_a_node_label(tmp_path, capsys):
    scenes_csv(tmp_path / "s.csv", [s % 3 for s in range(9)], node=True)
    rc, _, err = run(capsys, "import", "csv", tmp_path / "s.csv", "--out", tmp_path / "o.h5", "--window", 2,
                     "--stratify", "label_act")
    assert rc == 0 and not [ln for ln in warnings(err) if "node label 'act'" in ln]
    with Store(tmp_path / "o.h5") as s:
        act = s.node_label_array("act")
        split_of_row = np.repeat(s.splits, s.num_agents)
    for split in SPLITS:
        assert set(act[(split_of_row == split) & (act >= 0)].tolist()) == {0, 1, 2}


@pytest.mark.parametrize("extra, why", [
    (["--stratify", "graph_nope"], "--stratify: no label 'graph_nope' (labels: graph_kind"),
    (["--stratify", "kind", "--split-method", "hash"], "--stratify: needs --split-method exact"),
])
def test_csv_stratify_errors_are_one_line(tmp_path, capsys, extra, why):
    scenes_csv(tmp_path / "s.csv", [0, 1, 2])
    rc, _, err = run(capsys, "import", "csv", tmp_path / "s.csv", "--out", tmp_path / "o.h5", "--window", 2, *extra)
    assert rc == 2 and why in err and "Traceback" not in err and not (tmp_path / "o.h5").exists()


def test_csv_split_column_and_stratify_conflict(tmp_path, capsys):
    scenes_csv(tmp_path / "s.csv", [0, 1, 2])
    text = (tmp_path / "s.csv").read_text().splitlines()
    rows = [text[0] + ",split"] + [ln + ",train" for ln in text[1:]]
    (tmp_path / "s.csv").write_text("\n".join(rows) + "\n")
    rc, _, err = run(capsys, "import", "csv", tmp_path / "s.csv", "--out", tmp_path / "o.h5", "--window", 2,
                     "--stratify", "kind")
    assert rc == 2 and "gives its own splits (column 'split')" in err


# --------------------------------------------------------------------------- the real-data importers


def test_navwareset_alias_is_the_graph_label_pair(pipeline_inputs, tmp_path, capsys):
    src = pipeline_inputs / "navwareset"
    a, b = tmp_path / "a.h5", tmp_path / "b.h5"
    assert run(capsys, "import", "navwareset", src, "--out", a, "--no-labels")[0] == 0
    rc, out, _ = run(capsys, "import", "navwareset", src, "--out", b, "--no-labels", "--stratify", "scenario,behaviour")
    assert rc == 0 and "stratify=scenario,behaviour" in out
    assert a.read_bytes() == b.read_bytes()
    rc, _, err = run(capsys, "import", "navwareset", src, "--out", b, "--stratify", "scene", "--force")
    assert rc == 2 and "--stratify: no label 'scene' (labels: behaviour, robot_model, scenario, observed" in err


def test_eth_ucy_stratify_by_the_observed_label(pipeline_inputs, tmp_path, capsys):
    rc, out, _ = run(capsys, "import", "eth-ucy", pipeline_inputs / "eth_ucy", "--out", tmp_path / "e.h5",
                     "--stratify", "observed", "--window", 4)
    assert rc == 0 and "stratify=observed" in out
    with Store(tmp_path / "e.h5") as s:
        assert all(len(v) == 1 for v in by_group(s.groups, s.splits).values())


# --------------------------------------------------------------------------- the report of a store


def window(group, node, pair=None):
    from stars.record import Scenario

    n = len(node)
    return Scenario(tau=np.ones(n, np.int64), tracks=np.zeros((n, 2, 3), np.float32), valid=np.ones((n, 2), bool),
                    node_labels={"act": np.asarray(node, np.int64)}, graph_labels={"mood": 0},
                    pair_labels={"same_group": np.asarray(pair, np.int64)} if pair is not None else {},
                    group=group, rate=1.0)


def test_split_class_report_names_label_split_and_group_counts(tmp_path):
    from stars.store import write_store

    info = DatasetInfo(name="r", node_label_vocabs={"act": ("a", "b", "c")}, graph_label_vocabs={"mood": ("calm", "rush")},
                       pair_label_vocabs={"same_group": ("no", "yes")}, rate=1.0, window_steps=2)
    same = [[-1, 1], [1, -1]]
    wins = [window("g1", [0, 1], same), window("g2", [1, 2], same), window("g3", [0, -1]), window("g4", [2, 2])]
    write_store(tmp_path / "r.h5", info, wins, splits=["train", "train", "val", "test"])
    with Store(tmp_path / "r.h5") as s:
        lines = split_class_report(s)
    # node 'act': train holds a, b, c; val only a (b: g1 g2, c: g2 g4); test only c (a: g1 g3, b: g1 g2)
    # pair 'same_group': only train holds pairs, and its pairs are all 'yes'; val and test have no
    # labelled pair, so they lack 'yes'; graph 'mood' is 'calm' everywhere (nothing lacks it)
    assert lines == [
        "node label 'act': split 'val' lacks classes 'b' (2 groups), 'c' (2 groups)",
        "node label 'act': split 'test' lacks classes 'a' (2 groups), 'b' (2 groups)",
        "pair label 'same_group': split 'val' lacks class 'yes' (2 groups)",
        "pair label 'same_group': split 'test' lacks class 'yes' (2 groups)",
    ]


def test_stratifier_reads_pair_labels_once_per_unordered_pair():
    from types import SimpleNamespace

    from stars.splits import Stratifier

    st_ = Stratifier(INFO, resolve_labels(INFO, "same_group"))
    sc = SimpleNamespace(pair_labels={"same_group": np.array([[-1, 1, 0], [1, -1, -1], [0, -1, -1]])},
                         node_labels={}, graph_labels={})
    assert st_.classes_of(sc).tolist() == [1, 0]
    both = Stratifier(INFO, resolve_labels(INFO, "kind,graph_mood"))
    assert both.vocab[1 * 2 + 1] == "k1/rush"
    assert both.classes_of(SimpleNamespace(graph_labels={"kind": 1, "mood": 1})).tolist() == [3]
    assert both.classes_of(SimpleNamespace(graph_labels={"kind": 1})).tolist() == []
