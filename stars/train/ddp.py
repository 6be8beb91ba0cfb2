"""DistributedDataParallel for pretraining: the wrapped objective and loss reductions over ranks.

With one process nothing here does anything (:func:`wrap_ddp` returns ``None``, the reductions
are identities), so a plain run is unchanged to the byte.
"""

from __future__ import annotations


def loss_keys(model) -> list[str]:
    """Every loss term a step of ``model`` may report, in a fixed order (the reduced vector)."""
    return ["total", "node", "edge", "kl"] + [f"edge/{r}" for r in getattr(model, "relation_names", ())]


def reduce_losses(sums: dict, n: int, keys: list[str]) -> tuple[dict, int]:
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
