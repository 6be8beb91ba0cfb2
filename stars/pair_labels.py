"""Observed pedestrian-pedestrian pair labels read from trajectories alone.

The simulator's behaviour model knows which pedestrians walk together, who follows whom and
who gives way to whom (the *cause* side of a pair label); real recordings do not. This module
reads, from positions and the validity mask only, what each ordered pair ``(i, j)`` of a window
*observably* did, in the store's pair-label layout (``Scenario.pair_labels``: ``[N, N]`` class
indices, ``-1`` = none, diagonal ``-1``):

- **same_group** (:data:`stars.vocab.SAME_GROUP`, symmetric): i and j are close and move with
  nearly the same velocity for most of the time they are seen together (proximity and velocity
  coherence, the pairwise cues of group detection: Pellegrini et al. 2010, Yamaguchi et al.
  2011, Ge et al. 2012);
- **follows** (asymmetric): i walks behind j, along j's direction of motion, over the ground j
  covered a moment earlier (on j's path with a delay), within a following distance, for a
  sustained run; never both ``follows[i, j]`` and ``follows[j, i]``;
- **yields_to** (asymmetric): i slows down markedly (or stops) while j, near and in front of
  it, crosses i's intended path (the ray along i's heading before the slowdown).

All thresholds are in metres, seconds and degrees (:class:`PairLabelParams`; reasons and
sources in docs/labels.md, "Pedestrian-pedestrian pair labels"), so a motion sampled at 2.5, 5
or 10 Hz gets the same labels. Everything is vectorised over the ``N x N`` ordered pairs and the
``T`` steps (no Python loop over either); the *follows* path test compares only the candidate
steps (close, aligned, behind) with all of the leader's earlier positions.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from stars.errors import RecordError
from stars.labels import _held_heading, _longest_run, _velocity, _wrap, check_thresholds, speed_drop
from stars.vocab import SAME_GROUP

FOLLOWS = "follows"
"""Pair label: i follows j (behind j on j's path, with a delay); vocabulary ("no", "yes")."""
YIELDS_TO = "yields_to"
"""Pair label: i slows down or stops while j crosses its path in front of it; ("no", "yes")."""
NO_YES: tuple[str, ...] = ("no", "yes")
"""Vocabulary of the binary pair labels (the ETH/UCY importer's ``same_group`` vocabulary)."""
PAIR_LABELS: dict[str, tuple[str, ...]] = {SAME_GROUP: NO_YES, FOLLOWS: NO_YES, YIELDS_TO: NO_YES}
"""Pair-label name -> class names, for ``DatasetInfo.pair_label_vocabs``."""


@dataclass(frozen=True)
class PairLabelParams:
    """Thresholds of the observed pair labels (metres, seconds, degrees)."""

    min_joint_s: float = 2.0
    """Seconds i and j must be seen together for the pair to be labelled (else -1)."""
    vel_window_s: float = 0.4
    """Span of the finite differences giving velocities (as in ``stars.labels.LabelParams``)."""
    min_speed: float = 0.2
    """Speed (m/s) below which an agent counts as standing (its heading is then held)."""
    group_max_dist_m: float = 1.5
    """A together step: centre distance at most this..."""
    group_max_dvel: float = 0.5
    """...and velocity difference ``|v_i - v_j|`` at most this (m/s)..."""
    group_min_share: float = 0.7
    """...for at least this share of the steps both have a velocity."""
    follow_max_dist_m: float = 3.0
    """A follow step: j within this distance of i (the end of the following regime)..."""
    follow_path_tol_m: float = 0.5
    """...i within this distance of a position j held earlier (on j's path)..."""
    follow_heading_deg: float = 30.0
    """...both moving, headings within this angle, i behind j along j's direction..."""
    follow_min_s: float = 2.0
    """...for a run of at least this long (TrajNet++: 5 steps at 2.5 Hz)."""
    yield_speed_ratio: float = 0.5
    """A slow step: speed below this share of the highest speed reached so far..."""
    yield_min_ref_speed: float = 0.4
    """...which must be at least this (m/s: it was walking, the drop is no slow stroll)."""
    yield_radius_m: float = 4.0
    """j counts while within this distance of i (and ahead of i), also when the slowdown began."""
    yield_min_s: float = 1.0
    """Total slow time with j near and ahead of i, needed besides j's crossing."""

    def __post_init__(self):
        check_thresholds(self)
        if not self.group_min_share <= 1:
            raise ValueError(f"PairLabelParams.group_min_share: must be at most 1, got {self.group_min_share}")


_DEFAULT_PAIR_PARAMS = PairLabelParams()
"""Shared default thresholds (frozen; built once: building one runs the field checks)."""


@dataclass
class _Motion:
    """Per-agent and per-pair quantities shared by the three relations."""

    xy: np.ndarray  # [N, T, 2]
    valid: np.ndarray  # [N, T]
    vel: np.ndarray  # [N, T, 2]
    vok: np.ndarray  # [N, T] a velocity exists
    speed: np.ndarray  # [N, T]
    moving: np.ndarray  # [N, T]
    theta: np.ndarray  # [N, T] heading from motion, held while standing
    rel: np.ndarray  # [i, j, T, 2] j seen from i
    dist: np.ndarray  # [i, j, T]
    joint: np.ndarray  # [i, j, T] both valid
    labelled: np.ndarray  # [i, j] seen together long enough, i != j
    rate: float


def _steps(seconds: float, rate: float) -> int:
    return max(1, int(round(seconds * rate)))


def _motion(tracks, valid, rate, p: PairLabelParams) -> _Motion:
    tracks = np.asarray(tracks, dtype=np.float64)
    valid = np.asarray(valid, dtype=bool)
    if tracks.ndim != 3 or tracks.shape[2] != 3:
        raise RecordError(f"tracks: expected shape [N, T, 3], got {tracks.shape}")
    if valid.shape != tracks.shape[:2]:
        raise RecordError(f"valid: expected shape {tracks.shape[:2]}, got {valid.shape}")
    if not (isinstance(rate, int | float | np.integer | np.floating) and math.isfinite(rate) and rate > 0):
        raise RecordError(f"rate: must be a positive number of Hz, got {rate}")
    bad = valid & ~np.isfinite(tracks).all(axis=-1)
    if bad.any():
        i, t = np.argwhere(bad)[0]
        raise RecordError(f"tracks[{i}, {t}]: non-finite value at a valid step")
    tracks = np.where(valid[..., None], tracks, 0.0)
    n = valid.shape[0]
    xy = tracks[..., :2]
    h = max(1, int(round(p.vel_window_s * rate / 2)))
    vel, vok = _velocity(xy, valid, h, rate)
    speed = np.hypot(vel[..., 0], vel[..., 1])
    moving = vok & (speed > p.min_speed)
    theta = _held_heading(vel, moving, tracks[..., 2])
    rel = xy[None, :] - xy[:, None]
    dist = np.hypot(rel[..., 0], rel[..., 1])
    joint = valid[:, None] & valid[None, :]
    labelled = (joint.sum(axis=-1) >= _steps(p.min_joint_s, rate)) & ~np.eye(n, dtype=bool)
    return _Motion(xy, valid, vel, vok, speed, moving, theta, rel, dist, joint, labelled, float(rate))


def _as_label(fired: np.ndarray, m: _Motion) -> np.ndarray:
    return np.where(m.labelled, fired.astype(np.int8), np.int8(-1)).astype(np.int8)


# ----------------------------------------------------------------------------- relations


def _group_share(m: _Motion, p: PairLabelParams) -> np.ndarray:
    """``[N, N]`` share of the steps with both velocities where i and j are close and coherent."""
    both = m.vok[:, None] & m.vok[None, :]
    dv = m.vel[None, :] - m.vel[:, None]
    together = both & (m.dist <= p.group_max_dist_m) & (np.hypot(dv[..., 0], dv[..., 1]) <= p.group_max_dvel)
    k = both.sum(axis=-1)
    return np.where(k > 0, together.sum(axis=-1) / np.maximum(k, 1), 0.0)


def _follow_run_s(m: _Motion, p: PairLabelParams) -> np.ndarray:
    """``[N, N]`` longest run (s) of steps where i follows j, before the one-direction rule."""
    t = m.vok.shape[1]
    e_j = np.stack([np.cos(m.theta), np.sin(m.theta)], -1)[None, :]  # j's direction, [1, j, T, 2]
    behind = (m.rel * e_j).sum(-1) > 0  # j ahead of i along j's own direction: i behind j
    dtheta = np.abs(_wrap(m.theta[:, None] - m.theta[None, :]))
    step = (
        m.joint
        & m.moving[:, None]
        & m.moving[None, :]
        & behind
        & (m.dist <= p.follow_max_dist_m)
        & (dtheta <= np.deg2rad(p.follow_heading_deg))
    )
    # on j's path with a delay: i is near a position j held at an earlier step (checked on the
    # candidate steps only, against all of j's earlier positions at once)
    i, j, s = np.nonzero(step)
    earlier = np.arange(t)[None, :] < s[:, None]  # [E, T]
    gap = np.hypot(*(m.xy[i, s][:, None] - m.xy[j]).transpose(2, 0, 1))  # [E, T]
    on_path = (np.where(earlier & m.valid[j], gap, np.inf) <= p.follow_path_tol_m).any(axis=1)
    step[i[~on_path], j[~on_path], s[~on_path]] = False
    return _longest_run(step) / m.rate


def _yield_evidence(m: _Motion, p: PairLabelParams) -> tuple[np.ndarray, np.ndarray]:
    """``[N, N]`` slow seconds of i with j near and ahead, and whether j crossed i's path then."""
    t = m.vok.shape[1]
    idx = np.arange(t)
    slow, _ = speed_drop(m.speed, m.vok, p.yield_speed_ratio, p.yield_min_ref_speed)
    # i's intended direction: its heading while cruising, held through the slowdown
    cruising = m.moving & ~slow
    th = _held_heading(m.vel, cruising, m.theta)
    e = np.stack([np.cos(th), np.sin(th)], -1)[:, None]  # [i, 1, T, 2]
    nrm = np.stack([-np.sin(th), np.cos(th)], -1)[:, None]
    x = (m.rel * e).sum(-1)  # j ahead of i along i's intended direction
    y = (m.rel * nrm).sum(-1)  # j's side of i's intended path
    near_ahead = m.joint & (x > 0) & (m.dist <= p.yield_radius_m)
    # the slowdown began with j near: someone who stopped long before j came is not yielding to it
    run_start = np.minimum(np.maximum.accumulate(np.where(slow, -1, idx), axis=1) + 1, t - 1)  # [i, T]
    start = np.broadcast_to(run_start[:, None], m.dist.shape)
    d_start = np.take_along_axis(np.where(m.joint, m.dist, np.inf), start, axis=-1)
    slow_near = slow[:, None] & near_ahead & (d_start <= p.yield_radius_m)
    # j crosses the ray of i's intended path (its side changes) while moving and near ahead,
    # and i is slow at that moment
    cross = np.zeros_like(slow_near)
    cross[..., 1:] = (
        (y[..., 1:] * y[..., :-1] <= 0)
        & ((y[..., 1:] != 0) | (y[..., :-1] != 0))
        & slow_near[..., 1:]
        & near_ahead[..., :-1]
        & m.moving[None, :, 1:]
    )
    return slow_near.sum(axis=-1) / m.rate, cross.any(axis=-1)


def _same_group(m, p):
    share = _group_share(m, p)
    fired = share >= p.group_min_share
    return _as_label(fired & fired.T, m), share


def _follows(m, p):
    run = _follow_run_s(m, p)
    need = _steps(p.follow_min_s, m.rate) / m.rate - 1e-9
    # if both directions hold (they swapped places in the window), the longer run wins; a tie
    # says nothing about who follows whom
    fired = (run >= need) & (run > run.T)
    return _as_label(fired, m), run


def _yields_to(m, p):
    slow_s, crossed = _yield_evidence(m, p)
    fired = crossed & (slow_s >= _steps(p.yield_min_s, m.rate) / m.rate - 1e-9)
    return _as_label(fired, m), slow_s, crossed


# ----------------------------------------------------------------------------- public


def same_group(tracks, valid, rate, params: PairLabelParams | None = None) -> np.ndarray:
    """``[N, N] int8``, symmetric: 1 = i and j walk together (close and velocity-coherent for at
    least ``group_min_share`` of their joint steps), 0 otherwise, -1 on the diagonal and for
    pairs seen together less than ``min_joint_s``. Vocabulary :data:`NO_YES`."""
    p = params or _DEFAULT_PAIR_PARAMS
    return _same_group(_motion(tracks, valid, rate, p), p)[0]


def follows(tracks, valid, rate, params: PairLabelParams | None = None) -> np.ndarray:
    """``[N, N] int8``: ``[i, j] = 1`` when i follows j (behind j along j's direction, on j's
    path with a delay, within ``follow_max_dist_m``, for ``follow_min_s``); never 1 both ways;
    -1 as in :func:`same_group`."""
    p = params or _DEFAULT_PAIR_PARAMS
    return _follows(_motion(tracks, valid, rate, p), p)[0]


def yields_to(tracks, valid, rate, params: PairLabelParams | None = None) -> np.ndarray:
    """``[N, N] int8``: ``[i, j] = 1`` when i slows markedly (below ``yield_speed_ratio`` of its
    speed so far) while j, near and ahead of it, crosses i's intended path; -1 as in
    :func:`same_group`."""
    p = params or _DEFAULT_PAIR_PARAMS
    return _yields_to(_motion(tracks, valid, rate, p), p)[0]


def observed_pair_labels(tracks, valid, rate, params: PairLabelParams | None = None) -> dict[str, np.ndarray]:
    """Every observed pair label, ``{name: [N, N] int8}`` in :data:`PAIR_LABELS` order."""
    p = params or _DEFAULT_PAIR_PARAMS
    m = _motion(tracks, valid, rate, p)
    out = {SAME_GROUP: _same_group(m, p)[0], FOLLOWS: _follows(m, p)[0], YIELDS_TO: _yields_to(m, p)[0]}
    assert tuple(out) == tuple(PAIR_LABELS)
    return out


def explain_pair_labels(tracks, valid, rate, params: PairLabelParams | None = None) -> dict[str, np.ndarray]:
    """The labels and the evidence each rule thresholds, all ``[N, N]``, for calibration:
    ``joint_s`` (seconds seen together), ``group_share``, ``follow_run_s``, ``yield_slow_s``,
    ``yield_crossed``, plus the labels of :func:`observed_pair_labels` under their names."""
    p = params or _DEFAULT_PAIR_PARAMS
    m = _motion(tracks, valid, rate, p)
    g, share = _same_group(m, p)
    f, run = _follows(m, p)
    y, slow_s, crossed = _yields_to(m, p)
    return {SAME_GROUP: g, FOLLOWS: f, YIELDS_TO: y, "joint_s": m.joint.sum(axis=-1) / m.rate,
            "group_share": share, "follow_run_s": run, "yield_slow_s": slow_s, "yield_crossed": crossed}


__all__ = [
    "FOLLOWS",
    "YIELDS_TO",
    "NO_YES",
    "PAIR_LABELS",
    "PairLabelParams",
    "same_group",
    "follows",
    "yields_to",
    "observed_pair_labels",
    "explain_pair_labels",
]
