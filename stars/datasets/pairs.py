"""Labelled pairs of a pair label: the one listing of every labelled unordered pair.

A pair label (e.g. ETH/UCY's ``same_group``) is stored per ordered pair ``[N, N]`` of a window;
a probe wants each unordered pair ``i < j`` once. Used by the importers' checks and by
``evaluation.tasks``.
"""

from __future__ import annotations

import numpy as np

from stars.errors import UserError
from stars.vocab import DIRECTED_PAIR_LABELS


def _entries(num_agents, labels, where: str, name: str):
    """``(n, labels, offsets, window, i, j)`` of every stored entry (``N x N`` per window, row-major)."""
    n = np.asarray(num_agents, dtype=np.int64)
    labels = np.asarray(labels, dtype=np.int64)
    sizes = n * n
    if labels.shape[0] != int(sizes.sum()):
        raise UserError(f"{where}: pair label {name!r} has {labels.shape[0]} entries, "
                        f"expected {int(sizes.sum())} (N x N per window)")
    off = np.concatenate([[0], np.cumsum(sizes)])
    win = np.repeat(np.arange(n.size), sizes)
    local = np.arange(int(off[-1])) - off[win]
    return n, labels, off, win, local // n[win], local % n[win]


def unordered_pairs(num_agents: np.ndarray, labels: np.ndarray, where: str = "store",
                    name: str = "") -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Labelled unordered pairs from the ``N x N`` pair labels of every window.

    ``num_agents [W]``; ``labels [sum N^2]`` window by window, row-major, ``-1`` = none (the
    diagonal is ignored), as ``Store.pair_label_array(name, diagonal=True)`` returns them.
    Returns ``(window, i, j, y)`` with ``i < j``: a pair is labelled when either direction is;
    both directions labelled and different is a :class:`UserError` (the label must be symmetric).
    """
    n, labels, off, win, i, j = _entries(num_agents, labels, where, name)
    up = np.flatnonzero(i < j)
    w_u, i_u, j_u = win[up], i[up], j[up]
    a = labels[up]
    b = labels[off[w_u] + j_u * n[w_u] + i_u]  # the same pair, the other direction
    clash = (a >= 0) & (b >= 0) & (a != b)
    if clash.any():
        k = int(np.flatnonzero(clash)[0])
        raise UserError(f"{where}: pair label {name!r} is not symmetric: window {int(w_u[k])}, "
                        f"({int(i_u[k])}, {int(j_u[k])}) = {int(a[k])} but ({int(j_u[k])}, {int(i_u[k])}) = {int(b[k])}")
    y = np.where(a >= 0, a, b)
    keep = y >= 0
    return w_u[keep], i_u[keep], j_u[keep], y[keep]


def ordered_pairs(num_agents: np.ndarray, labels: np.ndarray, where: str = "store",
                  name: str = "") -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Labelled ordered pairs ``(window, i, j, y)``, ``i != j``, of a directed pair label
    (same input as :func:`unordered_pairs`): ``y`` is the label of ``(i, j)`` as stored."""
    _, labels, _, win, i, j = _entries(num_agents, labels, where, name)
    keep = (i != j) & (labels >= 0)
    return win[keep], i[keep], j[keep], labels[keep]


def labelled_pairs(num_agents: np.ndarray, labels: np.ndarray, where: str = "store",
                   name: str = "") -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The items of pair label ``name``: :func:`ordered_pairs` for a directed label
    (:data:`stars.vocab.DIRECTED_PAIR_LABELS`), else :func:`unordered_pairs`."""
    fn = ordered_pairs if name in DIRECTED_PAIR_LABELS else unordered_pairs
    return fn(num_agents, labels, where, name)
