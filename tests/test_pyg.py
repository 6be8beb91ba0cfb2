"""`stars.pyg`: PyG Data / HeteroData equal the project's own batch features, and PyG stays optional."""

import importlib.util
import math
import subprocess
import sys

import numpy as np
import pytest
import torch

from stars.batch import WindowDataset, collate, fit_scaler
from stars.record import DatasetInfo, Scenario
from stars.store import write_store

torch.set_num_threads(1)
needs_pyg = pytest.mark.skipif(importlib.util.find_spec("torch_geometric") is None,
                               reason="torch-geometric is not installed (the pyg or dev extra)")

INFO = DatasetInfo(name="unit", agent_types=("robot", "human", "cyclist"), node_attr_dim=3,
                   has_attributes={"robot": True},
                   node_label_vocabs={"cause": ("a", "b", "c"), "observed": ("a", "b")},
                   graph_label_vocabs={"competence": ("low", "high")},
                   pair_label_vocabs={"same_group": ("no", "yes")}, rate=5.0)


def window(rng, n, t, group="g"):
    valid = rng.random((n, t)) > 0.3
    valid[:2, 0] = True
    tau = np.r_[0, rng.integers(1, 3, n - 1)]
    # "observed" is left out: the batch and the export both fill it with -1
    return Scenario(tau=tau, tracks=rng.normal(size=(n, t, 3)) * 3, valid=valid,
                    node_attrs=rng.normal(size=(n, 3)), node_labels={"cause": rng.integers(-1, 3, n)},
                    graph_labels={"competence": int(rng.integers(0, 2))},
                    pair_labels={"same_group": rng.integers(-1, 2, (n, n))}, group=group, rate=5.0)


def dense(data, n, t):
    """Edge features and mask scattered back to ``[N, N, T, ...]`` (edge [i, j]: source j, target i)."""
    feats = torch.zeros(n, n, t, 8)
    mask = torch.zeros(n, n, t, dtype=torch.bool)
    j, i = data.edge_index
    feats[i, j] = data.edge_attr
    mask[i, j] = data.edge_mask
    return feats, mask


def assert_equals_batch(data, b, k=0):
    """``data`` (one window) against row ``k`` of the batch ``b`` (its real nodes and steps)."""
    n, t = data.num_nodes, data.node_valid.shape[1]
    feats, mask = dense(data, n, t)
    assert torch.equal(feats, b.edge_feats[k, :n, :n, :t]) and torch.equal(mask, b.edge_mask[k, :n, :n, :t])
    pairs = b.pair_index[b.pair_index[:, 0] == k, 1:]
    assert torch.equal(data.edge_index.flip(0).T, pairs)  # same pairs, same (i, j) order
    assert torch.equal(data.x, b.node_attrs[k, :n]) and torch.equal(data.node_type, b.tau[k, :n])
    assert torch.equal(data.has_attrs, b.has_attrs[k, :n]) and torch.equal(data.is_robot, b.is_robot[k, :n])
    assert torch.equal(data.node_valid, b.node_valid[k, :n, :t])
    for name, v in b.node_labels.items():
        assert torch.equal(data[f"y_node_{name}"], v[k, :n])
    for name, v in b.graph_labels.items():
        assert data[f"y_graph_{name}"].tolist() == [int(v[k])]
    i, j = pairs.T
    for name, v in b.pair_labels.items():
        assert torch.equal(data[f"y_pair_{name}"], v[k, i, j])


@needs_pyg
def test_hand_computed_edge_direction():
    from stars.pyg import to_data

    # i at (0,0) heading +y, j at (1,0) heading +x: j seen from i is dx=0, dy=-1, cos=0, sin=-1
    sc = Scenario(tau=[0, 1], tracks=[[[0, 0, math.pi / 2]] * 2, [[1, 0, 0.0], [1, 1, 0.0]]],
                  valid=np.ones((2, 2), bool))
    d = to_data(sc, DatasetInfo(name="hand"))
    # edges in (i, j) order: (0, 1) then (1, 0); PyG's row 0 is the source j
    assert d.edge_index.tolist() == [[1, 0], [0, 1]]
    np.testing.assert_allclose(d.edge_attr[0, 0, :4].numpy(), [0, -1, 0, -1], atol=1e-6)
    np.testing.assert_allclose(d.edge_attr[0, 1].numpy(), [1, -1, 0, -1, 1, 0, 0, 0], atol=1e-6)
    assert d.edge_attr.shape == (2, 2, 8) and d.edge_mask.all()


@needs_pyg
@pytest.mark.parametrize("seed", range(6))
def test_to_data_equals_collate(seed):
    from stars.pyg import to_data

    rng = np.random.default_rng(seed)
    sc = window(rng, int(rng.integers(2, 9)), int(rng.integers(1, 7)))
    assert_equals_batch(to_data(sc, INFO), collate([sc], info=INFO))


@needs_pyg
def test_store_windows_with_scaler_and_pyg_batching_equal_collate(tmp_path):
    from torch_geometric.data import Batch as PygBatch

    from stars.pyg import to_data

    rng = np.random.default_rng(3)
    path = write_store(tmp_path / "s.h5", INFO, [window(rng, int(rng.integers(2, 8)), 6, f"g{k}") for k in range(12)])
    scaler = fit_scaler(path, split=None)
    ds = WindowDataset(path, scaler=scaler)
    items = [ds[k] for k in range(len(ds))]
    b = collate(items)  # scaled with the dataset's scaler
    for k, w in enumerate(items):
        d = to_data(w)
        assert_equals_batch(d, b, k)
        assert d.window_id.tolist() == [w.index] and d.group == w.scenario.group
    raw = collate(items, scale=False)
    assert_equals_batch(to_data(items[0], scale=False), raw, 0)
    assert not torch.equal(b.edge_feats, raw.edge_feats)
    # PyG's own batching: edges stacked window after window = the batch's pair_index order
    pb = PygBatch.from_data_list([to_data(w) for w in items])
    j, i = pb.edge_index
    win = pb.batch[i]
    assert torch.equal(torch.stack([win, i - pb.ptr[win], j - pb.ptr[win]], 1), b.pair_index)
    assert torch.equal(pb.edge_attr, b.edge_feats[b.pair_index[:, 0], b.pair_index[:, 1], b.pair_index[:, 2]])
    assert torch.equal(pb.y_graph_competence, b.graph_labels["competence"])
    assert pb.window_id.tolist() == list(range(len(items)))


@needs_pyg
@pytest.mark.parametrize("seed", range(4))
def test_to_hetero_is_to_data_split_by_type(seed):
    from stars.pyg import RELATION, to_data, to_hetero

    rng = np.random.default_rng(10 + seed)
    sc = window(rng, int(rng.integers(2, 9)), 5)
    d, h = to_data(sc, INFO), to_hetero(sc, INFO)
    assert h.node_types == list(INFO.agent_types)
    assert len(h.edge_types) == 9 and all(r == RELATION for _, r, _ in h.edge_types)
    for code, name in enumerate(INFO.agent_types):
        ids = h[name].node_id
        assert torch.equal(ids, torch.nonzero(d.node_type == code).flatten())
        assert torch.equal(h[name].x, d.x[ids]) and torch.equal(h[name].node_valid, d.node_valid[ids])
        assert torch.equal(h[name].y_node_cause, d.y_node_cause[ids])
    for src, _, dst in h.edge_types:
        e = h[src, RELATION, dst]
        gj, gi = h[src].node_id[e.edge_index[0]], h[dst].node_id[e.edge_index[1]]
        assert (d.node_type[gj] == INFO.type_code(src)).all() and (d.node_type[gi] == INFO.type_code(dst)).all()
    # PyG's own to_homogeneous, mapped back through node_id, gives to_data's edge set and features
    hom = h.to_homogeneous()
    gj, gi = hom.node_id[hom.edge_index[0]], hom.node_id[hom.edge_index[1]]
    order = torch.argsort(gi * 100 + gj)
    assert torch.equal(torch.stack([gj, gi])[:, order], d.edge_index)
    assert torch.equal(hom.edge_attr[order], d.edge_attr) and torch.equal(hom.edge_mask[order], d.edge_mask)
    assert torch.equal(hom.y_pair_same_group[order], d.y_pair_same_group)
    assert h.y_graph_competence.tolist() == d.y_graph_competence.tolist()


@needs_pyg
def test_bad_input_is_named():
    from stars.pyg import to_data

    rng = np.random.default_rng(0)
    with pytest.raises(TypeError, match="info="):
        to_data(window(rng, 3, 2))
    with pytest.raises(TypeError, match="Scenario or a stars.batch.Window"):
        to_data("window.h5", INFO)


def test_missing_pyg_gives_a_clear_error_and_the_core_never_imports_it():
    blocked = subprocess.run(
        [sys.executable, "-c", "import sys; sys.modules['torch_geometric'] = None; import stars.pyg"],
        capture_output=True, text=True, timeout=120)
    assert blocked.returncode != 0
    assert "ImportError: stars.pyg needs PyTorch Geometric" in blocked.stderr and "pip install" in blocked.stderr
    core = ("import sys, stars, stars.batch, stars.graph, stars.store, stars.record, stars.train, stars.encode, "
            "stars.cli, sim.generate, sim.crowdnav, evaluation.experiment; "
            "print('torch_geometric' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", core], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0 and out.stdout.strip() == "False", out.stderr
