"""Observed actions with context: a pedestrian who moves with another takes that one's action.

:func:`stars.labels.label_actions` reads each pedestrian's action toward the robot from its own
motion relative to the robot. In a group, a queue or a chain of companions the robot's effect
reaches pedestrians through others: a member far from the robot stops because its leader
yields; the one at the back of a queue waits because the one in front waits (the local rule
reads that as "blocked", not yielding); a companion walks behind a pedestrian who follows the
robot. :func:`context_actions` is the observed-motion counterpart of the simulator's context
labels (:mod:`sim.context`):

1. the local labels (:func:`stars.labels.label_actions`);
2. the observed pair labels ``same_group`` and ``follows`` (:mod:`stars.pair_labels`): ``i``
   moves with ``j`` when they walk together or ``i`` follows ``j``;
3. a pedestrian the local rule reads as yielding, who also gives way to a pedestrian ``j``
   (the observed pair label ``yields_to[i, j]``: j crossed its path near and ahead while it
   was slow), not one it moves with and not one walking its way (net directions of travel within
   ``CROSS_DEG``), that was nearer to it than ``PERSON_RATIO`` times the robot's distance while it was slow, gave
   way to that person,
   not to the robot: not_consider (toward the robot); so did a yielding pedestrian who moves
   with one that gave way to a person (step 2's relations, transitively), and none of them
   takes a label in step 4;
4. repeatedly, until nothing changes (at most once per pedestrian: chains), a pedestrian whose
   label is not_consider and who moves with pedestrians labelled avoid, follow, overtake or
   yield takes the label of the one of them closest to the robot on average; yield is taken
   only by a pedestrian that itself slowed down (below ``yield_speed_ratio`` of the speed it
   reached, for ``yield_min_s``, as the local yield rule); and one the local rule reads as
   yielding, who follows (``follows[i, j]``) a pedestrian labelled follow or overtake, was held
   up by it and takes that label.

Nothing but positions and the valid mask is read; it serves real recordings as well, though the
importers keep the local rule (docs/labels.md, "Context labels").
"""

from __future__ import annotations

import numpy as np

from stars.labels import _DEFAULT_PARAMS, LabelParams, _velocity, label_actions, speed_drop
from stars.pair_labels import FOLLOWS, YIELDS_TO, PairLabelParams, observed_pair_labels
from stars.vocab import ACTIONS, SAME_GROUP

NOT_CONSIDER = ACTIONS.index("not_consider")
YIELD = ACTIONS.index("yield")
FOLLOW, OVERTAKE = ACTIONS.index("follow"), ACTIONS.index("overtake")
CROSS_DEG = 45.0
"""A person one gives way to comes across or against one's path: net directions of travel
more than this many degrees apart (a crowd walking one's way does not count)."""
PERSON_RATIO = 0.7
"""...and was nearer than this share of the robot's distance while one was slow (in a crowd
someone is always a little nearer than the robot)."""
ADOPTED = tuple(ACTIONS.index(m) for m in ("avoid", "follow", "overtake", "yield"))
"""Labels a pedestrian can take from the one it moves with (not_consider is the default)."""


def slow_steps(tracks: np.ndarray, valid: np.ndarray, rate: float, params: LabelParams | None = None) -> np.ndarray:
    """``[N, T] bool``: the agent's speed is below ``yield_speed_ratio`` of the highest speed it
    has reached so far (at least ``yield_min_ref_speed``)."""
    p = params or _DEFAULT_PARAMS
    h = max(1, int(round(p.vel_window_s * rate / 2)))
    vel, ok = _velocity(np.asarray(tracks, float)[..., :2], np.asarray(valid, bool), h, rate)
    return speed_drop(np.hypot(vel[..., 0], vel[..., 1]), ok, p.yield_speed_ratio, p.yield_min_ref_speed)[0]


def slowed_down(tracks: np.ndarray, valid: np.ndarray, rate: float, params: LabelParams | None = None) -> np.ndarray:
    """``[N] bool``: :func:`slow_steps` for at least ``yield_min_s`` in all."""
    p = params or _DEFAULT_PARAMS
    return slow_steps(tracks, valid, rate, p).sum(1) / rate >= p.yield_min_s - 1e-9


def context_actions(tracks: np.ndarray, valid: np.ndarray, robot_index: int, rate: float,
                    params: LabelParams | None = None, pair_params: PairLabelParams | None = None,
                    pairs: dict[str, np.ndarray] | None = None) -> np.ndarray:
    """``[N] int64`` observed action toward the robot, with context (module docstring).

    ``pairs``: the observed pair labels of the window if the caller has them
    (:func:`stars.pair_labels.observed_pair_labels`).
    """
    tracks = np.asarray(tracks, float)
    valid = np.asarray(valid, bool)
    lab = label_actions(tracks, valid, robot_index, rate, params).astype(np.int64)
    n = lab.shape[0]
    if pairs is None:
        pairs = observed_pair_labels(tracks, valid, rate, pair_params)
    r = robot_index
    xy = tracks[..., :2]
    slow = slow_steps(tracks, valid, rate, params)
    follows = np.asarray(pairs[FOLLOWS]) == 1
    follows[r, :] = False
    follows[:, r] = False
    moves_with = (np.asarray(pairs[SAME_GROUP]) == 1) | follows
    moves_with[r, :] = False
    moves_with[:, r] = False
    gives_way = np.asarray(pairs.get(YIELDS_TO, np.zeros((n, n)))) == 1
    gives_way[:, r] = False
    gives_way &= ~(moves_with | moves_with.T)  # one's own companions do not count: they stop with one
    # nor do those walking one's way (a crowd's neighbours): the person one gives way to comes
    # across or against one's path (net directions more than CROSS_DEG apart)
    first = np.argmax(valid, axis=1)
    last = valid.shape[1] - 1 - np.argmax(valid[:, ::-1], axis=1)
    net = xy[np.arange(n), last] - xy[np.arange(n), first]
    u = net / np.maximum(np.hypot(net[:, 0], net[:, 1]), 1e-9)[:, None]
    gives_way &= (u @ u.T) < np.cos(np.radians(CROSS_DEG))
    person = np.zeros(n, bool)
    if gives_way.any():  # whom did a yielding pedestrian give way to: the robot, or a person?
        d = np.hypot(*(xy[:, None] - xy[None, :]).transpose(3, 0, 1, 2))  # [i, j, T]
        w = slow[:, None, :] & valid[None, :, :]
        d_slow = np.where(w.any(-1), (d * w).sum(-1) / np.maximum(w.sum(-1), 1), np.inf)
        person = (gives_way & (d_slow < PERSON_RATIO * d_slow[:, r : r + 1])).any(1) & (lab == YIELD)
        for _ in range(n):  # those walking with someone who gave way to a person gave way with it
            more = person | ((moves_with & person[None, :]).any(1) & (lab == YIELD))
            if np.array_equal(more, person):
                break
            person = more
        lab = np.where(person, NOT_CONSIDER, lab)
    if not moves_with.any():
        return lab
    # mean distance to the robot while both are seen: the one "closest to the robot" decides
    both = valid & valid[r]
    d = np.hypot(*(xy - xy[r]).transpose(2, 0, 1))
    mean_d = np.where(both.any(1), (d * both).sum(1) / np.maximum(both.sum(1), 1), np.inf)
    slowed = slow.sum(1) / rate >= (params or _DEFAULT_PARAMS).yield_min_s - 1e-9
    for _ in range(n):
        giver = np.isin(lab, ADOPTED)
        cand = moves_with & giver[None, :] & ((lab == NOT_CONSIDER) & ~person)[:, None]
        cand &= ~((lab[None, :] == YIELD) & ~slowed[:, None])
        # one who slows behind the one it follows, who follows or overtakes the robot, is held
        # up by it: it follows (overtakes) too, not yields
        held = follows & np.isin(lab, (FOLLOW, OVERTAKE))[None, :] & (lab == YIELD)[:, None]
        cand |= held
        has = cand.any(1)
        if not has.any():
            break
        j = np.argmin(np.where(cand, mean_d[None, :], np.inf), axis=1)
        new = np.where(has, lab[j], lab)
        if np.array_equal(new, lab):
            break
        lab = new
    return lab
