"""Where training runs and in which precision: device choice, moving batches, autocast."""

from __future__ import annotations

import contextlib
from types import SimpleNamespace

from stars.errors import UserError


def resolve_device(device="auto"):
    """``torch.device`` of ``"auto"`` (CUDA when available), ``"cpu"``, ``"cuda"``, ``"cuda:K"``;
    a device this machine lacks is a UserError (so it is refused before anything is written)."""
    import torch

    if isinstance(device, torch.device):
        dev = device
    elif device == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    else:
        try:
            dev = torch.device(device)
        except (RuntimeError, TypeError):
            raise UserError(f"--device {device}: not a device (use auto, cpu, cuda or cuda:K)") from None
    if dev.type == "cuda":
        if not torch.cuda.is_available():
            raise UserError(f"--device {device}: no CUDA device available")
        if dev.index is not None and dev.index >= torch.cuda.device_count():
            raise UserError(f"--device {device}: only {torch.cuda.device_count()} CUDA device(s)")
    elif dev.type != "cpu":
        raise UserError(f"--device {device}: only cpu and cuda devices are supported")
    return dev


def to_device(batch, device):
    """The batch (a :class:`stars.batch.Batch` or a test namespace) with its tensors on ``device``."""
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


def autocast(device, config):
    """float16 autocast on CUDA with ``config.amp``, bfloat16 on CPU with ``config.cpu_bf16``."""
    import torch

    if device.type == "cuda" and config.amp:
        return torch.autocast("cuda", dtype=torch.float16)
    if device.type == "cpu" and config.cpu_bf16:
        return torch.autocast("cpu", dtype=torch.bfloat16)
    return contextlib.nullcontext()
