"""Pair readouts: one vector per unordered pair ``(i, j)``, ``i < j``, of a window (pair tasks).

The paper's limitations call its node latents weak on edge-centric tasks such as group
detection and propose the edge encoder's embedding before message passing as future work.
These readouts measure that (``READOUTS``):

- ``zcat``: ``[z_i || z_j]`` of the frozen posterior means, lower node index first (the issue's
  readout; a linear probe on it cannot compare the two latents, only add their effects);
- ``zsym``: ``[z_i + z_j || |z_i - z_j|]``, order-free (the pair's sum and distance per
  dimension, so a linear probe can read "the two latents agree");
- ``pre-mp``: the mean of the temporal edge encoder's pooled embeddings of ``(i, j)`` and
  ``(j, i)`` (``stars.encode.encode_store(..., with_pairs=True)``), before message passing; a
  direction the encoder did not embed (no common valid step) is left out of the mean, a pair
  with neither is zeros;
- ``raw``: no learning, the baseline: the 8 edge features (``stars.graph.edge_features``) of
  ``(i, j)`` and of ``(j, i)``, each averaged over its valid steps (``edge_mask``), concatenated
  (16 values). It depends on the store only, not on a run.

Every function is vectorised over the pairs; ``raw_pooled`` computes the edge features window
by window (one array operation per window) because the store reads windows one at a time.
"""

from __future__ import annotations

import numpy as np

from evaluation.readout import NodeTable
from stars.graph import EDGE_DIM, edge_features

READOUTS: tuple[str, ...] = ("zcat", "zsym", "pre-mp", "raw")
"""Pair readouts an experiment may list (``pair_readouts``); ``raw`` is run-independent."""
RUN_READOUTS: tuple[str, ...] = ("zcat", "zsym", "pre-mp")
LABELS = {"zcat": "[z_i||z_j]", "zsym": "[z_i+z_j||abs(z_i-z_j)]", "pre-mp": "pre-MP edge",
          "raw": "Raw pooled edge features"}
"""Method-name suffixes of the readouts (``raw`` is a whole method name)."""


def node_pair(mu, window, node, item_window, i, j) -> tuple[np.ndarray, np.ndarray]:
    """``(z_i, z_j)``, each ``[n, d]``, looked up in the per-node rows ``mu [M, d]`` by ``(window, node)``."""
    mu = np.asarray(mu, dtype=np.float32)
    table = NodeTable(window, node)
    return mu[table.rows(item_window, i)], mu[table.rows(item_window, j)]


def zcat(mu, window, node, item_window, i, j) -> np.ndarray:
    """``[n, 2d]`` ``[z_i || z_j]`` (``i`` the lower node index)."""
    zi, zj = node_pair(mu, window, node, item_window, i, j)
    return np.concatenate([zi, zj], axis=1)


def zsym(mu, window, node, item_window, i, j) -> np.ndarray:
    """``[n, 2d]`` ``[z_i + z_j || |z_i - z_j|]`` (symmetric in ``i`` and ``j``)."""
    zi, zj = node_pair(mu, window, node, item_window, i, j)
    return np.concatenate([zi + zj, np.abs(zi - zj)], axis=1)


def _find(keys_sorted: np.ndarray, order: np.ndarray, query: np.ndarray) -> np.ndarray:
    """Row of each query key in the (sorted) key table, ``-1`` where absent."""
    if keys_sorted.size == 0:
        return np.full(query.shape, -1, np.int64)
    pos = np.minimum(np.searchsorted(keys_sorted, query), keys_sorted.size - 1)
    return np.where(keys_sorted[pos] == query, order[pos], -1)


def pre_mp(embedding, pair_window, pair_i, pair_j, item_window, i, j) -> np.ndarray:
    """``[n, d_hidden]`` mean of the directed pair embeddings of ``(i, j)`` and ``(j, i)`` present.

    ``embedding [P, d]`` with ``pair_window, pair_i, pair_j [P]`` as in
    :class:`stars.encode.PairLatents`.
    """
    emb = np.asarray(embedding, dtype=np.float32)
    pw, pi, pj = (np.asarray(a, dtype=np.int64) for a in (pair_window, pair_i, pair_j))
    iw, ii, jj = (np.asarray(a, dtype=np.int64) for a in (item_window, i, j))
    stride = int(max(pi.max(initial=0), pj.max(initial=0), ii.max(initial=0), jj.max(initial=0))) + 1
    key = (pw * stride + pi) * stride + pj
    order = np.argsort(key, kind="stable")
    ks = key[order]
    a = _find(ks, order, (iw * stride + ii) * stride + jj)
    b = _find(ks, order, (iw * stride + jj) * stride + ii)
    out = np.zeros((iw.size, emb.shape[1]), np.float64)
    for rows in (a, b):
        ok = rows >= 0
        out[ok] += emb[rows[ok]]
    cnt = (a >= 0).astype(np.float64) + (b >= 0)
    return (out / np.maximum(cnt, 1)[:, None]).astype(np.float32)


def pooled_edges(tracks: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """``[N, N, 8]`` edge features of one window averaged over each pair's valid steps (0 if none)."""
    f, m = edge_features(tracks, valid)  # [N, N, T, 8], [N, N, T]
    m = m.astype(np.float32)
    return (f * m[..., None]).sum(2) / np.maximum(m.sum(2), 1)[..., None]


def raw_pooled(windows, item_window, i, j, progress=None) -> np.ndarray:
    """``[n, 16]`` raw baseline: ``[pooled e_(i,j) || pooled e_(j,i)]`` per pair.

    ``windows``: indexable by window id, giving a :class:`stars.record.Scenario` (a
    :class:`stars.store.Store` or a list). Only the windows that hold items are read.
    """
    iw, ii, jj = (np.asarray(a, dtype=np.int64) for a in (item_window, i, j))
    out = np.zeros((iw.size, 2 * EDGE_DIM), np.float32)
    order = np.argsort(iw, kind="stable")
    uniq, start = np.unique(iw[order], return_index=True)
    stop = np.append(start[1:], iw.size)
    for w, a, b in zip(uniq, start, stop, strict=True):
        sc = windows[int(w)]
        s = pooled_edges(sc.tracks, sc.valid)
        rows = order[a:b]
        out[rows, :EDGE_DIM] = s[ii[rows], jj[rows]]
        out[rows, EDGE_DIM:] = s[jj[rows], ii[rows]]
        if progress is not None:
            progress(1)
    return out


def pair_readout(name: str, lat, item_window, i, j) -> np.ndarray:
    """Readout ``name`` (``zcat``, ``zsym`` or ``pre-mp``) of frozen latents ``lat`` (:class:`stars.encode.Latents`)."""
    if name == "zcat":
        return zcat(lat.mu, lat.window, lat.node, item_window, i, j)
    if name == "zsym":
        return zsym(lat.mu, lat.window, lat.node, item_window, i, j)
    if name == "pre-mp":
        p = lat.edge_embedding
        return pre_mp(p.embedding, p.window, p.i, p.j, item_window, i, j)
    raise ValueError(f"unknown pair readout {name!r}; known: {RUN_READOUTS} (and 'raw', run-independent)")
