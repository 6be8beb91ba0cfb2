"""One labelled window: its episode, its simulation (batched by shape) and its ``Scenario`` record.

``stars generate`` (:mod:`sim.generate`) draws window ``i``'s episode with
:func:`sample_episode`, rolls many out at once with :func:`simulate_batch` (episodes of one
shape in lockstep, each bit for bit as alone) and turns each rollout into a
:class:`stars.record.Scenario` with :func:`to_scenario` (cause, observed and robot labels).
"""

from __future__ import annotations

import math

import numpy as np

from scenarios.catalogue import PHYSICS_RATE, check_rate
from stars.errors import UserError
from stars.vocab import ACTIONS, NODE_LABEL_CAUSE, NODE_LABEL_OBSERVED

DEFAULT_RATE = 5.0
DEFAULT_WINDOW = 8.0
NOT_CONSIDER = ACTIONS.index("not_consider")


def control_setup(rate: float, window: float) -> tuple[float, int, int, int]:
    """``(control_rate, record_every, steps T, max_cycles)`` for a recording rate and window."""
    rate = check_rate(rate, "--rate")
    if not (math.isfinite(window) and window > 0):
        raise UserError(f"--window: expected a positive number of seconds, got {window}")
    t = window * rate
    if abs(t - round(t)) > 1e-6 or round(t) < 2:
        raise UserError(f"--window: {window} s at {rate} Hz is not a whole number (>= 2) of steps")
    control = 10.0 if abs(10.0 / rate - round(10.0 / rate)) < 1e-9 and rate <= 10 else PHYSICS_RATE
    every = int(round(control / rate))
    steps = int(round(t))
    return control, every, steps, (steps - 1) * every


def focus_table(families) -> dict[str, list[int]]:
    """Intent -> indices of the families whose focus groups can take it."""
    return {m: [k for k, f in enumerate(families) if any(g.focus and g.modes.get(m, 0) > 0 for g in f.groups)]
            for m in ACTIONS}


def simulate_window(family, rng: np.random.Generator, rate: float = DEFAULT_RATE,
                    window: float = DEFAULT_WINDOW, focus: str | None = None,
                    mode_weights: dict | None = None, params=None):
    """Sample one episode of ``family`` from ``rng`` and roll it out; returns a ``Rollout``."""
    spec = sample_episode(family, rng, focus, mode_weights)
    return simulate_batch([spec], rate, window, params)[0]


def sample_episode(family, rng: np.random.Generator, focus: str | None = None,
                   mode_weights: dict | None = None):
    """The episode of one window: ``family.sample`` and then the rollout's own seed draw (kept so
    that the draws after it, such as label noise, stay where they were)."""
    spec = family.sample(rng, focus=focus, mode_weights=mode_weights)
    rng.integers(2**31 - 1)
    return spec


def simulate_batch(specs, rate: float = DEFAULT_RATE, window: float = DEFAULT_WINDOW, params=None):
    """Roll out episodes with the built-in policies, those of one shape in lockstep; returns
    their ``Rollout`` in the order given (each the same, bit for bit, as alone)."""
    from sim.rollout import rollout_batch
    from sim.world import shape_key

    control, every, _, cycles = control_setup(rate, window)
    groups: dict[tuple, list[int]] = {}
    for k, s in enumerate(specs):
        groups.setdefault(shape_key(s), []).append(k)
    out = [None] * len(specs)
    for idx in groups.values():
        for k, ro in zip(idx, rollout_batch([specs[k] for k in idx], control, cycles, every, params), strict=True):
            out[k] = ro
    return out


def window_of(ro, start: int, steps: int):
    """The rollout ``ro`` cut to its recorded steps ``start .. start + steps - 1``: tracks and
    validity sliced, ``engaged`` recomputed on that span alone (:func:`sim.rollout.engaged_between`:
    the label says what the pedestrian does in this window), the robot's attributes made from
    the window's own first pose. The whole rollout is returned as it is."""
    from dataclasses import replace

    from sim.rollout import engaged_between, robot_attributes

    if start == 0 and steps == ro.tracks.shape[1]:
        return ro
    cut = slice(start, start + steps)
    tracks = ro.tracks[:, cut]
    return replace(ro, tracks=tracks, valid=ro.valid[:, cut],
                   engaged=engaged_between(ro, start, start + steps - 1),
                   robot_attrs=robot_attributes(ro.walls, tracks[0], ro.goals[0]),
                   acted=ro.acted[:, cut] if ro.acted is not None else None,
                   passed=ro.passed[:, cut] if ro.passed is not None else None)


def to_scenario(ro, group: str, meta: dict, rng: np.random.Generator | None = None,
                robot_label_noise: float = 0.0, t0: float = 0.0):
    """A :class:`stars.record.Scenario` with cause, observed and robot labels from a rollout
    (a whole one, or a window of one: :func:`window_of`; ``t0`` its start in the episode)."""
    from sim.rollout import ROBOT_ATTR_DIM
    from stars.labels import label_actions, robot_labels
    from stars.record import Scenario

    n = ro.tracks.shape[0]
    tau = np.ones(n, np.int64)
    tau[0] = 0
    attrs = np.zeros((n, ROBOT_ATTR_DIM), np.float32)
    attrs[0] = ro.robot_attrs
    if ro.spec is None or ro.spec.leader is None:  # not a context family
        cause = np.where(ro.engaged, ro.modes, NOT_CONSIDER)
        cause[0] = -1
        observed = label_actions(ro.tracks, ro.valid, 0, ro.rate)
        pairs = {}
    else:  # a context family: leaders decide labels (sim.context, stars.context_labels)
        from sim.context import cause_labels, pair_truth
        from stars.context_labels import context_actions
        from stars.pair_labels import observed_pair_labels

        ctx = ro.spec.context()
        cause = cause_labels(ro.modes, ro.engaged, ctx["leader"], ctx["yield_target"])
        seen = observed_pair_labels(ro.tracks, ro.valid, ro.rate)
        observed = context_actions(ro.tracks, ro.valid, 0, ro.rate, pairs=seen)
        pairs = pair_truth(ctx["leader"], ctx["link"], ctx["yield_target"], ro.engaged, ro.valid)
        pairs.update({f"observed_{k}": v.astype(np.int64) for k, v in seen.items()})
    cause = np.where(observed >= 0, cause, -1)  # unlabelled (barely observed) pedestrians: none
    # The robot's route (via points, then goal): progress toward a via point counts as intent.
    route = ro.spec.waypoints[0] if ro.spec is not None else ro.goals[0]
    graph = robot_labels(ro.tracks, ro.valid, 0, ro.rate, goal=route,
                         noise=robot_label_noise, rng=rng if robot_label_noise > 0 else None)
    meta = dict(meta, assigned=[int(m) for m in ro.modes], engaged=[bool(e) for e in ro.engaged],
                contacts=int(ro.contacts))
    return Scenario(tau=tau, tracks=ro.tracks, valid=ro.valid, node_attrs=attrs,
                    node_labels={NODE_LABEL_CAUSE: cause, NODE_LABEL_OBSERVED: observed},
                    graph_labels=graph, pair_labels=pairs, walls=ro.walls, group=group, rate=ro.rate,
                    t0=float(t0), meta=meta)


def label_agreement(family, windows: int = 10, seed: int = 0, rate: float = DEFAULT_RATE,
                    window: float = DEFAULT_WINDOW) -> np.ndarray:
    """Confusion matrix ``[5, 5]`` (rows cause, columns observed) of ``family`` on its own mixture.

    The family's canonical settings: its mode mixture, ``windows`` windows from
    ``SeedSequence([seed, i])``; unlabelled pedestrians are left out.
    """
    cm = np.zeros((len(ACTIONS), len(ACTIONS)), np.int64)
    for i in range(windows):
        rng = np.random.default_rng(np.random.SeedSequence([seed, i]))
        sc = to_scenario(simulate_window(family, rng, rate, window), f"{family.name}/{i}", {})
        c, o = sc.node_labels[NODE_LABEL_CAUSE], sc.node_labels[NODE_LABEL_OBSERVED]
        ok = (c >= 0) & (o >= 0)
        np.add.at(cm, (c[ok], o[ok]), 1)
    return cm
