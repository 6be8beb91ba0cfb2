"""Batch-like inputs for model tests and benchmarks, independent of ``stars.batch``.

:func:`make_batch` pads a list of :class:`stars.record.Scenario` into an object with the fields of
``stars.batch.Batch`` (docs/architecture.md), computing edge features with ``stars.graph``.
:func:`random_scenarios` draws small random walks from an explicit seed.
"""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import torch

from stars.graph import edge_features
from stars.record import DatasetInfo, Scenario


def synthetic_info(name: str = "toy", d_v: int = 0, robot_attrs: bool = False,
                   agent_types=("robot", "human"), window_steps: int = 0) -> DatasetInfo:
    return DatasetInfo(name=name, agent_types=tuple(agent_types), node_attr_dim=d_v,
                       has_attributes={"robot": robot_attrs}, rate=2.5, window_steps=window_steps,
                       node_label_vocabs={"observed": ("a", "b", "c")})


def random_scenarios(num: int, info: DatasetInfo, num_steps: int, n_range=(3, 6), seed: int = 0,
                     dropout_steps: float = 0.1, partial: float = 0.0) -> list[Scenario]:
    """``num`` random windows: one robot (index 0) and humans walking with noisy headings.

    ``dropout_steps``: probability of an unobserved step; ``partial``: fraction of humans seen
    only over a contiguous part of the window (entering or leaving, as in recorded crowds).
    """
    out = []
    for w in range(num):
        rng = np.random.default_rng(np.random.SeedSequence([seed, w]))
        n = int(rng.integers(n_range[0], n_range[1] + 1))
        tau = np.full(n, info.agent_types.index("human") if "human" in info.agent_types else 1)
        tau[0] = info.robot_code
        start = rng.uniform(-4, 4, (n, 2))
        vel = rng.normal(0, 0.4, (n, 2))
        t = np.arange(num_steps)[None, :, None]
        xy = start[:, None] + vel[:, None] * t + rng.normal(0, 0.02, (n, num_steps, 2))
        heading = np.arctan2(vel[:, 1], vel[:, 0])[:, None] + rng.normal(0, 0.05, (n, num_steps))
        tracks = np.concatenate([xy, heading[..., None]], -1)
        valid = rng.random((n, num_steps)) > dropout_steps
        for a in np.flatnonzero(rng.random(n) < partial):
            length = int(rng.integers(max(1, num_steps // 4), num_steps + 1))
            start = int(rng.integers(0, num_steps - length + 1))
            valid[a, :start] = False
            valid[a, start + length:] = False
        valid[:2] = True
        attrs = np.zeros((n, info.node_attr_dim), np.float32)
        if info.node_attr_dim and info.has_attributes.get("robot"):
            attrs[0] = rng.normal(0, 1, info.node_attr_dim)
        labels = rng.integers(-1, 3, n)
        labels[0] = -1
        out.append(Scenario(tau=tau, tracks=tracks, valid=valid, node_attrs=attrs,
                            node_labels={"observed": labels}, group=f"g{w % 7}", rate=info.rate or 2.5))
    return out


def make_batch(windows: list[Scenario], info, pad_to: int | None = None,
               window_index=None, scaler=None, num_steps: int | None = None,
               dataset_id=None) -> SimpleNamespace:
    """Collate windows into a padded Batch-like namespace (torch tensors).

    ``info``: one :class:`DatasetInfo` for all windows, or a list with one per window (a mixed
    batch: ``dataset`` is then ``None`` and ``dataset_id`` names each window's dataset).
    ``num_steps``: resample every window to this many steps first (``stars.graph``).
    """
    from stars.graph import resample_to_steps

    infos = list(info) if isinstance(info, (list, tuple)) else [info] * len(windows)
    b = len(windows)
    tracks_valid = []
    for w in windows:
        if num_steps is not None and w.num_steps != num_steps:
            tracks_valid.append(resample_to_steps(w.tracks, w.valid, num_steps))
        else:
            tracks_valid.append((w.tracks, w.valid))
    n = max([w.num_agents for w in windows] + [pad_to or 0])
    t = max(tv[0].shape[1] for tv in tracks_valid)
    d_v = max(i.node_attr_dim for i in infos)
    tau = np.zeros((b, n), np.int64)
    attrs = np.zeros((b, n, d_v), np.float32)
    node_mask = np.zeros((b, n), bool)
    has_attrs = np.zeros((b, n), bool)
    is_robot = np.zeros((b, n), bool)
    node_valid = np.zeros((b, n, t), bool)
    feats = np.zeros((b, n, n, t, 8), np.float32)
    emask = np.zeros((b, n, n, t), bool)
    labels = np.full((b, n), -1, np.int64)
    for k, (w, (tr, va), inf) in enumerate(zip(windows, tracks_valid, infos, strict=True)):
        m, s = w.num_agents, tr.shape[1]
        f, em = edge_features(tr, va)
        if scaler is not None:
            f = scaler.transform(f, em)
        tau[k, :m], node_mask[k, :m], node_valid[k, :m, :s] = w.tau, True, va
        attrs[k, :m, :inf.node_attr_dim] = w.node_attrs
        has_attrs[k, :m] = inf.has_attributes_mask(w.tau)
        is_robot[k, :m] = w.tau == inf.robot_code
        feats[k, :m, :m, :s], emask[k, :m, :m, :s] = f, em
        if "observed" in w.node_labels:
            labels[k, :m] = w.node_labels["observed"]
    pair = np.argwhere(emask.any(-1))
    names = {i.name for i in infos}
    return SimpleNamespace(
        tau=torch.from_numpy(tau), node_attrs=torch.from_numpy(attrs),
        has_attrs=torch.from_numpy(has_attrs), node_mask=torch.from_numpy(node_mask),
        node_valid=torch.from_numpy(node_valid), edge_feats=torch.from_numpy(feats),
        edge_mask=torch.from_numpy(emask), pair_index=torch.from_numpy(pair).long(),
        is_robot=torch.from_numpy(is_robot),
        node_labels={"observed": torch.from_numpy(labels)}, graph_labels={}, pair_labels={},
        window_index=torch.as_tensor(np.arange(b) if window_index is None else window_index),
        dataset=infos[0].name if len(names) == 1 else None,
        dataset_id=None if dataset_id is None else torch.as_tensor(dataset_id),
        info=infos[0] if len(names) == 1 else None,
    )
