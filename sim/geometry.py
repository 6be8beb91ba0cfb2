"""Geometry of one simulator state, formed once per step and shared by the behaviours, the
reward and the observations: agent pairs and agent-to-wall offsets, for ``B`` episodes at once.

**Pairs.** Every pair is formed as ``[B, N, N]`` arrays (a handful of array operations,
cheaper than any search at crowd sizes up to :data:`DENSE_MAX`). Above it (one episode only)
just the pairs closer than a cutoff are formed, found with a k-d tree
(``scipy.spatial.cKDTree``), so the cost grows with the number of close pairs: linearly in a
crowd of bounded density. Both forms hold the same value for the same pair (``p_i - p_j`` and
``np.hypot`` of it); sums over neighbours may differ in the last bits between the forms, which
add in different orders (tests/test_sim_geometry.py checks they agree to 1e-9).

**Layout.** Dense pair arrays and wall arrays put the *other* party (neighbour ``j``, wall
``w``) on the axis before the agent ``i``: a sum over neighbours or walls then adds whole rows
in order, which is both fast and the summation order the simulator's trajectory fixtures were
recorded with (a sum along a contiguous axis is numpy's pairwise sum, a different order).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


def _c(x: float) -> np.ndarray:
    """``x`` as a read-only 0-d float64 array: in arithmetic with float64 arrays the same value
    and result as the Python float, at about 0.6x the call's cost (NumPy's weak-scalar promotion
    of a Python float costs ~0.25 us an operation, which adds up over a step's hundreds of small
    ones)."""
    a = np.array(x, np.float64)
    a.setflags(write=False)
    return a


_ZERO, _ONE = _c(0.0), _c(1.0)
DENSE_MAX = 48
"""Largest number of agents whose pairs are formed densely (above it: one episode at a time)."""


@dataclass
class Pairs:
    """Agent ``i`` relative to agent ``j`` for every (dense) or every close (sparse) pair.

    Dense: ``ox[b, j, i] = x_i - x_j``, ``oy`` likewise and ``nd[b, j, i]`` their length
    (symmetric in ``i, j``). Sparse (one episode): ``d [P, 2] = p_i - p_j`` and ``nd [P]`` for
    pairs sorted by ``(i, j)``, both orders of every pair present.
    """

    nd: np.ndarray
    ox: np.ndarray | None = None
    oy: np.ndarray | None = None
    d: np.ndarray | None = None
    i: np.ndarray | None = None
    j: np.ndarray | None = None
    cutoff: float = np.inf
    """Sparse only: every pair with ``nd <= cutoff`` is present (others may be too)."""

    @property
    def dense(self) -> bool:
        return self.i is None


def pair_geometry(pos: np.ndarray, cutoff: float, dense_max: int | None = None) -> Pairs:
    """Pairs of ``pos [B, N, 2]``: all of them, or (one episode above ``dense_max`` agents,
    default :data:`DENSE_MAX`) those within ``cutoff``."""
    b, n = pos.shape[:2]
    dense_max = DENSE_MAX if dense_max is None else dense_max
    if n <= dense_max or b != 1 or not np.isfinite(pos).all():
        x, y = pos[..., 0], pos[..., 1]
        ox = x[:, None, :] - x[:, :, None]
        oy = y[:, None, :] - y[:, :, None]
        return Pairs(np.hypot(ox, oy), ox, oy)
    from scipy.spatial import cKDTree

    p = pos[0]
    # a hair above the cutoff: the tree's distance and np.hypot may differ in the last bit
    ab = cKDTree(p).query_pairs(cutoff * (1 + 1e-9) + 1e-12, output_type="ndarray")
    i = np.concatenate([ab[:, 0], ab[:, 1]])
    j = np.concatenate([ab[:, 1], ab[:, 0]])
    # sorted by (i, j): every pair once, so the key i * n + j is unique and any sort of it gives
    # lexsort's order (about 8x faster than lexsort at 10^4 pairs)
    order = np.argsort(i * n + j)
    i, j = i[order], j[order]
    d = p[i] - p[j]
    return Pairs(np.hypot(d[:, 0], d[:, 1]), d=d, i=i, j=j, cutoff=float(cutoff))


def k_nearest(pos: np.ndarray, candidates: np.ndarray, k: int, radius: float) -> tuple[np.ndarray, np.ndarray]:
    """For every agent of ``pos [N, 2]`` its ``k`` nearest ``candidates`` (bool ``[N]``) other
    than itself closer than ``radius``, nearest first, ties by index.

    Returns ``idx [N, k]`` (int) and ``present [N, k]`` (bool; absent slots hold index 0).
    """
    from scipy.spatial import cKDTree

    n = pos.shape[0]
    cand = np.flatnonzero(candidates)
    idx = np.zeros((n, k), np.int64)
    present = np.zeros((n, k), bool)
    if len(cand) == 0 or k == 0:
        return idx, present
    kq = min(k + 2, len(cand))  # one for the agent itself, one spare for near-ties at the edge
    _, nb = cKDTree(pos[cand]).query(pos, k=kq, distance_upper_bound=radius * (1 + 1e-9) + 1e-12)
    nb = nb.reshape(n, kq)
    found = nb < len(cand)
    j = np.where(found, cand[np.minimum(nb, len(cand) - 1)], 0)
    rel = pos[j] - pos[:, None, :]
    dist = np.hypot(rel[..., 0], rel[..., 1])
    ok = found & (j != np.arange(n)[:, None]) & (dist < radius)
    order = np.lexsort((np.where(ok, j, n), np.where(ok, dist, np.inf)), axis=1)[:, :k]
    rows = np.arange(n)[:, None]
    kk = order.shape[1]
    idx[:, :kk] = j[rows, order]
    present[:, :kk] = ok[rows, order]
    idx[~present] = 0
    return idx, present


class Walls:
    """Wall segments ``[B, W, 4]`` prepared once per episode for :meth:`offsets`."""

    def __init__(self, walls: np.ndarray):
        w = np.asarray(walls, float)
        self.walls = w.reshape(w.shape[0], -1, 4) if w.ndim == 3 else w.reshape(1, -1, 4)
        a, b = self.walls[..., :2], self.walls[..., 2:]
        ab = b - a
        self.a0, self.a1 = a[..., 0:1], a[..., 1:2]  # [B, W, 1]
        self.ab0, self.ab1 = ab[..., 0:1], ab[..., 1:2]
        self.l2 = np.maximum(self.ab0 * self.ab0 + self.ab1 * self.ab1, 1e-12)

    def __len__(self) -> int:
        return self.walls.shape[1]

    def offsets(self, pos: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(wx, wy, wn)``, each ``[B, W, N]``: agent minus its closest point on wall ``w``,
        and the distance."""
        x, y = pos[:, None, :, 0], pos[:, None, :, 1]
        t = ((x - self.a0) * self.ab0 + (y - self.a1) * self.ab1) / self.l2
        np.minimum(np.maximum(t, _ZERO, out=t), _ONE, out=t)
        wx = x - (self.a0 + t * self.ab0)
        wy = y - (self.a1 + t * self.ab1)
        return wx, wy, np.hypot(wx, wy)


@dataclass
class StateGeometry:
    """What one state's behaviours, reward and observations share."""

    pairs: Pairs
    wx: np.ndarray | None = None
    """``[B, W, N]`` agent minus closest wall point, x (``None`` without walls)."""
    wy: np.ndarray | None = None
    wn: np.ndarray | None = None
    """``[B, W, N]`` distance to each wall."""


def state_geometry(pos: np.ndarray, walls: Walls | None, cutoff: float) -> StateGeometry:
    geo = StateGeometry(pair_geometry(pos, cutoff))
    if walls is not None and len(walls):
        geo.wx, geo.wy, geo.wn = walls.offsets(pos)
    return geo


def closest_on_segments(p: np.ndarray, walls: np.ndarray) -> np.ndarray:
    """``p [N, 2]``, ``walls [W, 4]`` -> closest points ``[N, W, 2]`` (``sim.crowdnav``'s metrics)."""
    a, b = walls[:, :2], walls[:, 2:]
    ab = b - a
    L2 = np.maximum((ab * ab).sum(-1), 1e-12)
    t = np.clip(((p[:, None, :] - a) * ab).sum(-1) / L2, 0.0, 1.0)
    return a + t[..., None] * ab
