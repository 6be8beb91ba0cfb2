"""The STARS graph VAE: edge encoder -> Ho / He core -> latent heads -> decoders, and Eq. 5.

``StarsVAE(config, datasets)`` builds, per Table 9 of the paper:

| component              | Ho                       | He                              |
|------------------------|--------------------------|---------------------------------|
| node input projection  | shared (bias-free + type)| per dataset and agent type      |
| temporal edge encoder  | shared (``num_steps``)   | per dataset (native ``T_k``)    |
| message passing        | shared TransformerConv   | shared HEAT layers              |
| edge-type embedding    | none                     | shared                          |
| latent heads           | shared                   | shared                          |
| edge decoder           | shared                   | per dataset                     |
| node decoder           | datasets with attributes | per dataset with attributes     |

``forward(batch, generator=None)`` takes a ``stars.batch.Batch`` (or any object with its fields)
and returns a dict; :meth:`StarsVAE.loss` turns it into Eq. 5.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import nn

from stars.config import StarsConfig
from stars.model.common import (
    MLP,
    dense_to_packed,
    packed_to_dense,
    pair_validity,
    relation_names,
    use_fast_dropout,
)
from stars.model.edge_encoder import TemporalEdgeEncoder
from stars.model.he import HeEncoder
from stars.model.ho import HoEncoder

SHARED = "shared"


@dataclass(frozen=True)
class DatasetSpec:
    """What the model needs to know about one training dataset."""

    name: str
    """Dataset name (``DatasetInfo.name``); batches name their dataset."""
    agent_types: tuple[str, ...]
    """Agent-type vocabulary (``tau`` codes index it)."""
    has_attributes: dict
    """Per agent type: does it carry node attributes."""
    node_attr_dim: int
    """``d_v`` of the dataset."""
    num_steps: int
    """Native window length ``T_k`` (He) or the common window (Ho)."""

    @classmethod
    def from_info(cls, info, num_steps: int) -> DatasetSpec:
        return cls(info.name, tuple(info.agent_types), dict(info.has_attributes),
                   int(info.node_attr_dim), int(num_steps))

    def to_dict(self) -> dict:
        return {"name": self.name, "agent_types": list(self.agent_types),
                "has_attributes": dict(self.has_attributes), "node_attr_dim": self.node_attr_dim,
                "num_steps": self.num_steps}

    @classmethod
    def from_dict(cls, d: dict) -> DatasetSpec:
        return cls(d["name"], tuple(d["agent_types"]), dict(d["has_attributes"]),
                   int(d["node_attr_dim"]), int(d["num_steps"]))

    @property
    def any_attributes(self) -> bool:
        return any(self.has_attributes.get(t, False) for t in self.agent_types)


def beta_at(epoch: int, config: StarsConfig) -> float:
    """KL weight of (0-based) ``epoch``: linear from beta_max / K at epoch 0 to beta_max at K - 1."""
    k = max(int(config.kl_warmup_epochs), 0)
    if k == 0:
        return float(config.beta_max)
    return float(config.beta_max) * min(1.0, (epoch + 1) / k)


class StarsVAE(nn.Module):
    """The graph VAE. ``datasets``: list of :class:`DatasetSpec` it is trained on."""

    def __init__(self, config: StarsConfig, datasets: list[DatasetSpec]):
        super().__init__()
        if not datasets:
            raise ValueError("StarsVAE needs at least one dataset")
        self.config = config
        self.datasets = {d.name: d for d in datasets}
        c = config
        self.variant = c.variant
        self.packed = True
        edge_enc = lambda t: TemporalEdgeEncoder(  # noqa: E731
            t, c.d_hidden, c.edge_layers, c.edge_heads, c.edge_ff, c.dropout, c.patch,
            buckets=c.edge_buckets, checkpoint=c.edge_checkpoint, pack=c.edge_pack,
            fast_dropout=c.fast_dropout, compile=c.edge_compile)
        if c.variant == "ho":
            self.num_steps = {d.name: c.num_steps for d in datasets}
            self.node_attr_dim = max(d.node_attr_dim for d in datasets)
            self.node_types = ("robot", "bystander")
            self.edge_encoders = nn.ModuleDict({SHARED: edge_enc(c.num_steps)})
            self.core = HoEncoder(self.node_attr_dim, c.d_hidden, c.mp_layers, c.mp_heads,
                                  c.dropout, c.mp_beta, c.mp_root_weight)
            self.edge_decoders = nn.ModuleDict(
                {SHARED: MLP(2 * c.d_latent, c.mlp_hidden, c.num_steps * 8, c.dropout)})
            attr = [d for d in datasets if d.any_attributes]
            self.node_decoders = nn.ModuleDict(
                {SHARED: MLP(c.d_latent, c.mlp_hidden, self.node_attr_dim, c.dropout)} if attr else {})
        else:
            self.num_steps = {d.name: d.num_steps for d in datasets}
            self.core = HeEncoder(datasets, c.d_hidden, c.mp_layers, c.d_type, c.d_edge_type,
                                  c.mlp_hidden, c.dropout, c.extra_node_types)
            self.node_types = self.core.node_types
            self.edge_encoders = nn.ModuleDict({self._key(d.name): edge_enc(d.num_steps) for d in datasets})
            self.edge_decoders = nn.ModuleDict({
                self._key(d.name): MLP(2 * c.d_latent + c.d_edge_type, c.mlp_hidden, d.num_steps * 8, c.dropout)
                for d in datasets})
            self.node_decoders = nn.ModuleDict({
                self._key(d.name): MLP(c.d_latent, c.mlp_hidden, d.node_attr_dim, c.dropout)
                for d in datasets if d.any_attributes})
        # Node-attribute standardisation (fitted on the training nodes that carry attributes,
        # by the trainer): buffers, so that a checkpoint is self-contained.
        for key, width in self._attr_keys().items():
            self.register_buffer(f"attr_mean__{key}", torch.zeros(width))
            self.register_buffer(f"attr_std__{key}", torch.ones(width))
        self.relation_names = relation_names(self.node_types)
        self.mu_head = nn.Linear(c.d_hidden, c.d_latent)
        self.logvar_head = nn.Linear(c.d_hidden, c.d_latent)
        if c.fast_dropout:
            use_fast_dropout(self)

    @staticmethod
    def _key(name: str) -> str:
        return name.replace(".", "_")

    def _attr_keys(self) -> dict[str, int]:
        """Node-attribute scaler slots: ``{key: d_v}`` (Ho: one shared; He: per dataset)."""
        if self.variant == "ho":
            return {SHARED: self.node_attr_dim} if self.node_decoders else {}
        return {self._key(d.name): d.node_attr_dim for d in self.datasets.values() if d.any_attributes}

    def attr_key(self, dataset: str | None) -> str | None:
        key = SHARED if self.variant == "ho" else self._key(dataset or "")
        return key if key in self._attr_keys() else None

    def set_attr_scaler(self, dataset: str | None, mean, std):
        """Set the node-attribute standardisation of ``dataset`` (Ho: ``None``, shared)."""
        key = self.attr_key(dataset)
        mean = torch.as_tensor(mean, dtype=torch.float32)
        std = torch.as_tensor(std, dtype=torch.float32)
        std = torch.where(std > 1e-6, std, torch.ones_like(std))
        getattr(self, f"attr_mean__{key}").copy_(mean)
        getattr(self, f"attr_std__{key}").copy_(std)

    def scaled_attrs(self, batch, dataset: str | None) -> torch.Tensor:
        """``[B,N,d_v]``: standardised attributes on nodes that have them, zero elsewhere."""
        x = batch.node_attrs
        key = self.attr_key(dataset)
        if key is None:
            return x
        mean, std = getattr(self, f"attr_mean__{key}"), getattr(self, f"attr_std__{key}")
        if x.shape[-1] < mean.shape[0]:
            x = torch.cat([x, x.new_zeros(*x.shape[:-1], mean.shape[0] - x.shape[-1])], dim=-1)
        has = batch.has_attrs.bool().unsqueeze(-1)
        return torch.where(has, (x - mean) / std, torch.zeros_like(x))

    def batch_dataset(self, batch) -> str | None:
        """The one dataset of a batch (He requires one); ``None`` for a mixed Ho batch."""
        name = getattr(batch, "dataset", None)
        if isinstance(name, str):
            return name
        if self.variant == "he":
            raise ValueError("STARS-He batches must hold windows of one dataset (batch.dataset)")
        return None

    def encode_edges(self, batch):
        """Pairs, their edge sequences and encoding: ``(pairs [E,3], x [E,T,8], mask [E,T], e0 [E,d], dataset)``.

        With ``self.packed`` (the default) only the valid pairs ``batch.pair_index`` are encoded.
        ``packed = False`` is the straightforward reference path the benchmark compares with:
        the edge Transformer runs over all ``B x N x N`` padded sequences and message passing
        uses all ``N (N - 1)`` ordered pairs of every padded graph.
        """
        ds = self.batch_dataset(batch)
        if self.variant == "ho":
            if batch.edge_feats.shape[3] != self.config.num_steps:
                raise ValueError(f"STARS-Ho expects windows of {self.config.num_steps} steps, "
                                 f"got {batch.edge_feats.shape[3]}")
            enc = self.edge_encoders[SHARED]
        else:
            if ds not in self.datasets:
                raise ValueError(f"dataset {ds!r} is not one this model was built for: {sorted(self.datasets)}")
            enc = self.edge_encoders[self._key(ds)]
        if getattr(self, "packed", True):
            p = batch.pair_index
            x = dense_to_packed(batch.edge_feats, p)
            m = dense_to_packed(batch.edge_mask, p)
            return p, x, m, enc(x, m), ds
        bsz, n, _, t, c = batch.edge_feats.shape
        e_all = enc(batch.edge_feats.reshape(-1, t, c), batch.edge_mask.reshape(-1, t)).view(bsz, n, n, -1)
        off = ~torch.eye(n, dtype=torch.bool, device=e_all.device)
        p = torch.nonzero(off.expand(bsz, n, n))
        return p, dense_to_packed(batch.edge_feats, p), dense_to_packed(batch.edge_mask, p), \
            dense_to_packed(e_all, p), ds

    def forward(self, batch, generator: torch.Generator | None = None) -> dict:
        """Encode, sample (training) or take ``mu`` (eval), decode.

        Returns ``mu, logvar, z [B,N,d_z]``, ``h [B,N,d]``, ``pair_index [E,3]`` (the pairs
        of the edge outputs), ``edge_embedding [E,d]`` (encoder
        output before message passing), ``edge_state [E,d]`` (He: after the last HEAT layer;
        Ho: ``edge_embedding``, which Ho never updates), ``edge_seq, edge_seq_mask [E,T,(8)]``, ``edge_recon
        [E,T,8]``, ``node_recon [B,N,d_v]`` or ``None``, ``relation [E]``, ``node_type [B,N]``,
        ``attention``: per layer ``[B, N(dst), N(src)]`` (mean over heads), ``dataset``.
        """
        p, x, m, e0, ds = self.encode_edges(batch)
        attrs = self.scaled_attrs(batch, ds)
        if self.variant == "ho":
            h, attention = self.core(attrs, batch.is_robot, e0, p)
            node_type = (~batch.is_robot.bool()).long()
            b, i, j = p.unbind(-1)
            relation = node_type[b, j] * 2 + node_type[b, i]
            edge_state = e0  # Ho never updates edges
        else:
            h, node_type, relation, attention, edge_state = self.core(
                ds, batch.tau, attrs, batch.node_mask, e0, x, m, p)
        mu, logvar = self.mu_head(h), self.logvar_head(h)
        if self.training:
            eps = torch.randn(mu.shape, generator=generator, device=mu.device, dtype=mu.dtype)
            z = mu + torch.exp(0.5 * logvar) * eps
        else:
            z = mu
        edge_recon, node_recon = self.decode(z, p, relation, ds, x.shape[1])
        return dict(mu=mu, logvar=logvar, z=z, h=h, pair_index=p, edge_embedding=e0, edge_state=edge_state,
                    edge_seq=x, edge_seq_mask=m,
                    edge_recon=edge_recon, node_recon=node_recon, node_target=attrs, relation=relation,
                    node_type=node_type, attention=attention, dataset=ds)

    def decode(self, z: torch.Tensor, pair_index: torch.Tensor, relation: torch.Tensor,
               dataset: str | None, num_steps: int) -> tuple[torch.Tensor, torch.Tensor | None]:
        """Decoders from latents ``z [B,N,d_z]``: ``edge_recon [E, num_steps, 8]`` of the pairs
        ``pair_index [E,3]`` (relations ``[E]``) and ``node_recon [B,N,d_v]`` (``None`` where the
        dataset has no attributes). ``forward`` calls it with the sampled ``z`` (or ``mu``);
        diagnostics call it with other latents (shuffled, zero)."""
        b, i, j = pair_index.unbind(-1)
        if self.variant == "ho":
            dec_in = torch.cat([z[b, i], z[b, j]], dim=-1)
            dec = self.edge_decoders[SHARED]
            ndec = self.node_decoders[SHARED] if SHARED in self.node_decoders else None
        else:
            dec_in = torch.cat([z[b, i], z[b, j], self.core.edge_type_emb(relation)], dim=-1)
            dec = self.edge_decoders[self._key(dataset)]
            ndec = self.node_decoders[self._key(dataset)] if self._key(dataset) in self.node_decoders else None
        edge_recon = dec(dec_in).view(-1, dec[-1].out_features // 8, 8)[:, :num_steps]
        return edge_recon, (ndec(z) if ndec is not None else None)

    @torch.no_grad()
    def edge_states(self, batch, which: str = "readout") -> tuple[torch.Tensor, torch.Tensor]:
        """Per-pair edge states of ``batch`` as dense tensors, in eval mode (no sampling).

        ``which``: ``"encoder"`` the temporal edge encoder's output before message passing;
        ``"updated"`` the edge states after message passing (He only: Ho does not update edges);
        ``"readout"`` (default) what the edge-aware readout reads: He's updated states, Ho's
        encoder embedding.

        Returns ``(states [B, N, N, d_hidden] float32, valid [B, N, N] bool)``: entry
        ``[b, i, j]`` is the pair "j seen from i" (the message j -> i); zero where the pair is
        not valid at any step (``valid`` False), and on the diagonal.
        """
        if which not in ("readout", "encoder", "updated"):
            raise ValueError(f"which must be 'readout', 'encoder' or 'updated', got {which!r}")
        if which == "updated" and self.variant == "ho":
            raise ValueError("STARS-Ho does not update edge states; use which='encoder'")
        was = self.training
        self.eval()
        try:
            out = self(batch)
        finally:
            self.train(was)
        key = "edge_embedding" if which == "encoder" else "edge_state"
        bsz, n = batch.node_mask.shape
        p = out["pair_index"]
        return (packed_to_dense(out[key].float(), p, (bsz, n, n)), pair_validity(p, (bsz, n, n)))

    def loss(self, out: dict, batch, beta: float) -> dict:
        """Eq. 5: ``lambda_v`` node term + sum_rho ``lambda_rho`` edge term_rho + beta KL.

        ``config.objective = "paper"`` (the paper presets) is Eq. 5 as written, per graph:

        - edge term of relation rho: sum over the batch's rho-pairs of the pair's MSE (its
          squared error averaged over its valid steps x 8 channels), divided by ``B``;
        - node term: sum over the nodes that carry attributes of their MSE (averaged over the
          attribute width), divided by ``B``;
        - KL: the full KL of every valid node (summed over latent dimensions), summed over
          nodes, divided by ``B``.

        ``"mean"`` (the small presets) uses masked means instead:

        - edge term of relation rho: squared error summed over the valid steps and 8 channels of
          every rho-pair in the batch, divided by their count;
        - node term: mean over the (standardised) attributes of the nodes that carry them;
        - KL: averaged (``kl_reduction="mean"``) or summed over latent dimensions, then averaged
          over the valid nodes.

        Means keep the weights independent of batch and graph size; sums make beta mean what
        the paper's beta means (docs/model.md, "Objective", gives the effective KL weight).
        Returns tensors: ``total, node, edge, kl`` and ``edge/<src->dst>`` per relation present.
        """
        c = self.config
        paper = c.objective == "paper"
        x, m = out["edge_seq"].float(), out["edge_seq_mask"]
        w = m.to(x.dtype).unsqueeze(-1)
        sq = ((out["edge_recon"].float() - x) ** 2 * w).sum((1, 2))
        cnt = w.sum((1, 2)) * x.shape[-1]
        nrel = len(self.relation_names)
        node_mask = batch.node_mask.bool()
        graphs = float(node_mask.shape[0])
        if paper:  # per pair: its own MSE; per relation: their sum
            num = sq / cnt.clamp(min=1.0)
            den = torch.ones_like(sq)
        else:  # per relation: all squared errors over all valid entries
            num, den = sq, cnt
        rel_num = sq.new_zeros(nrel).index_add_(0, out["relation"], num)
        rel_den = sq.new_zeros(nrel).index_add_(0, out["relation"], den)
        result: dict = {}
        edge = sq.new_zeros(())
        for r, name in enumerate(self.relation_names):
            if float(rel_den[r]) > 0:  # host sync per relation (a handful) is cheap
                term = rel_num[r] / graphs if paper else rel_num[r] / rel_den[r]
                result[f"edge/{name}"] = term
                edge = edge + c.lambda_edge.get(name, 1.0) * term
        node = sq.new_zeros(())
        if out["node_recon"] is not None:
            sel = batch.has_attrs.bool() & node_mask
            if bool(sel.any()):
                err = ((out["node_recon"].float() - out["node_target"].float()) ** 2)[sel]
                node = err.mean(-1).sum() / graphs if paper else err.mean()
        mu, lv = out["mu"].float(), out["logvar"].float()
        kl_el = 0.5 * (mu.pow(2) + lv.exp() - 1.0 - lv)
        if paper:
            kl = (kl_el.sum(-1) * node_mask).sum() / graphs
        else:
            kl_node = kl_el.mean(-1) if c.kl_reduction == "mean" else kl_el.sum(-1)
            kl = (kl_node * node_mask).sum() / node_mask.sum().clamp(min=1)
        total = c.lambda_node * node + edge + beta * kl
        result.update(total=total, node=node, edge=edge, kl=kl)
        return result


def count_parameters(module: nn.Module) -> int:
    return sum(p.numel() for p in module.parameters() if p.requires_grad)
