"""The observed-action labeller's tests against other agents (:func:`stars.labels.explain_actions`).

Who else is near a pedestrian at each step: an agent closer than the robot ahead of it (its
slowdown is then no yield), its nearest other agent, a neighbour on its path side (its push is
then no avoidance). Small scenes form every pair at every step; crowds only the pairs closer
than the largest radius a test uses, so the cost grows with the close pairs, not with N^2.
"""

from __future__ import annotations

import math

import numpy as np

LABEL_DENSE_MAX = 12
"""Up to this many agents the neighbour tests of :func:`explain_actions` form all pairs at
every step; above it only pairs closer than the rules' largest radius (a k-d tree over
``(x, y, step)``). The two give identical evidence: each pair's values are the same
expressions, and the tests only ask whether any neighbour qualifies, or the nearest."""


def neighbour_evidence(xy, valid, theta, dist, side, n_r, r, p):
    """``(blocked, nearest_other, inward)``, each ``[N, T]``, from the other agents (not the robot).

    ``blocked``: another agent closer than the robot and than ``yield_block_m`` lies within
    ``yield_block_deg`` of the pedestrian's heading. ``nearest_other``: distance of the nearest
    other agent, exact where it can matter (below the radius the avoid tests use; ``inf``
    beyond). ``inward``: a neighbour closer than ``avoid_crowd_side_m`` on the path side
    (``None`` when that test is off).
    """
    n, t = valid.shape
    deg = np.deg2rad
    side_on = p.avoid_crowd_side_m > 0
    slack_on = math.isfinite(p.attribution_slack_m)
    if n <= LABEL_DENSE_MAX:
        d_all = xy[None, :, :, :] - xy[:, None, :, :]  # [i, j, T, 2]: j seen from i
        dd = np.hypot(d_all[..., 0], d_all[..., 1])
        b_all = np.abs(_wrap(np.arctan2(d_all[..., 1], d_all[..., 0]) - theta[:, None, :]))
        other = valid[:, None, :] & valid[None, :, :] & ~np.eye(n, dtype=bool)[..., None]
        other[:, r] = False
        blocker = (dd < dist[:, None, :]) & (dd < p.yield_block_m)
        blocked = (other & (b_all <= deg(p.yield_block_deg)) & blocker).any(axis=1)
        nearest_other = np.where(other, dd, np.inf).min(axis=1)
        inward = None
        if side_on:
            y_all = np.einsum("ijtc,tc->ijt", d_all, n_r)  # lateral offset of j relative to i
            inward = ((y_all * side[:, None, :] < 0) & (dd < p.avoid_crowd_side_m) & other).any(axis=1)
        return blocked, nearest_other, inward
    # only pairs closer than the largest radius any test looks at: nearest_other decides only
    # "closer than avoid_crowd_m" and, with a finite slack, "closer than the robot" where the
    # robot is within avoid_radius_m
    radius = max(p.yield_block_m, p.avoid_crowd_side_m if side_on else 0.0, p.avoid_crowd_m,
                 p.avoid_radius_m if slack_on else 0.0)
    blocked = np.zeros((n, t), bool)
    nearest_other = np.full((n, t), np.inf)
    inward = np.zeros((n, t), bool) if side_on else None
    pi, pj, pt = _close_pairs(xy, valid, radius)
    keep = pj != r
    pi, pj, pt = pi[keep], pj[keep], pt[keep]
    if len(pi) == 0:
        return blocked, nearest_other, inward
    d = xy[pj, pt] - xy[pi, pt]
    dd = np.hypot(d[:, 0], d[:, 1])
    flat = pi * t + pt
    b = np.abs(_wrap(np.arctan2(d[:, 1], d[:, 0]) - theta[pi, pt]))
    hit = (b <= deg(p.yield_block_deg)) & (dd < dist[pi, pt]) & (dd < p.yield_block_m)
    blocked.reshape(-1)[flat[hit]] = True
    np.minimum.at(nearest_other.reshape(-1), flat, dd)
    if side_on:
        y_j = np.einsum("pc,pc->p", d, n_r[pt])
        hit = (y_j * side[pi, pt] < 0) & (dd < p.avoid_crowd_side_m)
        inward.reshape(-1)[flat[hit]] = True
    return blocked, nearest_other, inward


def _close_pairs(xy: np.ndarray, valid: np.ndarray, radius: float):
    """``(i, j, t)`` of the valid pairs of agents ``i != j`` at the same step ``t`` that are
    within ``radius`` (a hair more: the tree's distance may differ from ``np.hypot`` in the last
    bit); both orders of every pair."""
    from scipy.spatial import cKDTree

    ii, tt = np.nonzero(valid)
    if radius <= 0 or len(ii) < 2:
        z = np.zeros(0, np.int64)
        return z, z, z
    # steps apart by more than the radius: no pair across steps is ever within it
    pts = np.column_stack([xy[ii, tt, 0], xy[ii, tt, 1], tt * (2.0 * radius + 1.0)])
    ab = cKDTree(pts).query_pairs(radius * (1 + 1e-9) + 1e-12, output_type="ndarray")
    a, b = ab[:, 0], ab[:, 1]
    return np.concatenate([ii[a], ii[b]]), np.concatenate([ii[b], ii[a]]), np.concatenate([tt[a], tt[a]])



def _wrap(a: np.ndarray) -> np.ndarray:
    return (a + np.pi) % (2 * np.pi) - np.pi
