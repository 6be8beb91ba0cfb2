"""A loaded pretraining run and the batches of a store as that run's model sees them.

:func:`as_loaded` accepts a run folder, the ``(model, config, scaler, infos)`` tuple that
``stars.train.load_run`` returns today, or an object with those attributes (the ``Run`` it will
return). :func:`store_batches` builds ``stars.batch`` batches of a store's windows in store order:
resampled to the run's common window (Ho), scaled by the run's edge scaler (the store's
dataset's own where the run keeps one per dataset) and on the run's edge set (``edge_knn``: the
k-nearest pairs the run was trained on, so ``stars diagnose`` and the edge-state readouts see them).
"""

from __future__ import annotations

import os
from collections.abc import Iterator
from types import SimpleNamespace

import numpy as np

from stars.errors import UserError


def as_loaded(run) -> SimpleNamespace:
    """``.model, .config, .scaler, .infos`` of a run folder, a ``load_run`` tuple or a ``Run``."""
    if isinstance(run, (str, os.PathLike)):
        from stars.train import load_run

        run = load_run(run)
    if isinstance(run, tuple):
        run = SimpleNamespace(**dict(zip(("model", "config", "scaler", "infos"), run, strict=True)))
    return run


def scaler_for(scaler, dataset: str):
    """The edge scaler a window of ``dataset`` is scaled with (one shared, or the dataset's own)."""
    if scaler is not None and hasattr(scaler, "scalers"):  # stars.graph.DatasetScalers
        return scaler[dataset]
    return scaler


def check_store(loaded, store) -> None:
    """A clear error where the run's model cannot encode ``store``'s windows."""
    model, cfg, name = loaded.model, loaded.config, store.info.name
    if cfg.variant == "he":
        if name not in model.datasets:
            raise UserError(f"{store.path}: dataset {name!r} is not one the run was trained on "
                            f"({', '.join(sorted(model.datasets))})")
        t_max = int(np.max(store.num_steps)) if len(store) else 0
        if t_max > model.datasets[name].num_steps:
            raise UserError(f"{store.path}: windows of {t_max} steps; the run's {name!r} encoder "
                            f"takes {model.datasets[name].num_steps}")
    elif store.info.node_attr_dim > model.node_attr_dim:
        raise UserError(f"{store.path}: dataset {name!r} has d_v={store.info.node_attr_dim}; "
                        f"the run's Ho model takes at most {model.node_attr_dim}")


def store_batches(loaded, store_path, split: str | None = None, batch_size: int = 64,
                  max_windows: int = 0) -> Iterator:
    """``stars.batch.Batch`` es of the store's ``split`` windows (all when ``None``), in store
    order, on the model's device; at most ``max_windows`` windows when that is positive."""
    from stars.batch import WindowDataset
    from stars.store import Store

    loaded = as_loaded(loaded)
    store = Store(store_path)
    try:
        check_store(loaded, store)
        ds = WindowDataset.for_config(store, loaded.config, split=split,
                                      scaler=scaler_for(loaded.scaler, store.info.name))
        n = len(ds) if max_windows <= 0 else min(len(ds), int(max_windows))
        device = next(loaded.model.parameters()).device
        for s in range(0, n, batch_size):
            yield ds.collate([ds[k] for k in range(s, min(s + batch_size, n))]).to(device)
    finally:
        store.close()
