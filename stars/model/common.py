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
