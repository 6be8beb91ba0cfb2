"""Small labelled stores for tests and examples, independent of the simulator.

Each window has a robot walking along +x and 3-6 pedestrians whose motion depends on their
class: ``toward`` walks at the robot, ``away`` walks away from it, ``still`` stands. The graph
label ``fast`` says whether the robot walks faster than 1 m/s. The labels are therefore
recoverable from the trajectories, which lets tests check that a working method beats chance.

:func:`pair_scenarios` makes windows with a symmetric pair label ``same_group`` (people who walk
together) and a node label ``observed``, spread over a few groups (scenes).
"""

from __future__ import annotations

import numpy as np

from stars.record import DatasetInfo, Scenario

CLASSES = ("toward", "away", "still")


def toy_info(name: str = "toy", steps: int = 8) -> DatasetInfo:
    return DatasetInfo(name=name, node_label_vocabs={"cause": CLASSES},
                       graph_label_vocabs={"fast": ("low", "high")}, rate=2.5, window_steps=steps)


def toy_scenarios(num: int, steps: int = 8, seed: int = 0) -> list[Scenario]:
    out = []
    for w in range(num):
        rng = np.random.default_rng(np.random.SeedSequence([seed, w]))
        n = int(rng.integers(4, 7))
        dt = 0.4
        t = np.arange(steps) * dt
        fast = int(rng.random() < 0.5)
        v_r = 1.4 if fast else 0.6
        tracks = np.zeros((n, steps, 3), np.float32)
        tracks[0, :, 0] = v_r * t
        labels = np.full(n, -1)
        for i in range(1, n):
            c = int(rng.choice(3, p=[0.3, 0.3, 0.4]))
            labels[i] = c
            start = rng.uniform(-5, 5, 2)
            d = -start / (np.linalg.norm(start) + 1e-6)
            speed = rng.uniform(0.8, 1.3)
            vel = {0: d * speed, 1: -d * speed, 2: np.zeros(2)}[c]
            xy = start + vel * t[:, None] + rng.normal(0, 0.03, (steps, 2))
            tracks[i, :, :2] = xy
            tracks[i, :, 2] = np.arctan2(vel[1], vel[0]) if c != 2 else rng.uniform(-np.pi, np.pi)
        valid = np.ones((n, steps), bool)
        tau = np.ones(n, np.int64)
        tau[0] = 0
        out.append(Scenario(tau=tau, tracks=tracks, valid=valid, node_labels={"cause": labels},
                            graph_labels={"fast": fast}, group=f"g{w}", rate=2.5))
    return out


def write_toy_store(path, num: int = 120, steps: int = 8, seed: int = 0, name: str = "toy"):
    from stars.store import write_store

    return write_store(path, toy_info(name, steps), toy_scenarios(num, steps, seed), seed=seed)


PAIR_VOCAB = ("no", "yes")


def pair_info(name="pairs", steps=8) -> DatasetInfo:
    return DatasetInfo(name=name, pair_label_vocabs={"same_group": PAIR_VOCAB},
                       node_label_vocabs={"observed": ("a", "b")}, rate=2.5, window_steps=steps)


def pair_scenarios(num, steps=8, groups=3, seed=0) -> list[Scenario]:
    """Windows of 4-6 people; some walk in twos (same velocity, side by side): label ``yes``.

    Pairs with the robot (node 0) and a few random pairs are unlabelled (-1) in both directions;
    in some windows only the direction i > j is labelled (the label is symmetric).
    """
    out = []
    for w in range(num):
        rng = np.random.default_rng(np.random.SeedSequence([seed, w]))
        n = int(rng.integers(4, 7))
        t = np.arange(steps)[None, :, None] * 0.4
        member = rng.integers(0, 3, n)  # social group id per person
        member[0] = -1
        vel = rng.normal(0, 0.8, (3, 2))[np.maximum(member, 0)]
        start = rng.uniform(-4, 4, (n, 2))
        start[member >= 0] = rng.uniform(-4, 4, (3, 2))[member[member >= 0]] + rng.normal(0, 0.4, (int((member >= 0).sum()), 2))
        xy = start[:, None] + vel[:, None] * t + rng.normal(0, 0.02, (n, steps, 2))
        tracks = np.concatenate([xy, np.arctan2(vel[:, 1], vel[:, 0])[:, None, None].repeat(steps, 1)], -1)
        valid = rng.random((n, steps)) > 0.15
        valid[:, 0] = True
        lab = (member[:, None] == member[None, :]).astype(np.int64)
        lab[0, :] = lab[:, 0] = -1
        np.fill_diagonal(lab, -1)
        drop = np.triu(rng.random((n, n)) < 0.15, 1)
        lab[drop | drop.T] = -1
        if w % 4 == 1:  # only the lower triangle given
            lab[np.triu_indices(n, 1)] = -1
        tau = np.ones(n, np.int64)
        tau[0] = 0
        obs = rng.integers(0, 2, n)
        obs[0] = -1
        out.append(Scenario(tau=tau, tracks=tracks, valid=valid, pair_labels={"same_group": lab},
                            node_labels={"observed": obs}, group=f"scene{w % groups}", rate=2.5))
    return out
