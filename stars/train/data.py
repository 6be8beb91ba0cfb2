"""What pretraining reads: the stores, their dataset specs, and the training and validation
loaders (:mod:`stars.batch`), with the edge and node-attribute scalers fitted on the training
windows as the model sees them."""

from __future__ import annotations

from collections import defaultdict

import numpy as np

from stars.config import StarsConfig
from stars.errors import UserError


def open_stores(paths) -> list:
    """The stores of ``--data`` (each non-empty, no dataset twice)."""
    from stars.store import Store

    if not paths:
        raise UserError("--data: give at least one store")
    stores, names = [], set()
    for p in paths:
        s = Store(p).validate()  # a full pass: NaN tracks or bad codes must not train silently
        if len(s) == 0:
            raise UserError(f"{p}: the store holds no windows")
        if s.info.name in names:
            raise UserError(f"{p}: dataset {s.info.name!r} given twice (merge its stores first)")
        names.add(s.info.name)
        stores.append(s)
    return stores


def dataset_specs(stores, config: StarsConfig):
    """One :class:`stars.model.DatasetSpec` per store (Ho: the common window; He: its longest)."""
    from stars.model import DatasetSpec

    return [DatasetSpec.from_info(s.info, config.num_steps if config.variant == "ho"
                                  else int(np.max(s.num_steps))) for s in stores]


def fit_attr_scalers(dataset, model) -> dict:
    """Standardise node attributes: mean / std over the nodes of ``dataset`` (a
    :class:`stars.batch.WindowDataset`, the training windows) that carry them.

    He: per dataset; Ho: one over all datasets (zero-padded to the widest). Sets the model's
    buffers and returns ``{dataset or "shared": (mean, std)}``.
    """
    ho = model.variant == "ho"
    groups: dict = defaultdict(list)
    for k in range(len(dataset)):
        w = dataset[k]
        info = w.info
        if not any(info.has_attributes.values()):
            continue
        rows = w.scenario.node_attrs[info.has_attributes_mask(w.scenario.tau)]
        if ho and rows.shape[1] < model.node_attr_dim:
            rows = np.pad(rows, ((0, 0), (0, model.node_attr_dim - rows.shape[1])))
        groups[None if ho else info.name].append(rows)
    out = {}
    for name, rows in groups.items():
        x = np.concatenate(rows).astype(np.float64)
        if len(x) == 0 or model.attr_key(name) is None:
            continue
        mean, std = x.mean(0), x.std(0)
        model.set_attr_scaler(name, mean, std)
        out[name or "shared"] = (mean, std)
    return out


def training_loaders(stores, config: StarsConfig, seed: int, scaler=None, progress: bool = False):
    """``(train loader, val loader, scaler)``: the training split shuffled by the configured
    sampler, the validation split in order, both cached, scaled by ``scaler`` (fitted on the
    training windows when ``None``). Under DDP each loader holds this rank's shard."""
    from stars.batch import Loader, WindowDataset, fit_scaler

    train = WindowDataset.for_config(stores, config, "train", cache=True)
    if len(train) == 0:
        raise UserError(f"{', '.join(str(s.path) for s in stores)}: no windows in the training split")
    if scaler is None:
        # every rank fits it (same windows, same order: the same float64 sums, bit for bit)
        scaler = fit_scaler(train, progress=progress, config=config)
    train.scaler = scaler
    val = WindowDataset.for_config(stores, config, "val", scaler=scaler, cache=True)
    return (Loader.for_config(train, config, seed, shuffle=True),
            Loader.for_config(val, config, seed, shuffle=False, drop_remainder=False), scaler)
