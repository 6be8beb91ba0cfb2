"""Readouts from frozen per-node latents (paper Eq. 7).

- graph level: ``[z_r || mean_{i in V_H} z_i]`` per window;
- node level: ``[z_r || z_i]`` per labelled pedestrian ``i``;
- ablations: ``robot`` (``z_r`` only) and ``bystander`` (``mean z_h`` or ``z_i`` only).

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
