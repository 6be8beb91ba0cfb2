"""The behaviour model's own labels for context: who decides a pedestrian's label, and pair labels.

A context family (docs/simulator.md, "Context families") links pedestrians to leaders
(``EpisodeSpec.leader`` / ``link``) and lets some give way to a pedestrian instead of the
robot (``yield_target``). This module turns those arrays into the *cause* side of the labels:

- :func:`cause_labels`: a pedestrian's ``cause`` toward the robot. An unlinked pedestrian's is
  its mode if the mode engaged, else not_consider (as before); one that gave way to a
  pedestrian is not_consider toward the robot; a linked pedestrian takes the cause of the head
  of its chain of leaders (members adopt their leader's choice; a queue waits because its head
  waits; a companion of a follower follows).
- :func:`pair_truth`: the pair labels ``same_group`` (a leader and the pedestrians linked
  ``beside`` it, transitively), ``follows`` (``i`` linked ``behind`` ``j``: a companion
  following, a queue) and ``yields_to`` (``i`` gave way to pedestrian ``j``), in the store's
  pair-label layout (``[N, N]``, ``-1`` where none: the robot, the diagonal, pairs never seen
  together).

All of it is array code over agents (a loop over chain depth only).
"""

from __future__ import annotations

import numpy as np

from stars.vocab import ACTIONS

NOT_CONSIDER = ACTIONS.index("not_consider")
BESIDE, BEHIND = 1, 2
"""``EpisodeSpec.link`` codes."""


def chain_head(leader: np.ndarray, links: np.ndarray | None = None) -> np.ndarray:
    """``[N]`` the agent at the head of each agent's chain of leaders (itself if it has none).

    ``links [N] bool``: only follow the links where this is true (default: every leader).
    """
    leader = np.asarray(leader, np.int64)
    n = leader.shape[0]
    step = np.where(leader >= 0, leader, np.arange(n)) if links is None else \
        np.where((leader >= 0) & links, leader, np.arange(n))
    head = np.arange(n)
    for _ in range(n):  # a chain is at most N long; validated acyclic on load
        nxt = step[head]
        if np.array_equal(nxt, head):
            break
        head = nxt
    return head


def cause_labels(modes: np.ndarray, engaged: np.ndarray, leader: np.ndarray,
                 yield_target: np.ndarray) -> np.ndarray:
    """``[N] int64`` the cause toward the robot (robot -1): see the module docstring."""
    modes = np.asarray(modes, np.int64)
    cause = np.where(np.asarray(engaged, bool), modes, NOT_CONSIDER)
    cause = np.where(np.asarray(yield_target) > 0, NOT_CONSIDER, cause)
    cause = cause[chain_head(leader)]
    cause[0] = -1
    return cause


def pair_truth(leader: np.ndarray, link: np.ndarray, yield_target: np.ndarray, engaged: np.ndarray,
               valid: np.ndarray) -> dict[str, np.ndarray]:
    """``{"same_group", "follows", "yields_to"}``: ``[N, N] int64`` cause-side pair labels.

    0/1 for ordered pairs of pedestrians seen together at least one step, ``-1`` otherwise
    (agent 0 is the robot).
    """
    leader = np.asarray(leader, np.int64)
    link = np.asarray(link, np.int64)
    n = leader.shape[0]
    valid = np.asarray(valid, bool)
    together = (valid[:, None, :] & valid[None, :, :]).any(-1)
    ped = np.arange(n) > 0
    known = together & ped[:, None] & ped[None, :] & ~np.eye(n, dtype=bool)
    group = chain_head(leader, link == BESIDE)
    same = group[:, None] == group[None, :]
    idx = np.arange(n)
    follows = (leader[:, None] == idx[None, :]) & (link == BEHIND)[:, None]
    yt = np.asarray(yield_target, np.int64)
    yields = (yt[:, None] == idx[None, :]) & (yt > 0)[:, None] & np.asarray(engaged, bool)[:, None]
    return {name: np.where(known, rel.astype(np.int64), -1)
            for name, rel in (("same_group", same), ("follows", follows), ("yields_to", yields))}
