"""`stars generate`: determinism over workers and shards, store contents, errors, interruption."""

import numpy as np
import pytest

import sim.generate as gen
from stars.cli import main
from stars.store import Store, merge_stores
from stars.vocab import ACTIONS

FAMS = "frontal_approach,pedestrian_overtaking,following_leading,intersection"


def windows(path):
    with Store(path) as st:
        return [st[i] for i in range(len(st))], st.splits.copy(), st.info


def same(a, b):
    wa, sa, ia = windows(a)
    wb, sb, ib = windows(b)
    return ia.to_json() == ib.to_json() and len(wa) == len(wb) and np.array_equal(sa, sb) and all(
        x.equals(y) for x, y in zip(wa, wb, strict=True))


def test_same_seed_same_store_with_1_and_2_workers(tmp_path):
    a = gen.generate_store(tmp_path / "a.h5", scenarios=FAMS, count=10, seed=4, progress=False)
    b = gen.generate_store(tmp_path / "b.h5", scenarios=FAMS, count=10, seed=4, progress=False)
    c = gen.generate_store(tmp_path / "c.h5", scenarios=FAMS, count=10, seed=4, workers=2, progress=False)
    assert same(a, b) and same(a, c)
    assert a.read_bytes() == c.read_bytes()
    d = gen.generate_store(tmp_path / "d.h5", scenarios=FAMS, count=10, seed=5, progress=False)
    assert not same(a, d)


def test_shards_merge_into_the_full_run(tmp_path):
    full = gen.generate_store(tmp_path / "full.h5", scenarios=FAMS, count=8, seed=1, progress=False)
    s0 = gen.generate_store(tmp_path / "s0.h5", scenarios=FAMS, count=8, seed=1, index_range="0:3", progress=False)
    s1 = gen.generate_store(tmp_path / "s1.h5", scenarios=FAMS, count=8, seed=1, index_range="3:8", progress=False)
    merged = merge_stores([s0, s1], tmp_path / "merged.h5")
    assert same(full, merged)


def test_store_contents(tmp_path):
    p = gen.generate_store(tmp_path / "s.h5", count=24, seed=0, progress=False)
    ws, splits, info = windows(p)
    assert info.node_attr_dim == 592 and info.has_attributes == {"robot": True, "human": False}
    assert info.node_label_vocabs["cause"] == ACTIONS == info.node_label_vocabs["observed"]
    assert info.rate == 5.0 and info.window_steps == 40
    for w in ws:
        assert w.tracks.shape[1] == 40 and w.tau[0] == 0 and (w.tau[1:] == 1).all()
        assert w.node_attrs[0, :512].sum() > 0 and (w.node_attrs[1:] == 0).all()
        assert w.node_labels["cause"][0] == -1 and w.node_labels["observed"][0] == -1
        assert set(w.graph_labels) == {"competence", "surprise", "intention"}
        assert w.group == f"{w.meta['family']}/{w.meta['index']}" and len(w.walls) > 0
    # splits by group: with one window per instance every split gets some
    assert set(splits.tolist()) == {"train", "val", "test"}
    summary = (tmp_path / "s.h5.summary.json").read_text()
    assert "agreement_per_class" in summary
    # the balanced mix gives every intent some pedestrians
    cause = np.concatenate([w.node_labels["cause"][1:] for w in ws])
    assert all((cause == k).sum() >= 3 for k in range(len(ACTIONS)))


def test_agree_only_keeps_agreeing_windows(tmp_path):
    p = gen.generate_store(tmp_path / "s.h5", scenarios=FAMS, count=12, seed=2, agree_only=True, progress=False)
    ws, _, _ = windows(p)
    for w in ws:
        c, o = w.node_labels["cause"], w.node_labels["observed"]
        assert np.array_equal(c[o >= 0], o[o >= 0])
    assert gen.generate_store.last_summary.windows + gen.generate_store.last_summary.dropped == 12


@pytest.mark.parametrize("args, needle", [
    (["--count", "0"], "--count"),
    (["--count", "x"], "--count"),
    (["--rate", "3"], "--rate"),
    (["--window", "-1"], "--window"),
    (["--label-mix", "dance=1"], "--label-mix"),
    (["--scenarios", "nope"], "--scenarios"),
    (["--index-range", "5:2"], "--index-range"),
    (["--workers", "0"], "--workers"),
])
def test_bad_cli_values_exit_2(tmp_path, capsys, args, needle):
    rc = main(["generate", "--out", str(tmp_path / "x.h5"), "--count", "2", "--no-progress"] + args)
    err = capsys.readouterr().err
    assert rc == 2 and needle in err and "Traceback" not in err
    assert not (tmp_path / "x.h5").exists()


def test_bad_scenario_dir_exits_2(tmp_path, capsys):
    (tmp_path / "bad.toml").write_text("[layout]\nname = 'corridor'\nwidht = 3\n")
    rc = main(["generate", "--out", str(tmp_path / "x.h5"), "--scenarios-dir", str(tmp_path), "--no-progress"])
    err = capsys.readouterr().err
    assert rc == 2 and "bad.toml" in err and "layout.widht" in err


def test_cli_writes_and_reports(tmp_path, capsys):
    rc = main(["generate", "--out", str(tmp_path / "x.h5"), "--count", "3", "--scenarios", "frontal_approach",
               "--no-progress"])
    out = capsys.readouterr().out
    assert rc == 0 and "wrote" in out and "agree" in out and (tmp_path / "x.h5").exists()


def test_interrupt_leaves_no_partial_output(tmp_path, monkeypatch):
    keep = gen.generate_store(tmp_path / "s.h5", scenarios=FAMS, count=2, seed=0, progress=False)
    before = keep.read_bytes()
    real = gen.simulate_window
    calls = {"n": 0}

    def boom(*a, **k):
        calls["n"] += 1
        if calls["n"] == 4:
            raise KeyboardInterrupt
        return real(*a, **k)

    monkeypatch.setattr(gen, "simulate_window", boom)
    with pytest.raises(KeyboardInterrupt):
        gen.generate_store(tmp_path / "s.h5", scenarios=FAMS, count=10, seed=9, progress=False)
    with pytest.raises(KeyboardInterrupt):
        calls["n"] = 0
        gen.generate_store(tmp_path / "new.h5", scenarios=FAMS, count=10, seed=9, progress=False)
    assert keep.read_bytes() == before  # the previous store is intact
    assert sorted(p.name for p in tmp_path.iterdir()) == ["s.h5", "s.h5.summary.json"]
