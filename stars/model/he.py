"""STARS-He: the heterogeneous graph encoder with HEAT-style layers (Appendix B.1.4, B.2).

Node types are ``robot``, ``bystander`` and any agent type the configuration keeps apart
(``extra_node_types``, e.g. SEAN's ``follower``). The relation of the pair (b, i, j), which
carries the message j -> i, is ``type(j) -> type(i)``; with robot and bystander that gives
robot->bystander, bystander->robot and bystander->bystander (and robot->robot where a window
has two robots), each with a learned edge-type embedding ``t_ij``.

Input projections are per dataset and agent type: a type whose dataset carries attributes
(SEAN-T's robot: 592 values) goes through an MLP of them; any other node gets an 8-d learned
type embedding concatenated with the 8-d mean of its incident robot->X edge features (each
edge's masked time mean, averaged over the node's robot->X edges), then an MLP.
"""

from __future__ import annotations

import torch
from torch import nn

from stars.model.common import MLP, dense_to_packed, masked_softmax, packed_to_dense, scatter_to_dst

ROBOT, BYSTANDER = "robot", "bystander"


class HeatLayer(nn.Module):
    """One HEAT-style layer, exactly Appendix B.2:

        u_ij = [h_j || h_i || e_ij || t_ij]
        s_ij = f_attn(u_ij),  m_ij = f_msg(u_ij)
        a_ij = softmax over the incoming edges j of destination i of s_ij
        h_i <- LN(h_i + f_upd([h_i || sum_j a_ij m_ij]))
        e_ij <- LN_edge(e_ij + m_ij)

    ``f_attn``, ``f_msg``, ``f_upd`` are two-layer MLPs (their depth is not stated in the paper).
    Shapes: ``h [B,N,d]``, ``e [E,d]``, ``t [E,d_t]``, ``pair_index [E,3]`` ->
    ``h [B,N,d]``, ``e [E,d]``, ``alpha [B,N(dst),N(src)]``.
    """

    def __init__(self, d_hidden: int, d_edge_type: int, mlp_hidden: int, dropout: float = 0.0):
        super().__init__()
        d_u = 3 * d_hidden + d_edge_type
        self.f_attn = MLP(d_u, mlp_hidden, 1, dropout)
        self.f_msg = MLP(d_u, mlp_hidden, d_hidden, dropout)
        self.f_upd = MLP(2 * d_hidden, mlp_hidden, d_hidden, dropout)
        self.norm = nn.LayerNorm(d_hidden)
        self.edge_norm = nn.LayerNorm(d_hidden)

    def forward(self, h, e, t, pair_index):
        bsz, n, _ = h.shape
        b, i, j = pair_index.unbind(-1)
        u = torch.cat([h[b, j], h[b, i], e, t], dim=-1)
        s = self.f_attn(u).squeeze(-1)
        m = self.f_msg(u)
        valid = torch.zeros(bsz, n, n, dtype=torch.bool, device=h.device)
        valid[b, i, j] = True
        alpha = masked_softmax(packed_to_dense(s, pair_index, (bsz, n, n)), valid, dim=2)
        a = dense_to_packed(alpha, pair_index)
        m_bar = scatter_to_dst(a.unsqueeze(-1) * m, pair_index, n, bsz)
        h = self.norm(h + self.f_upd(torch.cat([h, m_bar], dim=-1)))
        e = self.edge_norm(e + m)
        return h, e, alpha


class EmbeddedNode(nn.Module):
    """Attribute-less node input: ``MLP([type embedding (d_type) || pooled edge (8)])``."""

    def __init__(self, d_type: int, edge_dim: int, mlp_hidden: int, d_hidden: int, dropout: float):
        super().__init__()
        self.type_emb = nn.Parameter(torch.empty(d_type))
        nn.init.normal_(self.type_emb, std=1.0)
        self.mlp = MLP(d_type + edge_dim, mlp_hidden, d_hidden, dropout)

    def forward(self, pooled: torch.Tensor) -> torch.Tensor:
        emb = self.type_emb.to(pooled.dtype).expand(*pooled.shape[:-1], -1)
        return self.mlp(torch.cat([emb, pooled], dim=-1))


class HeEncoder(nn.Module):
    """Per-dataset input projections, shared edge-type embedding and HEAT core.

    ``datasets``: list of ``DatasetSpec`` (name, agent_types, has_attributes, node_attr_dim).
    ``forward(dataset, tau [B,N], node_attrs [B,N,d_v], node_mask [B,N], edge_emb [E,d],
    edge_seq [E,T,8], edge_seq_mask [E,T], pair_index [E,3])`` ->
    ``(h [B,N,d], node_type [B,N], relation [E], attention: list of [B,N,N], e [E,d])``, ``e``
    the edge states after the last layer.
    """

    def __init__(self, datasets, d_hidden: int, layers: int, d_type: int, d_edge_type: int,
                 mlp_hidden: int, dropout: float, extra_node_types: tuple[str, ...] = (),
                 edge_dim: int = 8):
        super().__init__()
        self.node_types = (ROBOT, BYSTANDER, *[t for t in extra_node_types if t not in (ROBOT, BYSTANDER)])
        k = len(self.node_types)
        self.inputs = nn.ModuleDict()
        self._type_maps: dict[str, list[int]] = {}
        for ds in datasets:
            codes = []
            for agent_type in ds.agent_types:
                codes.append(self.node_types.index(agent_type) if agent_type in self.node_types
                             else self.node_types.index(BYSTANDER))
                key = self.key(ds.name, agent_type)
                if ds.has_attributes.get(agent_type, False):
                    self.inputs[key] = MLP(ds.node_attr_dim, mlp_hidden, d_hidden, dropout)
                else:
                    self.inputs[key] = EmbeddedNode(d_type, edge_dim, mlp_hidden, d_hidden, dropout)
            self._type_maps[ds.name] = codes
        self._agent_types = {ds.name: tuple(ds.agent_types) for ds in datasets}
        self.edge_type_emb = nn.Embedding(k * k, d_edge_type)
        self.layers = nn.ModuleList(HeatLayer(d_hidden, d_edge_type, mlp_hidden, dropout)
                                    for _ in range(layers))

    @staticmethod
    def key(dataset: str, agent_type: str) -> str:
        return f"{dataset}/{agent_type}".replace(".", "_")

    def node_type(self, dataset: str, tau: torch.Tensor) -> torch.Tensor:
        """He node type of every node, ``[B, N] long`` (padding maps through code 0, unused)."""
        return torch.tensor(self._type_maps[dataset], device=tau.device)[tau]

    def pooled_robot_edges(self, node_type, edge_seq, edge_seq_mask, pair_index):
        """``[B, N, 8]``: mean over a node's incident robot->X pairs of each pair's time mean."""
        w = edge_seq_mask.to(edge_seq.dtype).unsqueeze(-1)
        time_mean = (edge_seq * w).sum(1) / w.sum(1).clamp(min=1.0)
        b, i, j = pair_index.unbind(-1)
        sel = ((node_type[b, j] == 0) & (node_type[b, i] != 0)).to(edge_seq.dtype)
        bsz, n = node_type.shape
        acc = edge_seq.new_zeros(bsz * n, edge_seq.shape[-1])
        cnt = edge_seq.new_zeros(bsz * n)
        for end in (i, j):  # a bystander is the pair's destination, the robot its source
            acc.index_add_(0, b * n + end, time_mean * sel.unsqueeze(-1))
            cnt.index_add_(0, b * n + end, sel)
        return (acc / cnt.clamp(min=1.0).unsqueeze(-1)).view(bsz, n, -1)

    def input(self, dataset, tau, node_attrs, node_type, edge_seq, edge_seq_mask, pair_index):
        pooled = self.pooled_robot_edges(node_type, edge_seq, edge_seq_mask, pair_index)
        h = None
        # A loop over the dataset's few agent types, not over nodes.
        for code, agent_type in enumerate(self._agent_types[dataset]):
            proj = self.inputs[self.key(dataset, agent_type)]
            out = proj(pooled) if isinstance(proj, EmbeddedNode) else proj(node_attrs)
            sel = (tau == code).unsqueeze(-1)
            h = torch.where(sel, out, 0.0 if h is None else h)
        return h

    def forward(self, dataset, tau, node_attrs, node_mask, edge_emb, edge_seq, edge_seq_mask, pair_index):
        if dataset not in self._type_maps:
            raise ValueError(f"dataset {dataset!r} is not one this model was built for: {sorted(self._type_maps)}")
        node_type = self.node_type(dataset, tau)
        h = self.input(dataset, tau, node_attrs, node_type, edge_seq, edge_seq_mask, pair_index)
        h = h * node_mask.unsqueeze(-1).to(h.dtype)
        k = len(self.node_types)
        b, i, j = pair_index.unbind(-1)
        relation = node_type[b, j] * k + node_type[b, i]
        t = self.edge_type_emb(relation)
        e = edge_emb
        attention = []
        for layer in self.layers:
            h, e, alpha = layer(h, e, t, pair_index)
            attention.append(alpha)
        return h, node_type, relation, attention, e
