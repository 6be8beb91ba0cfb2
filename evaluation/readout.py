"""Readouts from frozen per-node latents (paper Eq. 7).

- graph level: ``[z_r || mean_{i in V_H} z_i]`` per window;
- node level: ``[z_r || z_i]`` per labelled pedestrian ``i``;
- ablations: ``robot`` (``z_r`` only) and ``bystander`` (``mean z_h`` or ``z_i`` only);
- beyond the paper, edge-aware node level: ``[z_r || z_i || e_ri || e_ir]``
  (:func:`edge_node_readout`), the states of the pairs between the robot and ``i``
  (He: after message passing; Ho: the edge encoder's embedding), from
  :func:`encode_edge_states`.

Latents come as flat per-node rows ``mu [M, d]`` with ``window [M]``, ``node [M]`` and
``tau [M]`` (what :func:`stars.encode.encode_store` returns). A window's robot is its first node
of the robot type; windows are expected to hold exactly one robot.
"""

from __future__ import annotations

import numpy as np

MODES = ("full", "robot", "bystander")


class NodeTable:
    """Look-up of per-node rows by ``(window, node)``, vectorised."""

    def __init__(self, window: np.ndarray, node: np.ndarray):
        self.window = np.asarray(window, dtype=np.int64)
        self.node = np.asarray(node, dtype=np.int64)
        self.stride = int(self.node.max(initial=0)) + 1
        key = self.window * self.stride + self.node
        self.order = np.argsort(key, kind="stable")
        self.sorted_keys = key[self.order]

    def rows(self, window: np.ndarray, node: np.ndarray) -> np.ndarray:
        """Row index of each ``(window, node)``; ``KeyError`` if one is missing."""
        window = np.asarray(window, dtype=np.int64)
        node = np.asarray(node, dtype=np.int64)
        key = window * self.stride + node
        pos = np.searchsorted(self.sorted_keys, key)
        pos = np.minimum(pos, max(len(self.sorted_keys) - 1, 0))
        ok = (node < self.stride) & (self.sorted_keys[pos] == key) if len(key) else np.ones(0, bool)
        if not ok.all():
            k = int(np.flatnonzero(~ok)[0])
            raise KeyError(f"no latent for window {window[k]}, node {node[k]}")
        return self.order[pos]


def robot_rows(window: np.ndarray, tau: np.ndarray, robot_code: int, windows: np.ndarray) -> np.ndarray:
    """Row of each requested window's (first) robot node; ``KeyError`` where a window has none."""
    window = np.asarray(window, dtype=np.int64)
    is_robot = np.asarray(tau) == robot_code
    rows = np.flatnonzero(is_robot)
    w = window[rows]
    # first robot per window: stable sort by window, take the first of each run
    o = np.argsort(w, kind="stable")
    w_sorted, r_sorted = w[o], rows[o]
    first = np.ones(len(w_sorted), bool)
    first[1:] = w_sorted[1:] != w_sorted[:-1]
    w_u, r_u = w_sorted[first], r_sorted[first]
    windows = np.asarray(windows, dtype=np.int64)
    pos = np.minimum(np.searchsorted(w_u, windows), max(len(w_u) - 1, 0))
    ok = (w_u[pos] == windows) if len(w_u) else np.zeros(len(windows), bool)
    if not ok.all():
        raise KeyError(f"window {int(windows[np.flatnonzero(~ok)[0]])} has no robot node")
    return r_u[pos]


def human_means(mu: np.ndarray, window: np.ndarray, tau: np.ndarray, robot_code: int,
                windows: np.ndarray) -> np.ndarray:
    """``[len(windows), d]`` mean of the non-robot latents of each window (zeros if it has none)."""
    windows = np.asarray(windows, dtype=np.int64)
    window = np.asarray(window, dtype=np.int64)
    human = np.asarray(tau) != robot_code
    # dense id of each requested window
    uniq, inv = np.unique(windows, return_inverse=True)
    pos = np.searchsorted(uniq, window)
    pos = np.minimum(pos, len(uniq) - 1)
    take = human & (uniq[pos] == window)
    acc = np.zeros((len(uniq), mu.shape[1]), dtype=np.float64)
    np.add.at(acc, pos[take], mu[take])
    cnt = np.bincount(pos[take], minlength=len(uniq)).astype(np.float64)
    acc /= np.maximum(cnt, 1)[:, None]
    return acc[inv].astype(np.float32)


def graph_readout(mu, window, tau, robot_code: int, windows, mode: str = "full") -> np.ndarray:
    """Graph-level readout per window: ``[z_r || mean z_h]`` (``full``), ``z_r``, or ``mean z_h``."""
    mu = np.asarray(mu, dtype=np.float32)
    parts = []
    if mode in ("full", "robot"):
        parts.append(mu[robot_rows(window, tau, robot_code, windows)])
    if mode in ("full", "bystander"):
        parts.append(human_means(mu, window, tau, robot_code, windows))
    if not parts:
        raise ValueError(f"unknown readout mode {mode!r}; known: {MODES}")
    return np.concatenate(parts, axis=1)


def node_readout(mu, window, node, tau, robot_code: int, item_window, item_node,
                 mode: str = "full") -> np.ndarray:
    """Node-level readout per item ``(window, node)``: ``[z_r || z_i]``, ``z_r`` or ``z_i``."""
    mu = np.asarray(mu, dtype=np.float32)
    parts = []
    if mode in ("full", "robot"):
        parts.append(mu[robot_rows(window, tau, robot_code, item_window)])
    if mode in ("full", "bystander"):
        parts.append(mu[NodeTable(window, node).rows(item_window, item_node)])
    if not parts:
        raise ValueError(f"unknown readout mode {mode!r}; known: {MODES}")
    return np.concatenate(parts, axis=1)


class PairTable:
    """Look-up of per-pair rows by ``(window, i, j)``, vectorised; missing pairs give -1."""

    def __init__(self, window: np.ndarray, i: np.ndarray, j: np.ndarray):
        self.window, self.i, self.j = (np.asarray(a, dtype=np.int64) for a in (window, i, j))
        self.stride = int(max(self.i.max(initial=0), self.j.max(initial=0))) + 1
        key = self._key(self.window, self.i, self.j)
        self.order = np.argsort(key, kind="stable")
        self.sorted_keys = key[self.order]

    def _key(self, w, i, j):
        return (w * self.stride + i) * self.stride + j

    def rows(self, window, i, j) -> np.ndarray:
        """Row of each ``(window, i, j)``, -1 where the table has no such pair."""
        window, i, j = (np.asarray(a, dtype=np.int64) for a in (window, i, j))
        inside = (i < self.stride) & (j < self.stride)
        key = self._key(window, np.where(inside, i, 0), np.where(inside, j, 0))
        if not len(self.sorted_keys):
            return np.full(len(key), -1, np.int64)
        pos = np.minimum(np.searchsorted(self.sorted_keys, key), len(self.sorted_keys) - 1)
        ok = inside & (self.sorted_keys[pos] == key)
        return np.where(ok, self.order[pos], -1)


def edge_node_readout(mu, window, node, tau, robot_code: int, item_window, item_node, pairs) -> np.ndarray:
    """Edge-aware node readout per item ``(window, node)``: ``[z_r || z_i || e_ri || e_ir]``.

    ``pairs``: per-pair edge states with ``embedding [P, d]``, ``window, i, j [P]``
    (``stars.encode.PairLatents``, e.g. from :func:`encode_edge_states`); the pair ``(i, j)``
    is "j seen from i", so ``e_ri`` is the pair ``(robot, i)`` (i seen from the robot, the
    message i -> robot) and ``e_ir`` the pair ``(i, robot)`` (the robot seen from i). A pair
    never observed together has no state: its part is zero.

    Returns ``[K, 2 d_z + 2 d]`` float32 for ``K`` items. Goes beyond the paper (Eq. 7 reads
    ``[z_r || z_i]`` only).
    """
    mu = np.asarray(mu, dtype=np.float32)
    item_window = np.asarray(item_window, dtype=np.int64)
    item_node = np.asarray(item_node, dtype=np.int64)
    r_rows = robot_rows(window, tau, robot_code, item_window)
    robot = np.asarray(node, dtype=np.int64)[r_rows]
    emb = np.asarray(pairs.embedding, dtype=np.float32)
    table = PairTable(pairs.window, pairs.i, pairs.j)
    parts = [mu[r_rows], mu[NodeTable(window, node).rows(item_window, item_node)]]
    for a, b in ((robot, item_node), (item_node, robot)):
        rows = table.rows(item_window, a, b)
        parts.append(np.where((rows >= 0)[:, None], emb[np.maximum(rows, 0)], 0.0).astype(np.float32))
    return np.concatenate(parts, axis=1)


def encode_edge_states(run, store_path, split: str | None = None, batch_size: int = 64,
                       which: str = "readout", robot_only: bool = True):
    """Edge states of a store's valid pairs under a pretrained run (``stars.encode.PairLatents``).

    ``which`` as :meth:`stars.model.StarsVAE.edge_states` (``"readout"``: He's states after
    message passing, Ho's encoder embedding). ``robot_only``: only the pairs between each
    window's robot and the others (what :func:`edge_node_readout` reads), in both directions.
    """
    import torch

    from evaluation.runs import as_loaded, store_batches
    from stars.encode import PairLatents
    from stars.errors import UserError

    loaded = as_loaded(run)
    emb, win, ii, jj = [], [], [], []
    for batch in store_batches(loaded, store_path, split, batch_size):
        states, valid = loaded.model.edge_states(batch, which)
        if robot_only:
            robot = batch.is_robot.bool()
            valid = valid & (robot[:, :, None] | robot[:, None, :])
        b, i, j = torch.nonzero(valid, as_tuple=True)
        emb.append(states[b, i, j].cpu().numpy())
        win.append(batch.window_index.cpu().numpy()[b.cpu().numpy()])
        ii.append(i.cpu().numpy())
        jj.append(j.cpu().numpy())
    if not emb:
        raise UserError(f"{store_path}: no windows to encode" + (f" in split {split!r}" if split else ""))
    return PairLatents(np.concatenate(emb).astype(np.float32), *(np.concatenate(a).astype(np.int64)
                                                                 for a in (win, ii, jj)))
