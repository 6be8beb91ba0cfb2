"""Model and pretraining configurations: one dataclass, named presets.

``paper-ho`` / ``paper-he`` hold the values of the paper's Appendix C.3 (hyper-parameter search
results) where the paper states them; values the paper leaves open are marked "not stated" in
their field's docstring and in docs/model.md. ``cpu-*`` are small enough to pretrain on a few
thousand windows in minutes on 2 CPU cores; ``tiny-*`` are for tests.

>>> cfg = get_config("cpu-he", overrides={"epochs": 3})
"""

from __future__ import annotations

import dataclasses
import json
import math
import typing
from dataclasses import dataclass, field

from stars.errors import UserError


@dataclass
class StarsConfig:
    """Everything that fixes a STARS model and its pretraining run."""

    name: str = "custom"
    """Preset name this configuration was made from (informational)."""
    variant: str = "he"
    """``"ho"``: homogeneous graph, TransformerConv core; ``"he"``: heterogeneous, HEAT-style core."""

    # ---- model ---------------------------------------------------------------------------
    d_hidden: int = 256
    """Hidden width of node states and encoded edges (``d_hidden``)."""
    d_latent: int = 128
    """Per-node latent width ``d_z``."""
    edge_layers: int = 3
    """Depth of the temporal edge Transformer."""
    edge_heads: int = 4
    """Attention heads of the temporal edge Transformer."""
    edge_ff: int = 512
    """Feed-forward width of the edge Transformer (not stated in the paper; PyTorch's default 2048 is never used)."""
    patch: int = 1
    """Consecutive time steps grouped into one edge-Transformer token (1 = the paper)."""
    edge_buckets: int = 4
    """Edge encoder: pairs run in this many groups of similar observed span, each trimmed (exact)."""
    edge_checkpoint: bool = False
    """Edge encoder: recompute each Transformer layer in backward instead of storing its activations (same results)."""
    edge_pack: bool = False
    """Edge encoder: each pair's valid tokens packed together, pairs bucketed by their count (same results)."""
    fast_dropout: bool = False
    """Dropout masks from numpy's PCG64 on CPU (same distribution, another random stream; faster)."""
    edge_compile: bool = False
    """Edge encoder: ``torch.compile`` the per-bucket Transformer (dynamic shapes; same maths)."""
    edge_knn: int = 0
    """Edge set: each observer's k nearest sources plus every robot pair, in every batch of the run (0 = the paper's complete graph; stars.model.sparsity)."""
    mp_layers: int = 2
    """Message-passing layers (He: 2 in the paper; Ho: not stated)."""
    mp_heads: int = 4
    """Ho only: attention heads of the TransformerConv layer (not stated; width per head is d_hidden / heads)."""
    mp_beta: bool = False
    """Ho only: TransformerConv's gated skip (``beta=True``)."""
    mp_root_weight: bool = True
    """Ho only: TransformerConv's skip projection ``W_r h_i`` (``root_weight``)."""
    d_type: int = 8
    """He: width of the learned node-type embedding of attribute-less nodes (8 in the paper)."""
    d_edge_type: int = 16
    """He: width of the learned edge-type embedding ``t_ij`` (not stated)."""
    extra_node_types: tuple[str, ...] = ()
    """He: agent types kept as their own node type (e.g. ``("follower",)``); others become bystanders."""
    mlp_hidden: int = 256
    """Hidden width of the input MLPs, f_attn / f_msg / f_upd and the decoders (not stated)."""
    dropout: float = 0.2
    """Dropout in the edge Transformer, attention and MLPs."""
    num_steps: int = 40
    """Ho: the common window every dataset is resampled to (40 in the paper); He ignores it."""

    # ---- objective -----------------------------------------------------------------------
    lambda_node: float = 1.0
    """Weight of the node-attribute MSE (lambda_v)."""
    lambda_edge: dict[str, float] = field(default_factory=dict)
    """Per relation type ``"src->dst"`` edge-MSE weight (lambda_rho); missing types weigh 1."""
    beta_max: float = 0.9
    """Final KL weight."""
    objective: str = "mean"
    """``"paper"``: Eq. 5 as written (per-pair / per-node MSEs and the full KL summed, per graph); ``"mean"``: masked means (docs/model.md)."""
    kl_reduction: str = "mean"
    """``objective="mean"`` only: KL per node ``"mean"`` over latent dimensions or ``"sum"`` (the paper objective always sums)."""
    kl_warmup_epochs: int = 25
    """Epochs over which beta rises linearly from 0 to beta_max."""

    # ---- input scaling (stars.graph.EdgeScaler) ------------------------------------------
    edge_scaler: str = "standard"
    """Edge-feature scaling: ``"standard"`` (the paper), ``"asinh"`` or ``"clip"`` on the delta channels (docs/graph.md)."""
    edge_scaler_per_dataset: bool = False
    """Fit one edge scaler per dataset (the paper) rather than one over all training datasets."""
    edge_clip_quantile: float = 0.01
    """``edge_scaler="clip"``: each delta channel is clipped to its [q, 1 - q] quantiles."""

    # ---- optimisation --------------------------------------------------------------------
    batch_size: int = 32
    """Graphs (windows) per batch."""
    lr: float = 1.156e-4
    """AdamW learning rate."""
    weight_decay: float = 1e-4
    """AdamW decoupled weight decay (not applied to biases, norms and embeddings)."""
    grad_clip: float = 20.0
    """Gradient-norm clipping threshold."""
    epochs: int = 300
    """Maximum epochs (early stopping usually ends earlier; the paper's maximum is not stated)."""
    patience: int = 20
    """Early-stopping patience in epochs on the validation loss."""
    max_batches_per_epoch: int = 0
    """Cap on training batches per epoch (0 = a full pass over the training windows)."""

    # ---- sampler (Appendix C.4) ----------------------------------------------------------
    sampler: str = "uniform"
    """``"uniform"`` or ``"adaptive"`` (class-balanced mixing after a warmup, Appendix C.4)."""
    sampler_label: str = "observed"
    """Node label whose class balance the adaptive sampler targets."""
    sampler_warmup: int = 20
    """Adaptive sampler: epochs of uniform sampling before mixing starts."""
    sampler_ramp: int = 100
    """Adaptive sampler: epochs over which the mixing coefficient rises to its maximum."""
    sampler_max_mix: float = 0.75
    """Adaptive sampler: maximum weight of the class-balanced distribution."""

    # ---- numerics ------------------------------------------------------------------------
    amp: bool = True
    """Mixed precision (float16 autocast + grad scaling) when training on CUDA."""
    cpu_bf16: bool = False
    """bfloat16 autocast when training on CPU."""

    def __post_init__(self):
        check_values(dataclasses.asdict(self), f"config {self.name!r}")
        if self.variant not in ("ho", "he"):
            raise UserError(f"config {self.name!r}: variant must be 'ho' or 'he', got {self.variant!r}")
        if self.d_hidden % self.edge_heads:
            raise UserError(f"config {self.name!r}: d_hidden={self.d_hidden} not divisible by edge_heads={self.edge_heads}")
        if self.variant == "ho" and self.d_hidden % self.mp_heads:
            raise UserError(f"config {self.name!r}: d_hidden={self.d_hidden} not divisible by mp_heads={self.mp_heads}")
        if self.edge_knn < 0:
            raise UserError(f"config {self.name!r}: edge_knn must be >= 0 (0 = complete graph), got {self.edge_knn}")
        if self.patch < 1:
            raise UserError(f"config {self.name!r}: patch must be >= 1, got {self.patch}")
        if self.kl_reduction not in ("mean", "sum"):
            raise UserError(f"config {self.name!r}: kl_reduction must be 'mean' or 'sum', got {self.kl_reduction!r}")
        if self.objective not in ("paper", "mean"):
            raise UserError(f"config {self.name!r}: objective must be 'paper' or 'mean', got {self.objective!r}")
        if self.edge_scaler not in ("standard", "asinh", "clip"):
            raise UserError(f"config {self.name!r}: edge_scaler must be 'standard', 'asinh' or 'clip', "
                            f"got {self.edge_scaler!r}")
        if not 0.0 < self.edge_clip_quantile < 0.5:
            raise UserError(f"config {self.name!r}: edge_clip_quantile must be in (0, 0.5), got {self.edge_clip_quantile}")
        if self.sampler not in ("uniform", "adaptive"):
            raise UserError(f"config {self.name!r}: sampler must be 'uniform' or 'adaptive', got {self.sampler!r}")
        self.extra_node_types = tuple(self.extra_node_types)
        self.lambda_edge = {str(k): float(v) for k, v in dict(self.lambda_edge).items()}

    def to_dict(self) -> dict:
        d = dataclasses.asdict(self)
        d["extra_node_types"] = list(self.extra_node_types)
        return d

    def to_json(self) -> str:
        return json.dumps(self.to_dict(), indent=2, sort_keys=True)

    @classmethod
    def from_dict(cls, d: dict, where: str = "config") -> StarsConfig:
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(d) - known)
        if unknown:
            raise UserError(f"{where}: unknown configuration fields {unknown}")
        check_values(d, where)
        return cls(**d)

    def replace(self, **changes) -> StarsConfig:
        return self.from_dict({**self.to_dict(), **changes})


# Ranges of the numeric fields, beyond their type: (lowest, highest, lowest excluded).
# A field not listed only has its type checked (a field added later is still type-checked).
_RANGES: dict[str, tuple[float, float, bool]] = {
    **{k: (1, math.inf, False) for k in (
        "d_hidden", "d_latent", "edge_layers", "edge_heads", "edge_ff", "patch", "edge_buckets",
        "mp_layers", "mp_heads", "d_type", "d_edge_type", "mlp_hidden", "num_steps", "batch_size",
        "epochs", "patience")},
    **{k: (0, math.inf, False) for k in (
        "kl_warmup_epochs", "max_batches_per_epoch", "sampler_warmup", "sampler_ramp", "lambda_node",
        "beta_max", "weight_decay")},
    "lr": (0, math.inf, True),
    "grad_clip": (0, math.inf, True),
    "dropout": (0, 1, False),
    "sampler_max_mix": (0, 1, False),
}


def _type_error(hint, value) -> str | None:
    """Why ``value`` is not of the annotated type ``hint`` (``None`` when it is)."""
    origin, args = typing.get_origin(hint), typing.get_args(hint)
    if hint is bool:
        return None if isinstance(value, bool) else "expected true or false"
    if hint is int:
        return None if isinstance(value, int) and not isinstance(value, bool) else "expected an integer"
    if hint is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            return "expected a number"
        return None if math.isfinite(value) else "expected a finite number"
    if hint is str:
        return None if isinstance(value, str) else "expected a string"
    if origin is tuple:
        if not isinstance(value, (list, tuple)) or not all(isinstance(v, str) for v in value):
            return "expected a list of strings"
        return None
    if origin is dict:
        if not isinstance(value, dict):
            return "expected a mapping"
        for k, v in value.items():
            if not isinstance(k, str):
                return f"key {k!r}: expected a string"
            why = _type_error(args[1], v) if len(args) == 2 else None
            if why:
                return f"{k!r}: {why}"
            if args[1:] == (float,) and v < 0:
                return f"{k!r}: expected a non-negative number"
        return None
    return None  # an annotation this check does not know: left to the consumer


def check_values(values: dict, where: str = "config") -> None:
    """Raise :class:`UserError` naming the first field of ``values`` whose value does not fit
    the :class:`StarsConfig` field's type or range (``{where}: d_hidden='abc': expected an
    integer``). Unknown names are left to :meth:`StarsConfig.from_dict`."""
    hints = typing.get_type_hints(StarsConfig)
    for k, v in values.items():
        if k not in hints:
            continue
        why = _type_error(hints[k], v)
        if why is None and k in _RANGES:
            lo, hi, open_lo = _RANGES[k]
            if v < lo or (open_lo and v == lo) or v > hi:
                low = f"above {lo}" if open_lo else f"at least {lo}"
                why = f"expected {low}" + (f" and at most {hi}" if hi != math.inf else "")
        if why:
            raise UserError(f"{where}: {k}={v!r}: {why}")


_PAPER_COMMON = dict(
    d_hidden=256, d_latent=128, edge_layers=3, edge_heads=4, edge_ff=512, patch=1,
    batch_size=32, weight_decay=1e-4, grad_clip=20.0, patience=20, kl_warmup_epochs=25,
    sampler="adaptive", sampler_warmup=20, sampler_ramp=100, sampler_max_mix=0.75,
    # not a hyper-parameter: the same numbers for several times less activation memory, which
    # is what lets batch 32 of the full-width edge Transformer fit (docs/model.md, "Memory")
    edge_checkpoint=True,
    # Eq. 5 as written: sums over pairs, nodes and latent dimensions, per graph
    objective="paper",
    edge_scaler_per_dataset=True,  # "features are standard-scaled" per dataset (Appendix B.1.2)
)

PRESETS: dict[str, dict] = {
    # Appendix C.3, homogeneous: batch 32, dropout 0.1, wd 1e-4, max mixing 0.75, beta_max 0.1,
    # hidden 256, latent 128, three Transformer layers, lr 1e-3.
    "paper-ho": dict(_PAPER_COMMON, variant="ho", dropout=0.1, beta_max=0.1, lr=1e-3,
                     mp_layers=2, num_steps=40),
    # Appendix C.3, heterogeneous: hidden 256, latent 128, batch 32, two HEAT layers, edge
    # Transformer depth 3 / 4 heads, lr 1.156e-4, KL warmup 25, dropout 0.2, adaptive warmup 20,
    # ramp 100, max mixing 0.75, beta_max 0.9.
    "paper-he": dict(_PAPER_COMMON, variant="he", dropout=0.2, beta_max=0.9, lr=1.156e-4,
                     mp_layers=2),
    "cpu-ho": dict(variant="ho", d_hidden=64, d_latent=32, edge_layers=1, edge_heads=2,
                   edge_ff=128, patch=2, mp_layers=2, mp_heads=2, mlp_hidden=64, dropout=0.1,
                   num_steps=40, beta_max=0.1, kl_warmup_epochs=5, batch_size=32, lr=1e-3,
                   epochs=40, patience=8),
    "cpu-he": dict(variant="he", d_hidden=64, d_latent=32, edge_layers=1, edge_heads=2,
                   edge_ff=128, patch=2, mp_layers=2, d_edge_type=8, mlp_hidden=64,
                   dropout=0.1, beta_max=0.5, kl_warmup_epochs=5, batch_size=32, lr=1e-3,
                   epochs=40, patience=8),
    "tiny-ho": dict(variant="ho", d_hidden=16, d_latent=8, edge_layers=1, edge_heads=2,
                    edge_ff=32, mp_layers=1, mp_heads=2, mlp_hidden=32, dropout=0.0,
                    num_steps=8, beta_max=0.01, kl_warmup_epochs=2, batch_size=4, lr=3e-3,
                    epochs=4, patience=3),
    "tiny-he": dict(variant="he", d_hidden=16, d_latent=8, edge_layers=1, edge_heads=2,
                    edge_ff=32, mp_layers=2, d_type=4, d_edge_type=4, mlp_hidden=32,
                    dropout=0.0, beta_max=0.01, kl_warmup_epochs=2, batch_size=4, lr=3e-3,
                    epochs=4, patience=3),
}


def config_names() -> list[str]:
    return list(PRESETS)


def get_config(name: str, overrides: dict | None = None) -> StarsConfig:
    """A preset by name, with optional field overrides; unknown names raise :class:`UserError`."""
    if name not in PRESETS:
        raise UserError(f"unknown configuration {name!r}; known: {', '.join(PRESETS)}")
    d = {"name": name, **PRESETS[name], **(overrides or {})}
    return StarsConfig.from_dict(d, where=f"config {name!r}")
