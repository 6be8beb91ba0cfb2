"""``stars encode``: frozen per-node latents ``mu`` of a store under a pretrained run.

Programmatic use (the evaluation harness)::

    from stars.encode import encode_store, encode_pairs
    lat = encode_store("runs/demo", "sns.h5", split="test")   # Latents
    lat.mu[lat.window == 3]                                     # nodes of window 3
    pairs = encode_pairs("runs/demo", "sns.h5")                 # PairLatents (edge encoder)

``Latents`` holds one row per valid node (``node_mask``) of every encoded window: ``mu [M, d_z]``
float32 and ``window``, ``node``, ``tau`` to join labels back (``store[window].node_labels[..]
[node]``). ``PairLatents`` holds the temporal edge encoder's pooled output (before message
passing) of every valid directed pair, with ``window, i, j`` ("j seen from i").

The output file of ``stars encode`` (HDF5, written atomically) has datasets ``mu``, ``window``,
``node``, ``tau`` and attributes ``run``, ``store``, ``dataset``, ``config``.
"""

from __future__ import annotations

import json
import numbers
import os
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from stars.errors import UserError
from stars.io import atomic_path


@dataclass
class PairLatents:
    """Pooled temporal edge embeddings of valid directed pairs."""

    embedding: np.ndarray
    """``[P, d_hidden] float32`` edge-encoder output (before message passing)."""
    window: np.ndarray
    """``[P] int64`` window index in the store."""
    i: np.ndarray
    """``[P] int64`` destination (observer) node."""
    j: np.ndarray
    """``[P] int64`` source (observed) node."""


@dataclass
class Latents:
    """Frozen per-node posterior means of a store's windows."""

    mu: np.ndarray
    """``[M, d_z] float32`` posterior mean of every valid node."""
    window: np.ndarray
    """``[M] int64`` window index in the store."""
    node: np.ndarray
    """``[M] int64`` node index within its window."""
    tau: np.ndarray
    """``[M] int64`` agent type code (the store's ``agent_types``)."""
    dataset: str = ""
    """Dataset name of the store."""
    pairs: PairLatents | None = None
    """Pair-level edge embeddings when requested (``with_pairs=True``)."""

    @property
    def edge_embedding(self) -> PairLatents:
        if self.pairs is None:
            raise UserError("these latents were encoded without pairs; use encode_pairs() or with_pairs=True")
        return self.pairs

    def __len__(self) -> int:
        return int(self.mu.shape[0])


def _loaded(run):
    """``(model, config, scaler)`` of a run folder, a :class:`stars.train.Run`, or a
    ``(model, config, scaler, infos)`` tuple (e.g. an untrained encoder of a run's architecture)."""
    from stars.train import load_run

    if isinstance(run, (str, os.PathLike)):
        run = load_run(run)
    model, cfg, scaler = run[0], run[1], run[2]
    return model, cfg, scaler


def _iterate(run, store_path, batch_size: int, split, progress: bool):
    """Yield ``(batch, out)`` for the store's windows, in store order, eval mode."""
    import torch
    from tqdm import tqdm

    from stars.batch import Loader, WindowDataset
    from stars.store import Store
    from stars.train import to_device

    if isinstance(batch_size, bool) or not isinstance(batch_size, numbers.Integral) or batch_size < 1:
        raise UserError(f"--batch-size {batch_size}: expected at least 1")
    model, cfg, scaler = _loaded(run)
    store = Store(store_path)
    name = store.info.name
    if cfg.variant == "he" and name not in model.datasets:
        raise UserError(f"{store_path}: dataset {name!r} is not one the run was trained on "
                        f"({', '.join(sorted(model.datasets))})")
    if cfg.variant == "ho":
        # Ho shares every component, but the attribute layout must fit the projection.
        if name not in model.datasets and store.info.node_attr_dim > model.node_attr_dim:
            raise UserError(f"{store_path}: dataset {name!r} has d_v={store.info.node_attr_dim}; "
                            f"the run's Ho model takes at most {model.node_attr_dim}")
    else:
        spec = model.datasets[name]
        t_max = int(np.max(store.num_steps)) if len(store) else 0
        if t_max > spec.num_steps:
            raise UserError(f"{store_path}: windows of {t_max} steps; the run's {name!r} encoder takes {spec.num_steps}")
    # the windows as the model was fitted on them (Ho resampled, scaled), in store order
    data = Loader.for_config(WindowDataset.for_config(store, cfg, split, scaler=scaler), cfg,
                             shuffle=False, rank=0, world_size=1, batch_size=batch_size)
    device = next(model.parameters()).device
    with torch.no_grad():
        for batch in tqdm(data.batches(0), total=data.num_batches(0), desc="encode", disable=not progress,
                          leave=False, file=sys.stderr):
            batch = to_device(batch, device)
            yield batch, model(batch)
    store.close()


def _finite(name: str, x: np.ndarray, window: np.ndarray, store_path) -> np.ndarray:
    bad = ~np.isfinite(x).all(axis=1)
    if bad.any():
        wins = np.unique(window[bad])
        shown = ", ".join(str(w) for w in wins[:5]) + (" ..." if len(wins) > 5 else "")
        raise UserError(f"{store_path}: {int(bad.sum())} of {len(x)} {name} are not finite (windows {shown}); "
                        "the store holds non-finite values or the run diverged; nothing written")
    return x


def encode_store(run_dir_or_loaded, store_path, batch_size: int = 64, split: str | None = None,
                 with_pairs: bool = False, progress: bool = False) -> Latents:
    """Per-node ``mu`` of every window of ``split`` (all when ``None``) of a store."""
    from stars.store import Store

    with Store(store_path) as s:
        dataset = s.info.name
    mus, wins, nodes, taus = [], [], [], []
    pe, pw, pi, pj = [], [], [], []
    for batch, out in _iterate(run_dir_or_loaded, store_path, batch_size, split, progress):
        b, n = np.nonzero(batch.node_mask.cpu().numpy())
        mus.append(out["mu"].float().cpu().numpy()[b, n])
        wins.append(batch.window_index.cpu().numpy()[b])
        nodes.append(n)
        taus.append(batch.tau.cpu().numpy()[b, n])
        if with_pairs:
            p = batch.pair_index.cpu().numpy()
            pe.append(out["edge_embedding"].float().cpu().numpy())
            pw.append(batch.window_index.cpu().numpy()[p[:, 0]])
            pi.append(p[:, 1])
            pj.append(p[:, 2])
    if not mus:
        raise UserError(f"{store_path}: no windows to encode" + (f" in split {split!r}" if split else ""))
    cat = lambda xs, dt: np.concatenate(xs).astype(dt)  # noqa: E731
    pairs = None
    mu, window = cat(mus, np.float32), cat(wins, np.int64)
    _finite("latents", mu, window, store_path)
    if with_pairs:
        pairs = PairLatents(cat(pe, np.float32), cat(pw, np.int64), cat(pi, np.int64), cat(pj, np.int64))
        _finite("pair embeddings", pairs.embedding, pairs.window, store_path)
    return Latents(mu, window, cat(nodes, np.int64), cat(taus, np.int64), dataset=dataset, pairs=pairs)


def encode_pairs(run_dir_or_loaded, store_path, batch_size: int = 64, split: str | None = None,
                 progress: bool = False) -> PairLatents:
    """Pooled temporal edge-encoder outputs of every valid directed pair, with (window, i, j)."""
    return encode_store(run_dir_or_loaded, store_path, batch_size, split, with_pairs=True,
                        progress=progress).pairs


def write_latents(path, lat: Latents, attrs: dict) -> Path:
    """Write ``lat`` to an HDF5 file atomically."""
    import h5py

    path = Path(path)
    with atomic_path(path) as tmp, h5py.File(tmp, "w") as f:
        for k in ("mu", "window", "node", "tau"):
            f.create_dataset(k, data=getattr(lat, k), compression="gzip")
        if lat.pairs is not None:
            g = f.create_group("pairs")
            for k in ("embedding", "window", "i", "j"):
                g.create_dataset(k, data=getattr(lat.pairs, k), compression="gzip")
        f.attrs["dataset"] = lat.dataset
        for k, v in attrs.items():
            f.attrs[k] = v
    return path


def read_latents(path) -> Latents:
    import h5py

    try:
        with h5py.File(path, "r") as f:
            pairs = None
            if "pairs" in f:
                g = f["pairs"]
                pairs = PairLatents(*(g[k][()] for k in ("embedding", "window", "i", "j")))
            return Latents(f["mu"][()], f["window"][()], f["node"][()], f["tau"][()],
                           dataset=str(f.attrs.get("dataset", "")), pairs=pairs)
    except (OSError, KeyError) as e:
        raise UserError(f"{path}: not a latents file ({e})") from None


def add_arguments(parser):
    parser.add_argument("--run", required=True, help="run folder written by stars pretrain")
    parser.add_argument("--data", required=True, metavar="STORE.h5", help="store to encode")
    parser.add_argument("--out", required=True, help="output HDF5 file, e.g. latents.h5")
    parser.add_argument("--split", default=None, choices=["train", "val", "test"], help="only this split")
    parser.add_argument("--batch-size", type=int, default=64)
    parser.add_argument("--pairs", action="store_true", help="also write pooled edge embeddings of pairs")
    parser.add_argument("--no-progress", action="store_true")
    parser.add_argument("--threads", type=int, default=None,
                        help="torch CPU threads (default: torch's; use 1 on a shared machine)")


def run(args) -> int:
    for opt, v in (("--batch-size", args.batch_size), ("--threads", args.threads)):
        if v is not None and v < 1:
            raise UserError(f"{opt} {v}: expected at least 1")
    if args.threads:
        import torch

        torch.set_num_threads(args.threads)
    from stars.train import load_run

    loaded = load_run(args.run)
    lat = encode_store(loaded, args.data, batch_size=args.batch_size, split=args.split,
                       with_pairs=args.pairs, progress=not args.no_progress)
    out = write_latents(args.out, lat, {"run": str(Path(args.run).resolve()),
                                        "store": str(Path(args.data).resolve()),
                                        "config": json.dumps(loaded.config.to_dict())})
    extra = f" and {len(lat.pairs.window)} pair embeddings" if lat.pairs is not None else ""
    print(f"wrote {out}: mu [{lat.mu.shape[0]}, {lat.mu.shape[1]}] of {len(np.unique(lat.window))} windows{extra}")
    return 0
