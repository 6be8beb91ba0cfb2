"""The full training state of ``checkpoints/last.pt``: what is saved each epoch and how ``--resume``
restores it, so that a resumed run equals the uninterrupted one.

Saved: model, optimizer, grad scaler, epoch, early-stopping counters, the torch RNG states (CPU
and CUDA) and the noise generator's; under DDP also every rank's RNG states (so each rank
continues its own streams) and the world size.
"""

from __future__ import annotations

import sys
from dataclasses import dataclass
from pathlib import Path

from stars.errors import UserError
from stars.train.files import RESUME_KEYS, load_checkpoint, load_weights


@dataclass
class Progress:
    """Where the epoch loop stands."""

    start: int = 0
    """First epoch still to run."""
    best_val: float = float("inf")
    """Best monitored loss so far."""
    bad: int = 0
    """Epochs since the last improvement."""
    stopped: bool = False
    """Early stopping has ended the run."""


def rng_states(device) -> dict:
    import torch

    out = {"rng_cpu": torch.get_rng_state()}
    if device.type == "cuda":
        out["rng_cuda"] = torch.cuda.get_rng_state(device)
    return out


def training_state(model, opt, grad_scaler, gen, epoch: int, prog: Progress, device, ctx) -> dict:
    """The state dict of ``last.pt`` after ``epoch`` (a collective under DDP: every rank calls it)."""
    import torch

    from stars import distributed

    rng = rng_states(device)
    state = {"model": model.state_dict(), "optimizer": opt.state_dict(),
             "grad_scaler": grad_scaler.state_dict(), "epoch": torch.tensor(epoch),
             "best_val": torch.tensor(prog.best_val, dtype=torch.float64), "bad_epochs": torch.tensor(prog.bad),
             "stopped": torch.tensor(prog.stopped), "rng_cpu": rng["rng_cpu"], "gen": gen.get_state()}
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
    return state


def read_resume_state(path: Path) -> dict:
    """``last.pt`` checked for every key ``--resume`` needs (one UserError naming it otherwise)."""
    return load_checkpoint(path, need=RESUME_KEYS, what="training checkpoint")


def restore(state: dict, path: Path, model, opt, grad_scaler, gen, seed: int, device, ctx) -> Progress:
    """Load ``state`` (from :func:`read_resume_state`) into the model, optimizer, scaler and RNGs."""
    import torch

    from stars import distributed

    load_weights(model, state, path)
    try:
        opt.load_state_dict(state["optimizer"])
        grad_scaler.load_state_dict(state["grad_scaler"])
        prog = Progress(int(state["epoch"]) + 1, float(state["best_val"]), int(state["bad_epochs"]),
                        bool(state["stopped"]))
        saved_world = int(state["world_size"]) if "world_size" in state else 1
    except (KeyError, TypeError, ValueError, RuntimeError, IndexError, AttributeError) as e:
        raise UserError(f"{path}: the optimizer or progress state does not fit the run ({e})") from None
    rng = state
    if ctx.enabled and saved_world == ctx.world_size:
        # clone: a row is a view at an offset, and the RNG setters read the whole storage
        rng = {k: state[f"{k}_ranks"][ctx.rank].clone() for k in ("rng_cpu", "gen", "rng_cuda")
               if f"{k}_ranks" in state}
    elif saved_world != ctx.world_size:
        # Another process count shards the epochs differently anyway: rank 0 continues the
        # saved streams, the others start fresh ones derived from (seed, rank, epoch).
        if ctx.is_main:
            print(f"--resume: {path} was written by {saved_world} process(es), now "
                  f"{ctx.world_size}: the run continues but will not equal an uninterrupted one",
                  file=sys.stderr)
        if not ctx.is_main:
            fresh = distributed.rank_seed(seed + 1_000_003 * prog.start, ctx.rank)
            torch.manual_seed(fresh)
            rng = {"gen": torch.Generator(device=device).manual_seed(fresh).get_state()}
    try:
        if "rng_cpu" in rng:
            torch.set_rng_state(rng["rng_cpu"])
        if device.type == "cuda" and "rng_cuda" in rng:
            torch.cuda.set_rng_state(rng["rng_cuda"], device)
        gen.set_state(rng["gen"].to(gen.get_state().device))
    except (TypeError, ValueError, RuntimeError, AttributeError) as e:
        raise UserError(f"{path}: the saved random-number states are not valid ({str(e).splitlines()[0]})") from None
    return prog
