"""The epoch loop (Appendix C): AdamW steps with clipping, KL warmup, validation, early stopping,
checkpoints and the metrics log; a non-finite loss stops the run."""

from __future__ import annotations

import math
import sys
import time
from collections import defaultdict
from pathlib import Path

from stars.config import StarsConfig
from stars.errors import UserError
from stars.train.ddp import loss_keys, reduce_losses, wrap_ddp
from stars.train.device import autocast, resolve_device, to_device
from stars.train.files import CHECKPOINTS, METRICS, read_metrics, save_checkpoint, write_metrics
from stars.train.state import Progress, read_resume_state, restore, training_state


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


def _mean_losses(sums: dict, n: int) -> dict:
    return {k: v / max(n, 1) for k, v in sums.items()}


def evaluate_loss(model, data, beta: float, device, config: StarsConfig) -> dict:
    """Mean losses over ``data``'s batches (a :class:`stars.batch.Loader`; eval mode, ``z = mu``).

    Under DDP each rank evaluates a disjoint strided share of the batches (its loader's shard,
    nothing dropped: no collective runs per batch) and the sums and counts are summed over
    ranks, so every rank gets the same value, equal to the single-process one up to float
    summation order.
    """
    import torch

    model.eval()
    sums, n = defaultdict(float), 0
    with torch.no_grad(), autocast(device, config):
        for batch in data.batches(0):
            batch = to_device(batch, device)
            out = model(batch)
            for k, v in model.loss(out, batch, beta).items():
                sums[k] += float(v)
            n += 1
    sums, n = reduce_losses(sums, n, loss_keys(model))
    return _mean_losses(sums, n)


def train_step(model, opt, grad_scaler, batch, beta: float, gen, config: StarsConfig, device, ddp=None) -> dict:
    """One optimizer step on ``batch`` (already on ``device``); returns the loss terms.

    ``ddp``: the :func:`stars.train.ddp.wrap_ddp` wrapper under DDP (its backward averages the
    gradients over ranks before clipping, so every rank clips and steps identically), ``None``
    otherwise.
    """
    import torch

    with autocast(device, config):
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


def _check_finite(losses: dict, what: str, epoch: int, run_dir: Path, done: int):
    """Stop on a non-finite loss, before this epoch writes anything (the same on every rank:
    the losses were reduced)."""
    bad = sorted(k for k, v in losses.items() if not math.isfinite(v))
    if bad:
        kept = (f"{run_dir} keeps its last finished epoch ({done}) in {CHECKPOINTS}/last.pt" if done
                else f"no epoch finished, so {run_dir} holds no checkpoint")
        terms = ", ".join(f"{k}={losses[k]}" for k in bad[:3]) + (" ..." if len(bad) > 3 else "")
        raise UserError(f"epoch {epoch + 1}: the {what} loss is not finite ({terms}); stopped, {kept}. "
                        "Check the stores for non-finite values (stars info) or lower lr")


def fit(model, config: StarsConfig, train_data, val_data, run_dir: Path, seed: int = 0,
        epochs: int | None = None, progress: bool = True, resume: bool = False, device=None) -> dict:
    """Train ``model`` in place; write checkpoints and metrics under ``run_dir``.

    ``train_data`` / ``val_data``: :class:`stars.batch.Loader` s (the training one shuffles;
    under DDP each holds this rank's shard). Returns the final state summary.
    Must be called with the torch RNG already seeded (``pretrain`` does it in a forked RNG;
    under DDP each rank with ``stars.distributed.rank_seed(seed, rank)``). Under DDP (an
    initialised process group) every rank calls it; rank 0 alone writes ``run_dir``.
    """
    import torch

    from stars import distributed
    from stars.model import beta_at
    from stars.progress import progress as progress_bar

    ctx = distributed.current()
    if device is None:
        device = distributed.rank_device("auto", ctx) if ctx.enabled else resolve_device("auto")
    progress = progress and ctx.is_main
    epochs = config.epochs if epochs is None else int(epochs)
    run_dir = Path(run_dir)
    ckpt_dir = run_dir / CHECKPOINTS
    last_path, best_path, metrics_path = ckpt_dir / "last.pt", ckpt_dir / "best.pt", run_dir / METRICS
    model.to(device)
    opt = torch.optim.AdamW(param_groups(model, config.weight_decay), lr=config.lr)
    use_scaler = device.type == "cuda" and config.amp
    grad_scaler = torch.amp.GradScaler("cuda", enabled=use_scaler)
    gen = torch.Generator(device=device).manual_seed(distributed.rank_seed(seed, ctx.rank))
    prog = Progress()
    if resume and last_path.exists():
        prog = restore(read_resume_state(last_path), last_path, model, opt, grad_scaler, gen, seed, device, ctx)
    metrics = [m for m in read_metrics(metrics_path) if m["epoch"] < prog.start] if resume else []
    ddp = wrap_ddp(model, device)  # broadcasts rank 0's parameters and buffers
    t_start = time.time()
    for epoch in range(prog.start, epochs):
        if prog.stopped:
            break
        beta = beta_at(epoch, config)
        model.train()
        sums, nb = defaultdict(float), 0
        t0 = time.time()
        count = train_data.num_batches(epoch)
        if count == 0:  # the same on every rank: all draw the same list
            if ctx.enabled:
                raise UserError(f"fewer training batches than the {ctx.world_size} processes of this launch "
                                "(use fewer processes or a smaller batch_size)")
            raise UserError("no training batch (the training split is empty)")
        bar = progress_bar(train_data.batches(epoch), total=count, desc=f"epoch {epoch + 1}/{epochs}",
                           unit="batch", enabled=progress)
        for batch in bar:
            batch = to_device(batch, device)
            losses = train_step(model, opt, grad_scaler, batch, beta, gen, config, device, ddp)
            for k, v in losses.items():
                sums[k] += float(v.detach())
            nb += 1
            bar.set_postfix(loss=f"{sums['total'] / nb:.4f}")
        sums, nb = reduce_losses(sums, nb, loss_keys(model))
        train_losses = _mean_losses(sums, nb)
        _check_finite(train_losses, "training", epoch, run_dir, epoch)
        val_losses = evaluate_loss(model, val_data, beta, device, config) if len(val_data) else {}
        _check_finite(val_losses, "validation", epoch, run_dir, epoch)
        src = val_losses or train_losses
        # Monitor the objective at the final KL weight, so the warmup's rising beta does not
        # look like a worsening model to early stopping.
        monitor = src["total"] - beta * src["kl"] + config.beta_max * src["kl"]
        improved = monitor < prog.best_val  # the same on every rank: the losses were reduced
        if improved:
            prog.best_val, prog.bad = monitor, 0
            if ctx.is_main:
                save_checkpoint({"model": model.state_dict(), "epoch": torch.tensor(epoch),
                                 "val": torch.tensor(monitor)}, best_path)
        else:
            prog.bad += 1
        prog.stopped = prog.bad >= config.patience
        record = {"epoch": epoch, "beta": beta, "lr": opt.param_groups[0]["lr"],
                  "sampler_mix": train_data.mix(epoch),
                  "batches": nb, "time": round(time.time() - t0, 3), "train": train_losses,
                  "val": val_losses, "monitor": monitor, "best": improved}
        if ctx.enabled:  # batches: over all ranks; per rank: batches / world_size
            record["world_size"] = ctx.world_size
        metrics.append(record)
        state = training_state(model, opt, grad_scaler, gen, epoch, prog, device, ctx)
        if ctx.is_main:
            # the log first: a run killed between the two writes resumes from the previous
            # last.pt and rewrites this epoch's line (lines past the checkpoint are dropped),
            # where the other order would lose the line for good
            write_metrics(metrics_path, metrics)
            save_checkpoint(state, last_path)
        if progress:
            v = f" val {val_losses['total']:.4f}" if val_losses else ""
            print(f"epoch {epoch + 1}/{epochs}: train {train_losses['total']:.4f}{v} "
                  f"beta {beta:.3g}{' *' if improved else ''}", file=sys.stderr)
    distributed.barrier()  # rank 0's files are complete when fit returns on any rank
    return {"best_val": prog.best_val, "stopped": prog.stopped, "epochs_run": len(metrics),
            "seconds": time.time() - t_start}
