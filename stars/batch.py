"""Batches: a torch Dataset over stores and a collate into dense padded tensors.

Graphs are small and complete (N up to about 31), so a batch is dense and padded to the
largest N (and T) in it; padded agents and steps are invalid, so their edge features are
zero and masked. Edge features are computed from the tracks on loading
(:func:`stars.graph.edge_features`, in numpy over the padded batch) and scaled by the
dataset's :class:`stars.graph.EdgeScaler` when one is given. ``pair_index`` lists the directed
pairs valid at one step at least, so that the edge encoder can pack only those.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from dataclasses import dataclass, fields

import numpy as np
import torch

from stars.errors import UserError
from stars.graph import EdgeScaler, edge_features, resample, resample_to_steps
from stars.record import DatasetInfo, Scenario
from stars.store import Store


@dataclass
class Window:
    """One item of a :class:`WindowDataset`: a scenario and where it came from."""

    scenario: Scenario
    """The window (already resampled when the dataset asks for it)."""
    index: int
    """Index of the window in its store."""
    dataset_id: int
    """Index of its dataset among the WindowDataset's distinct datasets."""
    info: DatasetInfo
    """Its dataset's info."""
    scaler: EdgeScaler | None = None
    """The scaler that :func:`collate` applies (the dataset's)."""


@dataclass
class Batch:
    """A dense padded batch (torch tensors). ``B`` windows, ``N``/``T`` = largest in the batch."""

    tau: torch.Tensor
    """``[B, N] long`` agent types (padding 0; use ``node_mask``)."""
    node_attrs: torch.Tensor
    """``[B, N, d_v] float32`` node attributes (zero where none)."""
    has_attrs: torch.Tensor
    """``[B, N] bool`` node carries real attributes (dataset/type flag, false on padding)."""
    node_mask: torch.Tensor
    """``[B, N] bool`` real (non-padding) node."""
    node_valid: torch.Tensor
    """``[B, N, T] bool`` valid mask ``m``."""
    edge_feats: torch.Tensor
    """``[B, N, N, T, 8] float32`` edge features ``[i, j]`` = j seen from i (scaled with a scaler)."""
    edge_mask: torch.Tensor
    """``[B, N, N, T] bool`` edge mask ``M``."""
    pair_index: torch.Tensor
    """``[E, 3] long`` (b, i, j) of directed pairs valid at one step at least, in (b, i, j) order."""
    is_robot: torch.Tensor
    """``[B, N] bool`` node is the robot type (false on padding)."""
    node_labels: dict[str, torch.Tensor]
    """``{name: [B, N] long}`` (-1 = none or padding)."""
    graph_labels: dict[str, torch.Tensor]
    """``{name: [B] long}`` (-1 = none)."""
    pair_labels: dict[str, torch.Tensor]
    """``{name: [B, N, N] long}`` (-1 = none or padding)."""
    window_index: torch.Tensor
    """``[B] long`` index of each window in its store."""
    dataset_id: torch.Tensor
    """``[B] long`` dataset of each window (index into ``info`` when several)."""
    dataset: str | None
    """Dataset name when the whole batch is from one dataset, else ``None``."""
    info: DatasetInfo | tuple[DatasetInfo, ...]
    """The DatasetInfo, or a tuple of them indexed by ``dataset_id`` when mixed."""

    @property
    def batch_size(self) -> int:
        return int(self.tau.shape[0])

    @property
    def num_nodes(self) -> int:
        return int(self.tau.shape[1])

    @property
    def num_steps(self) -> int:
        return int(self.node_valid.shape[2])

    def to(self, device, non_blocking: bool = False) -> Batch:
        """The batch with every tensor on ``device``."""
        out = {}
        for f in fields(self):
            v = getattr(self, f.name)
            if isinstance(v, torch.Tensor):
                v = v.to(device, non_blocking=non_blocking)
            elif isinstance(v, dict):
                v = {k: t.to(device, non_blocking=non_blocking) for k, t in v.items()}
            out[f.name] = v
        return Batch(**out)


# --------------------------------------------------------------------------- dataset

def _as_stores(stores) -> list[Store]:
    if isinstance(stores, (str, os.PathLike, Store)):
        stores = [stores]
    out = [s if isinstance(s, Store) else Store(s) for s in stores]
    if not out:
        raise UserError("no stores given")
    return out


def resample_window(sc: Scenario, num_steps: int | None = None, rate: float | None = None) -> Scenario:
    """``sc`` on ``num_steps`` steps over the same span (``rate`` None) or at ``rate`` Hz."""
    t = sc.num_steps
    if rate is None:
        if num_steps is None or num_steps == t:
            return sc
        tracks, valid = resample_to_steps(sc.tracks, sc.valid, num_steps)
        new_rate = sc.rate * (num_steps - 1) / (t - 1) if t > 1 and num_steps > 1 else sc.rate
    else:
        if rate == sc.rate and (num_steps is None or num_steps == t):
            return sc
        tracks, valid = resample(sc.tracks, sc.valid, sc.rate, rate, num_steps=num_steps)
        new_rate = float(rate)
    return Scenario(tau=sc.tau, tracks=tracks, valid=valid, node_attrs=sc.node_attrs, node_labels=sc.node_labels,
                    graph_labels=sc.graph_labels, pair_labels=sc.pair_labels, walls=sc.walls, group=sc.group,
                    rate=new_rate, t0=sc.t0, meta=sc.meta)


class WindowDataset(torch.utils.data.Dataset):
    """Windows of one or several stores, optionally one split, resampled and scaled on load.

    Args:
        stores: a path, a :class:`Store`, or a list of them.
        split: ``"train"``/``"val"``/``"test"`` or ``None`` for all windows.
        scaler: an :class:`EdgeScaler` applied by :func:`collate`.
        num_steps: resample every window to this many steps (over its span unless ``rate``).
        rate: resample every window to this rate (Hz).
    """

    def __init__(self, stores, split: str | None = None, scaler: EdgeScaler | None = None,
                 num_steps: int | None = None, rate: float | None = None):
        self.stores = _as_stores(stores)
        self.split = split
        self.scaler = scaler
        self.num_steps = num_steps
        self.rate = rate
        keys, self.infos, self._store_dataset = {}, [], []
        for st in self.stores:
            key = st.info.to_json()
            if key not in keys:
                keys[key] = len(self.infos)
                self.infos.append(st.info)
            self._store_dataset.append(keys[key])
        idx = [st.indices(split) for st in self.stores]
        self._store_of = np.concatenate([np.full(len(i), s, np.int64) for s, i in enumerate(idx)])
        self._index = np.concatenate(idx).astype(np.int64)

    def __len__(self) -> int:
        return int(self._index.size)

    def __getitem__(self, k: int) -> Window:
        s, i = int(self._store_of[k]), int(self._index[k])
        st = self.stores[s]
        sc = resample_window(st[i], self.num_steps, self.rate)
        return Window(sc, i, self._store_dataset[s], st.info, self.scaler)

    @property
    def num_agents(self) -> np.ndarray:
        """``[len]`` N of every window (e.g. for bucketing)."""
        return np.concatenate([st.num_agents for st in self.stores])[self._flat()]

    def _flat(self) -> np.ndarray:
        starts = np.cumsum([0] + [len(st) for st in self.stores[:-1]])
        return starts[self._store_of] + self._index

    def collate(self, windows: Sequence[Window]) -> Batch:
        return collate(windows, scaler=self.scaler)


# --------------------------------------------------------------------------- collate

def pad_windows(windows: Sequence[Window]) -> dict[str, np.ndarray]:
    """Numpy padding of windows: tracks ``[B,N,T,3]``, valid, tau, node_mask, node_attrs."""
    b = len(windows)
    n = max(w.scenario.num_agents for w in windows)
    t = max(w.scenario.num_steps for w in windows)
    dv = max(w.info.node_attr_dim for w in windows)
    tracks = np.zeros((b, n, t, 3), np.float32)
    valid = np.zeros((b, n, t), bool)
    tau = np.zeros((b, n), np.int64)
    mask = np.zeros((b, n), bool)
    attrs = np.zeros((b, n, dv), np.float32)
    has_attrs = np.zeros((b, n), bool)
    is_robot = np.zeros((b, n), bool)
    for k, w in enumerate(windows):
        sc = w.scenario
        ni, ti = sc.num_agents, sc.num_steps
        tracks[k, :ni, :ti] = sc.tracks
        valid[k, :ni, :ti] = sc.valid
        tau[k, :ni] = sc.tau
        mask[k, :ni] = True
        attrs[k, :ni, : sc.node_attrs.shape[1]] = sc.node_attrs
        has_attrs[k, :ni] = w.info.has_attributes_mask(sc.tau)
        is_robot[k, :ni] = sc.tau == w.info.robot_code
    return dict(tracks=tracks, valid=valid, tau=tau, node_mask=mask, node_attrs=attrs,
                has_attrs=has_attrs, is_robot=is_robot)


def padded_edge_features(windows: Sequence[Window], padded: dict[str, np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """Edge features ``[B, N, N, T, 8]`` and mask of the padded batch.

    Each window is featurised at its own N and T and placed in the zero padding: identical to
    featurising the padded batch (padded agents and steps are invalid, so their edges are zero
    and masked) at a fraction of the cost when N varies (the work grows with N^2).
    """
    b, n, t = padded["valid"].shape
    if all(w.scenario.num_agents == n and w.scenario.num_steps == t for w in windows):
        return edge_features(padded["tracks"], padded["valid"])
    feats = np.zeros((b, n, n, t, 8), np.float32)
    mask = np.zeros((b, n, n, t), bool)
    for k, w in enumerate(windows):
        sc = w.scenario
        ni, ti = sc.num_agents, sc.num_steps
        feats[k, :ni, :ni, :ti], mask[k, :ni, :ni, :ti] = edge_features(sc.tracks, sc.valid)
    return feats, mask


def _as_windows(items, info: DatasetInfo | None) -> list[Window]:
    out = []
    for k, it in enumerate(items):
        if isinstance(it, Window):
            out.append(it)
        elif isinstance(it, Scenario):
            if info is None:
                raise TypeError("collate: plain Scenario items need info=")
            out.append(Window(it, k, 0, info))
        else:
            raise TypeError(f"collate: expected Window or Scenario items, got {type(it).__name__}")
    if not out:
        raise ValueError("collate: empty batch")
    return out


def collate(items: Sequence[Window | Scenario], scaler: EdgeScaler | None = None,
            info: DatasetInfo | None = None, scale: bool = True) -> Batch:
    """Dense padded :class:`Batch` of windows (see the field docs for shapes).

    ``scaler`` defaults to the items' own (a :class:`WindowDataset`'s); ``scale=False`` gives
    raw edge features. Plain :class:`Scenario` items need ``info``.
    """
    windows = _as_windows(items, info)
    if scaler is None:
        scaler = windows[0].scaler
    if not scale:
        scaler = None
    p = pad_windows(windows)
    feats, emask = padded_edge_features(windows, p)
    if scaler is not None:
        feats = scaler.transform(feats, emask)
    pair_index = np.argwhere(emask.any(axis=-1))
    b, n = p["tau"].shape

    infos: dict[int, DatasetInfo] = {}
    for w in windows:
        infos.setdefault(w.dataset_id, w.info)
    node_names = sorted({k for i in infos.values() for k in i.node_label_vocabs})
    graph_names = sorted({k for i in infos.values() for k in i.graph_label_vocabs})
    pair_names = sorted({k for i in infos.values() for k in i.pair_label_vocabs})
    node_labels = {k: np.full((b, n), -1, np.int64) for k in node_names}
    graph_labels = {k: np.full(b, -1, np.int64) for k in graph_names}
    pair_labels = {k: np.full((b, n, n), -1, np.int64) for k in pair_names}
    for r, w in enumerate(windows):
        sc = w.scenario
        ni = sc.num_agents
        for k, v in sc.node_labels.items():
            node_labels[k][r, :ni] = v
        for k, v in sc.graph_labels.items():
            graph_labels[k][r] = v
        for k, v in sc.pair_labels.items():
            pair_labels[k][r, :ni, :ni] = v

    names = {i.name for i in infos.values()}
    if len(infos) == 1:
        batch_info = next(iter(infos.values()))
    else:
        top = max(infos) + 1
        batch_info = tuple(infos.get(d) for d in range(top))
    t = torch.from_numpy
    return Batch(
        tau=t(p["tau"]), node_attrs=t(p["node_attrs"]), has_attrs=t(p["has_attrs"]),
        node_mask=t(p["node_mask"]), node_valid=t(p["valid"]), edge_feats=t(np.ascontiguousarray(feats)),
        edge_mask=t(emask), pair_index=t(pair_index.astype(np.int64)), is_robot=t(p["is_robot"]),
        node_labels={k: t(v) for k, v in node_labels.items()},
        graph_labels={k: t(v) for k, v in graph_labels.items()},
        pair_labels={k: t(v) for k, v in pair_labels.items()},
        window_index=torch.tensor([w.index for w in windows], dtype=torch.long),
        dataset_id=torch.tensor([w.dataset_id for w in windows], dtype=torch.long),
        dataset=names.pop() if len(names) == 1 else None,
        info=batch_info,
    )


# --------------------------------------------------------------------------- scaler, loader

def fit_scaler(source, split: str | None = "train", num_steps: int | None = None, rate: float | None = None,
               chunk: int = 64, progress: bool = False) -> EdgeScaler:
    """Fit an :class:`EdgeScaler` on the valid edges of the ``split`` windows, streaming.

    ``source`` is a :class:`WindowDataset` (its split and resampling are used) or what
    :class:`WindowDataset` takes (stores/paths, with ``split``, ``num_steps``, ``rate``).
    Windows are read ``chunk`` at a time; only masked (valid) edges count.
    """
    ds = source if isinstance(source, WindowDataset) else WindowDataset(source, split=split, num_steps=num_steps,
                                                                         rate=rate)
    if len(ds) == 0:
        raise UserError(f"fit_scaler: no {ds.split or ''} windows to fit the edge scaler on".replace("  ", " "))
    scaler = EdgeScaler()
    starts = range(0, len(ds), chunk)
    if progress:
        from tqdm import tqdm

        starts = tqdm(starts, desc="fitting edge scaler", unit="chunk", leave=False)
    for s in starts:
        ws = [ds[k] for k in range(s, min(s + chunk, len(ds)))]
        feats, mask = padded_edge_features(ws, pad_windows(ws))
        scaler.partial_fit(feats, mask)
    if not scaler.fitted:
        raise UserError("fit_scaler: the windows hold no valid edge")
    return scaler


def make_loader(dataset: WindowDataset, batch_size: int = 32, shuffle: bool = True, seed: int = 0,
                num_workers: int = 0, drop_last: bool = False) -> torch.utils.data.DataLoader:
    """A DataLoader of :class:`Batch` es with a seeded order.

    Shuffling draws from ``torch.Generator().manual_seed(seed)``; under
    ``torch.distributed`` a ``DistributedSampler`` (same seed) gives each rank its share
    (call ``loader.sampler.set_epoch(epoch)`` each epoch).
    """
    gen = torch.Generator()
    gen.manual_seed(int(seed))
    sampler = None
    if torch.distributed.is_available() and torch.distributed.is_initialized():
        sampler = torch.utils.data.distributed.DistributedSampler(dataset, shuffle=shuffle, seed=int(seed),
                                                                  drop_last=drop_last)
        shuffle = False
    return torch.utils.data.DataLoader(
        dataset, batch_size=batch_size, shuffle=shuffle if sampler is None else False, sampler=sampler,
        collate_fn=dataset.collate, num_workers=num_workers, drop_last=drop_last, generator=gen,
        persistent_workers=num_workers > 0,
    )
