"""``stars pretrain``: pretrain a STARS graph VAE on one or more stores.

Programmatic use::

    from stars.train import pretrain, load_run
    run = pretrain(["a.h5", "b.h5"], "cpu-he", "runs/demo", seed=0)
    model, config, scaler, infos = load_run(run)

Training (Appendix C): AdamW with decoupled weight decay (none on biases, norms, embeddings),
gradient clipping, KL warmup, early stopping on the validation loss keeping the best checkpoint,
several datasets at once (He: each batch from one dataset), optional class-balanced adaptive
sampler (Appendix C.4), explicit seeds, CUDA mixed precision / optional CPU bf16.

The run folder (docs/architecture.md):

- ``config.json`` the :class:`stars.config.StarsConfig`; ``run.json`` datasets, seed, data paths;
- ``scaler.json`` the ``EdgeScaler`` fitted on the training edges (as the model sees them);
- ``checkpoints/last.pt`` full state (model, optimizer, epoch, early-stopping counters, RNG
  states as tensors) and ``checkpoints/best.pt`` (model of the best validation epoch), both
  loadable with ``torch.load(weights_only=True)``;
- ``metrics.jsonl`` one JSON line per epoch: losses per term and relation type, beta, lr, time.

``--resume`` continues from ``last.pt``; because the batch order of an epoch is a function of
(seed, epoch) and every RNG state is restored, the result equals the uninterrupted run.

Under ``torchrun`` (``WORLD_SIZE`` > 1, see :mod:`stars.distributed`) the model is wrapped in
DistributedDataParallel: every rank draws the same epoch batch list and trains on its strided
shard (equal lengths, remainder dropped), losses are summed over ranks, rank 0 alone writes the
run folder and prints. With one process nothing of this runs and the bytes are as before.
"""

from __future__ import annotations

import json
import math
import os
import sys
import time
from collections import defaultdict
from pathlib import Path
from types import SimpleNamespace

import numpy as np

from stars.config import StarsConfig, config_names, get_config
from stars.errors import UserError
from stars.io import atomic_path, write_text_atomic

CHECKPOINTS = "checkpoints"


# --------------------------------------------------------------------------- files

def _atomic_torch_save(obj, path: Path):
    import torch

    with atomic_path(path) as tmp:
        torch.save(obj, tmp)


def _read_metrics(path: Path) -> list[dict]:
    if not path.exists():
        return []
    return [json.loads(line) for line in path.read_text().splitlines() if line.strip()]


# --------------------------------------------------------------------------- data

def _collate(windows, infos, num_steps, scaler, window_index, dataset_id):
    """Windows -> :class:`stars.batch.Batch` (resampled to ``num_steps`` when given)."""
    from stars.batch import Window, collate, resample_window

    items = [Window(resample_window(w, num_steps), int(i), int(d), info, scaler)
             for w, info, i, d in zip(windows, infos, window_index, dataset_id, strict=True)]
    return collate(items, scaler=scaler)


class StoreData:
    """The windows of one split of several stores, cut into batches per epoch.

    He: every batch holds windows of one dataset, batches of all datasets interleaved in a
    seeded order. Ho: windows of all datasets mixed, every window resampled to ``num_steps``.
    The epoch's window draw depends only on (seed, epoch), so a resumed run sees the same data.
    """

    def __init__(self, stores, specs, split: str | None, config: StarsConfig, scaler=None,
                 seed: int = 0, cache: bool = True):
        self.stores, self.specs, self.config, self.scaler, self.seed = stores, specs, config, scaler, seed
        self.infos = [s.info for s in stores]
        self.index = [np.asarray(s.indices(split), dtype=np.int64) for s in stores]
        self.split = split
        self._cache: dict[tuple[int, int], object] | None = {} if cache else None
        self._classes = None

    def __len__(self) -> int:
        return sum(len(i) for i in self.index)

    def window(self, k: int, i: int):
        if self._cache is None:
            return self.stores[k][i]
        key = (k, int(i))
        if key not in self._cache:
            self._cache[key] = self.stores[k][i]
        return self._cache[key]

    # -- adaptive sampler (Appendix C.4)
    def window_classes(self) -> list[np.ndarray]:
        """Per store, ``[W_split]`` class of each window: its rarest labelled node class (-1 none)."""
        if self._classes is None:
            name = self.config.sampler_label
            out = []
            for store, idx in zip(self.stores, self.index, strict=True):
                if name not in store.info.node_label_vocabs or not len(idx):
                    out.append(np.full(len(idx), -1))
                    continue
                lab = store.node_label_array(name)
                win = np.repeat(np.arange(len(store)), store.num_agents)
                sel = np.isin(win, idx) & (lab >= 0)
                counts = np.bincount(lab[sel], minlength=len(store.info.node_label_vocabs[name]))
                rank = np.where(sel, counts[np.maximum(lab, 0)], np.iinfo(np.int64).max)
                cls = np.full(len(store), -1)
                # the rarest class per window: sort rows by (window, rank) and take each first
                order = np.lexsort((rank, win))
                first = order[np.r_[0, np.flatnonzero(np.diff(win[order])) + 1]]
                have = rank[first] < np.iinfo(np.int64).max
                cls[win[first][have]] = lab[first][have]
                out.append(cls[idx])
            self._classes = out
        return self._classes

    def mix(self, epoch: int) -> float:
        c = self.config
        if c.sampler != "adaptive":
            return 0.0
        ramp = max(c.sampler_ramp, 1)
        return float(c.sampler_max_mix) * float(np.clip((epoch - c.sampler_warmup + 1) / ramp, 0.0, 1.0))

    def draw(self, epoch: int, shuffle: bool = True) -> list[list[tuple[int, int]]]:
        """This epoch's batches as lists of (store, window index)."""
        c = self.config
        rng = np.random.default_rng(np.random.SeedSequence([self.seed, epoch, 7]))
        items = [(k, int(i)) for k, idx in enumerate(self.index) for i in idx]
        if not shuffle:
            chosen = items
        else:
            mix = self.mix(epoch)
            if mix <= 0:
                chosen = [items[i] for i in rng.permutation(len(items))]
            else:
                # Class balance within each dataset; each dataset keeps its share of the epoch.
                p = []
                for cls in self.window_classes():
                    u = np.full(len(cls), 1.0 / max(len(items), 1))
                    bal = u.copy()
                    lab = cls >= 0
                    if lab.any():
                        present, inv, cnt = np.unique(cls[lab], return_inverse=True, return_counts=True)
                        bal[lab] = u[lab].sum() / (len(present) * cnt[inv])
                    p.append((1 - mix) * u + mix * bal)
                p = np.concatenate(p)
                pick = rng.choice(len(items), size=len(items), replace=True, p=p / p.sum())
                chosen = [items[i] for i in pick]
        bs = c.batch_size
        if c.variant == "ho":
            batches = [chosen[s:s + bs] for s in range(0, len(chosen), bs)]
        else:
            batches = []
            for k in range(len(self.stores)):
                mine = [it for it in chosen if it[0] == k]
                batches += [mine[s:s + bs] for s in range(0, len(mine), bs)]
            if shuffle:
                batches = [batches[i] for i in rng.permutation(len(batches))]
        if shuffle and c.max_batches_per_epoch:
            batches = batches[: c.max_batches_per_epoch]
        return batches

    def make(self, items) -> SimpleNamespace:
        windows = [self.window(k, i) for k, i in items]
        infos = [self.infos[k] for k, _ in items]
        steps = self.config.num_steps if self.config.variant == "ho" else None
        return _collate(windows, infos, steps, self.scaler,
                        window_index=[i for _, i in items], dataset_id=[k for k, _ in items])

    def batches(self, epoch: int, shuffle: bool = True):
        for items in self.draw(epoch, shuffle):
            yield self.make(items)


def open_stores(paths) -> list:
    from stars.store import Store

    if not paths:
        raise UserError("--data: give at least one store")
    stores, names = [], set()
    for p in paths:
        s = Store(p)
        if len(s) == 0:
            raise UserError(f"{p}: the store holds no windows")
        if s.info.name in names:
            raise UserError(f"{p}: dataset {s.info.name!r} given twice (merge its stores first)")
        names.add(s.info.name)
        stores.append(s)
    return stores


def dataset_specs(stores, config: StarsConfig):
    from stars.model import DatasetSpec

    return [DatasetSpec.from_info(s.info, config.num_steps if config.variant == "ho"
                                  else int(np.max(s.num_steps))) for s in stores]


def fit_edge_scaler(data: StoreData, progress: bool = False):
    """``EdgeScaler`` over the valid edges of the training windows, as the model sees them
    (Ho: after resampling to the common window). One scaler for all datasets.

    The same statistics as ``stars.batch.fit_scaler``, computed from ``data``'s window cache so
    that each window is read from its store once per run.
    """
    from tqdm import tqdm

    from stars.batch import resample_window
    from stars.graph import EdgeScaler, edge_features

    steps = data.config.num_steps if data.config.variant == "ho" else None
    sc = EdgeScaler()
    items = [(k, int(i)) for k, idx in enumerate(data.index) for i in idx]
    for k, i in tqdm(items, desc="edge scaler", disable=not progress, leave=False, file=sys.stderr):
        w = resample_window(data.window(k, i), steps)
        sc.partial_fit(*edge_features(w.tracks, w.valid))
    if not sc.fitted:
        raise UserError("the training windows hold no valid edge (no two agents ever observed together)")
    return sc


def fit_attr_scalers(data: StoreData, model) -> dict:
    """Standardise node attributes: mean / std over the training nodes that carry them.

    He: per dataset; Ho: one over all datasets (zero-padded to the widest). Sets the model's
    buffers and returns ``{dataset or "shared": (mean, std)}``.
    """
    groups: dict = defaultdict(list)
    for k, idx in enumerate(data.index):
        info = data.infos[k]
        if not any(info.has_attributes.values()):
            continue
        name = None if data.config.variant == "ho" else info.name
        for i in idx:
            w = data.window(k, int(i))
            rows = w.node_attrs[info.has_attributes_mask(w.tau)]
            if data.config.variant == "ho" and rows.shape[1] < model.node_attr_dim:
                rows = np.pad(rows, ((0, 0), (0, model.node_attr_dim - rows.shape[1])))
            groups[name].append(rows)
    out = {}
    for name, rows in groups.items():
        x = np.concatenate(rows).astype(np.float64)
        if len(x) == 0 or model.attr_key(name) is None:
            continue
        mean, std = x.mean(0), x.std(0)
        model.set_attr_scaler(name, mean, std)
        out[name or "shared"] = (mean, std)
    return out


# --------------------------------------------------------------------------- training

def param_groups(model, weight_decay: float) -> list[dict]:
    """AdamW groups: decay on weight matrices only (not biases, norms, embeddings, positions)."""
    from torch import nn

    decay, no_decay = [], []
    for module in model.modules():
        for name, p in module.named_parameters(recurse=False):
            if not p.requires_grad:
                continue
            if p.ndim < 2 or isinstance(module, (nn.Embedding, nn.LayerNorm)) or name in ("pos", "type_emb"):
                no_decay.append(p)
            else:
                decay.append(p)
    return [{"params": decay, "weight_decay": weight_decay}, {"params": no_decay, "weight_decay": 0.0}]


def resolve_device(device: str = "auto"):
    import torch

    if device == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    try:
        dev = torch.device(device)
    except RuntimeError as e:
        raise UserError(f"--device: {e}") from None
    if dev.type == "cuda" and not torch.cuda.is_available():
        raise UserError("--device cuda: no CUDA device available")
    return dev


def to_device(batch, device):
    import torch

    if not isinstance(batch, SimpleNamespace) and hasattr(batch, "to"):
        return batch.to(device, non_blocking=True)
    out = SimpleNamespace(**vars(batch))
    for k, v in list(vars(out).items()):
        if isinstance(v, torch.Tensor):
            setattr(out, k, v.to(device, non_blocking=True))
        elif isinstance(v, dict) and v and all(isinstance(x, torch.Tensor) for x in v.values()):
            setattr(out, k, {n: x.to(device, non_blocking=True) for n, x in v.items()})
    return out


def _autocast(device, config: StarsConfig):
    import contextlib

    import torch

    if device.type == "cuda" and config.amp:
        return torch.autocast("cuda", dtype=torch.float16)
    if device.type == "cpu" and config.cpu_bf16:
        return torch.autocast("cpu", dtype=torch.bfloat16)
    return contextlib.nullcontext()


def _mean_losses(sums: dict, n: int) -> dict:
    return {k: v / max(n, 1) for k, v in sums.items()}


def _loss_keys(model) -> list[str]:
    return ["total", "node", "edge", "kl"] + [f"edge/{r}" for r in getattr(model, "relation_names", ())]


def _reduce_losses(sums: dict, n: int, keys: list[str]) -> tuple[dict, int]:
    """Sums of loss terms and batch count over all ranks (identity with one process).

    A term keeps the single-process meaning: absent if no rank saw it (e.g. a relation missing
    from every batch), else its sum over every batch of every rank.
    """
    from stars import distributed

    if not distributed.current().enabled:
        return sums, n
    unknown = set(sums) - set(keys)
    if unknown:  # every rank must reduce the same vector
        raise RuntimeError(f"loss terms {sorted(unknown)} not in {keys}")
    vec = [sums.get(k, 0.0) for k in keys] + [float(k in sums) for k in keys] + [float(n)]
    red = distributed.all_reduce_sum(vec)
    m = len(keys)
    return {k: float(red[i]) for i, k in enumerate(keys) if red[m + i] > 0}, int(round(red[-1]))


def _epoch_batches(data, epoch: int, shuffle: bool, drop_remainder: bool):
    """``(iterator of batches, count)`` of this rank for the epoch; ``count`` is ``None`` with
    one process (then ``data.batches`` runs as it always did)."""
    from stars import distributed

    ctx = distributed.current()
    if not ctx.enabled:
        return data.batches(epoch, shuffle), None
    if hasattr(data, "draw") and hasattr(data, "make"):  # StoreData: collate only this rank's
        mine = distributed.shard(data.draw(epoch, shuffle), ctx.rank, ctx.world_size, drop_remainder)
        return (data.make(items) for items in mine), len(mine)
    mine = distributed.shard(list(data.batches(epoch, shuffle)), ctx.rank, ctx.world_size, drop_remainder)
    return iter(mine), len(mine)


def evaluate_loss(model, data, beta: float, device, config: StarsConfig) -> dict:
    """Mean losses over ``data``'s batches (eval mode, ``z = mu``).

    Under DDP each rank evaluates a disjoint strided share of the batches (nothing dropped: no
    collective runs per batch) and the sums and counts are summed over ranks, so every rank
    gets the same value, equal to the single-process one up to float summation order.
    """
    import torch

    model.eval()
    sums, n = defaultdict(float), 0
    batches, _ = _epoch_batches(data, 0, False, drop_remainder=False)
    with torch.no_grad(), _autocast(device, config):
        for batch in batches:
            batch = to_device(batch, device)
            out = model(batch)
            for k, v in model.loss(out, batch, beta).items():
                sums[k] += float(v)
            n += 1
    sums, n = _reduce_losses(sums, n, _loss_keys(model))
    return _mean_losses(sums, n)


def _objective(model):
    """``model`` and its loss in one module, the module DDP wraps.

    DDP's ``find_unused_parameters`` traces the autograd graph from the forward's outputs; the
    model's own output dict holds tensors the loss may ignore (``node_recon`` when no node of
    the batch has attributes, ``attention``, ``h``), whose parameters would be marked used and
    then never receive a gradient. Returning the loss terms makes the trace exact.
    """
    from torch import nn

    class Objective(nn.Module):
        def __init__(self, model):
            super().__init__()
            self.model = model

        def forward(self, batch, generator, beta):
            return self.model.loss(self.model(batch, generator=generator), batch, beta)

    return Objective(model)


def wrap_ddp(model, device):
    """DDP around ``model``'s objective, or ``None`` with one process.

    ``find_unused_parameters=True``: He batches hold one dataset, so that dataset's edge encoder,
    input projections and decoders are used and the others' are not, and a batch without
    attributed nodes leaves the node decoder unused; which parameters a step uses changes from
    step to step and from rank to rank. DDP then marks the unused ones ready (zero gradient
    when another rank used them, untouched ``None`` when no rank did, so AdamW skips them as it
    does in one process). ``static_graph`` does not apply (the graph changes per batch) and
    dummy zero-weight uses of every module would cost a forward of every dataset's encoder.
    The extra cost is one traversal of the autograd graph per step.
    """
    from torch.nn.parallel import DistributedDataParallel

    from stars import distributed

    if not distributed.current().enabled:
        return None
    return DistributedDataParallel(_objective(model), device_ids=[device.index] if device.type == "cuda" else None,
                                   find_unused_parameters=True)


def train_step(model, opt, grad_scaler, batch, beta: float, gen, config: StarsConfig, device, ddp=None) -> dict:
    """One optimizer step on ``batch`` (already on ``device``); returns the loss terms.

    ``ddp``: the :func:`wrap_ddp` wrapper under DDP (its backward averages the gradients over
    ranks before clipping, so every rank clips and steps identically), ``None`` otherwise.
    """
    import torch

    with _autocast(device, config):
        if ddp is None:
            out = model(batch, generator=gen)
            losses = model.loss(out, batch, beta)
        else:
            losses = ddp(batch, gen, beta)
    opt.zero_grad(set_to_none=True)
    grad_scaler.scale(losses["total"]).backward()
    grad_scaler.unscale_(opt)
    torch.nn.utils.clip_grad_norm_(model.parameters(), config.grad_clip)
    grad_scaler.step(opt)
    grad_scaler.update()
    return losses


def _rng_states(device) -> dict:
    import torch

    out = {"rng_cpu": torch.get_rng_state()}
    if device.type == "cuda":
        out["rng_cuda"] = torch.cuda.get_rng_state(device)
    return out


def fit(model, config: StarsConfig, train_data, val_data, run_dir: Path, seed: int = 0,
        epochs: int | None = None, progress: bool = True, resume: bool = False, device=None) -> dict:
    """Train ``model`` in place; write checkpoints and metrics under ``run_dir``.

    ``train_data`` / ``val_data``: objects with ``batches(epoch, shuffle=True)`` and
    ``len()`` (e.g. :class:`StoreData`). Returns the final state summary.
    Must be called with the torch RNG already seeded (``pretrain`` does it in a forked RNG;
    under DDP each rank with ``stars.distributed.rank_seed(seed, rank)``). Under DDP (an
    initialised process group) every rank calls it; rank 0 alone writes ``run_dir``.
    """
    import torch
    from tqdm import tqdm

    from stars import distributed
    from stars.model import beta_at

    ctx = distributed.current()
    if device is None:
        device = distributed.rank_device("auto", ctx) if ctx.enabled else resolve_device("auto")
    progress = progress and ctx.is_main
    epochs = config.epochs if epochs is None else int(epochs)
    ckpt_dir = run_dir / CHECKPOINTS
    last_path, best_path, metrics_path = ckpt_dir / "last.pt", ckpt_dir / "best.pt", run_dir / "metrics.jsonl"
    model.to(device)
    opt = torch.optim.AdamW(param_groups(model, config.weight_decay), lr=config.lr)
    use_scaler = device.type == "cuda" and config.amp
    grad_scaler = torch.amp.GradScaler("cuda", enabled=use_scaler)
    gen = torch.Generator(device=device).manual_seed(distributed.rank_seed(seed, ctx.rank))
    start, best_val, bad, stopped = 0, math.inf, 0, False
    if resume and last_path.exists():
        state = torch.load(last_path, map_location="cpu", weights_only=True)
        model.load_state_dict(state["model"])
        opt.load_state_dict(state["optimizer"])
        grad_scaler.load_state_dict(state["grad_scaler"])
        start = int(state["epoch"]) + 1
        best_val, bad, stopped = float(state["best_val"]), int(state["bad_epochs"]), bool(state["stopped"])
        rng = state
        saved_world = int(state["world_size"]) if "world_size" in state else 1
        if ctx.enabled and saved_world == ctx.world_size:
            # clone: a row is a view at an offset, and the RNG setters read the whole storage
            rng = {k: state[f"{k}_ranks"][ctx.rank].clone() for k in ("rng_cpu", "gen", "rng_cuda")
                   if f"{k}_ranks" in state}
        elif saved_world != ctx.world_size:
            # Another process count shards the epochs differently anyway: rank 0 continues the
            # saved streams, the others start fresh ones derived from (seed, rank, epoch).
            if ctx.is_main:
                print(f"--resume: {last_path} was written by {saved_world} process(es), now "
                      f"{ctx.world_size}: the run continues but will not equal an uninterrupted one",
                      file=sys.stderr)
            if not ctx.is_main:
                fresh = distributed.rank_seed(seed + 1_000_003 * start, ctx.rank)
                torch.manual_seed(fresh)
                rng = {"gen": torch.Generator(device=device).manual_seed(fresh).get_state()}
        if "rng_cpu" in rng:
            torch.set_rng_state(rng["rng_cpu"])
        if device.type == "cuda" and "rng_cuda" in rng:
            torch.cuda.set_rng_state(rng["rng_cuda"], device)
        gen.set_state(rng["gen"].to(gen.get_state().device))
    metrics = [m for m in _read_metrics(metrics_path) if m["epoch"] < start] if resume else []
    ddp = wrap_ddp(model, device)  # broadcasts rank 0's parameters and buffers
    t_start = time.time()
    for epoch in range(start, epochs):
        if stopped:
            break
        beta = beta_at(epoch, config)
        model.train()
        sums, nb = defaultdict(float), 0
        t0 = time.time()
        batches, count = _epoch_batches(train_data, epoch, True, drop_remainder=True)
        if count == 0:  # the same on every rank: all draw the same list
            raise UserError(f"fewer training batches than the {ctx.world_size} processes of this launch "
                            "(use fewer processes or a smaller batch_size)")
        bar = tqdm(batches, total=count, desc=f"epoch {epoch + 1}/{epochs}",
                   disable=not progress, leave=False, file=sys.stderr)
        for batch in bar:
            batch = to_device(batch, device)
            losses = train_step(model, opt, grad_scaler, batch, beta, gen, config, device, ddp)
            for k, v in losses.items():
                sums[k] += float(v.detach())
            nb += 1
            bar.set_postfix(loss=f"{sums['total'] / nb:.4f}")
        if nb == 0:
            raise UserError("no training batch (the training split is empty)")
        sums, nb = _reduce_losses(sums, nb, _loss_keys(model))
        train_losses = _mean_losses(sums, nb)
        val_losses = evaluate_loss(model, val_data, beta, device, config) if len(val_data) else {}
        src = val_losses or train_losses
        # Monitor the objective at the final KL weight, so the warmup's rising beta does not
        # look like a worsening model to early stopping.
        monitor = src["total"] - beta * src["kl"] + config.beta_max * src["kl"]
        improved = monitor < best_val  # the same on every rank: the losses were reduced
        if improved:
            best_val, bad = monitor, 0
            if ctx.is_main:
                _atomic_torch_save({"model": model.state_dict(), "epoch": torch.tensor(epoch),
                                    "val": torch.tensor(monitor)}, best_path)
        else:
            bad += 1
        stopped = bad >= config.patience
        record = {"epoch": epoch, "beta": beta, "lr": opt.param_groups[0]["lr"],
                  "sampler_mix": getattr(train_data, "mix", lambda e: 0.0)(epoch),
                  "batches": nb, "time": round(time.time() - t0, 3), "train": train_losses,
                  "val": val_losses, "monitor": monitor, "best": improved}
        if ctx.enabled:  # batches: over all ranks; per rank: batches / world_size
            record["world_size"] = ctx.world_size
        metrics.append(record)
        rng = _rng_states(device)
        state = {"model": model.state_dict(), "optimizer": opt.state_dict(),
                 "grad_scaler": grad_scaler.state_dict(), "epoch": torch.tensor(epoch),
                 "best_val": torch.tensor(best_val, dtype=torch.float64), "bad_epochs": torch.tensor(bad),
                 "stopped": torch.tensor(stopped), "rng_cpu": rng["rng_cpu"], "gen": gen.get_state()}
        if device.type == "cuda":
            state["rng_cuda"] = rng["rng_cuda"]
        if ctx.enabled:
            # every rank's noise streams, so that --resume continues each of them (a collective:
            # all ranks take part, rank 0 writes)
            state["world_size"] = torch.tensor(ctx.world_size)
            state["rng_cpu_ranks"] = distributed.all_gather(rng["rng_cpu"])
            state["gen_ranks"] = distributed.all_gather(gen.get_state())
            if device.type == "cuda":
                state["rng_cuda_ranks"] = distributed.all_gather(rng["rng_cuda"])
        if ctx.is_main:
            # the log first: a run killed between the two writes resumes from the previous
            # last.pt and rewrites this epoch's line (lines past the checkpoint are dropped),
            # where the other order would lose the line for good
            write_text_atomic(metrics_path, "".join(json.dumps(m) + "\n" for m in metrics))
            _atomic_torch_save(state, last_path)
        if progress:
            v = f" val {val_losses['total']:.4f}" if val_losses else ""
            print(f"epoch {epoch + 1}/{epochs}: train {train_losses['total']:.4f}{v} "
                  f"beta {beta:.3g}{' *' if improved else ''}", file=sys.stderr)
    distributed.barrier()  # rank 0's files are complete when fit returns on any rank
    return {"best_val": best_val, "stopped": stopped, "epochs_run": len(metrics),
            "seconds": time.time() - t_start}


# --------------------------------------------------------------------------- runs

def _as_config(config, overrides) -> StarsConfig:
    if isinstance(config, StarsConfig):
        return config.replace(**overrides) if overrides else config
    return get_config(str(config), overrides)


def build_model(config: StarsConfig, specs, seed: int = 0):
    """The model with seeded initialisation (the caller's global RNG is left untouched)."""
    import torch

    from stars.model import StarsVAE

    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(int(seed))
        return StarsVAE(config, specs)


def pretrain(data_paths, config, out_dir, seed: int = 0, epochs: int | None = None,
             progress: bool = True, overrides: dict | None = None, resume: bool = False,
             device: str = "auto") -> Path:
    """Pretrain on the stores ``data_paths`` into the run folder ``out_dir``; returns it.

    ``config``: a preset name or a :class:`StarsConfig`; ``overrides``: field changes.
    With ``resume``, the run continues from ``checkpoints/last.pt`` (its saved configuration
    is used; ``epochs`` may extend it).

    Under ``torchrun`` (``WORLD_SIZE`` > 1 in the environment) every rank calls this: the
    process group is initialised here unless the caller already did (it then lives until the
    process exits, see :func:`stars.distributed.setup`); each rank fits the scalers on the same
    data (identical results), rank 0 alone writes files.
    """
    from stars import distributed

    ctx, rank_dev, _ = distributed.setup(device)
    # every rank sees the folder as it was before this call wrote anything
    distributed.barrier()
    return _pretrain(data_paths, config, out_dir, seed, epochs, progress and ctx.is_main, overrides,
                     resume, device if rank_dev is None else rank_dev, ctx)


def _pretrain(data_paths, config, out_dir, seed, epochs, progress, overrides, resume, device, ctx) -> Path:
    import torch

    from stars import distributed
    from stars.graph import EdgeScaler
    from stars.model import DatasetSpec, count_parameters

    out = Path(out_dir)
    data_paths = [str(p) for p in (data_paths if isinstance(data_paths, (list, tuple)) else [data_paths])]
    stores = open_stores(data_paths)
    last = out / CHECKPOINTS / "last.pt"
    if resume and last.exists():
        cfg = StarsConfig.from_dict(json.loads((out / "config.json").read_text()), where=str(out / "config.json"))
        run_info = json.loads((out / "run.json").read_text())
        seed = int(run_info["seed"])
        trained = [d["name"] for d in run_info["datasets"]]
        if trained != [s.info.name for s in stores]:
            raise UserError(f"--resume: {out} was trained on {trained}, got {[s.info.name for s in stores]}")
        specs = [DatasetSpec.from_dict(d) for d in run_info["datasets"]]
        scaler = EdgeScaler.load(out / "scaler.json")
    else:
        if last.exists():
            raise UserError(f"{out}: already holds a run; pass --resume to continue it or choose another --out")
        cfg = _as_config(config, overrides)
        specs = dataset_specs(stores, cfg)
        scaler = None
    train_data = StoreData(stores, specs, "train", cfg, seed=seed)
    if len(train_data) == 0:
        raise UserError(f"{', '.join(data_paths)}: no windows in the training split")
    if scaler is None:
        # every rank fits it (same windows, same order: the same float64 sums, bit for bit)
        scaler = fit_edge_scaler(train_data, progress)
        if ctx.is_main:
            out.mkdir(parents=True, exist_ok=True)
            scaler.save(out / "scaler.json")
            write_text_atomic(out / "config.json", cfg.to_json())
            write_text_atomic(out / "run.json", json.dumps({
                "seed": int(seed), "data": [os.path.abspath(p) for p in data_paths],
                "datasets": [s.to_dict() for s in specs],
                "infos": [json.loads(s.info.to_json()) for s in stores]}, indent=2))
    train_data.scaler = scaler
    val_data = StoreData(stores, specs, "val", cfg, scaler=scaler, seed=seed)
    device_t = device if isinstance(device, torch.device) else resolve_device(device)
    with torch.random.fork_rng(devices=[device_t] if device_t.type == "cuda" else []):
        # the model's initialisation uses `seed` on every rank; dropout noise is per rank
        torch.manual_seed(distributed.rank_seed(seed, ctx.rank))
        model = build_model(cfg, specs, seed)
        fit_attr_scalers(train_data, model)
        if progress:
            per = f" x {ctx.world_size} processes (effective batch {cfg.batch_size * ctx.world_size})" \
                if ctx.enabled else ""
            print(f"{cfg.name}: {count_parameters(model):,} parameters on {device_t}{per}; "
                  f"{len(train_data)} train / {len(val_data)} val windows", file=sys.stderr)
        fit(model, cfg, train_data, val_data, out, seed=seed, epochs=epochs, progress=progress,
            resume=resume, device=device_t)
    for s in stores:
        s.close()
    return out


def load_run(run_dir, checkpoint: str = "best", device: str = "cpu"):
    """``(model (eval mode), config, scaler, infos)`` of a run folder.

    ``checkpoint``: ``"best"`` (falls back to ``"last"``) or ``"last"``.
    """
    import torch

    from stars.graph import EdgeScaler
    from stars.model import DatasetSpec, StarsVAE
    from stars.record import DatasetInfo

    run = Path(run_dir)
    if not (run / "config.json").exists():
        raise UserError(f"{run}: not a STARS run folder (no config.json)")
    path = run / CHECKPOINTS / f"{checkpoint}.pt"
    if not path.exists() and checkpoint == "best":
        path = run / CHECKPOINTS / "last.pt"
    if not path.exists():
        raise UserError(f"{run}: no checkpoint in {run / CHECKPOINTS}")
    cfg = StarsConfig.from_dict(json.loads((run / "config.json").read_text()), where=str(run / "config.json"))
    run_info = json.loads((run / "run.json").read_text())
    specs = [DatasetSpec.from_dict(d) for d in run_info["datasets"]]
    infos = [DatasetInfo.from_json(json.dumps(d)) for d in run_info["infos"]]
    scaler = EdgeScaler.load(run / "scaler.json")
    model = StarsVAE(cfg, specs)
    try:
        state = torch.load(path, map_location="cpu", weights_only=True)
        model.load_state_dict(state["model"])
    except (RuntimeError, KeyError, OSError) as e:
        raise UserError(f"{path}: cannot load checkpoint ({str(e).splitlines()[0]})") from None
    model.to(resolve_device(device)).eval()
    return model, cfg, scaler, infos


# --------------------------------------------------------------------------- CLI

def _parse_set(items) -> dict:
    out = {}
    for it in items or []:
        if "=" not in it:
            raise UserError(f"--set {it!r}: expected KEY=VALUE")
        k, v = it.split("=", 1)
        try:
            out[k] = json.loads(v)
        except json.JSONDecodeError:
            out[k] = v
    return out


def add_arguments(parser):
    parser.add_argument("--data", nargs="+", required=True, metavar="STORE.h5", help="training stores")
    parser.add_argument("--config", default="cpu-he", help=f"preset: {', '.join(config_names())}")
    parser.add_argument("--out", required=True, help="run folder, e.g. runs/NAME")
    parser.add_argument("--epochs", type=int, default=None, help="maximum epochs (default: the config's)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--resume", action="store_true", help="continue the run in --out")
    parser.add_argument("--device", default="auto", help="auto, cpu or cuda")
    parser.add_argument("--set", nargs="*", default=[], metavar="KEY=VALUE", help="override config fields")
    parser.add_argument("--print-params", action="store_true", help="print the parameter count and exit")
    parser.add_argument("--no-progress", action="store_true")
    parser.add_argument("--threads", type=int, default=None,
                        help="torch CPU threads (default: torch's; use 1 on a shared machine)")


def run(args) -> int:
    overrides = _parse_set(args.set)
    if args.threads:
        import torch

        torch.set_num_threads(args.threads)
    from stars.distributed import env_dist

    main_rank = env_dist().is_main
    if args.print_params:
        if not main_rank:
            return 0
        cfg = _as_config(args.config, overrides)
        stores = open_stores(args.data)
        model = build_model(cfg, dataset_specs(stores, cfg), args.seed)
        from stars.model import count_parameters

        print(f"{cfg.name}: {count_parameters(model):,} trainable parameters")
        for name, child in model.named_children():
            print(f"  {name}: {count_parameters(child):,}")
        return 0
    out = pretrain(args.data, args.config, args.out, seed=args.seed, epochs=args.epochs,
                   progress=not args.no_progress, overrides=overrides, resume=args.resume,
                   device=args.device)
    if not main_rank:
        return 0
    metrics = _read_metrics(out / "metrics.jsonl")
    last = metrics[-1] if metrics else {}
    print(f"wrote {out}: config.json, run.json, scaler.json, checkpoints/best.pt, checkpoints/last.pt, "
          f"metrics.jsonl ({len(metrics)} epochs; last train loss {last.get('train', {}).get('total', float('nan')):.4f})")
    return 0
