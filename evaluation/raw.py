"""Raw (unlearned) per-node inputs for the unstructured baselines.

Every node gets one fixed-width vector built from the same edge features STARS reads
(``stars.graph.edge_features``), flattened over the window's ``T`` steps, with no graph
processing:

- a pedestrian ``i``: ``[ego_i || e_{r,i} || e_{i,r}]`` — its own motion, and the two directed
  temporal edges between it and the robot ``r`` (``e_{r,i}`` = ``i`` seen from ``r``);
- the robot: ``[ego_r || mean_h e_{r,h} || mean_h e_{h,r}]`` — its own motion and, per step, the
  mean over the pedestrians valid at that step of the same two edges;
- node attributes appended where the dataset has them.

``ego`` is the 8-channel edge-feature layout of a node seen from its own pose at its first valid
step (``[dx, dy, cos, sin]`` and their backward differences). Each block is ``T x 8`` values, so
a vector has ``24 T + d_v`` entries (960 at ``T = 40``). The rows have the layout of encoder
latents (``feats``, ``window``, ``node``, ``tau``), so the readouts of Eq. 7 apply unchanged:
the MLP baseline sees ``[v_r || v_i]`` (node tasks) or ``[v_r || mean v_h]`` (graph tasks); the
Random Forest the graph-level one; the autoencoder compresses ``v`` per node.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from stars.graph import edge_features


@dataclass
class NodeRows:
    """Per-node vectors in the layout of encoder latents."""

    feats: np.ndarray
    """``[M, D]``."""
    window: np.ndarray
    node: np.ndarray
    tau: np.ndarray


def ego_motion(tracks: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """``[N, T, 8]``: each node's pose in the frame of its first valid pose, plus backward differences."""
    n, t = valid.shape
    first = np.argmax(valid, axis=1)
    ref = tracks[np.arange(n), first]  # [N, 3]
    p = (tracks[..., 0] + 1j * tracks[..., 1]) - (ref[:, 0] + 1j * ref[:, 1])[:, None]
    zc = np.exp(-1j * ref[:, 2])[:, None]
    rel = p * zc
    rot = np.exp(1j * tracks[..., 2]) * zc
    vf = valid.astype(np.float64)
    rel, rot = rel * vf, rot * vf
    ok = vf[:, 1:] * vf[:, :-1]
    out = np.zeros((n, t, 4), np.complex128)
    out[..., 0], out[..., 1] = rel, rot
    out[:, 1:, 2] = (rel[:, 1:] - rel[:, :-1]) * ok
    out[:, 1:, 3] = (rot[:, 1:] - rot[:, :-1]) * ok
    return out.astype(np.complex64).view(np.float32).reshape(n, t, 8)


def window_vectors(tracks: np.ndarray, valid: np.ndarray, tau: np.ndarray, robot_code: int,
                   node_attrs: np.ndarray | None = None) -> np.ndarray:
    """``[N, 24 T + d_v]`` raw vectors of one window (see the module docstring)."""
    feats, mask = edge_features(tracks, valid)  # [N, N, T, 8], [N, N, T]
    n, t = valid.shape
    robots = np.flatnonzero(tau == robot_code)
    if robots.size == 0:
        raise ValueError("window has no robot node")
    r = int(robots[0])
    ego = ego_motion(tracks, valid)
    from_r = feats[r]  # [N, T, 8]: node seen from the robot
    to_r = feats[:, r]  # [N, T, 8]: the robot seen from the node
    human = np.ones(n, bool)
    human[r] = False
    m_from = mask[r][human].astype(np.float32)[..., None]  # [H, T, 1]
    m_to = mask[:, r][human].astype(np.float32)[..., None]
    mean_from = (from_r[human] * m_from).sum(0) / np.maximum(m_from.sum(0), 1)
    mean_to = (to_r[human] * m_to).sum(0) / np.maximum(m_to.sum(0), 1)
    from_r = from_r.copy()
    to_r = to_r.copy()
    from_r[r], to_r[r] = mean_from, mean_to
    parts = [ego.reshape(n, -1), from_r.reshape(n, -1), to_r.reshape(n, -1)]
    if node_attrs is not None and node_attrs.shape[1]:
        parts.append(np.asarray(node_attrs, np.float32))
    return np.concatenate(parts, axis=1).astype(np.float32)


def raw_rows(scenarios, info, num_steps: int | None = None, window_ids=None, progress=None) -> NodeRows:
    """Raw vectors of every node of ``scenarios`` (an iterable, e.g. a :class:`stars.store.Store`).

    Windows are resampled to ``num_steps`` (default: the dataset's ``window_steps``, else the
    first window's) so every vector has the same width.
    """
    from stars.batch import resample_window

    feats, win, node, tau = [], [], [], []
    t_common = num_steps or (info.window_steps or None)
    for k, sc in enumerate(scenarios):
        if t_common is None:
            t_common = sc.num_steps
        sc = resample_window(sc, num_steps=t_common)
        w = k if window_ids is None else int(window_ids[k])
        v = window_vectors(sc.tracks, sc.valid, sc.tau, info.robot_code,
                           sc.node_attrs if info.node_attr_dim else None)
        feats.append(v)
        win.append(np.full(sc.num_agents, w))
        node.append(np.arange(sc.num_agents))
        tau.append(sc.tau)
        if progress is not None:
            progress(1)
    if not feats:
        raise ValueError("no windows")
    return NodeRows(np.concatenate(feats), np.concatenate(win), np.concatenate(node), np.concatenate(tau))


def attribute_rows(scenarios, info, window_ids=None) -> NodeRows | None:
    """The raw node attributes as rows (``None`` when the dataset has none)."""
    if not info.node_attr_dim:
        return None
    feats, win, node, tau = [], [], [], []
    for k, sc in enumerate(scenarios):
        w = k if window_ids is None else int(window_ids[k])
        feats.append(sc.node_attrs)
        win.append(np.full(sc.num_agents, w))
        node.append(np.arange(sc.num_agents))
        tau.append(sc.tau)
    return NodeRows(np.concatenate(feats).astype(np.float32), np.concatenate(win),
                    np.concatenate(node), np.concatenate(tau))
