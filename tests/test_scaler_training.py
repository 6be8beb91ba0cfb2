"""Pretraining fits the configured edge scaler: one per dataset when asked (the paper), and a run
folder's scaler reloads as the kind that was fitted."""

from __future__ import annotations

import numpy as np
import pytest

from stars.batch import WindowDataset, collate, fit_scaler
from stars.config import get_config
from stars.graph import DatasetScalers, EdgeScaler, edge_features
from stars.store import Store


@pytest.fixture(scope="module")
def two_stores(tmp_path_factory):
    d = tmp_path_factory.mktemp("scalers")
    from stars.cli import main

    assert main(["generate", "--out", str(d / "a.h5"), "--count", "8", "--seed", "1", "--no-progress"]) == 0
    # a second dataset: the same windows under another name, their positions doubled
    import dataclasses

    from stars.store import write_store

    with Store(d / "a.h5") as st:
        info = dataclasses.replace(st.info, name="other")
        ws = [st[i] for i in range(len(st))]
        for w in ws:
            w.tracks = np.where(w.valid[..., None], w.tracks * np.array([2.0, 2.0, 1.0]), 0.0)
        write_store(d / "b.h5", info, ws, splits=st.splits)
    return d / "a.h5", d / "b.h5"


def test_per_dataset_scalers_are_each_fitted_on_their_own_windows(two_stores):
    cfg = get_config("tiny-he").replace(edge_scaler_per_dataset=True, edge_scaler="asinh")
    ds = WindowDataset([str(p) for p in two_stores], split="train")
    sc = fit_scaler(ds, config=cfg)
    assert isinstance(sc, DatasetScalers) and set(sc.scalers) == {"synthetic", "other"}
    for path, name in zip(two_stores, ("synthetic", "other"), strict=True):
        alone = EdgeScaler(kind="asinh")
        one = WindowDataset([str(path)], split="train")
        for k in range(len(one)):
            w = one[k].scenario
            alone.partial_fit(*edge_features(w.tracks, w.valid))
        assert sc[name].to_dict() == alone.to_dict()
    # collate scales each window with its dataset's scaler
    ds.scaler = sc
    b = collate([ds[0], ds[len(ds) - 1]])
    names = [ds[0].info.name, ds[len(ds) - 1].info.name]
    assert names[0] != names[1]
    for row, k in enumerate((0, len(ds) - 1)):
        w = ds[k].scenario
        f, m = edge_features(w.tracks, w.valid)
        n, t = w.tracks.shape[:2]
        np.testing.assert_allclose(b.edge_feats[row, :n, :n, :t].numpy(), sc[names[row]].transform(f, m), atol=1e-6)


def test_a_run_reloads_its_per_dataset_scaler(two_stores, tmp_path):
    from stars.train import load_run, pretrain

    run = pretrain([str(p) for p in two_stores], "tiny-he", tmp_path / "run", epochs=1, progress=False,
                   overrides={"edge_scaler_per_dataset": True})
    loaded = load_run(run)
    assert isinstance(loaded.scaler, DatasetScalers) and set(loaded.scaler.scalers) == {"synthetic", "other"}
