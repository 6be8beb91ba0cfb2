"""`stars generate`: determinism over workers and shards, store contents, errors, interruption."""

import sys
from pathlib import Path

import numpy as np
import pytest

import sim.generate as gen
from stars.cli import main
from stars.store import Store, merge_stores
from stars.vocab import ACTIONS

FAMS = "frontal_approach,pedestrian_overtaking,following_leading,intersection"


def generate(out, **kw):
    """``generate_store`` on a config, quietly; returns the store's path."""
    kw.setdefault("progress", False)
    return gen.generate_store(gen.GenerateConfig(out=out, **kw)).path


def windows(path):
    with Store(path) as st:
        return [st[i] for i in range(len(st))], st.splits.copy(), st.info


def same(a, b):
    wa, sa, ia = windows(a)
    wb, sb, ib = windows(b)
    return ia.to_json() == ib.to_json() and len(wa) == len(wb) and np.array_equal(sa, sb) and all(
        x.equals(y) for x, y in zip(wa, wb, strict=True))


def test_same_seed_same_store_with_1_and_2_workers(tmp_path):
    a = generate(tmp_path / "a.h5", scenarios=FAMS, count=10, seed=4)
    b = generate(tmp_path / "b.h5", scenarios=FAMS, count=10, seed=4)
    c = generate(tmp_path / "c.h5", scenarios=FAMS, count=10, seed=4, workers=2)
    assert same(a, b) and same(a, c)
    assert a.read_bytes() == c.read_bytes()
    d = generate(tmp_path / "d.h5", scenarios=FAMS, count=10, seed=5)
    assert not same(a, d)


def test_shards_merge_into_the_full_run(tmp_path):
    full = generate(tmp_path / "full.h5", scenarios=FAMS, count=8, seed=1)
    s0 = generate(tmp_path / "s0.h5", scenarios=FAMS, count=8, seed=1, index_range="0:3")
    s1 = generate(tmp_path / "s1.h5", scenarios=FAMS, count=8, seed=1, index_range="3:8")
    merged = merge_stores([s0, s1], tmp_path / "merged.h5")
    assert same(full, merged)


def test_store_contents(tmp_path):
    p = generate(tmp_path / "s.h5", count=24, seed=0)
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
    res = gen.generate_store(gen.GenerateConfig(out=tmp_path / "s.h5", scenarios=FAMS, count=12, seed=2,
                                                agree_only=True, progress=False))
    ws, _, _ = windows(res.path)
    for w in ws:
        c, o = w.node_labels["cause"], w.node_labels["observed"]
        assert np.array_equal(c[o >= 0], o[o >= 0])
    # exactly --count windows: further indices are tried for those that disagreed
    assert res.summary.windows == len(ws) == 12
    assert res.index_range == (0, 12 + res.summary.dropped) and res.summary_path == tmp_path / "s.h5.summary.json"


@pytest.mark.parametrize("args, needle", [
    (["--count", "0"], "--count"),
    (["--count", "x"], "--count"),
    (["--rate", "3"], "--rate"),
    (["--window", "-1"], "--window"),
    (["--label-mix", "dance=1"], "--label-mix"),
    (["--scenarios", "nope"], "--scenarios"),
    (["--index-range", "5:2"], "--index-range"),
    (["--workers", "0"], "--workers"),
    (["--seed", "-1"], "--seed"),
    (["--window", "1e7"], "--window"),
    (["--window", "601"], "--window"),
    (["--count", "5", "--index-range", "0:8"], "--index-range"),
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
    keep = generate(tmp_path / "s.h5", scenarios=FAMS, count=2, seed=0)
    before = keep.read_bytes()
    real = gen.simulate_batch
    calls = {"n": 0}

    def boom(*a, **k):
        calls["n"] += 1
        if calls["n"] == 2:
            raise KeyboardInterrupt
        return real(*a, **k)

    monkeypatch.setattr(gen, "simulate_batch", boom)
    monkeypatch.setattr(gen, "BATCH_WINDOWS", 3)
    with pytest.raises(KeyboardInterrupt):
        generate(tmp_path / "s.h5", scenarios=FAMS, count=10, seed=9)
    with pytest.raises(KeyboardInterrupt):
        calls["n"] = 0
        generate(tmp_path / "new.h5", scenarios=FAMS, count=10, seed=9)
    assert keep.read_bytes() == before  # the previous store is intact
    assert sorted(p.name for p in tmp_path.iterdir()) == ["s.h5", "s.h5.summary.json"]


def test_index_range_within_count_and_count_optional(tmp_path):
    # a shard given with the run's --count must lie inside it; without --count any range goes
    p = generate(tmp_path / "a.h5", scenarios=FAMS, count=8, seed=1, index_range="5:8")
    q = generate(tmp_path / "b.h5", scenarios=FAMS, seed=1, index_range="5:8")
    assert same(p, q)
    with Store(p) as st:
        assert sorted(st[i].meta["index"] for i in range(len(st))) == [5, 6, 7]


def test_workers_are_capped_at_cpus_and_windows(tmp_path, capsys, monkeypatch):
    monkeypatch.setattr(gen, "usable_cpus", lambda: 2)
    assert gen.plan_workers(1, 10) == 1 and gen.plan_workers(2, 10) == 2
    assert gen.plan_workers(64, 2) == 2 and "warning: --workers 64" in capsys.readouterr().err
    assert gen.plan_workers(2, 1) == 1  # never more workers than windows
    res = gen.generate_store(gen.GenerateConfig(out=tmp_path / "s.h5", scenarios=FAMS, count=1, workers=2,
                                                progress=False))
    assert res.workers == 1 and capsys.readouterr().err == ""


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc")
def test_workers_die_with_their_parent(tmp_path):
    """A generating parent killed with SIGKILL leaves no worker behind."""
    import os
    import signal
    import subprocess
    import time

    code = (f"import sim.generate as g; g.usable_cpus = lambda: 2; "
            f"g.generate_store(g.GenerateConfig(out={str(tmp_path / 'x.h5')!r}, count=400, workers=2, progress=False))")
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(Path(__file__).parents[1]), os.environ.get("PYTHONPATH", "")]))
    parent = subprocess.Popen([sys.executable, "-c", code], env=env)
    kids: list[int] = []
    for _ in range(200):  # wait until both workers run
        time.sleep(0.1)
        kids = _children(parent.pid)
        if len(kids) >= 2:
            break
    assert len(kids) >= 2, "the workers never started"
    os.kill(parent.pid, signal.SIGKILL)
    parent.wait()
    deadline = time.time() + 10
    while time.time() < deadline and any(_alive(k) for k in kids):
        time.sleep(0.1)
    assert not any(_alive(k) for k in kids)
    assert not (tmp_path / "x.h5").exists()


def _children(pid: int) -> list[int]:
    out = []
    for d in Path("/proc").iterdir():
        if d.name.isdigit():
            try:
                fields = (d / "stat").read_text().rsplit(")", 1)[1].split()
            except OSError:
                continue
            if int(fields[1]) == pid:
                out.append(int(d.name))
    return out


def _alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state != "Z"


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="fork start method")
def test_forked_workers_inherit_the_physics_imports(tmp_path):
    """Every forked worker finds pymunk and scipy.spatial imported on its first batch (the
    parent imports them before forking; each worker importing them cost 0.5 CPU-s) and splits
    a small run evenly (one batch each); the bytes equal a one-worker run's."""
    import os
    import subprocess

    seen = tmp_path / "seen.txt"
    code = (
        "import os, sys\n"
        "import sim.generate as g\n"
        "assert 'pymunk' not in sys.modules and 'scipy.spatial' not in sys.modules\n"
        "g.usable_cpus = lambda: 2\n"
        "run = g._run_batch\n"
        "def spy(indices):\n"
        f"    with open({str(seen)!r}, 'a') as f:\n"
        "        f.write(f\"{os.getpid()} {len(indices)} {'pymunk' in sys.modules and 'scipy.spatial' in sys.modules}\\n\")\n"
        "    return run(indices)\n"
        "g._run_batch = spy\n"
        f"g.generate_store(g.GenerateConfig(out={str(tmp_path / 'two.h5')!r}, scenarios={FAMS!r}, count=12, "
        "seed=3, workers=2, progress=False))\n")
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(Path(__file__).parents[1]), os.environ.get("PYTHONPATH", "")]))
    subprocess.run([sys.executable, "-c", code], env=env, check=True)
    rows = [line.split() for line in seen.read_text().splitlines()]
    assert sorted(int(r[1]) for r in rows) == [6, 6]  # 12 windows, one batch per worker
    assert len({r[0] for r in rows}) == 2 and all(r[2] == "True" for r in rows)
    one = generate(tmp_path / "one.h5", scenarios=FAMS, count=12, seed=3)
    assert same(one, tmp_path / "two.h5")
