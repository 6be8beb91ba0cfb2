"""PyTorch Geometric views of one window: :func:`to_data` (homogeneous) and :func:`to_hetero`.

Optional: needs ``torch-geometric`` (the ``pyg`` extra, also in ``dev``); nothing in the core
imports this module. The tensors are the ones :func:`stars.batch.collate` builds for the same
window (same edge features, masks, labels), laid out sparsely:

- an edge per directed pair ``(i, j)``, ``i != j``, valid together at one step at least (the
  batch's ``pair_index``), in ``(i, j)`` order. The STARS edge ``[i, j]`` is "j seen from i":
  ``j`` sends, ``i`` receives, so ``edge_index = [[j, ...], [i, ...]]`` (PyG's
  ``[source, target]``);
- ``edge_attr [E, T, 8]`` (float32, :data:`stars.graph.EDGE_CHANNELS`, scaled when a scaler is
  given), ``edge_mask [E, T]`` (bool, the edge mask ``M``);
- nodes: ``x [N, d_v]`` (node attributes), ``node_type [N]`` (``tau``, index into
  ``info.agent_types``), ``has_attrs [N]``, ``is_robot [N]``, ``node_valid [N, T]``,
  ``tracks [N, T, 3]`` (x, y, heading; zero where invalid);
- labels (``-1`` = none), for every label name of the DatasetInfo: ``y_node_<name> [N]``,
  ``y_graph_<name> [1]``, ``y_pair_<name> [E]`` (the label of the edge's pair; a labelled pair
  that is never valid together has no edge and so no entry);
- ``window_id [1]`` (the window's index in its store, when known), ``rate``, ``group``.

``Batch.from_data_list`` of windows with one ``T`` stacks them as PyG does any graphs
(names avoid PyG's ``index``/``batch`` increments). :func:`to_hetero` splits the same nodes by
agent type (``data["robot"]``, ``data["human"]``: the node fields above plus ``node_id``, the
node's index in the window) and the edges by relation ``(type of j, "seen_by", type of i)``,
with local ``edge_index``. Every type of ``info.agent_types`` and every relation between them is
present (empty when the window has none), so windows of one dataset share their metadata.
"""

from __future__ import annotations

try:
    from torch_geometric.data import Data, HeteroData
except ImportError as exc:  # an optional extra: say how to get it
    raise ImportError(
        "stars.pyg needs PyTorch Geometric (torch-geometric), which is not installed: "
        "pip install 'stars-socialnav[pyg]' or pip install torch-geometric") from exc

import numpy as np
import torch

from stars.graph import EdgeScaler, edge_features
from stars.record import DatasetInfo, Scenario

RELATION = "seen_by"
"""Relation name of ``(type of j, RELATION, type of i)``: j as seen from i."""


def _window(window, info: DatasetInfo | None, scaler: EdgeScaler | None):
    """``(scenario, info, scaler, index)`` of a :class:`stars.batch.Window` or a Scenario."""
    if isinstance(window, Scenario):
        if info is None:
            raise TypeError("stars.pyg: a plain Scenario needs info= (its DatasetInfo)")
        return window, info, scaler, None
    sc = getattr(window, "scenario", None)
    if not isinstance(sc, Scenario):
        raise TypeError(f"stars.pyg: expected a Scenario or a stars.batch.Window, got {type(window).__name__}")
    return sc, info or window.info, scaler if scaler is not None else window.scaler, int(window.index)


def _arrays(window, info, scaler, scale) -> dict:
    """Numpy fields of the homogeneous graph (see the module docstring)."""
    sc, info, scaler, index = _window(window, info, scaler)
    feats, mask = edge_features(sc.tracks, sc.valid)
    if scaler is not None and scale:
        if hasattr(scaler, "scalers"):  # DatasetScalers: the window's dataset's scaler
            scaler = scaler[info.name]
        feats = scaler.transform(feats, mask)
    i, j = np.nonzero(mask.any(-1))  # row-major: (i, j) order, as the batch's pair_index
    n = sc.num_agents
    tau = np.asarray(sc.tau, np.int64)
    out = {
        "edge_index": np.stack([j, i]).astype(np.int64),
        "edge_attr": np.ascontiguousarray(feats[i, j], np.float32),
        "edge_mask": mask[i, j],
        "x": np.zeros((n, info.node_attr_dim), np.float32),
        "node_type": tau,
        "has_attrs": info.has_attributes_mask(tau),
        "is_robot": tau == info.robot_code,
        "node_valid": np.asarray(sc.valid, bool),
        "tracks": np.asarray(sc.tracks, np.float32),
    }
    out["x"][:, : sc.node_attrs.shape[1]] = sc.node_attrs
    for name in info.node_label_vocabs:
        out[f"y_node_{name}"] = np.asarray(sc.node_labels.get(name, np.full(n, -1)), np.int64)
    for name in info.graph_label_vocabs:
        out[f"y_graph_{name}"] = np.array([sc.graph_labels.get(name, -1)], np.int64)
    for name in info.pair_label_vocabs:
        lab = sc.pair_labels.get(name)
        out[f"y_pair_{name}"] = (np.full(len(i), -1, np.int64) if lab is None
                                 else np.asarray(lab, np.int64)[i, j])
    return out, sc, info, index


def _meta(data, sc: Scenario, index: int | None) -> None:
    if index is not None:
        data.window_id = torch.tensor([index], dtype=torch.long)
    data.rate = float(sc.rate)
    data.group = str(sc.group)


def to_data(window, info: DatasetInfo | None = None, scaler: EdgeScaler | None = None,
            scale: bool = True) -> Data:
    """A ``torch_geometric.data.Data`` of one window (fields in the module docstring).

    Args:
        window: a :class:`stars.batch.Window` (its info and scaler are used) or a
            :class:`stars.record.Scenario` with ``info``.
        info: the window's :class:`DatasetInfo` (required for a plain Scenario).
        scaler: an :class:`EdgeScaler` for ``edge_attr`` (default: the Window's own).
        scale: ``False`` gives raw edge features even with a scaler.
    """
    arr, sc, _, index = _arrays(window, info, scaler, scale)
    data = Data(**{k: torch.from_numpy(v) for k, v in arr.items()})
    data.num_nodes = sc.num_agents
    _meta(data, sc, index)
    return data


def to_hetero(window, info: DatasetInfo | None = None, scaler: EdgeScaler | None = None,
              scale: bool = True) -> HeteroData:
    """A ``torch_geometric.data.HeteroData`` of one window: node types = ``info.agent_types``.

    Same arguments as :func:`to_data`; node stores add ``node_id`` (index in the window) and
    edge stores are keyed ``(type of j, "seen_by", type of i)`` with local indices.
    """
    arr, sc, info, index = _arrays(window, info, scaler, scale)
    tau = arr["node_type"]
    local = np.zeros(len(tau), np.int64)  # each node's index among the nodes of its type
    data = HeteroData()
    node_keys = [k for k in arr if k.startswith("y_node_")] + ["x", "has_attrs", "is_robot", "node_valid", "tracks"]
    for code, name in enumerate(info.agent_types):
        sel = np.flatnonzero(tau == code)
        local[sel] = np.arange(len(sel))
        store = data[name]
        store.num_nodes = len(sel)
        store.node_id = torch.from_numpy(sel.astype(np.int64))
        for k in node_keys:
            store[k] = torch.from_numpy(np.ascontiguousarray(arr[k][sel]))
    src, dst = arr["edge_index"]
    edge_keys = ["edge_attr", "edge_mask"] + [k for k in arr if k.startswith("y_pair_")]
    for cs, s_name in enumerate(info.agent_types):
        for cd, d_name in enumerate(info.agent_types):
            sel = np.flatnonzero((tau[src] == cs) & (tau[dst] == cd))
            store = data[s_name, RELATION, d_name]
            store.edge_index = torch.from_numpy(np.stack([local[src[sel]], local[dst[sel]]]))
            for k in edge_keys:
                store[k] = torch.from_numpy(np.ascontiguousarray(arr[k][sel]))
    for k in arr:
        if k.startswith("y_graph_"):
            data[k] = torch.from_numpy(arr[k])
    _meta(data, sc, index)
    return data
