"""`stars generate` hygiene: --scenarios-dir adds (--scenarios-only-dir replaces), --agree-only
returns exactly --count windows, per-family agreement in the summary and warnings below 0.9."""

import json

import numpy as np
import pytest
from disagreement import seed_with_disagreement

import sim.generate as gen
from scenarios.catalogue import FAMILIES_DIR, load_catalogue
from sim.executors import SerialExecutor, generate_sharded
from stars.cli import main
from stars.store import Store
from stars.vocab import ACTIONS

NEW = """
name = "test_extra"
description = "an added family"
[layout]
name = "corridor"
width = 3.0
length = 20.0
[robot]
start = { rect = [-6.0, -5.0, -0.2, 0.2] }
goal = { rect = [6.0, 7.0, -0.2, 0.2] }
[[pedestrians]]
count = [1, 2]
start = { rect = [3.0, 4.0, -0.5, 0.5] }
goal = { rect = [-8.0, -7.0, -0.5, 0.5] }
modes = { avoid = 1.0, yield = 1.0 }
"""


@pytest.fixture
def extra(tmp_path):
    d = tmp_path / "fams"
    d.mkdir()
    (d / "test_extra.toml").write_text(NEW)
    return d


def listed(capsys, argv) -> list[str]:
    assert main(["scenarios"] + argv) == 0
    return [line.split()[0] for line in capsys.readouterr().out.strip().splitlines()[1:-1]]


def test_scenarios_dir_adds_and_scenarios_only_dir_replaces(extra, capsys):
    builtin = list(load_catalogue())
    assert listed(capsys, ["--scenarios-dir", str(extra)]) == builtin + ["test_extra"]
    assert listed(capsys, ["--scenarios-only-dir", str(extra)]) == ["test_extra"]


def test_generate_with_an_added_family(extra, tmp_path):
    base = dict(count=2, seed=0, progress=False, summary_file=False)
    a = gen.generate_store(gen.GenerateConfig(out=tmp_path / "a.h5", scenarios="test_extra,frontal_approach",
                                              extra_scenario_paths=(extra,), **base)).path
    with Store(a) as st:
        assert sorted(st.info.attrs["scenarios"]) == ["frontal_approach", "test_extra"]
    b = gen.generate_store(gen.GenerateConfig(out=tmp_path / "b.h5", scenario_paths=(extra,), **base)).path
    with Store(b) as st:
        assert st.info.attrs["scenarios"] == ["test_extra"]
    rc = main(["generate", "--out", str(tmp_path / "c.h5"), "--count", "2", "--no-progress",
               "--scenarios-dir", str(extra), "--scenarios", "test_extra"])
    assert rc == 0


def test_a_clash_with_a_builtin_names_both_files(tmp_path, capsys):
    d = tmp_path / "fams"
    d.mkdir()
    # another file defining a built-in family's name (by default a family is named by its file)
    (d / "mine.toml").write_text('name = "frontal_approach"\n' + (FAMILIES_DIR / "frontal_approach.toml").read_text())
    for argv in (["scenarios", "--scenarios-dir", str(d)],
                 ["generate", "--out", str(tmp_path / "x.h5"), "--count", "2", "--no-progress",
                  "--scenarios-dir", str(d)]):
        assert main(argv) == 2
        err = capsys.readouterr().err.strip()
        assert len(err.splitlines()) == 1 and "Traceback" not in err
        assert str(d / "mine.toml") in err and str(FAMILIES_DIR / "frontal_approach.toml") in err
    assert not (tmp_path / "x.h5").exists()


def _agreeing_indices(tmp_path, n: int, **kw) -> list[int]:
    """Independently: the window indices of a plain run of ``n`` windows whose labels agree."""
    p = gen.generate_store(gen.GenerateConfig(out=tmp_path / "plain.h5", count=n, progress=False,
                                              summary_file=False, **kw)).path
    with Store(p) as st:
        return [st[i].meta["index"] for i in range(len(st)) if gen.agrees(st[i])]


def test_agree_only_returns_exactly_count_first_agreeing_windows(tmp_path):
    # the whole catalogue, with a seed some of whose first windows disagree
    seed = seed_with_disagreement(tmp_path / "search", first=10, count=20, min_agreeing=10)
    kw = dict(count=10, seed=seed, agree_only=True, progress=False)
    res = gen.generate_store(gen.GenerateConfig(out=tmp_path / "one.h5", **kw))
    with Store(res.path) as st:
        kept = [st[i].meta["index"] for i in range(len(st))]
    first = _agreeing_indices(tmp_path, 20, seed=seed)[:10]
    assert len(first) == 10 and kept == first
    assert res.summary.windows == 10 and res.summary.dropped == kept[-1] + 1 - 10 > 0
    assert res.index_range == (0, kept[-1] + 1)
    two = gen.generate_store(gen.GenerateConfig(out=tmp_path / "two.h5", workers=2, **kw))
    assert res.path.read_bytes() == two.path.read_bytes()
    sharded = generate_sharded(tmp_path / "sh.h5", SerialExecutor(), shards=4, **kw)
    assert res.path.read_bytes() == sharded.path.read_bytes()
    assert (tmp_path / "one.h5.summary.json").read_bytes() == (tmp_path / "sh.h5.summary.json").read_bytes()


def test_agree_only_refuses_an_index_range(tmp_path, capsys):
    rc = main(["generate", "--out", str(tmp_path / "x.h5"), "--count", "4", "--no-progress", "--agree-only",
               "--index-range", "0:2"])
    err = capsys.readouterr().err.strip()
    assert rc == 2 and "--agree-only" in err and "--index-range" in err and len(err.splitlines()) == 1


def _disagreeing(real):
    """``to_scenario`` whose observed labels never equal the cause."""
    def make(*a, **k):
        sc = real(*a, **k)
        c = sc.node_labels["cause"]
        o = sc.node_labels["observed"]
        o[:] = np.where(c >= 0, (c + 1) % len(ACTIONS), o)
        return sc
    return make


def test_agree_only_gives_up_naming_families_and_classes(tmp_path, capsys, monkeypatch):
    monkeypatch.setattr(gen, "to_scenario", _disagreeing(gen.to_scenario))
    rc = main(["generate", "--out", str(tmp_path / "x.h5"), "--count", "2", "--no-progress", "--agree-only",
               "--scenarios", "frontal_approach"])
    err = capsys.readouterr().err.strip()
    assert rc == 2 and len(err.splitlines()) == 1 and "Traceback" not in err
    assert f"only 0 of 2 windows agreed in {2 * gen.MAX_AGREE_TRIES} tries" in err
    assert "frontal_approach/" in err
    assert not (tmp_path / "x.h5").exists()


def test_low_agreement_hand_case():
    s = gen.Summary()
    f, y = ACTIONS.index("follow"), ACTIONS.index("yield")
    a = np.zeros((5, 5), np.int64)
    a[f, f], a[f, y] = 25, 5  # 25 of 30: 0.833
    a[y, y], a[y, f] = 5, 5  # 0.5, but only 10 pedestrians: too few to warn about
    b = np.zeros((5, 5), np.int64)
    b[f, f] = 40
    s.family_confusion = {"fam_a": a, "fam_b": b}
    assert s.low_agreement() == ["warning: fam_a: cause 'follow' agrees with the observed label for 0.833 of "
                                 "30 pedestrians (below 0.9)"]
    assert s.low_agreement(min_pedestrians=10)[1].startswith("warning: fam_a: cause 'yield'")


def test_summary_carries_agreement_per_family(tmp_path):
    res = gen.generate_store(gen.GenerateConfig(out=tmp_path / "s.h5", count=12, seed=3, progress=False))
    fams = json.loads(res.summary_path.read_text())["agreement_per_family"]
    with Store(res.path) as st:  # recomputed from the store
        ws = [st[i] for i in range(len(st))]
    assert sorted(fams) == sorted({w.meta["family"] for w in ws})
    for fam, d in fams.items():
        c = np.concatenate([w.node_labels["cause"] for w in ws if w.meta["family"] == fam])
        o = np.concatenate([w.node_labels["observed"] for w in ws if w.meta["family"] == fam])
        ok = (c >= 0) & (o >= 0)
        for k, m in enumerate(ACTIONS):
            sel = ok & (c == k)
            assert d["cause_counts"][m] == int(sel.sum())
            want = None if not sel.any() else float((o[sel] == k).mean())
            assert d["agreement_per_class"][m] == pytest.approx(want)


def test_generate_warns_per_family_and_class(tmp_path, capsys, monkeypatch):
    monkeypatch.setattr(gen, "to_scenario", _disagreeing(gen.to_scenario))
    rc = main(["generate", "--out", str(tmp_path / "x.h5"), "--count", "24", "--no-progress",
               "--scenarios", "frontal_approach", "--label-mix", "yield=1"])
    err = capsys.readouterr().err
    assert rc == 0
    lines = [x for x in err.splitlines() if x.startswith("warning: frontal_approach: cause ")]
    assert lines and all("below 0.9" in x for x in lines)
