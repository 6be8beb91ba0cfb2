"""Small labelled stores for tests and examples, independent of the simulator.

Each window has a robot walking along +x and 3-6 pedestrians whose motion depends on their
class: ``toward`` walks at the robot, ``away`` walks away from it, ``still`` stands. The graph
label ``fast`` says whether the robot walks faster than 1 m/s. The labels are therefore
recoverable from the trajectories, which lets tests check that a working method beats chance.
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
