"""Rank awareness for pretraining under ``torchrun`` (PyTorch DistributedDataParallel).

``torchrun --nproc_per_node K -m stars.cli pretrain ...`` starts K processes and sets
``WORLD_SIZE``, ``RANK``, ``LOCAL_RANK``, ``MASTER_ADDR`` and ``MASTER_PORT`` in each. Every helper
here has a single-process path that does nothing (``WORLD_SIZE`` unset or 1): rank 0 of 1, no
process group, no collective, so a plain run is unchanged to the byte.

- :func:`env_dist` reads the launch from the environment; :func:`current` the initialised group;
- :func:`setup` initialises the process group (NCCL on CUDA, Gloo on CPU) and picks the rank's
  device (``cuda:LOCAL_RANK``);
- :func:`shard` (from :mod:`stars.sampler`, whose ``EpochSampler`` uses it) cuts an epoch's
  batch list (drawn identically on every rank) into disjoint per-rank slices of equal length;
- :func:`barrier`, :func:`all_reduce_sum`, :func:`broadcast`, :func:`all_gather` wrap the
  collectives (identity with one process);
- :func:`rank_seed` gives each rank its own noise stream (rank 0 keeps the run's seed).
"""

from __future__ import annotations

import atexit
import os
from dataclasses import dataclass
from datetime import timedelta

import numpy as np
import torch
import torch.distributed as dist

from stars.errors import UserError
from stars.sampler import shard  # noqa: F401  (the epoch sampler shards; kept here for callers)

TIMEOUT_ENV = "STARS_DIST_TIMEOUT"
"""Seconds a collective may wait for the other ranks before failing (default 1800)."""


@dataclass(frozen=True)
class Dist:
    """Where this process stands in the launch."""

    rank: int = 0
    """Global rank (0 .. world_size - 1)."""
    local_rank: int = 0
    """Rank on this machine (its GPU index)."""
    world_size: int = 1
    """Number of processes."""

    @property
    def enabled(self) -> bool:
        return self.world_size > 1

    @property
    def is_main(self) -> bool:
        """Rank 0: the one process that writes files, prints and shows progress bars."""
        return self.rank == 0


SINGLE = Dist()


def _env_int(name: str, default: int) -> int:
    v = os.environ.get(name)
    if v is None or v.strip() == "":
        return default
    try:
        return int(v)
    except ValueError:
        raise UserError(f"environment variable {name}={v!r}: expected an integer (set by torchrun)") from None


def env_dist() -> Dist:
    """The launch as ``torchrun`` describes it in the environment (single process if unset)."""
    world = _env_int("WORLD_SIZE", 1)
    if world <= 1:
        return SINGLE
    rank = _env_int("RANK", 0)
    local = _env_int("LOCAL_RANK", rank)
    if not 0 <= rank < world:
        raise UserError(f"environment variable RANK={rank}: outside 0..{world - 1} (WORLD_SIZE={world})")
    return Dist(rank, local, world)


def current() -> Dist:
    """This process in the initialised process group, or :data:`SINGLE` when there is none."""
    if not (dist.is_available() and dist.is_initialized()) or dist.get_world_size() <= 1:
        return SINGLE
    return Dist(dist.get_rank(), _env_int("LOCAL_RANK", dist.get_rank()), dist.get_world_size())


def _nccl() -> bool:
    return dist.get_backend() == "nccl"


def comm_device() -> torch.device:
    """The device collectives run on: the rank's GPU with NCCL, else the CPU."""
    if current().enabled and _nccl():
        return torch.device("cuda", torch.cuda.current_device())
    return torch.device("cpu")


def rank_device(requested: str, ctx: Dist) -> torch.device:
    """The rank's device under DDP: ``cuda:LOCAL_RANK`` for ``auto`` (with CUDA) or ``cuda``."""
    if requested not in ("auto", "cpu", "cuda"):
        raise UserError(f"--device {requested}: under torchrun each rank uses cuda:LOCAL_RANK; "
                        "pass --device auto, cuda or cpu")
    use_cuda = requested == "cuda" or (requested == "auto" and torch.cuda.is_available())
    if not use_cuda:
        return torch.device("cpu")
    if not torch.cuda.is_available():
        raise UserError("--device cuda: no CUDA device available")
    if ctx.local_rank >= torch.cuda.device_count():
        raise UserError(f"LOCAL_RANK={ctx.local_rank} but only {torch.cuda.device_count()} CUDA devices: "
                        "use --nproc_per_node <= the number of GPUs")
    return torch.device("cuda", ctx.local_rank)


def setup(requested_device: str = "auto") -> tuple[Dist, torch.device | None, bool]:
    """Join the launch described by the environment.

    Returns ``(ctx, device, created)``: ``device`` is the rank's device under DDP (``None`` for
    a single process: the caller resolves it as before); ``created`` tells whether this call
    initialised the process group. The group then lives until the process exits (destroyed by
    an ``atexit`` hook): a process group cannot be initialised again under the same torchrun
    rendezvous once destroyed, so a script that pretrains twice reuses it. An already
    initialised group (a caller's own script) is used as it is.
    """
    ctx = env_dist()
    if not ctx.enabled:
        return current(), None, False
    if not dist.is_available():
        raise UserError("WORLD_SIZE > 1 but this torch build has no torch.distributed")
    device = rank_device(requested_device, ctx)
    if device.type == "cuda":
        torch.cuda.set_device(device)
    if dist.is_initialized():
        return current(), device, False
    timeout = timedelta(seconds=float(os.environ.get(TIMEOUT_ENV, 1800)))
    dist.init_process_group("nccl" if device.type == "cuda" else "gloo", init_method="env://",
                            timeout=timeout)
    atexit.register(teardown)
    return current(), device, True


def teardown():
    """Destroy the process group if there is one (at exit; see :func:`setup`)."""
    if dist.is_available() and dist.is_initialized():
        dist.destroy_process_group()


def barrier():
    """Wait for every rank (no-op with one process)."""
    if current().enabled:
        if _nccl():
            dist.barrier(device_ids=[torch.cuda.current_device()])
        else:
            dist.barrier()


def all_reduce_sum(values) -> np.ndarray:
    """Element-wise sum over ranks of a float vector, in float64; every rank gets rank 0's result
    bit for bit (a broadcast after the reduction), so decisions taken from it agree."""
    x = np.asarray(values, dtype=np.float64)
    if not current().enabled:
        return x
    t = torch.as_tensor(x, device=comm_device())
    dist.all_reduce(t, op=dist.ReduceOp.SUM)
    dist.broadcast(t, src=0)
    return t.cpu().numpy()


def broadcast(tensor: torch.Tensor, src: int = 0) -> torch.Tensor:
    """``tensor`` of rank ``src`` on every rank (a copy on the tensor's own device)."""
    if not current().enabled:
        return tensor
    t = tensor.detach().to(comm_device()).clone()
    dist.broadcast(t, src=src)
    return t.to(tensor.device)


def all_gather(tensor: torch.Tensor) -> torch.Tensor:
    """``[world, *tensor.shape]``: every rank's ``tensor`` (same shape and dtype on all ranks),
    returned on the CPU. With one process: ``tensor[None]``."""
    if not current().enabled:
        return tensor.detach().cpu()[None]
    t = tensor.detach().to(comm_device()).contiguous()
    out = [torch.empty_like(t) for _ in range(dist.get_world_size())]
    dist.all_gather(out, t)
    return torch.stack([o.cpu() for o in out])


def rank_seed(seed: int, rank: int) -> int:
    """Seed of rank ``rank``'s noise (reparameterisation, dropout): ``seed`` itself on rank 0,
    an independent stream from ``SeedSequence([seed, rank])`` elsewhere."""
    if rank == 0:
        return int(seed)
    return int(np.random.SeedSequence([int(seed), int(rank), 11]).generate_state(1, np.uint64)[0] >> 1)
