"""STARS models: temporal edge encoder, homogeneous (Ho) and heterogeneous (He) graph VAEs.

See docs/model.md. Import cost: torch (this package is not imported by ``import stars``).
"""

from stars.model.edge_encoder import TemporalEdgeEncoder
from stars.model.he import HeatLayer, HeEncoder
from stars.model.ho import EdgeTransformerConv, HoEncoder
from stars.model.vae import DatasetSpec, StarsVAE, beta_at, count_parameters

__all__ = [
    "DatasetSpec", "EdgeTransformerConv", "HeEncoder", "HeatLayer", "HoEncoder", "StarsVAE",
    "TemporalEdgeEncoder", "beta_at", "count_parameters",
]
