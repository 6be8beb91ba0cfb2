"""Batches: padding leaves real entries untouched, pairs, labels, scaler, seeded loaders."""

import dataclasses
import math

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from stars.batch import Batch, Window, WindowDataset, collate, fit_scaler, make_loader
from stars.errors import UserError
from stars.record import DatasetInfo, Scenario
from stars.store import write_store

torch.set_num_threads(1)

INFO = DatasetInfo(name="unit", node_attr_dim=3, has_attributes={"robot": True},
                   node_label_vocabs={"cause": ("a", "b", "c")}, graph_label_vocabs={"competence": ("low", "high")},
                   pair_label_vocabs={"same_group": ("no", "yes")}, rate=5.0)

CONTRACT_FIELDS = {  # docs/architecture.md, stars.batch
    "tau", "node_attrs", "has_attrs", "node_mask", "node_valid", "edge_feats", "edge_mask", "pair_index",
    "is_robot", "node_labels", "graph_labels", "pair_labels", "window_index", "dataset", "dataset_id", "info",
}


def window(rng, n, t, group="g", offset=0.0):
    valid = rng.random((n, t)) > 0.25
    valid[:2, 0] = True
    return Scenario(tau=np.r_[0, np.ones(n - 1, int)], tracks=rng.normal(size=(n, t, 3)) + offset, valid=valid,
                    node_attrs=rng.normal(size=(n, 3)), node_labels={"cause": rng.integers(-1, 3, n)},
                    graph_labels={"competence": int(rng.integers(0, 2))},
                    pair_labels={"same_group": rng.integers(-1, 2, (n, n))}, group=group, rate=5.0)


def test_fields_match_contract_and_hand_computed_edge():
    # i at (0,0) heading +y, j at (1,0) heading +x: j seen from i is dx=0, dy=-1, cos=0, sin=-1.
    sc = Scenario(tau=[0, 1], tracks=[[[0, 0, math.pi / 2]] * 2, [[1, 0, 0.0], [1, 1, 0.0]]],
                  valid=np.ones((2, 2), bool))
    b = collate([sc], info=DatasetInfo(name="hand"))
    assert {f.name for f in dataclasses.fields(Batch)} == CONTRACT_FIELDS
    np.testing.assert_allclose(b.edge_feats[0, 0, 1, 0, :4].numpy(), [0, -1, 0, -1], atol=1e-6)
    # step 1: j moved to (1,1): in i's frame (x_i = +y, y_i = -x) that is (1, -1); delta (1, 0).
    np.testing.assert_allclose(b.edge_feats[0, 0, 1, 1].numpy(), [1, -1, 0, -1, 1, 0, 0, 0], atol=1e-6)
    assert b.pair_index.tolist() == [[0, 0, 1], [0, 1, 0]]
    assert b.is_robot.tolist() == [[True, False]] and b.dataset == "hand"
    assert b.tau.dtype == torch.long and b.edge_mask.dtype == torch.bool and b.edge_feats.dtype == torch.float32


@settings(max_examples=25, deadline=None)
@given(st.integers(2, 5), st.integers(1, 6), st.integers(0, 3), st.integers(0, 3), st.integers(0, 10**6))
def test_padding_leaves_real_entries_identical(n, t, dn, dt, seed):
    rng = np.random.default_rng(seed)
    small = window(rng, n, t)
    big = window(rng, n + dn, t + dt)
    alone = collate([small], info=INFO)
    both = collate([small, big], info=INFO)
    nb, tb = both.num_nodes, both.num_steps
    assert (nb, tb) == (n + dn, t + dt)
    for f in ("tau", "node_attrs", "has_attrs", "node_mask", "node_valid", "is_robot"):
        a, b = getattr(alone, f)[0], getattr(both, f)[0]
        sl = tuple(slice(0, s) for s in a.shape)
        assert torch.equal(b[sl], a), f
    assert torch.equal(both.edge_feats[0, :n, :n, :t], alone.edge_feats[0])
    assert torch.equal(both.edge_mask[0, :n, :n, :t], alone.edge_mask[0])
    # padded agents and steps: zero and masked
    pad = torch.ones(nb, nb, tb, dtype=torch.bool)
    pad[:n, :n, :t] = False
    assert not both.edge_mask[0][pad].any() and not both.edge_feats[0][pad].any()
    assert not both.node_mask[0, n:].any() and not both.node_valid[0, n:].any() and not both.node_valid[0, :, t:].any()
    assert not both.is_robot[0, n:].any() and not both.has_attrs[0, n:].any()
    assert (both.node_labels["cause"][0, n:] == -1).all() and (both.pair_labels["same_group"][0, n:] == -1).all()
    assert torch.equal(both.node_labels["cause"][0, :n], alone.node_labels["cause"][0])
    assert torch.equal(both.pair_labels["same_group"][0, :n, :n], alone.pair_labels["same_group"][0])
    first = both.pair_index[both.pair_index[:, 0] == 0]
    assert torch.equal(first, alone.pair_index)


def test_pair_index_is_every_pair_valid_at_one_step():
    rng = np.random.default_rng(1)
    ws = [window(rng, 4, 5), window(rng, 3, 2)]
    ws[0].valid[3] = False  # never observed: no pair with agent 3
    b = collate(ws, info=INFO)
    want = []
    for k, w in enumerate(ws):
        for i in range(w.num_agents):
            for j in range(w.num_agents):
                if i != j and (w.valid[i] & w.valid[j]).any():
                    want.append([k, i, j])
    assert b.pair_index.tolist() == want


def store_of(tmp_path, name="s.h5", n_windows=30, seed=0, info=INFO):
    rng = np.random.default_rng(seed)
    ws = [window(rng, int(rng.integers(2, 6)), 4, group=f"g{k % 10}") for k in range(n_windows)]
    splits = ["train" if k % 3 else "val" for k in range(n_windows)]
    # make validation windows far larger in scale so that a leak would move the fit
    ws = [w if s == "train" else dataclasses.replace(w, tracks=w.tracks * 100) for w, s in zip(ws, splits, strict=True)]
    return write_store(tmp_path / name, info, ws, splits=splits), ws, splits


def test_fit_scaler_uses_training_edges_only(tmp_path):
    from stars.graph import edge_features

    path, ws, splits = store_of(tmp_path)
    sc = fit_scaler(path, split="train")
    feats = []
    for w, s in zip(ws, splits, strict=True):
        if s == "train":
            f, m = edge_features(w.tracks, w.valid)
            feats.append(f[m])
    feats = np.concatenate(feats).astype(np.float64)
    np.testing.assert_allclose(sc.mean, feats.mean(0), rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(sc.std, feats.std(0), rtol=1e-4)
    # applied by the dataset's collate: (x - mean) / std where masked, zero elsewhere
    ds = WindowDataset(path, split="val", scaler=sc)
    raw = collate([ds[0]], scale=False)
    scaled = collate([ds[0]])
    m = raw.edge_mask[..., None].float()
    want = (raw.edge_feats - torch.from_numpy(sc.mean)) / torch.from_numpy(sc.std) * m
    torch.testing.assert_close(scaled.edge_feats, want)
    with pytest.raises(UserError, match="no test windows"):
        fit_scaler(path, split="test")


def test_dataset_split_filter_and_seeded_loader(tmp_path):
    path, ws, splits = store_of(tmp_path)
    ds = WindowDataset(path, split="train")
    assert len(ds) == splits.count("train")
    item = ds[0]
    assert isinstance(item, Window) and item.scenario.equals(ws[item.index]) and splits[item.index] == "train"

    def order(seed):
        return torch.cat([b.window_index for b in make_loader(ds, batch_size=4, shuffle=True, seed=seed)]).tolist()

    a, b, c = order(7), order(7), order(8)
    assert a == b and a != c and sorted(a) == [k for k, s in enumerate(splits) if s == "train"]
    unshuffled = torch.cat([b.window_index for b in make_loader(ds, batch_size=4, shuffle=False)]).tolist()
    assert unshuffled == sorted(unshuffled)


def test_loader_workers_reopen_the_store(tmp_path):
    path, ws, splits = store_of(tmp_path, n_windows=8)
    ds = WindowDataset(path)
    batches = list(make_loader(ds, batch_size=4, shuffle=False, num_workers=1))
    assert torch.cat([b.window_index for b in batches]).tolist() == list(range(8))
    ref = collate([ds[k] for k in range(4)])
    assert torch.equal(batches[0].edge_feats, ref.edge_feats)


def test_resampling_on_load(tmp_path):
    path, ws, _ = store_of(tmp_path, n_windows=4)
    ds = WindowDataset(path, num_steps=7)
    sc = ds[0].scenario
    assert sc.num_steps == 7 and sc.rate == pytest.approx(5.0 * 6 / 3)
    # endpoints are the original samples (same span)
    w0 = ws[0]
    both = w0.valid[:, 0]
    np.testing.assert_allclose(sc.tracks[both, 0, :2], w0.tracks[both, 0, :2], atol=1e-6)
    ds2 = WindowDataset(path, rate=10.0)
    assert ds2[0].scenario.num_steps == 7 and ds2[0].scenario.rate == 10.0
    assert collate([ds[0], ds[1]]).num_steps == 7


def test_several_stores(tmp_path):
    a, wa, _ = store_of(tmp_path, "a.h5", n_windows=3)
    b, wb, _ = store_of(tmp_path, "b.h5", n_windows=3, seed=1)
    other = dataclasses.replace(INFO, name="other")
    c, wc, _ = store_of(tmp_path, "c.h5", n_windows=3, seed=2, info=other)
    same = WindowDataset([a, b])
    batch = collate([same[k] for k in range(len(same))])
    assert batch.dataset == "unit" and batch.dataset_id.tolist() == [0] * 6 and batch.info.name == "unit"
    assert batch.window_index.tolist() == [0, 1, 2, 0, 1, 2]
    mixed = WindowDataset([a, c])
    batch = collate([mixed[0], mixed[3]])
    assert batch.dataset is None and batch.dataset_id.tolist() == [0, 1]
    assert [i.name for i in batch.info] == ["unit", "other"]
