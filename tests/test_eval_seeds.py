"""`stars evaluate --run SEED_FOLDER`: the K runs of `stars pretrain --seeds` are one method measured
over pretraining seeds; the report's std over pretraining seeds is the one computed by hand."""

import csv
import io
import json
import shutil

import numpy as np
import pytest
import torch

from evaluation.testing import write_toy_store
from stars.cli import main

torch.set_num_threads(1)
SEEDS = (0, 1, 2)


@pytest.fixture(scope="module")
def seeded(tmp_path_factory):
    d = tmp_path_factory.mktemp("evalseeds")
    store = write_toy_store(d / "toy.h5", num=60)
    runs = d / "he"
    assert main(["pretrain", "--data", str(store), "--config", "tiny-he", "--out", str(runs), "--seeds",
                 str(len(SEEDS)), "--epochs", "1", "--no-progress"]) == 0
    return d, store, runs


def _evaluate(store, run, out, *extra):
    assert main(["evaluate", "--run", str(run), "--data", str(store), "--seeds", "2", "--fractions", "0.2", "1",
                 "--baselines", "weighted-random", "random-encoder", "--no-plots", "--no-progress",
                 "--out", str(out), *extra]) == 0
    rows = list(csv.DictReader(io.StringIO((out / "results.csv").read_text())))
    return rows, json.loads((out / "results.json").read_text()), (out / "report.md").read_text()


@pytest.fixture(scope="module")
def report(seeded):
    d, store, runs = seeded
    return _evaluate(store, runs, d / "rep")


def test_rows_carry_the_pretraining_seed(report):
    rows, res, _ = report
    stars = [r for r in rows if r["method"] == "STARS-He"]
    assert {(int(r["pretrain_seed"]), int(r["seed"])) for r in stars} == {(p, s) for p in SEEDS for s in (0, 1)}
    assert {r["pretrain_seed"] for r in rows if r["method"] == "Weighted random"} == {""}
    rnd = [r for r in rows if r["method"] == "Random encoder (He)"]
    assert {int(r["pretrain_seed"]) for r in rnd} == set(SEEDS)
    # the edge-aware rows (node tasks, beyond the paper) are measured over the seeds too
    assert res["pretrain_seeds"] == {m: list(SEEDS) for m in ("STARS-He", "Random encoder (He)", "STARS-He (edge-aware)",
                                                              "Random encoder (He) (edge-aware)")}
    assert res["random_of"] == {"Random encoder (He)": "STARS-He",
                                "Random encoder (He) (edge-aware)": "STARS-He (edge-aware)"}
    # one method, one interval per fraction (the K runs pooled), not one per run
    iv = [i for i in res["intervals"] if i["method"] == "STARS-He" and i["task"] == "cause"]
    assert sorted(i["fraction"] for i in iv) == [0.2, 1.0]


def test_pretraining_seed_std_equals_the_hand_computed_one(report):
    rows, res, md = report
    for method in ("STARS-He", "Random encoder (He)"):
        for task, metric in (("cause", "macro_f1"), ("fast", "f1")):
            for frac in (0.2, 1.0):
                sel = [r for r in rows if (r["method"], r["task"], r["metric"]) == (method, task, metric)
                       and float(r["fraction"]) == frac]
                per_seed = [np.mean([float(r["value"]) for r in sel if int(r["pretrain_seed"]) == p]) for p in SEEDS]
                want_std = float(np.sqrt(np.mean((np.array(per_seed) - np.mean(per_seed)) ** 2)))
                got = next(s for s in res["pretrain_summary"] if (s["method"], s["task"], s["metric"],
                                                                   s["fraction"]) == (method, task, metric, frac))
                assert got["pretrain_seeds"] == list(SEEDS) and got["n"] == len(SEEDS)
                assert got["per_seed"] == pytest.approx(per_seed, abs=1e-12)
                assert got["std"] == pytest.approx(want_std, abs=1e-12)
                # the main table pools all K x S rows
                pooled = next(s for s in res["summary"] if (s["method"], s["task"], s["metric"], s["fraction"])
                              == (method, task, metric, frac))
                assert pooled["n"] == 2 * len(SEEDS)
                assert pooled["mean"] == pytest.approx(np.mean([float(r["value"]) for r in sel]), abs=1e-12)
    assert "Over pretraining seeds" in md and "STARS-He (3 pretraining x 2 label seeds)" in md
    cause = next(s for s in res["pretrain_summary"] if (s["method"], s["task"], s["metric"], s["fraction"])
                 == ("STARS-He", "cause", "macro_f1", 1.0))
    assert f"{cause['mean']:.3f} ± {cause['std']:.3f}" in md


def test_each_seed_run_is_probed_as_it_would_be_alone(seeded, report, tmp_path):
    d, store, runs = seeded
    rows, _, _ = report
    for p in (0, 1):
        alone, _, _ = _evaluate(store, runs / f"seed-{p}", tmp_path / f"alone{p}")
        key = lambda r: (r["task"], r["metric"], r["fraction"], r["seed"])  # noqa: E731
        for m in ("STARS-He", "STARS-He (edge-aware)"):
            mine = {key(r): r["value"] for r in rows if r["method"] == m and r["pretrain_seed"] == str(p)}
            assert mine and mine == {key(r): r["value"] for r in alone if r["method"] == m}
        if p == 0:  # a single run's random encoder is seeded by the first label seed, 0: the same init
            mine = {key(r): r["value"] for r in rows if r["method"] == "Random encoder (He)"
                    and r["pretrain_seed"] == "0"}
            assert mine == {key(r): r["value"] for r in alone if r["method"] == "Random encoder (He)"}


def test_one_random_initialisation_per_pretraining_seed(seeded):
    from evaluation.experiment import load_runs_checked
    from evaluation.methods import random_encoder

    _, _, runs = seeded
    members, seeds = load_runs_checked(runs)
    assert seeds == list(SEEDS)

    def weights(k):
        sd = random_encoder(members[k], seeds[k]).model.state_dict()
        return {n: v for n, v in sd.items() if not n.startswith("attr_") and v.is_floating_point()}

    a, b, a2 = weights(0), weights(1), weights(0)
    assert all(torch.equal(a[n], a2[n]) for n in a)  # seeded: the same init again
    assert any(not torch.equal(a[n], b[n]) for n in a)  # another seed, another init


def test_seed_runs_of_different_configs_are_refused(seeded, tmp_path, capsys):
    d, store, runs = seeded
    bad = tmp_path / "mixed"
    shutil.copytree(runs, bad)
    cfg = json.loads((bad / "seed-2" / "config.json").read_text())
    cfg["lr"] = float(cfg["lr"]) * 2
    (bad / "seed-2" / "config.json").write_text(json.dumps(cfg))
    rc = main(["evaluate", "--run", str(bad), "--data", str(store), "--out", str(tmp_path / "r"), "--no-progress"])
    err = capsys.readouterr().err
    assert rc == 2 and "'lr'" in err and "differ only in their seed" in err and "Traceback" not in err


def test_kfold_pooled_rows_keep_the_pretraining_seed(seeded, tmp_path):
    d, store, runs = seeded
    rows, res, md = _evaluate(store, runs, tmp_path / "kf", "--protocol", "kfold", "--folds", "3",
                              "--repeats", "1", "--tasks", "fast")
    pooled = [r for r in rows if r["method"] == "STARS-He" and r["fold"] == "pooled"]
    assert {int(r["pretrain_seed"]) for r in pooled} == set(SEEDS)
    got = next(s for s in res["pretrain_summary"] if (s["method"], s["metric"], s["fraction"], s.get("fold"))
               == ("STARS-He", "f1", 1.0, "pooled"))
    per_seed = [np.mean([float(r["value"]) for r in pooled if r["metric"] == "f1" and float(r["fraction"]) == 1.0
                         and int(r["pretrain_seed"]) == p]) for p in SEEDS]
    assert got["std"] == pytest.approx(float(np.std(per_seed)), abs=1e-12)
    assert "Over pretraining seeds" in md


def test_paired_gaps_by_hand():
    """Two pretraining seeds: the gap is paired seed by seed, so a seed that lifts both rows
    alike leaves the gap's std at 0 (by hand: (0.7 - 0.5) and (0.9 - 0.7) = 0.2 and 0.2)."""
    from types import SimpleNamespace

    from evaluation.seedstats import paired_gap_table, paired_gaps, pretrain_summary
    from evaluation.tasks import Task

    rows = []
    for method, vals in (("STARS-He", {0: [0.6, 0.8], 1: [0.9, 0.9]}),
                         ("Random encoder (He)", {0: [0.5, 0.5], 1: [0.7, 0.7]})):
        for ps, vs in vals.items():
            for s, v in enumerate(vs):
                rows.append(dict(method=method, task="cause", metric="macro_f1", fraction=0.1, seed=s,
                                 value=v, pretrain_seed=ps))
    res = SimpleNamespace(rows=rows, random_of={"Random encoder (He)": "STARS-He"}, fractions=[0.1],
                          methods=["STARS-He", "Random encoder (He)"], beyond_paper={})
    ps = pretrain_summary(res)
    (g,) = paired_gaps(ps, res.random_of)
    assert g["per_seed"] == pytest.approx([0.2, 0.2]) and g["mean"] == pytest.approx(0.2)
    assert g["std"] == pytest.approx(0.0, abs=1e-12)
    # unpaired, the two rows' own stds are 0.1 each: pairing is what removes the shared seed effect
    assert {s["method"]: s["std"] for s in ps} == pytest.approx({"STARS-He": 0.1, "Random encoder (He)": 0.1})
    table = paired_gap_table(res, Task("cause", "node", ("a", "b", "c")), ps)
    assert "| STARS-He | 0, 1 | +0.200 ± 0.000 |" in table


def test_report_pairs_each_run_with_its_own_random_encoder(report):
    """The end-to-end report's paired gaps equal the CSV rows recomputed seed by seed."""
    rows, res, md = report
    assert "Pretraining's gain, paired by pretraining seed" in md
    for frac in (0.2, 1.0):
        def seed_means(method, frac=frac):
            sel = [r for r in rows if (r["method"], r["task"], r["metric"]) == (method, "cause", "macro_f1")
                   and float(r["fraction"]) == frac]
            return np.array([np.mean([float(r["value"]) for r in sel if int(r["pretrain_seed"]) == p]) for p in SEEDS])
        want = seed_means("STARS-He") - seed_means("Random encoder (He)")
        got = next(g for g in res["paired_gaps"] if (g["method"], g["task"], g["fraction"]) == ("STARS-He", "cause", frac))
        assert got["random"] == "Random encoder (He)"
        np.testing.assert_allclose(got["per_seed"], want, atol=1e-9)
        assert got["std"] == pytest.approx(float(want.std()), abs=1e-9)


def _experiment(tmp_path, store, body):
    f = tmp_path / "exp.toml"
    f.write_text(f'data = "{store}"\nseeds = 2\nfractions = [0.2, 1.0]\nbaselines = ["weighted-random"]\n'
                 f'plots = false\ncertificate = false\n{body}')
    return f


def test_an_experiment_pretrains_a_seed_folder_as_stars_pretrain_seeds_does(seeded, tmp_path):
    """`[[pretrain]] seeds = 3` writes the folder `stars pretrain --seeds 3` writes (the same weights
    seed by seed), probes it as one method over its seeds, and a second call trains nothing again."""
    d, store, runs = seeded
    f = _experiment(tmp_path, store, '[[pretrain]]\nname = "he"\nconfig = "tiny-he"\nepochs = 1\nseeds = 3\n')
    out = tmp_path / "rep"
    assert main(["evaluate", "--experiment", str(f), "--out", str(out), "--no-progress"]) == 0
    folder = tmp_path / "rep-runs" / "he"
    index = json.loads((folder / "seeds.json").read_text())
    assert index == json.loads((runs / "seeds.json").read_text()) | {"data": index["data"]}
    for s in SEEDS:
        a = torch.load(folder / f"seed-{s}" / "checkpoints" / "best.pt", weights_only=True)["model"]
        b = torch.load(runs / f"seed-{s}" / "checkpoints" / "best.pt", weights_only=True)["model"]
        assert a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)
    md = (out / "report.md").read_text()
    assert "Over pretraining seeds" in md and "STARS-He (3 pretraining x 2 label seeds)" in md
    stamp = {p: p.stat().st_mtime_ns for p in folder.rglob("*.pt")}
    assert main(["evaluate", "--experiment", str(f), "--out", str(out), "--force", "--no-progress"]) == 0
    assert {p: p.stat().st_mtime_ns for p in folder.rglob("*.pt")} == stamp  # nothing trained again
    assert (out / "results.csv").read_bytes() == (tmp_path / "rep" / "results.csv").read_bytes()


def test_an_interrupted_seed_folder_resumes_where_it_stopped(seeded, tmp_path):
    """A seed run that never started (here: removed) is trained on the next call; the finished
    ones stay as they were."""
    d, store, runs = seeded
    f = _experiment(tmp_path, store, '[[pretrain]]\nname = "he"\nconfig = "tiny-he"\nepochs = 1\nseeds = [0, 1]\n')
    out = tmp_path / "rep"
    assert main(["evaluate", "--experiment", str(f), "--out", str(out), "--no-progress"]) == 0
    folder = tmp_path / "rep-runs" / "he"
    kept = (folder / "seed-0" / "checkpoints" / "best.pt").stat().st_mtime_ns
    shutil.rmtree(folder / "seed-1")
    assert main(["evaluate", "--experiment", str(f), "--out", str(out), "--force", "--no-progress"]) == 0
    assert (folder / "seed-0" / "checkpoints" / "best.pt").stat().st_mtime_ns == kept
    a = torch.load(folder / "seed-1" / "checkpoints" / "best.pt", weights_only=True)["model"]
    b = torch.load(runs / "seed-1" / "checkpoints" / "best.pt", weights_only=True)["model"]
    assert all(torch.equal(a[k], b[k]) for k in a)


@pytest.mark.parametrize("body, match", [
    ('[[pretrain]]\nname = "he"\nseed = 0\nseeds = 2\n', "seed or seeds"),
    ('[[pretrain]]\nname = "he"\nseeds = 0\n', "seeds must be a count"),
    ('[[pretrain]]\nname = "he"\nseeds = [1, 1]\n', "given twice"),
    ('[[pretrain]]\nname = "he"\nseed_count = 2\n', "seed_count"),
    ('[[pretrain]]\nname = "he"\noverrides = 3\n', "overrides must be a table"),
    ('[[pretrain]]\nname = "he"\noverrides = { objectiv = "paper" }\n', "objectiv"),
    ('[[pretrain]]\nname = "he"\nconfig = "cpu-hx"\n', "cpu-hx"),
    ('[[pretrain]]\nname = "a/b"\n', "folder name"),
    ('[[pretrain]]\nname = "he"\nepochs = 0\n', "epochs must be"),
    ('[[pretrain]]\nname = "he"\ndata = "p.h5"\n', "data must be a list"),
    ('[[pretrain]]\nname = "he"\n[[pretrain]]\nname = "he"\n', "more than once"),
])
def test_bad_pretrain_entries_are_one_line_errors(tmp_path, capsys, body, match):
    from evaluation.experiment import load_experiment
    from stars.errors import UserError

    store = write_toy_store(tmp_path / "toy.h5", num=8)
    f = _experiment(tmp_path, store, body)
    with pytest.raises(UserError, match=match):
        load_experiment(f)
    assert main(["evaluate", "--experiment", str(f), "--out", str(tmp_path / "rep"), "--no-progress"]) != 0
    err = capsys.readouterr().err
    assert "[[pretrain]]" in err and str(f) in err and "Traceback" not in err


def test_a_single_run_entry_continues_instead_of_being_reused_half_trained(tmp_path):
    """A `[[pretrain]]` run from an earlier call keeps its epochs and trains on to the entry's
    `epochs`; called again unchanged it trains nothing."""
    store = write_toy_store(tmp_path / "toy.h5", num=40)
    out = tmp_path / "rep"
    folder = tmp_path / "rep-runs" / "he"
    for epochs, want in ((1, 1), (2, 2), (2, 2)):
        f = _experiment(tmp_path, store, f'[[pretrain]]\nname = "he"\nconfig = "tiny-he"\nepochs = {epochs}\n')
        assert main(["evaluate", "--experiment", str(f), "--out", str(out), "--force", "--no-progress"]) == 0
        assert len((folder / "metrics.jsonl").read_text().splitlines()) == want
