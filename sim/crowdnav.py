"""``stars/CrowdNav-v0``: a single-agent Gymnasium robot env over :class:`sim.env.CrowdEnv`.

The robot is the learner; the pedestrians keep their built-in behaviours (``sim.behaviours``,
their modes included), exactly as in ``stars generate``. The env drives ``CrowdEnv`` through
its public API only (``reset``, ``builtin_actions``, ``step_array``, ``state``,
``observation_space``/``action_space``, ``target``, ``spec_now``, ``render_rgb``), so it follows the
simulator as it changes.

Observation: the robot's ``CrowdEnv`` observation (54 float32 values with the defaults
``k_neighbours=6``, ``k_walls=4``; body frame, x along the robot's heading)::

    [goal dx, goal dy, own vx, own vy, preferred speed, radius,          6
     k nearest agents x (dx, dy, dvx, dvy, is_robot, present),           6k
     m nearest walls x (closest-point dx, dy, present)]                  3m

"goal" is the robot's current waypoint (a via point, then the goal).

Action: ``Box(-2.5, 2.5, (2,), float32)``, the desired planar velocity (m/s) in the robot's
body frame (``action_frame="body"``, the observation's frame, so ``obs[:2]`` scaled to
``obs[4]`` walks to the goal) or the world frame (``action_frame="world"``, as ``CrowdEnv``).
The body tracks it under its speed (1.2x preferred) and acceleration limits.

Reward (CrowdNav's, vita-epfl/CrowdNav ``crowd_sim.py``; :class:`CrowdNavReward`): per step
``collision`` (-0.25) on a collision, else ``success`` (+1) on reaching the goal, else
``(d_min - discomfort_dist) * discomfort_factor * dt`` while the closest pedestrian is nearer
than ``discomfort_dist`` (0.2 m, factor 0.5), else 0; plus ``progress`` x metres of route
length gained (0 by default: CrowdNav's sparse reward).

Episode end: *terminated* on success or (``terminate_on_collision``, default) collision;
*truncated* at ``time_limit`` seconds (a timeout). Exactly one of ``info["success"]``,
``info["collision"]``, ``info["timeout"]`` is true at the end of an episode (collision first,
then success, when both happen in one step).

Metrics in ``info`` (every step, values for the episode so far; CrowdNav's definitions where
it has one):

- ``success``: the robot's centre is within its radius of the goal (CrowdNav ``ReachGoal``);
- ``collision``: the robot touched a pedestrian or a wall at some step: surface gap below
  ``sim.world.CONTACT_GAP`` (2 cm). CrowdNav's test is gap < 0; pymunk keeps bodies from
  overlapping, so touching is the contact that can be seen here;
- ``wall_collision``: that contact was with a wall (CrowdNav has none; its collisions are the
  pedestrian ones);
- ``timeout``: the time limit passed without success (or an ending collision; CrowdNav
  ``Timeout``);
- ``time``: seconds since reset;
- ``min_distance``: the smallest surface gap (centre distance minus both radii, m) to any
  present pedestrian over the episode (CrowdNav ``dmin``; ``inf`` before any pedestrian is
  present);
- ``intrusion_time``: seconds with that gap below ``discomfort_dist`` (CrowdNav's "danger"
  steps x time step; the collision step counts too);
- ``path_length``: metres the robot travelled (sum of per-step displacements);
- ``path_length_ratio``: ``path_length`` over the route length covered: the route (start,
  via points, goal) minus what is left of it (distance to the current waypoint plus the legs
  after it). 1 for a straight run toward the goal, larger for detours (about 1 when a via point
  is cut short); ``inf`` when the robot moved without covering any route, 1 before it moved.
  Compare it on successful episodes;
- ``is_success``: ``success`` again, under the name Stable-Baselines3's monitor reads.

Registration: importing :mod:`sim` registers ``stars/CrowdNav-v0``; Gymnasium 1.x has no
plugin discovery, so without an import use ``gymnasium.make("sim:stars/CrowdNav-v0", ...)``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import gymnasium
import numpy as np

from sim.env import CrowdEnv
from sim.geometry import closest_on_segments
from sim.world import CONTACT_GAP
from stars.errors import UserError

ENV_ID = "stars/CrowdNav-v0"
ACTION_FRAMES = ("body", "world")
INFO_KEYS = ("success", "collision", "wall_collision", "timeout", "time", "min_distance",
             "intrusion_time", "path_length", "path_length_ratio", "is_success")


@dataclass(frozen=True)
class CrowdNavReward:
    """CrowdNav's reward terms (its ``env.config`` defaults), plus an optional progress term."""

    success: float = 1.0
    """Paid on the step the robot reaches its goal."""
    collision: float = -0.25
    """Paid on a step with a collision (replaces the other terms)."""
    discomfort_dist: float = 0.2
    """Personal space (m): a surface gap below it is an intrusion."""
    discomfort_factor: float = 0.5
    """While intruding, ``(gap - discomfort_dist) * discomfort_factor * dt`` per step."""
    progress: float = 0.0
    """Reward per metre of route length gained (0: CrowdNav's sparse reward)."""


def _route_left(waypoints: np.ndarray, target: np.ndarray, p: np.ndarray) -> float:
    """Route length left from ``p`` through the current ``target`` and the rest of ``waypoints``."""
    j = int(np.flatnonzero((waypoints == target).all(1))[0])
    legs = np.linalg.norm(np.diff(waypoints[j:], axis=0), axis=1).sum()
    return float(np.linalg.norm(target - p) + legs)


class CrowdNavEnv(gymnasium.Env):
    """The robot of a :class:`CrowdEnv` as a Gymnasium agent (see the module docstring).

    Args:
        family: scenario family (name or :class:`scenarios.catalogue.Family`) sampled at
            each reset; ignored when ``episode`` is given.
        num_pedestrians: pedestrians per episode (``CrowdEnv``'s default, 4, when ``None``).
        seed: seeds the first ``reset()`` that is called without a seed.
        episode: a fixed :class:`scenarios.catalogue.EpisodeSpec` replayed at every reset.
        time_limit: seconds before the episode is truncated (a timeout).
        control_rate: steps per second (must divide 20 Hz).
        action_frame: ``"body"`` (default) or ``"world"``.
        reward: the :class:`CrowdNavReward` terms.
        terminate_on_collision: end the episode at the first collision (CrowdNav does).
        render_mode: ``None`` or ``"rgb_array"`` (``CrowdEnv``'s top-down picture; for rerun
            recordings use ``CrowdEnv`` itself).
        k_neighbours, k_walls: sizes of the observation's neighbour and wall lists.
        **env_kwargs: passed to :class:`CrowdEnv` (``params``, ``rerun_path``, ...).
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 10}

    def __init__(self, family="circular_crossing", num_pedestrians: int | None = None,
                 seed: int | None = None, episode=None, time_limit: float = 60.0,
                 control_rate: float = 10.0, action_frame: str = "body",
                 reward: CrowdNavReward | None = None, terminate_on_collision: bool = True,
                 render_mode: str | None = None, k_neighbours: int = 6, k_walls: int = 4,
                 **env_kwargs):
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise UserError(f"CrowdNavEnv: unknown render_mode {render_mode!r}; known: "
                            f"{', '.join(self.metadata['render_modes'])} or None")
        if action_frame not in ACTION_FRAMES:
            raise UserError(f"CrowdNavEnv: action_frame must be one of {ACTION_FRAMES}, got {action_frame!r}")
        if not (isinstance(time_limit, int | float) and math.isfinite(time_limit) and time_limit > 0):
            raise UserError(f"CrowdNavEnv: time_limit must be a positive number of seconds, got {time_limit!r}")
        # the wrapper ends episodes itself; the inner env must never truncate first
        self.sim = CrowdEnv(spec=episode, family=None if episode is not None else family,
                            num_pedestrians=num_pedestrians, control_rate=control_rate,
                            max_cycles=2**62, k_neighbours=k_neighbours, k_walls=k_walls,
                            render_mode=render_mode, **env_kwargs)
        self.dt = 1.0 / self.sim.control_rate
        self.max_steps = max(1, int(math.ceil(time_limit * self.sim.control_rate - 1e-9)))
        self.time_limit = float(time_limit)
        self.action_frame = action_frame
        self.reward_terms = reward or CrowdNavReward()
        self.terminate_on_collision = bool(terminate_on_collision)
        self.render_mode = render_mode
        self.metadata = dict(self.metadata, render_fps=int(round(self.sim.control_rate)))
        self.observation_space = self.sim.observation_space("robot")
        self.action_space = self.sim.action_space("robot")
        self._first_seed = seed
        self._done = True

    # -- episode -----------------------------------------------------------------------------
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        if seed is None and self._first_seed is not None:
            seed, self._first_seed = self._first_seed, None
        super().reset(seed=seed)
        # the inner env's episode draw comes from this env's generator: same seed, same episode
        obs, _ = self.sim.reset(seed=int(self.np_random.integers(2**63 - 1)), options=options)
        spec = self.sim.spec_now
        self._radius = np.asarray(spec.radius, float)
        self._walls = np.asarray(spec.walls, float).reshape(-1, 4)
        self._route = np.asarray(spec.waypoints, float)[0]
        self._goal = self._route[-1]
        st = self._state()
        start = st[0, :2]
        self._route_length = _route_left(self._route, self._route[0], start)
        self._prev = start
        self._route_left = _route_left(self._route, self.sim.target()[0], start)
        self.steps = 0
        self.path_length = 0.0
        self.min_distance = math.inf
        self.intrusion_steps = 0
        self.success = self.collision = self.wall_collision = self.timeout = False
        self._done = False
        return obs["robot"], self._info()

    def step(self, action):
        if self._done:
            raise RuntimeError("CrowdNavEnv.step() after the episode ended; call reset()")
        a = np.asarray(action, dtype=float).reshape(2)
        if self.action_frame == "body":
            th = float(self._state()[0, 4])
            c, s = math.cos(th), math.sin(th)
            a = np.array([c * a[0] - s * a[1], s * a[0] + c * a[1]])
        v = self.sim.builtin_actions()  # pedestrians: their behaviours (the robot's row is replaced)
        v[0] = a
        obs, _, _, _, _ = self.sim.step_array(v)
        self.steps += 1
        st = self._state()
        p = st[0, :2]
        self.path_length += float(np.linalg.norm(p - self._prev))
        self._prev = p
        left = _route_left(self._route, self.sim.target()[0], p)
        progress, self._route_left = self._route_left - left, left
        gap, wall_gap = self._observe_gaps(st)
        contact = gap < CONTACT_GAP or wall_gap < CONTACT_GAP
        reached = float(np.linalg.norm(p - self._goal)) < self._radius[0]
        r = self.reward_terms
        if contact:
            reward = r.collision
        elif reached:
            reward = r.success
        elif gap < r.discomfort_dist:
            reward = (gap - r.discomfort_dist) * r.discomfort_factor * self.dt
        else:
            reward = 0.0
        reward += r.progress * progress
        self.intrusion_steps += int(gap < r.discomfort_dist)
        self.collision |= contact
        self.wall_collision |= wall_gap < CONTACT_GAP
        crashed = contact and self.terminate_on_collision
        self.success |= reached and not crashed
        terminated = self.success or crashed
        truncated = not terminated and self.steps >= self.max_steps
        self.timeout = truncated
        self._done = terminated or truncated
        return obs["robot"], float(reward), bool(terminated), bool(truncated), self._info()

    # -- metrics -----------------------------------------------------------------------------
    def _state(self) -> np.ndarray:
        """``[N, 8]`` (x, y, vx, vy, heading, goal x, goal y, active) from ``CrowdEnv.state()``."""
        return self.sim.state().reshape(len(self.sim.possible_agents), 8).astype(float)

    def _observe_gaps(self, st: np.ndarray) -> tuple[float, float]:
        """Surface gaps now to the closest pedestrian and to the closest wall (``inf`` when
        none); updates the episode's minimum (pedestrian) distance."""
        p = st[:, :2]
        present = st[1:, 7] > 0.5
        gaps = np.linalg.norm(p[1:] - p[0], axis=1) - self._radius[1:] - self._radius[0]
        gap = float(gaps[present].min()) if present.any() else math.inf
        wall_gap = math.inf
        if len(self._walls):
            q = closest_on_segments(p[:1], self._walls)[0]
            wall_gap = float((np.linalg.norm(q - p[0], axis=1) - self._radius[0]).min())
        self.min_distance = min(self.min_distance, gap)
        return gap, wall_gap

    @property
    def path_length_ratio(self) -> float:
        covered = self._route_length - self._route_left
        if covered <= 1e-9:
            return 1.0 if self.path_length <= 1e-9 else math.inf
        return self.path_length / covered

    def _info(self) -> dict:
        return {"success": bool(self.success), "collision": bool(self.collision),
                "wall_collision": bool(self.wall_collision), "timeout": bool(self.timeout),
                "time": self.steps * self.dt,
                "min_distance": float(self.min_distance),
                "intrusion_time": self.intrusion_steps * self.dt,
                "path_length": float(self.path_length),
                "path_length_ratio": float(self.path_length_ratio),
                "is_success": bool(self.success)}

    # -- rendering ---------------------------------------------------------------------------
    def render(self):
        if self.render_mode == "rgb_array":
            return self.sim.render_rgb()
        return None

    def close(self):
        self.sim.close()


def goal_seeking_action(obs: np.ndarray) -> np.ndarray:
    """A body-frame action straight at the current waypoint at the preferred speed (a baseline)."""
    g = np.asarray(obs[:2], float)
    return (g / max(float(np.linalg.norm(g)), 1e-9) * float(obs[4])).astype(np.float32)
