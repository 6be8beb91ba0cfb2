"""Small building blocks shared by the STARS encoders: MLPs, masked softmax, packed-pair helpers.

Pairs are *packed*: ``pair_index [E, 3]`` lists (b, i, j) of directed pairs valid at one step at
least (i != j). In message passing ``j`` is the source and ``i`` the destination, so every
softmax normalises over the source axis ``j`` of a destination ``i``.
"""

from __future__ import annotations

import torch
from torch import nn


class MLP(nn.Sequential):
    """``Linear -> GELU -> Dropout -> Linear``: ``[..., d_in] -> [..., d_out]``."""

    def __init__(self, d_in: int, d_hidden: int, d_out: int, dropout: float = 0.0):
        super().__init__(
            nn.Linear(d_in, d_hidden), nn.GELU(), nn.Dropout(dropout), nn.Linear(d_hidden, d_out)
        )


def masked_softmax(scores: torch.Tensor, mask: torch.Tensor, dim: int = -1) -> torch.Tensor:
    """Softmax of ``scores`` over ``dim`` restricted to ``mask``; all-masked slices give zeros.

    No NaN appears in the output or the gradient, even for rows without any valid entry
    (a destination without incoming edges, a padded node).
    """
    s = scores.masked_fill(~mask, float("-inf"))
    s = s.masked_fill(~mask.any(dim=dim, keepdim=True), 0.0)
    return torch.softmax(s, dim=dim) * mask


def dense_to_packed(dense: torch.Tensor, pair_index: torch.Tensor) -> torch.Tensor:
    """``[B, N, N, ...] -> [E, ...]`` at the pairs (b, i, j)."""
    b, i, j = pair_index.unbind(-1)
    return dense[b, i, j]


def packed_to_dense(packed: torch.Tensor, pair_index: torch.Tensor, shape: tuple[int, int, int],
                    fill: float = 0.0) -> torch.Tensor:
    """``[E, ...] -> [B, N, N, ...]`` with ``fill`` where there is no pair."""
    b, i, j = pair_index.unbind(-1)
    out = packed.new_full((*shape, *packed.shape[1:]), fill)
    out[b, i, j] = packed
    return out


def scatter_to_dst(values: torch.Tensor, pair_index: torch.Tensor, num_nodes: int,
                   batch_size: int) -> torch.Tensor:
    """Sum ``values [E, ...]`` into their destinations: ``[B, N, ...]``."""
    b, i, _ = pair_index.unbind(-1)
    flat = values.new_zeros((batch_size * num_nodes, *values.shape[1:]))
    flat.index_add_(0, b * num_nodes + i, values)
    return flat.view(batch_size, num_nodes, *values.shape[1:])


def pair_validity(pair_index: torch.Tensor, shape: tuple[int, int, int]) -> torch.Tensor:
    """``[B, N, N] bool``: True at the packed pairs."""
    out = torch.zeros(shape, dtype=torch.bool, device=pair_index.device)
    b, i, j = pair_index.unbind(-1)
    out[b, i, j] = True
    return out


def relation_index(node_type: torch.Tensor, pair_index: torch.Tensor, num_types: int) -> torch.Tensor:
    """Relation type of every pair, ``src_type * num_types + dst_type``: ``[E] long``.

    The pair (b, i, j) carries the message j -> i, so its relation is ``type(j) -> type(i)``.
    """
    b, i, j = pair_index.unbind(-1)
    return node_type[b, j] * num_types + node_type[b, i]


def relation_names(type_names: tuple[str, ...]) -> list[str]:
    """Names ``"src->dst"`` in :func:`relation_index` order."""
    return [f"{s}->{d}" for s in type_names for d in type_names]


class FastDropout(nn.Module):
    """Dropout whose CPU masks come from numpy's PCG64 rather than ``torch.bernoulli_``.

    Same distribution (each element kept with probability ``1 - p``, to 1/65536; kept values
    scaled by ``1 / (1 - p_eff)``), another random stream: several times faster on CPU, where
    torch draws masks one element at a time. Each call seeds its generator with one draw from
    torch's global generator, so ``torch.manual_seed`` and saved RNG states still fix the masks.
    On other devices it is ``nn.functional.dropout``.
    """

    def __init__(self, p: float = 0.5):
        super().__init__()
        self.p = float(p)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if not self.training or self.p <= 0.0:
            return x
        if x.device.type != "cpu":
            return nn.functional.dropout(x, self.p, True)
        import numpy as np

        seed = int(torch.randint(0, 2**62, (1,)).item())
        bits = np.random.Generator(np.random.PCG64(seed)).integers(0, 65536, size=x.shape, dtype=np.uint16)
        thr = round(self.p * 65536)
        keep = torch.from_numpy(bits.view(np.int16)) >= thr - 32768  # int16: torch has no uint16 compare
        # one float mask holding the scale: a multiply is cheaper than torch.where on CPU
        return x * keep.to(x.dtype).mul_(65536.0 / (65536 - thr))

    def extra_repr(self) -> str:
        return f"p={self.p}"


def use_fast_dropout(module: nn.Module) -> int:
    """Replace every ``nn.Dropout`` inside ``module`` by a :class:`FastDropout` of the same ``p``;
    returns how many were replaced. (Attention-weight dropout inside ``nn.MultiheadAttention``
    is not a module: the edge encoder handles it, see ``TemporalEdgeEncoder``.)"""
    count = 0
    for parent in module.modules():
        for name, child in list(parent.named_children()):
            if type(child) is nn.Dropout:
                setattr(parent, name, FastDropout(child.p))
                count += 1
    return count
