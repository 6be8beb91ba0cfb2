"""Batches: a torch Dataset over stores and a collate into dense padded tensors.

Graphs are small and complete (N up to about 31), so a batch is dense and padded to the
largest N (and T) in it; padded agents and steps are invalid, so their edge features are
zero and masked. Edge features are computed from the tracks on loading
(:func:`stars.graph.edge_features`, in numpy over the padded batch) and scaled by the
dataset's :class:`stars.graph.EdgeScaler` when one is given. ``pair_index`` lists the directed
pairs valid at one step at least, so that the edge encoder can pack only those; with
``edge_knn = k > 0`` (a run's configuration, :meth:`WindowDataset.for_config`) it lists only each
observer's ``k`` nearest sources plus every robot pair (:func:`stars.model.sparsity.knn_pair_index`,
chosen here on the raw features, before scaling). ``pair_index`` is the model's edge set: every
model path reads pairs from it, while ``edge_feats``/``edge_mask`` stay dense over all pairs.

Every reader of windows goes through here: a :class:`WindowDataset` (stores, split,
resampling, optional cache), an :class:`stars.sampler.EpochSampler` (sequential, shuffled,
class-balanced, DDP-sharded) and :func:`collate`, joined by :class:`Loader` (pretraining,
encoding, the viewer, the supervised baseline) or :func:`make_loader` (a torch DataLoader).
:func:`fit_scaler` is the one way an :class:`EdgeScaler` is fitted.
"""

from __future__ import annotations

import os
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, fields

import numpy as np
import torch

from stars.errors import UserError
from stars.graph import EdgeScaler, edge_features, resample, resample_to_steps
from stars.record import DatasetInfo, Scenario
from stars.sampler import EpochSampler, adaptive_mix, shard  # noqa: F401  (part of this API)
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
    """``[E, 3] long`` (b, i, j) of the model's directed pairs, in (b, i, j) order: valid at one step at least (with ``edge_knn``: only the kept ones)."""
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
        cache: keep every window read (after resampling) in memory, so that a training run
            reads each window from its store once.
        edge_knn: ``k > 0`` makes :func:`collate` keep each observer's ``k`` nearest sources plus
            every robot pair in ``pair_index`` (0: every valid pair, the paper's graph).

    Positions ``0 .. len - 1`` run over the stores in the order given, each store's windows in
    store order; :meth:`subset` keeps some of them.
    """

    def __init__(self, stores, split: str | None = None, scaler: EdgeScaler | None = None,
                 num_steps: int | None = None, rate: float | None = None, cache: bool = False,
                 edge_knn: int = 0):
        self.stores = _as_stores(stores)
        self.edge_knn = int(edge_knn)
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
        self._cache: dict[tuple[int, int], Scenario] | None = {} if cache else None

    @classmethod
    def for_config(cls, stores, config, split: str | None = None, scaler: EdgeScaler | None = None,
                   cache: bool = False) -> WindowDataset:
        """The windows as a model of ``config`` (a :class:`stars.config.StarsConfig`) sees them:
        STARS-Ho resamples every window to ``config.num_steps``, STARS-He keeps each dataset's own;
        batches carry the configuration's edge set (``config.edge_knn``)."""
        steps = config.num_steps if config.variant == "ho" else None
        return cls(stores, split=split, scaler=scaler, num_steps=steps, cache=cache, edge_knn=config.edge_knn)

    def __len__(self) -> int:
        return int(self._index.size)

    def __getitem__(self, k: int) -> Window:
        s, i = int(self._store_of[k]), int(self._index[k])
        st = self.stores[s]
        if self._cache is None:
            sc = resample_window(st[i], self.num_steps, self.rate)
        else:
            sc = self._cache.get((s, i))
            if sc is None:
                sc = self._cache[(s, i)] = resample_window(st[i], self.num_steps, self.rate)
        return Window(sc, i, self._store_dataset[s], st.info, self.scaler)

    def __getstate__(self):
        # a DataLoader worker starts with an empty cache (stores reopen themselves in the worker)
        state = dict(self.__dict__)
        if state["_cache"] is not None:
            state["_cache"] = {}
        return state

    def subset(self, positions) -> WindowDataset:
        """The windows at ``positions`` (in that order), sharing the stores and the cache."""
        pos = np.asarray(positions, dtype=np.int64).reshape(-1)
        out = object.__new__(type(self))
        out.__dict__.update(self.__dict__)
        out._store_of, out._index = self._store_of[pos], self._index[pos]
        return out

    @property
    def store_of(self) -> np.ndarray:
        """``[len]`` store (index into ``stores``) of every position."""
        return self._store_of

    @property
    def window_index(self) -> np.ndarray:
        """``[len]`` index of every position's window in its store."""
        return self._index

    @property
    def dataset_ids(self) -> np.ndarray:
        """``[len]`` dataset (index into ``infos``) of every position."""
        return np.asarray(self._store_dataset, np.int64)[self._store_of]

    @property
    def num_agents(self) -> np.ndarray:
        """``[len]`` N of every window (e.g. for bucketing)."""
        return np.concatenate([st.num_agents for st in self.stores])[self._flat()]

    def _flat(self) -> np.ndarray:
        starts = np.cumsum([0] + [len(st) for st in self.stores[:-1]])
        return starts[self._store_of] + self._index

    def window_classes(self, label: str) -> np.ndarray:
        """``[len]`` class of every window for the class-balanced sampler: the rarest class of
        node label ``label`` among its labelled nodes (-1: none, or a store without the label).

        "Rarest" counts the nodes of this dataset's windows in each store.
        """
        out = np.full(len(self), -1, np.int64)
        for s, store in enumerate(self.stores):
            at = np.flatnonzero(self._store_of == s)
            idx = self._index[at]
            if label not in store.info.node_label_vocabs or not len(idx):
                continue
            lab = store.node_label_array(label)
            win = np.repeat(np.arange(len(store)), store.num_agents)
            sel = np.isin(win, idx) & (lab >= 0)
            counts = np.bincount(lab[sel], minlength=len(store.info.node_label_vocabs[label]))
            big = np.iinfo(np.int64).max
            rank = np.where(sel, counts[np.maximum(lab, 0)], big)
            cls = np.full(len(store), -1, np.int64)
            # the rarest class per window: sort rows by (window, rank) and take each first
            order = np.lexsort((rank, win))
            first = order[np.r_[0, np.flatnonzero(np.diff(win[order])) + 1]]
            have = rank[first] < big
            cls[win[first][have]] = lab[first][have]
            out[at] = cls[idx]
        return out

    def collate(self, windows: Sequence[Window]) -> Batch:
        return collate(windows, scaler=self.scaler, edge_knn=self.edge_knn)

    def batch(self, positions) -> Batch:
        """The collated :class:`Batch` of the windows at ``positions``."""
        return self.collate([self[int(k)] for k in positions])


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
            info: DatasetInfo | None = None, scale: bool = True, edge_knn: int = 0) -> Batch:
    """Dense padded :class:`Batch` of windows (see the field docs for shapes).

    ``scaler`` defaults to the items' own (a :class:`WindowDataset`'s); ``scale=False`` gives
    raw edge features. Plain :class:`Scenario` items need ``info``. ``edge_knn = k > 0``:
    ``pair_index`` keeps each observer's ``k`` nearest sources (closest approach over the
    window, on the raw features) plus every pair with the robot; ``k >= N - 1`` gives every
    valid pair, as ``0`` does.
    """
    windows = _as_windows(items, info)
    if scaler is None:
        scaler = windows[0].scaler
    if not scale:
        scaler = None
    p = pad_windows(windows)
    feats, emask = padded_edge_features(windows, p)
    if edge_knn > 0:  # distances need the raw features: select before scaling
        from stars.model.sparsity import knn_pair_index

        pair_index = knn_pair_index(feats, emask, p["is_robot"], int(edge_knn))
    else:
        pair_index = np.argwhere(emask.any(axis=-1))
    if scaler is not None:
        if hasattr(scaler, "scalers"):  # DatasetScalers: each window by its dataset's scaler
            feats = scaler.transform(feats, emask, [w.info.name for w in windows])
        else:
            feats = scaler.transform(feats, emask)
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
               progress: bool = False, config=None):
    """Fit an :class:`EdgeScaler` on the valid edges of the ``split`` windows, streaming.

    ``source`` is a :class:`WindowDataset` (its windows, split and resampling are used: a
    training run fits on the windows as the model sees them) or what :class:`WindowDataset`
    takes (stores/paths, with ``split``, ``num_steps``, ``rate``). Each window is featurised at
    its own N and T and added in dataset order; only masked (valid) edges count. This is the
    one scaler-fitting path (pretraining uses it).

    ``config`` (a :class:`stars.config.StarsConfig`) picks the scaler: ``edge_scaler`` (its
    kind) and ``edge_scaler_per_dataset`` (one :class:`stars.graph.DatasetScalers` entry per
    dataset, fitted on that dataset's windows only, as the paper scales). Without it: one
    standard :class:`EdgeScaler` over every window.
    """
    from stars.graph import DatasetScalers
    ds = source if isinstance(source, WindowDataset) else WindowDataset(source, split=split, num_steps=num_steps,
                                                                         rate=rate)
    what = f"{ds.split} windows" if ds.split else "windows"
    if len(ds) == 0:
        raise UserError(f"no {what} to fit the edge scaler on")
    kw = {} if config is None else dict(kind=config.edge_scaler, clip_quantile=config.edge_clip_quantile)
    per_dataset = config is not None and config.edge_scaler_per_dataset
    if per_dataset:
        scaler = DatasetScalers.new(sorted({st.info.name for st in ds.stores}), **kw)
    else:
        scaler = EdgeScaler(**kw)
    positions = range(len(ds))
    if progress:
        from stars.progress import progress as progress_bar

        positions = progress_bar(positions, desc="edge scaler", unit="window")
    for k in positions:
        w = ds[k]
        target = scaler[w.info.name] if per_dataset else scaler
        target.partial_fit(*edge_features(w.scenario.tracks, w.scenario.valid))
    if not scaler.fitted:
        raise UserError(f"the {what} hold no valid edge (no two agents ever observed together)"
                        + (" in one of the datasets" if per_dataset else ""))
    parts = list(scaler.scalers.values()) if per_dataset else [scaler]
    if not all(np.isfinite(q.sum).all() and np.isfinite(q.sumsq).all() for q in parts):
        for k in range(len(ds)):  # only on this error path: name the first culprit
            w = ds[k]
            f, m = edge_features(w.scenario.tracks, w.scenario.valid)
            if not np.isfinite(f[m]).all():
                raise UserError(f"{ds.stores[int(ds.store_of[k])].path}: window {w.index} gives non-finite "
                                "edge features (non-finite or huge track values at valid steps)")
        raise UserError(f"the {what} give edge features too large to scale (huge track values)")
    return scaler


class Loader:
    """Batches of a :class:`WindowDataset` in the order its :class:`EpochSampler` draws."""

    def __init__(self, dataset: WindowDataset, sampler: EpochSampler):
        self.dataset, self.sampler = dataset, sampler

    @classmethod
    def for_config(cls, dataset: WindowDataset, config, seed: int = 0, shuffle: bool = True,
                   rank: int | None = None, world_size: int | None = None, drop_remainder: bool = True,
                   batch_size: int | None = None) -> Loader:
        """The loader a model of ``config`` trains (``shuffle``) or is evaluated on: its batch
        size, its sampler (``uniform``/``adaptive`` on ``sampler_label``), one dataset per
        batch for STARS-He, ``max_batches_per_epoch``. ``rank``/``world_size`` default to this
        process in the initialised DDP group (:func:`stars.distributed.current`)."""
        if rank is None or world_size is None:
            from stars.distributed import current

            ctx = current()
            rank = ctx.rank if rank is None else rank
            world_size = ctx.world_size if world_size is None else world_size
        c = config
        sampler = EpochSampler(
            dataset.dataset_ids, batch_size or c.batch_size, seed=seed, shuffle=shuffle,
            group_batches=c.variant == "he", classes=lambda: dataset.window_classes(c.sampler_label),
            mix=lambda e: adaptive_mix(e, c.sampler, c.sampler_warmup, c.sampler_ramp, c.sampler_max_mix),
            max_batches=c.max_batches_per_epoch, rank=rank, world_size=world_size,
            drop_remainder=drop_remainder)
        return cls(dataset, sampler)

    def __len__(self) -> int:
        """Windows in the dataset (not batches)."""
        return len(self.dataset)

    def mix(self, epoch: int) -> float:
        return self.sampler.mix(epoch)

    def draw(self, epoch: int) -> list[np.ndarray]:
        """The epoch's batches of positions, before sharding."""
        return self.sampler.draw(epoch)

    def num_batches(self, epoch: int) -> int:
        """This rank's batch count in ``epoch``."""
        return len(self.sampler.batches(epoch))

    def batches(self, epoch: int = 0) -> Iterator[Batch]:
        """This rank's collated batches of ``epoch``."""
        for positions in self.sampler.batches(epoch):
            yield self.dataset.batch(positions)


def make_loader(dataset: WindowDataset, batch_size: int = 32, shuffle: bool = True, seed: int = 0,
                num_workers: int = 0, drop_last: bool = False) -> torch.utils.data.DataLoader:
    """A DataLoader of :class:`Batch` es in the :class:`EpochSampler`'s seeded order.

    Each pass over the loader draws the sampler's next epoch (``loader.batch_sampler.set_epoch``
    pins one). Under ``torch.distributed`` each rank takes its strided shard of the batches
    (with ``drop_last``, the batches that do not fill a round over all ranks are dropped).
    """
    rank, world = 0, 1
    if torch.distributed.is_available() and torch.distributed.is_initialized():
        rank, world = torch.distributed.get_rank(), torch.distributed.get_world_size()
    sampler = EpochSampler(np.zeros(len(dataset), np.int64), batch_size, seed=seed, shuffle=shuffle,
                           rank=rank, world_size=world, drop_remainder=drop_last)
    gen = torch.Generator()
    gen.manual_seed(int(seed))  # worker seeds come from here, not from the global RNG
    return torch.utils.data.DataLoader(
        dataset, batch_sampler=sampler, collate_fn=dataset.collate, num_workers=num_workers,
        generator=gen, persistent_workers=num_workers > 0,
    )
