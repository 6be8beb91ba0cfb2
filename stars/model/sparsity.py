"""An optional k-nearest edge set: fewer pairs than the paper's complete graph, for speed.

The paper's graph is complete over the co-observed agents (``N (N - 1)`` directed pairs). With
``k`` nearest, each observer ``i`` keeps the ``k`` sources ``j`` that come closest to it during
the window (smallest distance over their co-valid steps), and every pair between the robot and
another agent is kept whatever its distance (the tasks read the robot's relations). The edge
encoder, message passing and the edge reconstruction then run on the kept pairs only, so the
edge cost falls from ``N^2`` to about ``N k``. It changes the model (a pedestrian no longer
hears about far ones), so it is measured against the complete graph, never claimed equal.

The distance needs raw (unscaled) features, so the selection happens where batches are built,
before scaling: ``stars.batch.collate(..., edge_knn=k)`` sets
``pair_index = knn_pair_index(raw_feats, edge_mask, is_robot, k)``. A run's configuration
(``StarsConfig.edge_knn``) carries ``k`` to every reader of its windows through
``WindowDataset.for_config`` and ``evaluation.runs.store_batches``: training, validation,
resume, ``stars encode``, ``stars evaluate``, ``stars diagnose`` and ``stars view`` all see the
same graph. ``edge_feats`` / ``edge_mask`` stay dense over every pair; a dropped pair simply has
no edge state (encoders, decoder and loss read ``pair_index`` only). ``k >= N - 1`` keeps every
valid pair: the complete graph, bit for bit.
"""

from __future__ import annotations

import numpy as np


def knn_pair_index(feats, mask, is_robot, k: int):
    """``pair_index [E, 3]`` (b, i, j) of the kept directed pairs, in (b, i, j) order.

    ``feats [B, N, N, T, 8]`` raw edge features (``[..., 0:2]`` = j's position in i's frame),
    ``mask [B, N, N, T]`` the edge mask, ``is_robot [B, N]``. ``k <= 0`` keeps every valid pair
    (the complete graph: the same ``pair_index`` as ``stars.batch``). numpy or torch in, the
    same kind out (int64).
    """
    if hasattr(feats, "detach"):
        import torch

        out = knn_pair_index(feats.detach().cpu().numpy(), mask.cpu().numpy(), is_robot.cpu().numpy(), k)
        return torch.from_numpy(out).to(feats.device)
    feats, mask, is_robot = np.asarray(feats), np.asarray(mask, bool), np.asarray(is_robot, bool)
    valid = mask.any(-1)  # [B, N, N]
    if k <= 0:
        return np.argwhere(valid).astype(np.int64)
    dist = np.where(mask, np.hypot(feats[..., 0], feats[..., 1]), np.inf).min(-1)  # [B, N, N]
    dist = np.where(valid, dist, np.inf)
    # rank of each source j among i's sources by distance (ties: lower j first)
    rank = np.argsort(np.argsort(dist, axis=-1, kind="stable"), axis=-1, kind="stable")
    robot_pair = is_robot[:, :, None] | is_robot[:, None, :]
    keep = valid & ((rank < k) | robot_pair)
    return np.argwhere(keep).astype(np.int64)
