"""`diagnose` on a tiny run writes its table, plot and data, and its numbers agree with the
latents `stars encode` gives."""

import argparse
import csv
import json

import numpy as np
import pytest
import torch

from evaluation import diagnose as dg
from evaluation.testing import write_toy_store
from stars.encode import encode_store
from stars.errors import UserError
from stars.train import pretrain

torch.set_num_threads(1)


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    d = tmp_path_factory.mktemp("diag")
    store = write_toy_store(d / "toy.h5", num=40, steps=8, seed=0)
    run = pretrain([str(store)], "tiny-he", d / "run", seed=0, epochs=2, progress=False)
    return run, store


def test_diagnose_writes_its_table_and_plot(tiny):
    run, store = tiny
    before = {p: p.read_bytes() for p in run.rglob("*") if p.is_file()}
    args = argparse.Namespace(run=str(run), data=str(store), split="test", max_windows=0, batch_size=7,
                              seed=0, no_random=False, threads=None)
    assert dg.run(args) == 0
    for ext in ("md", "csv", "json", "png"):
        assert (run / f"diagnose_toy.{ext}").stat().st_size > 0
    assert (run / "diagnose_toy.png").read_bytes()[:4] == b"\x89PNG"
    # nothing the run wrote was touched
    assert all(p.read_bytes() == data for p, data in before.items())
    rep = json.loads((run / "diagnose_toy.json").read_text())
    lu = rep["latent_use"]
    assert len(lu["kl_per_dim"]) == lu["d_latent"] == 8
    assert lu["kl_per_node"] == pytest.approx(sum(lu["kl_per_dim"]), rel=1e-5)
    # the active units are those whose mean varies across the test nodes (same latents as encode)
    lat = encode_store(run, store, split="test")
    np.testing.assert_allclose(lu["mu_variance"], lat.mu.var(0), rtol=1e-3, atol=1e-7)
    assert lu["active_units"] == int((lat.mu.var(0) > dg.ACTIVE_THRESHOLD).sum())
    assert lu["nodes"] == len(lat.mu)
    recon = lu["recon_1_minus_r2"]
    assert set(recon) == {"edge pose", "edge deltas"}
    assert all(v >= 0 for g in recon.values() for v in g.values())
    f1 = rep["probes"]["cause"]["macro_f1"]
    assert len(f1) == 6 and all(0.0 <= v <= 1.0 for v in f1.values())
    md = (run / "diagnose_toy.md").read_text()
    assert "| edge pose |" in md and "Active units" in md and r"edge-aware [z_r \|\| z_i \|\| e_ri \|\| e_ir]" in md
    rows = list(csv.DictReader((run / "diagnose_toy.csv").open()))
    assert sum(r["measure"] == "kl" for r in rows) == 8
    assert {r["item"] for r in rows if r["section"] == "probe"} == {"cause"}


def test_zero_latents_reconstruct_no_better_than_the_decoder_at_zero(tiny):
    """1 - R^2 with z = 0 equals the squared error of the decoder's constant output over the
    channel's variance, recomputed here from the store batches."""
    from evaluation.runs import as_loaded, store_batches

    run, store = tiny
    loaded = as_loaded(run)
    lu = dg.latent_use(loaded, store, "test", 64, 0, seed=0)
    sse, sx, sxx, n = np.zeros(8), np.zeros(8), np.zeros(8), 0.0
    with torch.no_grad():
        for batch in store_batches(loaded, store, "test"):
            out = loaded.model(batch)
            x, m = out["edge_seq"].numpy(), out["edge_seq_mask"].numpy()
            rec, _ = loaded.model.decode(torch.zeros_like(out["mu"]), out["pair_index"], out["relation"],
                                         out["dataset"], x.shape[1])
            v = x[m]
            sse += ((rec.numpy()[m] - v) ** 2).sum(0)
            sx, sxx, n = sx + v.sum(0), sxx + (v**2).sum(0), n + len(v)
    sst = sxx - sx**2 / n
    assert lu["recon_1_minus_r2"]["edge deltas"]["zero"] == pytest.approx(sse[4:].sum() / sst[4:].sum(), rel=1e-4)


def test_bad_split_is_a_user_error(tiny):
    run, store = tiny
    args = argparse.Namespace(run=str(run), data=str(store), split="dev", max_windows=0, batch_size=8,
                              seed=0, no_random=True, threads=None)
    with pytest.raises(UserError, match="dev"):
        dg.run(args)


def test_probe_score_averages_over_the_classes_the_test_split_holds():
    """A test split without class 2: a readout that predicts it now and then loses nothing for
    the absent class (its F1 would be 0 over all classes), as in `stars evaluate`'s
    `macro_f1_present` and the certificate."""
    from evaluation.tasks import Task

    task = Task("t", "node", ("a", "b", "c"))
    y = np.array([0, 0, 1, 1])
    pred = np.array([0, 2, 1, 1])
    score, text = dg._scorer(task, y)
    # by hand: class a P 1 R 0.5 F1 2/3; class b F1 1; mean over the present a, b = 5/6
    assert score(y, pred) == pytest.approx(5 / 6)
    assert "'c'" in text
    binary = Task("b", "node", ("no", "yes"))
    score, text = dg._scorer(binary, np.array([0, 1, 1]))
    assert score(np.array([0, 1, 1]), np.array([1, 1, 0])) == pytest.approx(0.5)  # P 1/2, R 1/2
    assert "'yes'" in text
