"""Temporal edge encoder: a Transformer over each valid pair's edge-feature sequence.

The paper's ``Enc_edge`` (Appendix B.1.3): per-step linear embedding of the ``d_e = 8`` channels,
learned positional embeddings, a Transformer encoder whose key-padding mask comes from the edge
mask, and masked mean pooling to ``d_hidden``. It dominates the model's cost, so it runs on the
valid directed pairs only, packed (``[E, T, 8]``, never the padded ``B x N x N``), and trims the
token axis to the last step any pair observes.

``patch = p`` groups ``p`` consecutive steps into one token (``8 p`` input values, valid when one
of its steps is): ``p = 1`` is the paper; ``p > 1`` is a faster variant (attention cost / p^2).
"""

from __future__ import annotations

import torch
from torch import nn


class TemporalEdgeEncoder(nn.Module):
    """``(x [E, T, 8], mask [E, T] bool) -> [E, d_hidden]``.

    Args:
        max_steps: the longest window ``T`` this encoder sees (sizes the positional table).
        d_hidden, layers, heads, ff: Transformer width, depth, heads, feed-forward width.
        patch: steps per token.
        edge_dim: channels per step (8).
    """

    def __init__(self, max_steps: int, d_hidden: int, layers: int, heads: int, ff: int,
                 dropout: float = 0.0, patch: int = 1, edge_dim: int = 8):
        super().__init__()
        self.patch = int(patch)
        self.edge_dim = edge_dim
        self.max_steps = int(max_steps)
        self.max_tokens = -(-self.max_steps // self.patch)
        self.embed = nn.Linear(edge_dim * self.patch, d_hidden)
        self.pos = nn.Parameter(torch.empty(self.max_tokens, d_hidden))
        nn.init.normal_(self.pos, std=0.02)
        layer = nn.TransformerEncoderLayer(
            d_hidden, heads, dim_feedforward=ff, dropout=dropout, activation="gelu", batch_first=True
        )
        self.transformer = nn.TransformerEncoder(layer, layers, enable_nested_tensor=False)

    def tokens(self, x: torch.Tensor, mask: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Group steps into tokens: ``[E, T, 8] -> [E, ceil(T/p), 8p]`` and the token mask."""
        e, t, c = x.shape
        if t > self.max_steps:
            raise ValueError(f"edge sequences have T={t} steps; this encoder was built for {self.max_steps}")
        x = x * mask.unsqueeze(-1).to(x.dtype)  # invalid steps carry no value, even inside a patch
        p = self.patch
        if p > 1:
            pad = (-t) % p
            if pad:
                x = torch.cat([x, x.new_zeros(e, pad, c)], dim=1)
                mask = torch.cat([mask, mask.new_zeros(e, pad)], dim=1)
            x = x.reshape(e, -1, p * c)
            mask = mask.reshape(e, -1, p).any(-1)
        return x, mask

    def forward(self, x: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        tok, tmask = self.tokens(x, mask)
        if tok.shape[0] == 0:
            return tok.new_zeros(0, self.pos.shape[1])
        # Tokens after the last one any sequence observes only cost time: cut them.
        used = torch.nonzero(tmask.any(0))
        length = int(used.max()) + 1 if used.numel() else 1
        tok, tmask = tok[:, :length], tmask[:, :length]
        h = self.embed(tok) + self.pos[:length]
        # A sequence with no valid token would make every attention row empty (NaN): let it
        # attend to its first token and zero its output below.
        empty = ~tmask.any(1)
        attn_mask = tmask.clone()
        attn_mask[:, 0] |= empty
        h = self.transformer(h, src_key_padding_mask=~attn_mask)
        w = tmask.to(h.dtype).unsqueeze(-1)
        return (h * w).sum(1) / w.sum(1).clamp(min=1.0)
