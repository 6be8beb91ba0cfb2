"""Temporal edge encoder: a Transformer over each valid pair's edge-feature sequence.

The paper's ``Enc_edge`` (Appendix B.1.3): per-step linear embedding of the ``d_e = 8`` channels,
learned positional embeddings, a Transformer encoder whose key-padding mask comes from the edge
mask, and masked mean pooling to ``d_hidden``. It dominates the model's cost, so it runs on the
valid directed pairs only, packed (``[E, T, 8]``, never the padded ``B x N x N``), and runs
pairs in a few buckets of similar observed span, each trimmed to the tokens its pairs observe.

``checkpoint=True`` keeps only each layer's input for backward and recomputes the layer there
(``torch.utils.checkpoint``, dropout masks replayed from the saved RNG state): identical
outputs and gradients, about a third more edge-encoder compute, several times less memory.

``patch = p`` groups ``p`` consecutive steps into one token (``8 p`` input values, valid when one
of its steps is): ``p = 1`` is the paper; ``p > 1`` is a faster variant (attention cost / p^2).

``pack=True`` moves each pair's valid tokens to the front (each keeps its own positional
embedding) and buckets pairs by their number of valid tokens, so only the tokens of unobserved
steps inside a pair's span are skipped too: exact (a masked token is never a key and never
pooled), tested equal to one unbucketed pass.

``fast_dropout=True`` runs each layer by hand (:func:`encoder_layer`, the same maths and
parameters as ``nn.TransformerEncoderLayer``) so that every dropout, attention weights
included, is a :class:`stars.model.common.FastDropout`: same distribution, another random
stream, cheaper on CPU. ``compile=True`` compiles the per-bucket encoder with ``torch.compile``
(dynamic shapes).
"""

from __future__ import annotations

import math

import torch
from torch import nn
from torch.utils.checkpoint import checkpoint as recompute

from stars.model.common import FastDropout, use_fast_dropout

_COMPILED = None


def _compiled_encode():
    """``TemporalEdgeEncoder._encode`` under ``torch.compile`` (built once, on first use)."""
    global _COMPILED
    if _COMPILED is None:
        _COMPILED = torch.compile(TemporalEdgeEncoder._encode, dynamic=True)
    return _COMPILED


def encoder_layer(layer: nn.TransformerEncoderLayer, h: torch.Tensor, pad: torch.Tensor,
                  attn_drop: nn.Module) -> torch.Tensor:
    """``layer`` (post-norm, as built here) applied by hand: ``h [E, L, d]``, ``pad [E, L]``
    True at keys to ignore. Equals ``layer(h, src_key_padding_mask=pad)`` with the dropout on
    attention weights done by ``attn_drop`` (tested equal without dropout).

    Head by head, with each head's slice of the projections: every product then reads
    contiguous ``[E, L, d/H]`` operands (a transposed last pair of axes is free), where
    splitting one ``[E, L, 3d]`` projection into heads costs a copy per operand.
    """
    sa = layer.self_attn
    d = h.shape[-1]
    heads = sa.num_heads
    dh = d // heads
    w, b = sa.in_proj_weight, sa.in_proj_bias
    keys_off = pad[:, None, :]
    o = None
    for k in range(heads):
        rows = [slice(j * d + k * dh, j * d + (k + 1) * dh) for j in range(3)]
        q, key, v = (nn.functional.linear(h, w[r], b[r]) for r in rows)
        scores = (q @ key.transpose(-1, -2)) * (1.0 / math.sqrt(dh))
        att = attn_drop(torch.softmax(scores.masked_fill(keys_off, float("-inf")), dim=-1))
        part = nn.functional.linear(att @ v, sa.out_proj.weight[:, k * dh:(k + 1) * dh])
        o = part if o is None else o + part
    h = layer.norm1(h + layer.dropout1(o + sa.out_proj.bias))
    return layer.norm2(h + layer.dropout2(layer.linear2(layer.dropout(layer.activation(layer.linear1(h))))))


class TemporalEdgeEncoder(nn.Module):
    """``(x [E, T, 8], mask [E, T] bool) -> [E, d_hidden]``.

    Args:
        max_steps: the longest window ``T`` this encoder sees (sizes the positional table).
        d_hidden, layers, heads, ff: Transformer width, depth, heads, feed-forward width.
        patch: steps per token.
        edge_dim: channels per step (8).
        buckets: groups of similar observed span, each cut to its own tokens (1 = one group).
        checkpoint: recompute each layer in backward rather than store its activations.
        pack: bucket by valid-token count, each pair's valid tokens moved to the front (exact).
        fast_dropout: layers by hand, every dropout a ``FastDropout`` (same distribution).
        compile: ``torch.compile`` the per-bucket encoder.
    """

    def __init__(self, max_steps: int, d_hidden: int, layers: int, heads: int, ff: int,
                 dropout: float = 0.0, patch: int = 1, edge_dim: int = 8, buckets: int = 4,
                 checkpoint: bool = False, pack: bool = False, fast_dropout: bool = False,
                 compile: bool = False):
        super().__init__()
        self.checkpoint = bool(checkpoint)
        self.pack = bool(pack)
        self.manual = bool(fast_dropout)
        self.compile = bool(compile)
        self.attn_drop = FastDropout(dropout) if fast_dropout else None
        self.patch = int(patch)
        self.buckets = int(buckets)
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
        if fast_dropout:
            use_fast_dropout(self.transformer)

    def _run(self, *args) -> torch.Tensor:
        return (_compiled_encode() if self.compile else TemporalEdgeEncoder._encode)(self, *args)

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
        e, length = tmask.shape
        out = tok.new_zeros(e, self.pos.shape[1])
        if e == 0:
            return out
        any_valid = tmask.any(1)
        if self.pack:
            return self._forward_packed(tok, tmask, any_valid, out)
        ar = torch.arange(length, device=tmask.device)
        first = torch.where(tmask, ar, length).amin(1).clamp(max=length - 1)
        first = torch.where(any_valid, first, 0)  # an empty sequence: token 0 only
        last = torch.where(tmask, ar, -1).amax(1).clamp(min=0)
        # Sequences sorted by their observed span go through in `buckets` groups, each cut to
        # the tokens its members observe: a masked token changes nothing (it is never a key
        # and never pooled), so this is exact, and it skips the steps before agents appear
        # and after they leave.
        order = torch.argsort(last * length + first, stable=True)
        groups = torch.tensor_split(order, min(self.buckets, e)) if self.buckets > 1 else (order,)
        for idx in groups:
            if idx.numel() == 0:
                continue
            s, t = int(first[idx].min()), int(last[idx].max()) + 1
            out[idx] = self._run(tok[idx, s:t], tmask[idx, s:t], any_valid[idx], self.pos[s:t]).to(out.dtype)
        return out

    def _forward_packed(self, tok, tmask, any_valid, out):
        """Valid tokens first (stable: in time order), pairs bucketed by their count."""
        count = tmask.sum(1)
        front = torch.argsort((~tmask).to(torch.int8), dim=1, stable=True)  # valid positions first
        order = torch.argsort(count, stable=True)
        groups = torch.tensor_split(order, min(self.buckets, len(order))) if self.buckets > 1 else (order,)
        for idx in groups:
            if idx.numel() == 0:
                continue
            width = max(int(count[idx].max()), 1)  # an empty sequence keeps one (masked) token
            at = front[idx, :width]
            keep = torch.arange(width, device=tok.device) < count[idx, None]
            toks = torch.gather(tok[idx], 1, at[..., None].expand(-1, -1, tok.shape[-1]))
            pos = nn.functional.embedding(at, self.pos)  # a cheaper backward than self.pos[at]
            out[idx] = self._run(toks, keep, any_valid[idx], pos).to(out.dtype)
        return out

    def _encode(self, tok, tmask, any_valid, pos) -> torch.Tensor:
        """``tok [n, L, 8p]``, ``tmask [n, L]``, ``any_valid [n]``, ``pos [L, d]`` or ``[n, L, d]``."""
        h = self.embed(tok) + pos
        # A sequence with no valid token would make every attention row empty (NaN): let it
        # attend to its first token and zero its output.
        attn_mask = tmask.clone()
        attn_mask[:, 0] |= ~any_valid
        pad = ~attn_mask
        if self.manual:
            for layer in self.transformer.layers:
                step = lambda h, layer=layer: encoder_layer(layer, h, pad, self.attn_drop)  # noqa: E731
                if self.checkpoint and self.training and torch.is_grad_enabled():
                    h = recompute(step, h, use_reentrant=False)
                else:
                    h = step(h)
        elif self.checkpoint and self.training and torch.is_grad_enabled():
            for layer in self.transformer.layers:
                h = recompute(layer, h, None, pad, use_reentrant=False)
        else:
            h = self.transformer(h, src_key_padding_mask=pad)
        w = tmask.to(h.dtype).unsqueeze(-1)
        return (h * w).sum(1) / w.sum(1).clamp(min=1.0)
