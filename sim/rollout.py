"""Run an episode with the built-in policies (any replaceable) and return plain arrays.

``rollout(env, policies=None, seed=0)`` resets ``env`` with ``seed``, steps it until truncation
with every agent's built-in policy (``sim.behaviours``) unless ``policies[agent]`` gives a
callable ``obs -> action`` (desired velocity, m/s) for that agent, and records the state every
``record_every`` steps. It returns a :class:`Rollout` of numpy arrays; no live simulator object
leaves this module. ``rollout_batch(specs, ...)`` runs many episodes of one shape with the
built-in policies in lockstep (:class:`sim.world.World`): the same rollouts, bit for bit.

``robot_attributes`` builds the robot's node attributes in SEAN Together's layout (592 values):

- ``[0:512]`` a robot-centred occupancy grid of the static map, ``16 x 32`` cells of 0.5 m in
  the robot's frame at the window's first step: rows are lateral ``y`` from -4 m (row 0) to
  +4 m, columns forward ``x`` from -8 m (column 0) to +8 m; 1 where a wall passes, else 0;
  flattened row-major;
- ``[512:592]`` the goal trajectory: the robot's goal in its own frame at each of 40 steps
  (the window resampled to 40 steps), ``(dx, dy)`` interleaved, in metres.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

GRID_SHAPE = (16, 32)
"""(lateral rows, forward columns) of the occupancy grid."""
GRID_CELL = 0.5
GOAL_STEPS = 40
ROBOT_ATTR_DIM = GRID_SHAPE[0] * GRID_SHAPE[1] + 2 * GOAL_STEPS
"""592 = 512 occupancy cells + 40 x 2 goal trajectory."""


@dataclass
class Rollout:
    """What one episode produced (agent 0 is the robot)."""

    tracks: np.ndarray
    """``[N, T, 3]`` x, y, heading at the recording rate."""
    valid: np.ndarray
    """``[N, T]`` agent present (delayed agents are not valid before they appear)."""
    types: list[str]
    """Agent types, ``"robot"`` then ``"human"``."""
    modes: np.ndarray
    """``[N]`` assigned mode (the cause), index into ``stars.vocab.ACTIONS``; -1 for the robot."""
    engaged: np.ndarray
    """``[N]`` whether the pedestrian's mode controller ever took over."""
    goals: np.ndarray
    """``[N, 2]`` final goals."""
    walls: np.ndarray
    """``[W, 4]`` wall segments."""
    robot_attrs: np.ndarray
    """``[592]`` the robot's node attributes (:func:`robot_attributes`)."""
    rate: float
    robot_return: float
    """Sum of the robot's rewards."""
    contacts: int
    """Steps with a robot contact."""
    spec: object = None
    acted: np.ndarray | None = None
    """``[N, T]`` seconds each pedestrian's mode controller had been in charge, at each
    recorded step (cumulative; :func:`engaged_between` reads a window's share)."""
    passed: np.ndarray | None = None
    """``[N, T]`` an overtaker had got ahead of the robot, at each recorded step."""
    min_expressed: float = 1.5
    """``BehaviourParams.min_expressed`` of the run: controller seconds that make a mode show."""


def engaged_between(ro: Rollout, first: int, last: int) -> np.ndarray:
    """``[N]`` did each pedestrian's mode show between recorded steps ``first`` and ``last``
    (inclusive): the behaviour's ``engaged`` rule on that span alone.

    The mode's controller was in charge for at least ``min_expressed`` seconds during the span
    (an overtaker: it got ahead of the robot during the span). Over the whole rollout
    (``0, T - 1``) this is ``ro.engaged``.
    """
    from sim.behaviours import OVERTAKE

    if ro.acted is None:
        if first == 0 and last == ro.tracks.shape[1] - 1:
            return ro.engaged
        raise ValueError("engaged_between: this rollout recorded no per-step controller activity")
    out = ro.acted[:, last] - ro.acted[:, first] >= ro.min_expressed - 1e-9
    passed = ro.passed[:, last] & ~ro.passed[:, first]
    out = np.where(ro.modes == OVERTAKE, passed, out)
    out[0] = False
    return out


def _segments_to_cells(walls: np.ndarray, origin: np.ndarray, theta: float) -> np.ndarray:
    """Occupancy ``[16, 32]`` of the walls in the frame at ``origin`` with heading ``theta``."""
    grid = np.zeros(GRID_SHAPE, np.float32)
    if len(walls) == 0:
        return grid
    a, b = walls[:, :2], walls[:, 2:]
    length = np.linalg.norm(b - a, axis=1)
    per = np.maximum(2, np.ceil(length / (GRID_CELL / 4)).astype(int) + 1)
    s = int(per.max())
    t = np.linspace(0.0, 1.0, s)
    pts = a[:, None, :] + t[None, :, None] * (b - a)[:, None, :]  # [W, S, 2] oversampled is fine
    c, sn = np.cos(theta), np.sin(theta)
    d = pts.reshape(-1, 2) - origin
    x = c * d[:, 0] + sn * d[:, 1]
    y = -sn * d[:, 0] + c * d[:, 1]
    h, w = GRID_SHAPE
    col = np.floor((x + w * GRID_CELL / 2) / GRID_CELL).astype(int)
    row = np.floor((y + h * GRID_CELL / 2) / GRID_CELL).astype(int)
    ok = (col >= 0) & (col < w) & (row >= 0) & (row < h)
    grid[row[ok], col[ok]] = 1.0
    return grid


def robot_attributes(walls: np.ndarray, robot_track: np.ndarray, goal: np.ndarray) -> np.ndarray:
    """``[592]`` float32: occupancy grid (512) + goal trajectory (80), see the module docstring.

    Args:
        walls: ``[W, 4]``; robot_track: ``[T, 3]`` (x, y, heading); goal: ``[2]``.
    """
    walls = np.asarray(walls, float).reshape(-1, 4)
    tr = np.asarray(robot_track, float)
    grid = _segments_to_cells(walls, tr[0, :2], float(tr[0, 2]))
    t = tr.shape[0]
    src = np.linspace(0, t - 1, GOAL_STEPS)
    lo = np.floor(src).astype(int)
    hi = np.minimum(lo + 1, t - 1)
    f = (src - lo)[:, None]
    xy = tr[lo, :2] * (1 - f) + tr[hi, :2] * f
    th = np.where(f[:, 0] < 0.5, tr[lo, 2], tr[hi, 2])
    d = np.asarray(goal, float)[None, :] - xy
    c, s = np.cos(th), np.sin(th)
    rel = np.stack([c * d[:, 0] + s * d[:, 1], -s * d[:, 0] + c * d[:, 1]], -1)
    return np.concatenate([grid.reshape(-1), rel.reshape(-1).astype(np.float32)]).astype(np.float32)


def rollout(env, policies: dict[str, Callable] | None = None, seed: int | None = 0,
            record_every: int = 1, options: dict | None = None) -> Rollout:
    """Run one episode of ``env`` (a :class:`sim.env.CrowdEnv`) and record it.

    Args:
        env: the environment; it runs until it truncates (``env.max_cycles`` steps).
        policies: ``{agent name: callable(obs) -> action}`` replacing built-in policies.
        seed: passed to ``env.reset``.
        record_every: record every k-th step (the recording rate is ``control_rate / k``);
            states are recorded at steps 0, k, 2k, ...
        options: passed to ``env.reset`` (e.g. ``{"spec": EpisodeSpec}``).
    """
    policies = policies or {}
    for a in policies:
        if a not in env.possible_agents:
            raise KeyError(f"policies: unknown agent {a!r}; agents: {env.possible_agents}")
    obs, _ = env.reset(seed=seed, options=options)
    n = len(env.possible_agents)
    idx = {a: i for i, a in enumerate(env.possible_agents)}
    n_rec = env.max_cycles // record_every + 1
    xy = np.zeros((n, n_rec, 2))
    th = np.zeros((n, n_rec))
    valid = np.zeros((n, n_rec), bool)
    acted = np.zeros((n, n_rec))
    passed = np.zeros((n, n_rec), bool)
    beh = env.behaviour

    def record(k):
        xy[:, k] = env.pos
        th[:, k] = env.heading
        valid[:, k] = env.active
        acted[:, k] = beh.acted[0]
        passed[:, k] = beh.passed[0]

    record(0)
    ret, contacts, step = 0.0, 0, 0
    while env.agents:
        v = env.builtin_actions()
        if policies:
            for a, fn in policies.items():
                if a in obs:
                    v[idx[a]] = np.asarray(fn(obs[a]), float).reshape(2)
            obs, rew, _, _, infos = env.step_array(v)
            r, contact = rew.get("robot", 0.0), infos.get("robot", {}).get("contact", False)
        else:  # nobody reads observations: skip forming them
            r, contact = env.advance(v)
        ret += r
        contacts += int(contact)
        step += 1
        if step % record_every == 0:
            record(step // record_every)
    return _result(env.spec_now, xy, th, valid, env.behaviour.engaged[0], env.walls,
                   env.control_rate / record_every, ret, contacts, acted, passed, beh.p.min_expressed)


def _result(spec, xy, th, valid, engaged, walls, rate, ret, contacts, acted=None, passed=None,
            min_expressed=1.5) -> Rollout:
    tracks = np.concatenate([xy, th[..., None]], -1)
    goals = np.asarray(spec.goal, float)
    n = tracks.shape[0]
    return Rollout(
        tracks=tracks, valid=valid, types=["robot"] + ["human"] * (n - 1),
        modes=np.asarray(spec.modes, np.int64).copy(), engaged=np.array(engaged, bool),
        goals=goals, walls=np.array(walls, float), robot_attrs=robot_attributes(walls, tracks[0], goals[0]),
        rate=rate, robot_return=float(ret), contacts=int(contacts), spec=spec,
        acted=acted, passed=passed, min_expressed=float(min_expressed),
    )


def rollout_batch(specs, control_rate: float, max_cycles: int, record_every: int = 1,
                  params=None, leave_at_goal: bool = True) -> list[Rollout]:
    """Run episodes of one shape (:func:`sim.world.shape_key`) with the built-in policies, in
    lockstep; the same rollouts, bit for bit, as one :func:`rollout` each.

    Args:
        specs: :class:`scenarios.catalogue.EpisodeSpec` list, all of one shape.
        control_rate: steps per second (must divide 20 Hz).
        max_cycles: steps of every episode.
        record_every: record every k-th step (states at steps 0, k, 2k, ...).
        params, leave_at_goal: as for :class:`sim.env.CrowdEnv`.
    """
    from sim.world import World

    world = World(specs, control_rate, params, leave_at_goal)
    b, n = world.b, world.n
    n_rec = max_cycles // record_every + 1
    xy = np.zeros((b, n, n_rec, 2))
    th = np.zeros((b, n, n_rec))
    valid = np.zeros((b, n, n_rec), bool)
    acted = np.zeros((b, n, n_rec))
    passed = np.zeros((b, n, n_rec), bool)
    beh = world.behaviour

    def record(k):
        xy[:, :, k] = world.pos
        th[:, :, k] = world.heading
        valid[:, :, k] = world.active
        acted[:, :, k] = beh.acted
        passed[:, :, k] = beh.passed

    record(0)
    ret, contacts = np.zeros(b), np.zeros(b, np.int64)
    for step in range(1, max_cycles + 1):
        r, contact = world.advance(world.builtin_actions())
        ret += r
        contacts += contact
        if step % record_every == 0:
            record(step // record_every)
    engaged = world.behaviour.engaged
    rate = float(control_rate) / record_every
    return [_result(s, xy[k], th[k], valid[k], engaged[k], world.walls[k], rate, ret[k], contacts[k],
                    acted[k], passed[k], beh.p.min_expressed)
            for k, s in enumerate(specs)]





def counterfactual_pair(env_factory: Callable, spec, agent: int, mode: str, seed: int = 0,
                        record_every: int = 1) -> tuple[Rollout, Rollout]:
    """Two rollouts from the same seed and initial state; pedestrian ``agent``'s mode switched.

    ``env_factory(spec) -> CrowdEnv``. The first rollout uses ``spec`` as is, the second
    ``spec.with_mode(agent, mode)``; every other draw (noise streams, starts, goals) is shared.
    """
    a = rollout(env_factory(spec), seed=seed, record_every=record_every)
    b_spec = spec.with_mode(agent, mode)
    b = rollout(env_factory(b_spec), seed=seed, record_every=record_every)
    return a, b
