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
``node``, ``tau`` and attributes ``format`` (``stars-latents/1``), ``run``, ``store``, ``dataset``,
``config``, ``notes`` (JSON list). An existing output is replaced only with ``--force``, and only
when it is a latents file. Whether the run may read the store is :func:`stars.compat.check_compatible`
(``--allow-transfer``: a STARS-Ho run on another dataset).
"""

from __future__ import annotations

import json
import numbers
import os
import sys
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from stars.errors import UserError
from stars.io import atomic_h5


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
    notes: list[str] = field(default_factory=list)
    """What differs between the run's training data and the store (:func:`stars.compat.check_compatible`)."""

    @property
    def edge_embedding(self) -> PairLatents:
        if self.pairs is None:
            raise UserError("these latents were encoded without pairs; use encode_pairs() or with_pairs=True")
        return self.pairs

    def __len__(self) -> int:
        return int(self.mu.shape[0])


def _loaded(run):
    """A run folder loaded as a :class:`stars.train.Run`; a ``Run`` or a ``(model, config, scaler,
    infos)`` tuple (e.g. an untrained encoder of a run's architecture) as it is."""
    from stars.train import load_run

    return load_run(run) if isinstance(run, (str, os.PathLike)) else run


def _iterate(run, store_path, batch_size: int, split, progress: bool, allow_transfer: bool, notes: list):
    """Yield ``(batch, out)`` for the store's windows, in store order, eval mode; the
    compatibility notes (:func:`stars.compat.check_compatible`) are appended to ``notes``."""
    import torch

    from stars.batch import Loader, WindowDataset
    from stars.compat import check_compatible
    from stars.progress import progress as progress_bar
    from stars.store import Store
    from stars.train import to_device

    if isinstance(batch_size, bool) or not isinstance(batch_size, numbers.Integral) or batch_size < 1:
        raise UserError(f"--batch-size {batch_size}: expected at least 1")
    run = _loaded(run)
    model, cfg, scaler = run[0], run[1], run[2]
    with Store(store_path) as store:
        store.validate()
        notes.extend(check_compatible(run, store, allow_transfer))
        # the windows as the model was fitted on them (Ho resampled, scaled), in store order
        data = Loader.for_config(WindowDataset.for_config(store, cfg, split, scaler=scaler), cfg,
                                 shuffle=False, rank=0, world_size=1, batch_size=batch_size)
        device = next(model.parameters()).device
        with torch.no_grad():
            for batch in progress_bar(data.batches(0), total=data.num_batches(0), desc="encode", unit="batch",
                                      enabled=progress):
                batch = to_device(batch, device)
                yield batch, model(batch)


def _finite(name: str, x: np.ndarray, window: np.ndarray, store_path) -> np.ndarray:
    bad = ~np.isfinite(x).all(axis=1)
    if bad.any():
        wins = np.unique(window[bad])
        shown = ", ".join(str(w) for w in wins[:5]) + (" ..." if len(wins) > 5 else "")
        raise UserError(f"{store_path}: {int(bad.sum())} of {len(x)} {name} are not finite (windows {shown}); "
                        "the store holds non-finite values or the run diverged; nothing written")
    return x


def encode_store(run_dir_or_loaded, store_path, batch_size: int = 64, split: str | None = None,
                 with_pairs: bool = False, progress: bool = False, allow_transfer: bool = True) -> Latents:
    """Per-node ``mu`` of every window of ``split`` (all when ``None``) of a store.

    The run must be able to read the store (:func:`stars.compat.check_compatible`, a
    :class:`UserError` otherwise); its notes are ``Latents.notes``. ``allow_transfer``: let a
    STARS-Ho run read another dataset. Its default keeps the behaviour callers that apply the
    rule themselves rely on (``stars evaluate`` checks its own ``--allow-transfer`` first);
    ``stars encode`` passes its flag.
    """
    from stars.store import Store

    with Store(store_path) as s:
        dataset = s.info.name
    mus, wins, nodes, taus = [], [], [], []
    pe, pw, pi, pj = [], [], [], []
    notes: list[str] = []
    for batch, out in _iterate(run_dir_or_loaded, store_path, batch_size, split, progress, allow_transfer, notes):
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
    return Latents(mu, window, cat(nodes, np.int64), cat(taus, np.int64), dataset=dataset, pairs=pairs,
                   notes=notes)


def encode_pairs(run_dir_or_loaded, store_path, batch_size: int = 64, split: str | None = None,
                 progress: bool = False, allow_transfer: bool = True) -> PairLatents:
    """Pooled temporal edge-encoder outputs of every valid directed pair, with (window, i, j)."""
    return encode_store(run_dir_or_loaded, store_path, batch_size, split, with_pairs=True,
                        progress=progress, allow_transfer=allow_transfer).pairs


def write_latents(path, lat: Latents, attrs: dict) -> Path:
    """Write ``lat`` to an HDF5 file atomically (a full disk: one ``OSError`` naming ``path``)."""
    path = Path(path)
    with atomic_h5(path) as f:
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


LATENTS_FORMAT = "stars-latents/1"
"""The ``format`` attribute of a latents file (how ``--force`` knows the file is one of its own)."""


def is_latents_file(path) -> bool:
    """Whether ``path`` is a latents file written by ``stars encode`` (this or an earlier version)."""
    import h5py

    try:
        with h5py.File(path, "r") as f:
            return f.attrs.get("format") == LATENTS_FORMAT or (
                "mu" in f and "window" in f and "run" in f.attrs and "store" in f.attrs)
    except (OSError, ValueError):
        return False


def check_output(out: Path, data: Path, force: bool) -> None:
    """Refuse an output that would overwrite what ``stars encode`` did not write.

    An existing ``--out`` needs ``--force``, and even then only a latents file is replaced (never
    the store being encoded, a folder, or another file)."""
    if out.exists() and out.resolve() == Path(data).resolve():
        raise UserError(f"--out {out}: is the store being encoded (--data); choose another file")
    if out.is_dir():
        raise UserError(f"--out {out}: is a folder; give a file name, e.g. {out / 'latents.h5'}")
    if out.exists():
        if not force:
            raise UserError(f"--out {out}: exists; pass --force to replace it (or choose another file)")
        if not is_latents_file(out):
            raise UserError(f"--out {out}: exists and is not a latents file written by stars encode; "
                            "--force replaces only those (move it away yourself)")


def add_arguments(parser):
    parser.add_argument("--run", required=True, help="run folder written by stars pretrain")
    parser.add_argument("--data", required=True, metavar="STORE.h5", help="store to encode")
    parser.add_argument("--out", required=True, help="output HDF5 file, e.g. latents.h5")
    parser.add_argument("--split", default=None, choices=["train", "val", "test"],
                        help="only this split (default: every window)")
    parser.add_argument("--batch-size", type=int, default=64, help="windows per forward pass (default: %(default)s)")
    parser.add_argument("--pairs", action="store_true",
                        help="also write pooled edge embeddings of pairs (default: off)")
    parser.add_argument("--allow-transfer", action="store_true",
                        help="let a STARS-Ho run read a store of another dataset (default: off; see docs/model.md)")
    parser.add_argument("--force", action="store_true",
                        help="replace --out if it is a latents file written by stars encode (default: off)")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar or lines (default: shown)")
    parser.add_argument("--threads", type=int, default=None,
                        help="torch CPU threads (default: torch's; use 1 on a shared machine)")


def run(args) -> int:
    for opt, v in (("--batch-size", args.batch_size), ("--threads", args.threads)):
        if v is not None and v < 1:
            raise UserError(f"{opt} {v}: expected at least 1")
    out = Path(args.out)
    check_output(out, Path(args.data), args.force)
    if args.threads:
        import torch

        torch.set_num_threads(args.threads)
    from stars.train import load_run

    loaded = load_run(args.run)
    lat = encode_store(loaded, args.data, batch_size=args.batch_size, split=args.split,
                       with_pairs=args.pairs, progress=not args.no_progress, allow_transfer=args.allow_transfer)
    for note in lat.notes:
        print(f"stars encode: note: {note}", file=sys.stderr)
    write_latents(out, lat, {"format": LATENTS_FORMAT, "run": str(Path(args.run).resolve()),
                             "store": str(Path(args.data).resolve()),
                             "config": json.dumps(loaded.config.to_dict()), "notes": json.dumps(lat.notes)})
    extra = f" and {len(lat.pairs.window)} pair embeddings" if lat.pairs is not None else ""
    print(f"wrote {out}: mu [{lat.mu.shape[0]}, {lat.mu.shape[1]}] of {len(np.unique(lat.window))} windows{extra}")
    return 0
