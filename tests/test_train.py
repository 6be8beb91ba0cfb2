"""Pretraining: the loss falls, seeds reproduce, resume equals an uninterrupted run, run folders
load with weights_only, the sampler balances classes, and user mistakes exit 2."""

import json

import numpy as np
import pytest
import torch

from stars.batch import Loader, WindowDataset
from stars.config import get_config
from stars.graph import EdgeScaler, edge_features
from stars.model import DatasetSpec, StarsVAE
from stars.model.testing import make_batch, random_scenarios, synthetic_info
from stars.store import write_store
from stars.train import load_run, open_stores, param_groups, pretrain

torch.set_num_threads(1)


@pytest.fixture(scope="module")
def stores(tmp_path_factory):
    d = tmp_path_factory.mktemp("stores")
    a_info = synthetic_info("alpha", d_v=5, robot_attrs=True, window_steps=8)
    b_info = synthetic_info("beta", window_steps=5)
    a = write_store(d / "a.h5", a_info, random_scenarios(28, a_info, 8, seed=1),
                    split_fractions=(0.6, 0.2, 0.2), seed=0)
    b = write_store(d / "b.h5", b_info, random_scenarios(20, b_info, 5, seed=2),
                    split_fractions=(0.6, 0.2, 0.2), seed=0)
    return a, b


def losses(run):
    return [(m["epoch"], m["train"], m["val"], m["beta"]) for m in
            map(json.loads, (run / "metrics.jsonl").read_text().splitlines())]


@pytest.mark.parametrize("variant", ["he", "ho"])
def test_reconstruction_loss_falls_90_percent(variant):
    cfg = get_config(f"tiny-{variant}", {"beta_max": 0.0})
    info = synthetic_info(d_v=5, robot_attrs=True)
    steps = cfg.num_steps if variant == "ho" else 8
    windows = random_scenarios(4, info, steps, seed=0)
    scaler = EdgeScaler()
    for w in windows:
        scaler.partial_fit(*edge_features(w.tracks, w.valid))
    batch = make_batch(windows, info, scaler=scaler)
    torch.manual_seed(0)
    model = StarsVAE(cfg, [DatasetSpec.from_info(info, steps)]).train()
    opt = torch.optim.AdamW(model.parameters(), lr=1e-2, weight_decay=0.0)
    gen = torch.Generator().manual_seed(0)
    recon = []
    for _ in range(300):  # the bound
        out = model(batch, gen)
        loss = model.loss(out, batch, 0.0)
        opt.zero_grad()
        loss["total"].backward()
        opt.step()
        recon.append(float((loss["edge"] + loss["node"]).detach()))
    assert recon[-1] <= 0.1 * recon[0], (recon[0], recon[-1])


def test_same_seed_same_losses_and_resume_equals_uninterrupted(stores, tmp_path):
    data = [str(stores[0]), str(stores[1])]
    kw = dict(progress=False, overrides={"epochs": 4})
    full = pretrain(data, "tiny-he", tmp_path / "full", seed=3, **kw)
    again = pretrain(data, "tiny-he", tmp_path / "again", seed=3, **kw)
    assert losses(full) == losses(again)
    other = pretrain(data, "tiny-he", tmp_path / "other", seed=4, epochs=2, **kw)
    assert losses(other)[:2] != losses(full)[:2]
    # interrupted after 2 epochs, then resumed to 4
    part = pretrain(data, "tiny-he", tmp_path / "part", seed=3, epochs=2, **kw)
    assert len(losses(part)) == 2
    pretrain(data, "tiny-he", part, resume=True, **kw)
    assert losses(part) == losses(full)
    a = torch.load(full / "checkpoints/last.pt", weights_only=True)
    b = torch.load(part / "checkpoints/last.pt", weights_only=True)
    for k in a["model"]:
        assert torch.equal(a["model"][k], b["model"][k]), k
    # both terms fell and beta warmed up
    ls = losses(full)
    assert ls[-1][1]["edge"] < ls[0][1]["edge"]
    assert [x[3] for x in ls[:3]] == pytest.approx([0.005, 0.01, 0.01])
    assert {"edge/robot->bystander", "edge/bystander->robot", "edge/bystander->bystander"} <= set(ls[0][1])


def test_run_folder_loads_with_weights_only(stores, tmp_path):
    run = pretrain([str(stores[0])], "tiny-ho", tmp_path / "ho", seed=0, epochs=2, progress=False)
    assert {"config.json", "run.json", "scaler.json", "metrics.jsonl"} <= {p.name for p in run.iterdir()}
    for name in ("best.pt", "last.pt"):
        state = torch.load(run / "checkpoints" / name, weights_only=True)
        assert "model" in state
    loaded = load_run(run)
    model = loaded.model
    assert loaded.config.variant == "ho" and loaded.infos[0].name == "alpha" and loaded.scaler.fitted
    assert not model.training
    # node attributes are standardised with statistics of the training nodes that have them
    assert model.attr_mean__shared.abs().sum() > 0 and (model.attr_std__shared > 0).all()
    best = torch.load(run / "checkpoints/best.pt", weights_only=True)["model"]
    for k, v in model.state_dict().items():
        assert torch.equal(v, best[k])
    with pytest.raises(Exception, match="already holds a run"):
        pretrain([str(stores[0])], "tiny-ho", run, progress=False)


def test_ho_mixes_datasets_he_keeps_one_per_batch(stores):
    st = open_stores([str(stores[0]), str(stores[1])])
    for variant, mixed in (("ho", True), ("he", False)):
        cfg = get_config(f"tiny-{variant}", {"batch_size": 8})
        ds = WindowDataset.for_config(st, cfg, "train")
        batches = Loader.for_config(ds, cfg, seed=0).draw(0)
        kinds = [len({int(ds.store_of[k]) for k in b}) for b in batches]
        assert sum(len(b) for b in batches) == len(ds)
        assert (max(kinds) > 1) == mixed
        batch = ds.batch(batches[0])
        t = batch.edge_feats.shape[3]
        assert t == cfg.num_steps if variant == "ho" else t in (5, 8)


def test_adaptive_sampler_moves_toward_class_balance(stores):
    st = open_stores([str(stores[0])])
    cfg = get_config("tiny-he", {"sampler": "adaptive", "sampler_warmup": 2, "sampler_ramp": 2,
                                 "sampler_max_mix": 1.0, "batch_size": 4})
    ds = WindowDataset.for_config(st, cfg, "train")
    data = Loader.for_config(ds, cfg, seed=0)
    assert [data.mix(e) for e in range(5)] == [0.0, 0.0, 0.5, 1.0, 1.0]
    cls = ds.window_classes(cfg.sampler_label)
    counts_u = np.bincount(cls[cls >= 0], minlength=3)
    drawn = np.concatenate([cls[b] for e in range(3, 40) for b in data.draw(e)])
    counts_b = np.bincount(drawn[drawn >= 0], minlength=3)
    present = counts_u > 0
    spread_u = np.ptp(counts_u[present] / counts_u[present].sum())
    spread_b = np.ptp(counts_b[present] / counts_b[present].sum())
    assert spread_b < spread_u


def test_no_weight_decay_on_biases_norms_embeddings():
    cfg = get_config("tiny-he")
    info = synthetic_info(d_v=5, robot_attrs=True)
    model = StarsVAE(cfg, [DatasetSpec.from_info(info, 6)])
    decay, no_decay = param_groups(model, 0.1)
    names = {id(p): n for n, p in model.named_parameters()}
    assert decay["weight_decay"] == 0.1 and no_decay["weight_decay"] == 0.0
    nd = {names[id(p)] for p in no_decay["params"]}
    d = {names[id(p)] for p in decay["params"]}
    assert all(n.endswith("bias") or "norm" in n or "emb" in n or n.endswith(".pos") for n in nd)
    assert "core.edge_type_emb.weight" in nd and not any(n.endswith(".bias") for n in d)
    assert len(nd) + len(d) == len(list(model.parameters()))


def test_cli_user_errors_exit_2(stores, tmp_path, capsys):
    from stars.cli import main

    info = synthetic_info("e")
    no_train = write_store(tmp_path / "no_train.h5", info, random_scenarios(3, info, 5), splits=["test"] * 3)
    (tmp_path / "empty.h5").write_bytes(b"")
    cases = [
        ["pretrain", "--data", str(tmp_path / "missing.h5"), "--out", str(tmp_path / "r1")],
        ["pretrain", "--data", str(tmp_path / "empty.h5"), "--out", str(tmp_path / "r2")],
        ["pretrain", "--data", str(no_train), "--out", str(tmp_path / "r2")],
        ["pretrain", "--data", str(stores[0]), "--config", "no-such", "--out", str(tmp_path / "r3")],
        ["encode", "--run", str(tmp_path / "r1"), "--data", str(stores[0]), "--out", str(tmp_path / "x.h5")],
    ]
    for argv in cases:
        assert main(argv) == 2, argv
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and "error:" in err, err


@pytest.mark.parametrize("variant", ["he", "ho"])
def test_mixed_precision_step_is_finite(variant):
    """bf16 autocast on CPU exercises the same mixed-dtype paths as CUDA float16 AMP."""
    from stars.train import _autocast

    cfg = get_config(f"tiny-{variant}", {"cpu_bf16": True})
    info = synthetic_info(d_v=5, robot_attrs=True)
    steps = cfg.num_steps if variant == "ho" else 8
    batch = make_batch(random_scenarios(3, info, steps, seed=0), info)
    model = StarsVAE(cfg, [DatasetSpec.from_info(info, steps)]).train()
    with _autocast(torch.device("cpu"), cfg):
        out = model(batch, torch.Generator().manual_seed(0))
        loss = model.loss(out, batch, 0.5)
    loss["total"].backward()
    assert out["edge_recon"].dtype == torch.bfloat16
    assert torch.isfinite(loss["total"]) and all(
        torch.isfinite(p.grad).all() for p in model.parameters() if p.grad is not None)


def test_cli_print_params(stores, tmp_path, capsys):
    from stars.cli import main

    assert main(["pretrain", "--data", str(stores[0]), str(stores[1]), "--config", "tiny-he",
                 "--out", str(tmp_path / "p"), "--print-params"]) == 0
    out = capsys.readouterr().out
    st = open_stores([str(stores[0]), str(stores[1])])
    from stars.model import count_parameters
    from stars.train import build_model, dataset_specs

    cfg = get_config("tiny-he")
    assert f"{count_parameters(build_model(cfg, dataset_specs(st, cfg))):,} trainable" in out
    assert not (tmp_path / "p").exists()
