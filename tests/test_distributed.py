"""Pretraining under torchrun (DDP, Gloo on CPU, 2 processes).

One ``torchrun --standalone --nproc_per_node 2`` launch of this file (its ``__main__`` part is the
worker) does every distributed step and leaves per-rank results in a folder; the tests compare
them with each other and with single-process runs done here:

- the ranks draw the same epoch (uniform and class-balanced adaptive sampler) and take disjoint
  shards that cover it;
- one DDP step with per-rank batch B/2 moves the parameters exactly as one process with batch B
  (SGD, so the update is the gradient itself), and both ranks end with identical parameters;
- ``pretrain`` under DDP writes one run folder (one metrics line per epoch), its all-reduced
  validation loss equals a single-process evaluation of its checkpoint, ``--resume``
  reproduces the uninterrupted DDP run, and one process can resume a DDP checkpoint;
- ``torchrun -m stars.cli pretrain`` reports and writes once;
- He with two datasets (per-dataset modules unused in some steps) trains, ranks stay identical.
"""

from __future__ import annotations

import dataclasses
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
import torch.distributed as dist

torch.set_num_threads(1)

SEED = 3


def _equal_count_store(path):
    """Windows of 4 agents, every step valid: every half batch has the same counts of pairs,
    valid steps and attributed nodes, so the masked means of two halves average to the mean of
    the whole (the condition for DDP's gradient average to equal the full-batch gradient)."""
    from stars.model.testing import random_scenarios, synthetic_info
    from stars.store import write_store

    info = synthetic_info("alpha", d_v=5, robot_attrs=True, window_steps=8)
    scen = random_scenarios(30, info, 8, n_range=(4, 4), dropout_steps=0.0, seed=1)
    return write_store(path, info, scen, split_fractions=(0.6, 0.2, 0.2), seed=0)


def _ragged_store(path):
    from stars.model.testing import random_scenarios, synthetic_info
    from stars.store import write_store

    info = synthetic_info("beta", window_steps=5)
    return write_store(path, info, random_scenarios(24, info, 5, seed=2, partial=0.3),
                       split_fractions=(0.6, 0.2, 0.2), seed=0)


def _quiet_noise(model):
    """``log sigma^2 = -200``: ``exp(-100) * eps`` underflows, so ``z = mu`` exactly in training
    (each rank's noise stream differs from one process's; this takes the noise out)."""
    with torch.no_grad():
        model.logvar_head.weight.zero_()
        model.logvar_head.bias.fill_(-200.0)


def _flat(model) -> torch.Tensor:
    return torch.cat([p.detach().reshape(-1).clone() for p in model.parameters()])


def _one_step(store, batch_size, rank, world, ddp_on):
    """Parameter change of one SGD step (lr 1, no clipping) on the first ``4 / batch_size`` batches
    of epoch 0, this rank's shard of them."""
    from stars import distributed
    from stars.batch import Loader, WindowDataset, fit_scaler
    from stars.config import get_config
    from stars.train import (
        build_model,
        dataset_specs,
        fit_attr_scalers,
        open_stores,
        train_step,
        wrap_ddp,
    )

    st = open_stores([store])
    cfg = get_config("tiny-ho", {"batch_size": batch_size, "grad_clip": 1e9})
    specs = dataset_specs(st, cfg)
    ds = WindowDataset.for_config(st, cfg, "train")
    ds.scaler = fit_scaler(ds)
    data = Loader.for_config(ds, cfg, seed=SEED, rank=rank, world_size=world)
    model = build_model(cfg, specs, seed=SEED)
    fit_attr_scalers(ds, model)
    _quiet_noise(model)
    cpu = torch.device("cpu")
    ddp = wrap_ddp(model, cpu) if ddp_on else None
    first = data.draw(0)[: 4 // batch_size]
    mine = distributed.shard(first, rank, world)
    assert [b.tolist() for b in data.sampler.batches(0)[:1]] == [b.tolist() for b in mine]
    assert len(mine) == 1
    opt = torch.optim.SGD(model.parameters(), lr=1.0)
    scaler = torch.amp.GradScaler("cuda", enabled=False)
    gen = torch.Generator().manual_seed(distributed.rank_seed(SEED, rank))
    before = _flat(model)
    losses = train_step(model, opt, scaler, ds.batch(mine[0]), 0.01, gen, cfg, cpu, ddp)
    for s in st:
        s.close()
    return _flat(model) - before, {k: float(v.detach()) for k, v in losses.items()}


def _items(loader, batches) -> list:
    """Batches of positions as lists of (store, window index)."""
    ds = loader.dataset
    return [[(int(ds.store_of[k]), int(ds.window_index[k])) for k in b] for b in batches]


# --------------------------------------------------------------------------- worker (torchrun)

def worker(out: Path, a: str, b: str):
    from stars import distributed
    from stars.batch import Loader, WindowDataset
    from stars.cli import main
    from stars.config import StarsConfig, get_config
    from stars.train import (
        build_model,
        dataset_specs,
        fit,
        fit_attr_scalers,
        open_stores,
        pretrain,
        training_loaders,
    )

    # 0. the command line as users launch it: pretrain joins the launch from the environment
    assert not dist.is_initialized()
    assert main(["pretrain", "--data", a, b, "--config", "tiny-he", "--out", str(out / "cli"),
                 "--epochs", "1", "--device", "cpu", "--no-progress"]) == 0
    ctx, device, created = distributed.setup("cpu")  # the group pretrain created, kept
    assert not created and ctx.world_size == 2 and device.type == "cpu", ctx
    r, w = ctx.rank, ctx.world_size
    res: dict = {"rank": r, "world": w}
    # 1. the epoch draws and their shards, uniform (Ho) and adaptive (He)
    st = open_stores([a, b])
    for variant, over in (("ho", {}), ("he", {"sampler": "adaptive", "sampler_warmup": 0,
                                             "sampler_ramp": 1, "sampler_max_mix": 1.0})):
        cfg = get_config(f"tiny-{variant}", {"batch_size": 2, **over})
        data = Loader.for_config(WindowDataset.for_config(st, cfg, "train"), cfg, seed=SEED)
        assert variant == "ho" or data.mix(1) > 0
        drawn = _items(data, data.draw(1))
        res[f"draw_{variant}"] = drawn
        res[f"shard_{variant}"] = _items(data, data.sampler.batches(1))  # the loader's own shard (this rank)
    # 2. one DDP step, per-rank batch 2 (global 4)
    delta, losses = _one_step(a, 2, r, w, ddp_on=True)
    torch.save(delta, out / f"delta{r}.pt")
    res["step_losses"] = losses
    # 3. pretrain end to end (folder written by rank 0), and resume
    kw = dict(seed=SEED, progress=False, overrides={"epochs": 3}, device="cpu")
    pretrain([a], "tiny-ho", out / "ho_full", **kw)
    pretrain([a], "tiny-ho", out / "ho_part", epochs=1, **kw)
    pretrain([a], "tiny-ho", out / "ho_part", resume=True, **kw)
    # 4. He on two datasets through fit: per-dataset modules unused in some steps; with the edge
    # encoder's activation checkpointing where the configuration has it (the paper presets use it)
    has_ckpt = "edge_checkpoint" in {f.name for f in dataclasses.fields(StarsConfig)}
    cfg = get_config("tiny-he", {"epochs": 2, **({"edge_checkpoint": True} if has_ckpt else {})})
    specs = dataset_specs(st, cfg)
    train, val, _ = training_loaders(st, cfg, SEED)
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(distributed.rank_seed(SEED, r))
        model = build_model(cfg, specs, SEED)
        fit_attr_scalers(train.dataset, model)
        fit(model, cfg, train, val, out / "he", seed=SEED, progress=False, device=torch.device("cpu"))
    torch.save({n: p.detach().clone() for n, p in model.named_parameters()}, out / f"he_params{r}.pt")
    (out / f"rank{r}.json").write_text(json.dumps(res))


# --------------------------------------------------------------------------- tests

@pytest.fixture(scope="module")
def launch(tmp_path_factory):
    if not (dist.is_available() and dist.is_gloo_available()):
        pytest.skip("torch.distributed with the Gloo backend is not available in this build")
    d = tmp_path_factory.mktemp("ddp")
    a, b = _equal_count_store(d / "a.h5"), _ragged_store(d / "b.h5")
    out = d / "out"
    out.mkdir()
    env = dict(os.environ, OMP_NUM_THREADS="1", STARS_DIST_TIMEOUT="120")
    env.pop("WORLD_SIZE", None)
    cmd = [sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc_per_node", "2",
           "--max-restarts", "0", __file__, "--worker", str(out), str(a), str(b)]
    try:
        p = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=400)
    except subprocess.TimeoutExpired as e:
        pytest.fail(f"torchrun did not finish in {e.timeout} s: {(e.stderr or '')[-3000:]}")
    if p.returncode != 0 and "rendezvous" in p.stderr.lower() and not (out / "rank0.json").exists():
        pytest.skip(f"torchrun could not start its local rendezvous: {p.stderr.strip().splitlines()[-1]}")
    assert p.returncode == 0, p.stdout[-3000:] + p.stderr[-5000:]
    ranks = [json.loads((out / f"rank{r}.json").read_text()) for r in range(2)]
    return Launch(out, str(a), str(b), ranks, p.stdout)


class Launch:
    def __init__(self, out, a, b, ranks, stdout):
        self.out, self.a, self.b, self.ranks, self.stdout = out, a, b, ranks, stdout


RUN_FILES = [".stars-written.json", "checkpoints/best.pt", "checkpoints/last.pt", "config.json", "metrics.jsonl", "run.json",
             "scaler.json"]


def _files(run: Path) -> list[str]:
    return sorted(str(p.relative_to(run)) for p in run.rglob("*") if p.is_file())


def _metrics(run: Path) -> list[dict]:
    return [json.loads(x) for x in (run / "metrics.jsonl").read_text().splitlines()]


@pytest.mark.parametrize("variant", ["ho", "he"])
def test_ranks_draw_one_epoch_and_take_disjoint_covering_shards(launch, variant):
    r0, r1 = launch.ranks
    drawn = [tuple(map(tuple, b)) for b in r0[f"draw_{variant}"]]
    assert drawn == [tuple(map(tuple, b)) for b in r1[f"draw_{variant}"]]  # same seeded draw
    s0 = [tuple(map(tuple, b)) for b in r0[f"shard_{variant}"]]
    s1 = [tuple(map(tuple, b)) for b in r1[f"shard_{variant}"]]
    kept = len(drawn) // 2 * 2  # the remainder (at most world - 1 batches) is dropped
    assert len(s0) == len(s1) == kept // 2
    assert sorted(s0 + s1) == sorted(drawn[:kept])
    # disjoint positions of the epoch: rank 0 the even batches, rank 1 the odd ones
    assert s0 == drawn[0:kept:2] and s1 == drawn[1:kept:2]
    if variant == "ho":  # a uniform epoch is a permutation: no window on both ranks
        assert not {w for b in s0 for w in b} & {w for b in s1 for w in b}


def test_one_ddp_step_equals_one_process_with_the_global_batch(launch):
    d0 = torch.load(launch.out / "delta0.pt", weights_only=True)
    d1 = torch.load(launch.out / "delta1.pt", weights_only=True)
    assert torch.equal(d0, d1)  # every rank applied the same averaged gradient
    single, whole = _one_step(launch.a, 4, 0, 1, ddp_on=False)
    assert single.abs().max() > 1e-3  # the step moved something
    torch.testing.assert_close(d0, single, rtol=1e-4, atol=1e-6)
    # the per-rank losses are means over half the items: their average is the global mean
    l0, l1 = launch.ranks[0]["step_losses"], launch.ranks[1]["step_losses"]
    assert (l0["total"] + l1["total"]) / 2 == pytest.approx(whole["total"], rel=1e-5)


def test_ddp_pretrain_writes_one_run_folder(launch):
    run = launch.out / "ho_full"
    assert _files(run) == RUN_FILES
    m = _metrics(run)
    assert [x["epoch"] for x in m] == [0, 1, 2]
    assert all(x["world_size"] == 2 and x["batches"] % 2 == 0 and x["batches"] > 0 for x in m)
    state = torch.load(run / "checkpoints/last.pt", weights_only=True)
    assert int(state["world_size"]) == 2 and state["rng_cpu_ranks"].shape[0] == 2
    assert not torch.equal(state["gen_ranks"][0], state["gen_ranks"][1])  # ranks draw own noise
    # no stray files next to the run folders (temporary names, per-rank copies)
    assert sorted(p.name for p in launch.out.iterdir() if p.is_dir()) == ["cli", "he", "ho_full", "ho_part"]


def test_cli_under_torchrun_reports_and_writes_once(launch):
    assert launch.stdout.count("wrote ") == 1, launch.stdout  # rank 0 only
    assert _files(launch.out / "cli") == RUN_FILES
    assert [m["epoch"] for m in _metrics(launch.out / "cli")] == [0]


def test_ddp_validation_loss_equals_single_process_evaluation(launch):
    from stars.batch import Loader, WindowDataset
    from stars.train import evaluate_loss, load_run, open_stores

    run = launch.out / "ho_full"
    loaded = load_run(run, "last")
    model, cfg = loaded.model, loaded.config
    st = open_stores([launch.a])
    val = Loader.for_config(WindowDataset.for_config(st, cfg, "val", scaler=loaded.scaler), cfg, SEED, shuffle=False)
    last = _metrics(run)[-1]
    single = evaluate_loss(model, val, last["beta"], torch.device("cpu"), cfg)
    assert set(single) == set(last["val"])
    for k, v in single.items():
        assert last["val"][k] == pytest.approx(v, rel=1e-5, abs=1e-7), k


def test_ddp_resume_equals_uninterrupted_ddp_run(launch):
    full, part = launch.out / "ho_full", launch.out / "ho_part"

    def strip(m):
        return [{k: v for k, v in x.items() if k != "time"} for x in m]

    assert strip(_metrics(part)) == strip(_metrics(full))
    a = torch.load(full / "checkpoints/last.pt", weights_only=True)
    b = torch.load(part / "checkpoints/last.pt", weights_only=True)
    for k in a["model"]:
        assert torch.equal(a["model"][k], b["model"][k]), k


def test_ddp_checkpoint_resumes_in_one_process_with_a_warning(launch, tmp_path, capsys):
    import shutil

    from stars.train import pretrain

    run = tmp_path / "ho"
    shutil.copytree(launch.out / "ho_full", run)
    pretrain([launch.a], "tiny-ho", run, epochs=4, resume=True, progress=False)
    assert "written by 2 process(es), now 1" in capsys.readouterr().err
    m, before = _metrics(run), _metrics(launch.out / "ho_full")
    assert m[:3] == before and m[3]["epoch"] == 3 and "world_size" not in m[3]


def test_he_two_datasets_trains_and_ranks_stay_identical(launch):
    p0 = torch.load(launch.out / "he_params0.pt", weights_only=True)
    p1 = torch.load(launch.out / "he_params1.pt", weights_only=True)
    last = torch.load(launch.out / "he/checkpoints/last.pt", weights_only=True)["model"]
    assert {k for k in p0 if "edge_encoders" in k and "alpha" in k} and \
        {k for k in p0 if "edge_encoders" in k and "beta" in k}  # both datasets' modules
    for k in p0:
        assert torch.equal(p0[k], p1[k]), k  # the ranks never diverged
        assert torch.equal(p0[k], last[k]), k  # rank 0 saved what both hold
    m = _metrics(launch.out / "he")
    assert [x["epoch"] for x in m] == [0, 1] and all(np.isfinite(x["train"]["total"]) for x in m)
    assert {"edge/robot->bystander", "edge/bystander->bystander"} <= set(m[0]["train"])


def test_single_process_helpers_are_no_ops(monkeypatch):
    from stars import distributed

    monkeypatch.delenv("WORLD_SIZE", raising=False)
    assert distributed.env_dist() == distributed.SINGLE and not distributed.current().enabled
    ctx, device, owned = distributed.setup("auto")
    assert not ctx.enabled and device is None and not owned
    distributed.barrier()
    assert distributed.all_reduce_sum([1.5, 2.0]).tolist() == [1.5, 2.0]
    assert distributed.shard([1, 2, 3], 0, 1) == [1, 2, 3]
    assert distributed.shard(list(range(7)), 1, 3) == [1, 4]  # 7 -> 6 kept, strided
    assert distributed.rank_seed(5, 0) == 5 and distributed.rank_seed(5, 1) != 5
    monkeypatch.setenv("WORLD_SIZE", "1")
    assert distributed.env_dist() == distributed.SINGLE


if __name__ == "__main__" and sys.argv[1:2] == ["--worker"]:
    worker(Path(sys.argv[2]), sys.argv[3], sys.argv[4])
