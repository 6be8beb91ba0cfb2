"""STARS-Ho: the homogeneous graph encoder (Sec. 3.4, Appendix B.1.3 and B.2).

Node input: a bias-free linear projection of the (zero-padded) node attributes plus a 2-class
type embedding (robot / human), so that zeroed attributes contribute only through the type.
Message passing: :class:`EdgeTransformerConv`, PyG's ``TransformerConv`` with ``edge_dim``
(Shi et al. 2021) computed densely over each complete graph with a masked softmax; the encoded
temporal edge enters keys and values, and there is no edge-type embedding.

Each layer is ``h <- LayerNorm(h + Dropout(conv(h, e)))``. TransformerConv's own
``root_weight`` skip is kept (PyG's default); the outer residual and LayerNorm are our choice
(the paper does not state them) and keep a stack of layers at a stable scale, as in the He core.
"""

from __future__ import annotations

import math

import torch
from torch import nn

from stars.model.common import dense_to_packed, masked_softmax, packed_to_dense, scatter_to_dst


class EdgeTransformerConv(nn.Module):
    """TransformerConv over dense padded complete graphs.

    For destination ``i`` and source ``j`` (the pair (b, i, j)), with ``e_ij`` the encoded edge:

        q_i = W_q h_i + b_q,   k_ij = W_k h_j + b_k + W_e e_ij,   v_ij = W_v h_j + b_v + W_e e_ij
        a_ij = softmax_j(q_i . k_ij / sqrt(C))   over the valid pairs of i
        out_i = sum_j a_ij v_ij  (+ W_r h_i, or the beta gate, as TransformerConv)

    Parameter names match ``torch_geometric.nn.TransformerConv`` so state dicts load either way.

    Shapes: ``x [B, N, in]``, ``edge_attr [E, edge_dim]``, ``pair_index [E, 3]`` ->
    ``out [B, N, heads * out]`` (``concat``) or ``[B, N, out]``, and ``alpha [B, N, N, heads]``.
    """

    def __init__(self, in_channels: int, out_channels: int, heads: int = 1, concat: bool = True,
                 beta: bool = False, dropout: float = 0.0, edge_dim: int | None = None,
                 bias: bool = True, root_weight: bool = True):
        super().__init__()
        self.heads, self.out_channels, self.concat = heads, out_channels, concat
        self.beta = beta and root_weight
        self.root_weight = root_weight
        self.dropout = dropout
        hc = heads * out_channels
        self.lin_key = nn.Linear(in_channels, hc, bias=bias)
        self.lin_query = nn.Linear(in_channels, hc, bias=bias)
        self.lin_value = nn.Linear(in_channels, hc, bias=bias)
        self.lin_edge = nn.Linear(edge_dim, hc, bias=False) if edge_dim is not None else None
        width = hc if concat else out_channels
        self.lin_skip = nn.Linear(in_channels, width, bias=bias)
        self.lin_beta = nn.Linear(3 * width, 1, bias=False) if self.beta else None

    def forward(self, x: torch.Tensor, pair_index: torch.Tensor,
                edge_attr: torch.Tensor | None = None) -> tuple[torch.Tensor, torch.Tensor]:
        bsz, n, _ = x.shape
        h, c = self.heads, self.out_channels
        q = self.lin_query(x).view(bsz, n, h, c)
        k = self.lin_key(x).view(bsz, n, h, c)
        v = self.lin_value(x).view(bsz, n, h, c)
        scores = torch.einsum("bihc,bjhc->bijh", q, k)
        mask = torch.zeros(bsz, n, n, 1, dtype=torch.bool, device=x.device)
        mask[pair_index[:, 0], pair_index[:, 1], pair_index[:, 2]] = True
        if self.lin_edge is not None:
            e = self.lin_edge(edge_attr).view(-1, h, c)
            q_i = q[pair_index[:, 0], pair_index[:, 1]]
            scores = scores + packed_to_dense((q_i * e).sum(-1), pair_index, (bsz, n, n))
        alpha = masked_softmax(scores / math.sqrt(c), mask, dim=2)
        alpha_d = nn.functional.dropout(alpha, p=self.dropout, training=self.training)
        out = torch.einsum("bijh,bjhc->bihc", alpha_d, v)
        if self.lin_edge is not None:
            a_e = dense_to_packed(alpha_d, pair_index).unsqueeze(-1) * e
            out = out + scatter_to_dst(a_e, pair_index, n, bsz)
        out = out.reshape(bsz, n, h * c) if self.concat else out.mean(2)
        if self.root_weight:
            x_r = self.lin_skip(x)
            if self.lin_beta is not None:
                g = torch.sigmoid(self.lin_beta(torch.cat([out, x_r, out - x_r], dim=-1)))
                out = g * x_r + (1 - g) * out
            else:
                out = out + x_r
        return out, alpha


class HoEncoder(nn.Module):
    """Node input projection and the TransformerConv stack.

    ``forward(node_attrs [B,N,d_v], is_robot [B,N], edge_emb [E,d], pair_index [E,3])`` ->
    ``(h [B,N,d], attention: list of [B,N,N] (mean over heads))``.
    """

    def __init__(self, node_attr_dim: int, d_hidden: int, layers: int, heads: int,
                 dropout: float, beta: bool = False, root_weight: bool = True):
        super().__init__()
        self.node_attr_dim = node_attr_dim
        self.node_proj = nn.Linear(max(node_attr_dim, 1), d_hidden, bias=False)
        self.type_emb = nn.Embedding(2, d_hidden)
        self.convs = nn.ModuleList(
            EdgeTransformerConv(d_hidden, d_hidden // heads, heads=heads, concat=True, beta=beta,
                                dropout=dropout, edge_dim=d_hidden, root_weight=root_weight)
            for _ in range(layers)
        )
        self.norms = nn.ModuleList(nn.LayerNorm(d_hidden) for _ in range(layers))
        self.drop = nn.Dropout(dropout)

    def input(self, node_attrs: torch.Tensor, is_robot: torch.Tensor) -> torch.Tensor:
        x = node_attrs
        width = self.node_proj.in_features
        if x.shape[-1] < width:  # datasets with fewer (or no) attributes: zero-padded
            x = torch.cat([x, x.new_zeros(*x.shape[:-1], width - x.shape[-1])], dim=-1)
        elif x.shape[-1] > width:
            raise ValueError(f"node_attrs has {x.shape[-1]} values; the model was built for {width}")
        return self.node_proj(x) + self.type_emb(is_robot.long())

    def forward(self, node_attrs, is_robot, edge_emb, pair_index):
        h = self.input(node_attrs, is_robot)
        attention = []
        for conv, norm in zip(self.convs, self.norms, strict=True):
            out, alpha = conv(h, pair_index, edge_emb)
            h = norm(h + self.drop(out))
            attention.append(alpha.mean(-1))
        return h, attention
