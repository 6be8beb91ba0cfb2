"""``CrowdEnv``: a PettingZoo ``ParallelEnv`` of one robot among pedestrians, on pymunk.

Agents are ``"robot"`` and ``"ped_0" .. "ped_{P-1}"``, circular dynamic bodies (radius, mass,
speed and acceleration limits); walls are static pymunk segments; pymunk resolves contacts so
bodies do not overlap. Physics runs at a fixed 0.05 s step; one environment step is one control
period (``control_rate`` Hz, default 10 Hz = 2 physics steps) during which each agent's action,
a desired planar velocity (``Box(-2.5, 2.5, (2,))`` m/s), is tracked under its acceleration
limit.

Observation (``Box``, float32, egocentric: agent ``i``'s body frame, x along its heading)::

    [goal dx, goal dy, own vx, own vy, preferred speed, radius,          6
     k nearest agents x (dx, dy, dvx, dvy, is_robot, present),           6k
     m nearest walls x (closest-point dx, dy, present)]                  3m

with k = 6, m = 4 by default (60 values), all built at once from one ``[N, ...]`` state array.
The robot's reward per step: progress along its route (m), minus 1 per contact, minus the
personal-space intrusion (sum over pedestrians of ``max(0, 1 - gap / 0.5)`` x 0.1), plus 5 on
first reaching its goal. Pedestrians' rewards are 0. Episodes truncate after ``max_cycles``
steps (no terminations).

``state()`` is the flat global state ``[N x (x, y, vx, vy, heading, goal x, goal y, active)]``.
``render_mode="rgb_array"`` draws a top-down picture with numpy alone; ``"rerun"`` logs every
step to a rerun recording (``sim.render_rerun``, needs the ``viz`` extra): to ``rerun_path``
(an ``.rrd`` file) if given, to a spawned viewer with ``rerun_spawn=True``, else to a viewer
already running.
"""

from __future__ import annotations

import math

import numpy as np
import pymunk
import pymunk.batch
from gymnasium import spaces
from pettingzoo import ParallelEnv

from scenarios.catalogue import PHYSICS_RATE, EpisodeSpec, Family
from sim.behaviours import BehaviourParams, CrowdBehaviour, _norm
from sim.geometry import StateGeometry, k_nearest
from stars.errors import UserError
from stars.vocab import ACTIONS

PHYSICS_DT = 1.0 / PHYSICS_RATE
ACTION_BOUND = 2.5
"""Bound (m/s) of every action component; each agent's own max speed clamps it further."""
OBS_RANGE = 10.0
"""Observed relative positions are clipped to +- this (m); farther agents are absent."""
VEL_BOUND = 5.0
STATE_BOUND = 100.0
CONTACT_GAP = 0.02
PERSONAL_SPACE = 0.5
GOAL_LEAVE = 0.3
"""A pedestrian within this distance (m) of its final goal leaves the scene (no longer valid)."""
HEADING_MIN_SPEED = 0.25
"""Below this speed (m/s) an agent keeps its heading."""
ROBOT_YAW_RATE = 1.5
"""Largest turn rate (rad/s) of the robot's heading."""


def _rotate(v: np.ndarray, c: np.ndarray, s: np.ndarray) -> np.ndarray:
    """Rotate ``v [..., 2]`` by ``-theta`` given ``cos, sin`` broadcastable to ``v[..., 0]``."""
    return np.stack([c * v[..., 0] + s * v[..., 1], -s * v[..., 0] + c * v[..., 1]], -1)


class CrowdEnv(ParallelEnv):
    """One robot and ``P`` pedestrians in a scenario-family layout.

    Args:
        spec: a fixed :class:`EpisodeSpec` (every reset starts from it); or
        family: a :class:`Family` (or built-in family name) sampled at each reset from the
            env's generator, with ``num_pedestrians`` pedestrians (default 4).
        control_rate: environment steps per second (must divide 20 Hz).
        max_cycles: steps before truncation.
        k_neighbours, k_walls: sizes of the observation's neighbour and wall lists.
        render_mode: ``None``, ``"rgb_array"`` or ``"rerun"``.
        leave_at_goal: pedestrians leave the scene (stop being valid) at their goal.
        params: behaviour constants for the built-in policies.
    """

    metadata = {
        "name": "stars_crowd_v0",
        "render_modes": ["rgb_array", "rerun"],
        "render_fps": 10,
        "is_parallelizable": True,
    }

    def __init__(self, spec: EpisodeSpec | None = None, family: Family | str | None = None,
                 num_pedestrians: int | None = None, control_rate: float = 10.0,
                 max_cycles: int = 200, k_neighbours: int = 6, k_walls: int = 4,
                 render_mode: str | None = None, params: BehaviourParams | None = None,
                 recording_name: str = "stars_crowd", rerun_path: str | None = None,
                 rerun_spawn: bool = False, leave_at_goal: bool = True):
        if spec is None:
            if family is None:
                family = "circular_crossing"
            if isinstance(family, str):
                from scenarios.catalogue import load_catalogue

                cat = load_catalogue()
                if family not in cat:
                    raise UserError(f"CrowdEnv: unknown family {family!r}; known: {', '.join(cat)}")
                family = cat[family]
            n_ped = 4 if num_pedestrians is None else int(num_pedestrians)
        else:
            n_ped = spec.num_agents - 1
        k = PHYSICS_RATE / control_rate
        if abs(k - round(k)) > 1e-9 or round(k) < 1:
            raise UserError(f"CrowdEnv: control_rate {control_rate} Hz must divide {PHYSICS_RATE:g} Hz")
        self.substeps = int(round(k))
        self.dt = self.substeps * PHYSICS_DT
        self.control_rate = float(control_rate)
        self.fixed_spec = spec
        self.family = family
        self.num_peds = n_ped
        self.max_cycles = int(max_cycles)
        self.k = int(k_neighbours)
        self.m = int(k_walls)
        self.render_mode = render_mode
        self.params = params or BehaviourParams()
        self.recording_name = recording_name
        self.rerun_path = rerun_path
        self.rerun_spawn = bool(rerun_spawn)
        self.leave_at_goal = bool(leave_at_goal)
        self.metadata = dict(self.metadata, render_fps=int(round(control_rate)))
        self.possible_agents = ["robot"] + [f"ped_{i}" for i in range(n_ped)]
        self.agents: list[str] = []
        n = len(self.possible_agents)
        self.obs_dim = 6 + 6 * self.k + 3 * self.m
        lo, hi = self._obs_bounds()
        self._obs_lo, self._obs_hi = lo.astype(np.float64), hi.astype(np.float64)
        obs_space = spaces.Box(lo, hi, dtype=np.float32)
        act_space = spaces.Box(-ACTION_BOUND, ACTION_BOUND, shape=(2,), dtype=np.float32)
        # one object per agent, created once: the same object on every call
        self._obs_spaces = {a: obs_space for a in self.possible_agents}
        self._act_spaces = {a: act_space for a in self.possible_agents}
        self.state_space = spaces.Box(-STATE_BOUND, STATE_BOUND, shape=(n * 8,), dtype=np.float32)
        self._rng = np.random.default_rng()
        self._renderer = None
        self.spec_now: EpisodeSpec | None = None

    # -- spaces ----------------------------------------------------------------------------
    def _obs_bounds(self):
        own_lo = [-OBS_RANGE, -OBS_RANGE, -VEL_BOUND, -VEL_BOUND, 0.0, 0.0]
        own_hi = [OBS_RANGE, OBS_RANGE, VEL_BOUND, VEL_BOUND, 3.0, 1.0]
        nb_lo = [-OBS_RANGE, -OBS_RANGE, -2 * VEL_BOUND, -2 * VEL_BOUND, 0.0, 0.0]
        nb_hi = [OBS_RANGE, OBS_RANGE, 2 * VEL_BOUND, 2 * VEL_BOUND, 1.0, 1.0]
        wl_lo, wl_hi = [-OBS_RANGE, -OBS_RANGE, 0.0], [OBS_RANGE, OBS_RANGE, 1.0]
        lo = np.array(own_lo + nb_lo * self.k + wl_lo * self.m, np.float32)
        hi = np.array(own_hi + nb_hi * self.k + wl_hi * self.m, np.float32)
        return lo, hi

    def observation_space(self, agent):
        return self._obs_spaces[agent]

    def action_space(self, agent):
        return self._act_spaces[agent]

    # -- episode ---------------------------------------------------------------------------
    def reset(self, seed: int | None = None, options: dict | None = None):
        if seed is not None:
            self._rng = np.random.default_rng(seed)
        options = options or {}
        spec = options.get("spec") or self.fixed_spec
        if spec is None:
            spec = self.family.sample(self._rng, num_pedestrians=self.num_peds)
        if spec.num_agents != len(self.possible_agents):
            raise UserError(f"CrowdEnv.reset: spec has {spec.num_agents} agents, env expects "
                            f"{len(self.possible_agents)}")
        self.spec_now = spec
        n = spec.num_agents
        self._noise_rng = np.random.default_rng(np.random.SeedSequence([spec.noise_seed, 1]))
        self.behaviour = CrowdBehaviour(spec, self.dt, self.params)
        self.radius = np.asarray(spec.radius, float)
        self.max_speed = np.asarray(spec.max_speed, float)
        self.max_accel = np.asarray(spec.max_accel, float)
        self._dv_max = self.max_accel * PHYSICS_DT
        self.delay = np.asarray(spec.delay, float)
        self.waypoints = np.asarray(spec.waypoints, float)
        self.wp_index = np.zeros(n, np.int64)
        self.walls = np.asarray(spec.walls, float).reshape(-1, 4)
        self.t = 0.0
        self.steps = 0
        self.active = self.delay <= 0.0
        self.gone = np.zeros(len(self.delay), bool)  # pedestrians that reached their goal and left
        self._all_active = bool(self.active.all())
        self._pending = int((~self.active).sum())  # delayed agents yet to appear
        self.pos = np.asarray(spec.pos, float).copy()
        first = self.waypoints[:, 0] - self.pos
        self.heading = np.arctan2(first[:, 1], first[:, 0])
        # start walking: agents begin at their preferred speed toward their first waypoint
        e = first / np.maximum(np.linalg.norm(first, axis=1, keepdims=True), 1e-9)
        self.vel = np.where(self.active[:, None], e * np.asarray(spec.speed)[:, None], 0.0)
        self.goal_reached = False
        self._rows = np.arange(n)
        self._not_self = ~np.eye(n, dtype=bool)
        self._last_wp = self.waypoints.shape[1] - 1
        wp0 = self.waypoints[0]
        # remaining route length of the robot from each via point on (fixed per episode)
        self._legs = [float(_norm(np.diff(wp0[j:], axis=0)).sum()) if j < len(wp0) - 1 else 0.0
                      for j in range(len(wp0))]
        self._geom_step = -1
        self._build_space()
        self._target = self.waypoints[self._rows, self.wp_index]
        self._advance_waypoints()
        self.path_left = self._path_left()
        self.agents = list(self.possible_agents)
        obs_const = np.zeros((n, self.obs_dim))
        obs_const[:, 4] = np.asarray(spec.speed)
        obs_const[:, 5] = self.radius
        self._obs_const = obs_const
        self._log_render()
        return self._observations(), {a: {} for a in self.agents}

    def _build_space(self):
        self.space = pymunk.Space()
        self.space.gravity = (0.0, 0.0)
        # pymunk's defaults are in pixels; in metres a 0.1 slop would allow 10 cm overlaps
        self.space.collision_slop = 0.005
        self.space.iterations = 20
        self.space.collision_bias = 1e-5
        self.bodies, self.shapes = [], []
        for i in range(self.pos.shape[0]):
            body = pymunk.Body(float(self.spec_now.mass[i]), math.inf)
            body.position = tuple(self.pos[i])
            body.velocity = tuple(self.vel[i])
            shape = pymunk.Circle(body, float(self.radius[i]))
            shape.elasticity = 0.0
            shape.friction = 0.0
            if not self.active[i]:
                shape.filter = pymunk.ShapeFilter(categories=0, mask=0)
            self.space.add(body, shape)
            self.bodies.append(body)
            self.shapes.append(shape)
        for w in self.walls:
            seg = pymunk.Segment(self.space.static_body, tuple(w[:2]), tuple(w[2:]), 0.02)
            seg.elasticity = 0.0
            seg.friction = 0.0
            self.space.add(seg)
        self._get_fields = pymunk.batch.BodyFields.POSITION | pymunk.batch.BodyFields.VELOCITY
        self._set_fields = pymunk.batch.BodyFields.VELOCITY
        self._get_buf = pymunk.batch.Buffer()
        # native body order: our dynamic bodies in insertion order, then (with walls) the static
        # body; checked once here so a pymunk change cannot silently scramble agents
        pymunk.batch.get_space_bodies(self.space, self._get_fields, self._get_buf)
        pv = np.frombuffer(self._get_buf.float_buf(), np.float64).reshape(-1, 4)
        n = self.pos.shape[0]
        if pv.shape[0] < n or not np.array_equal(pv[:n, :2], self.pos):
            raise RuntimeError("pymunk.batch body order differs from insertion order")
        # only velocities are written: a body's position is the physics' own (inactive bodies
        # have no contacts and zero velocity, so they stay where they are)
        self._vel_buf = np.ascontiguousarray(pv[:, 2:])
        self._set_buf = pymunk.batch.Buffer()
        self._set_buf.set_float_buf(self._vel_buf)

    def _advance_waypoints(self):
        last = self._last_wp
        changed = False
        for _ in range(last):  # at most V - 1 advances per step; V is tiny
            wp = self._target
            nxt = self.waypoints[self._rows, np.minimum(self.wp_index + 1, last)]
            # a via point counts as passed once the agent is near it and past it along the next
            # leg (so an agent pushed back through a door aims at the door again, not the wall)
            past = ((self.pos - wp) * (nxt - wp)).sum(1) > 0
            near = _norm(wp - self.pos) < self.params.waypoint_reach
            reach = near & past & (self.wp_index < last)
            if not reach.any():
                break
            self.wp_index = self.wp_index + reach
            self._target = self.waypoints[self._rows, self.wp_index]
            changed = True
        if changed or self.steps == 0:
            self._final = self.wp_index == last

    def _geometry(self) -> StateGeometry:
        """Pair and wall geometry of the current state, formed once per step and shared by the
        behaviours, the reward and the observations."""
        if self._geom_step != self.steps:
            self._geom = self.behaviour.geometry(self.pos)
            self._geom_step = self.steps
        return self._geom

    def target(self) -> np.ndarray:
        """``[N, 2]`` each agent's current waypoint."""
        return self._target.copy()

    def _path_left(self) -> float:
        j = int(self.wp_index[0])
        return float(np.linalg.norm(self.waypoints[0, j] - self.pos[0]) + self._legs[j])

    def builtin_actions(self) -> np.ndarray:
        """``[N, 2]`` the built-in policies' desired velocities for the current state."""
        noise = self._noise_rng.standard_normal((len(self.pos), 2))
        uniform = self._noise_rng.random(len(self.pos))
        self.behaviour.t = self.t
        return self.behaviour.act(self.pos, self.vel, self.heading, self._target, self.active,
                                  noise, uniform, self._final, self._geometry())

    def step(self, actions: dict):
        """PettingZoo step: ``actions[agent]`` is a desired velocity (m/s, world frame).

        An agent missing from ``actions`` (or given ``None``) takes its built-in behaviour's
        action for this step (the behaviours are consulted only on such steps).
        """
        n = len(self.possible_agents)
        v_des = np.zeros((n, 2))
        missing = []
        for i, a in enumerate(self.possible_agents):
            act = actions.get(a)
            if act is None:
                missing.append(i)
            else:
                v_des[i] = np.asarray(act, dtype=float).reshape(2)
        if missing and self.agents:
            v_des[missing] = self.builtin_actions()[missing]
        return self.step_array(v_des)

    def step_array(self, v_des: np.ndarray):
        """Step with all desired velocities at once (``[N, 2]``); returns the PettingZoo 5-tuple."""
        if not self.agents:
            raise RuntimeError("step() called on a finished episode; call reset()")
        r_robot, contact = self._advance(v_des)
        obs = self._observations()
        rewards = dict.fromkeys(self.agents, 0.0)
        rewards["robot"] = r_robot
        trunc = self.steps >= self.max_cycles
        terminations = dict.fromkeys(self.agents, False)
        truncations = dict.fromkeys(self.agents, trunc)
        infos = {a: {} for a in self.agents}
        infos["robot"] = {"contact": contact, "goal_reached": bool(self.goal_reached)}
        self._log_render()
        if trunc:
            self.agents = []
        return obs, rewards, terminations, truncations, infos

    def advance(self, v_des: np.ndarray) -> tuple[float, bool]:
        """:meth:`step_array` without observations or dicts (rollouts that need neither).

        Returns the robot's reward and whether it was in contact.
        """
        if not self.agents:
            raise RuntimeError("step() called on a finished episode; call reset()")
        out = self._advance(v_des)
        self._log_render()
        if self.steps >= self.max_cycles:
            self.agents = []
        return out

    def _advance(self, v_des: np.ndarray) -> tuple[float, bool]:
        """Physics and bookkeeping of one step; returns the robot's reward and contact flag."""
        v_des = np.clip(np.asarray(v_des, float), -ACTION_BOUND, ACTION_BOUND)
        bad = np.isnan(v_des)
        if bad.any():
            v_des[bad] = 0.0
        n = len(self.possible_agents)
        speed = _norm(v_des)
        v_des *= np.minimum(1.0, self.max_speed / np.maximum(speed, 1e-9))[:, None]
        if self._pending:
            # appear delayed agents (their bodies collide from now on)
            appear = ~self.active & ~self.gone & (self.delay <= self.t + 1e-9)
            for i in np.flatnonzero(appear):
                self.shapes[i].filter = pymunk.ShapeFilter()
            self.active |= appear
            self._pending -= int(appear.sum())
            self._all_active = bool(self.active.all())
        if not self._all_active:
            v_des = np.where(self.active[:, None], v_des, 0.0)
        dv_max = self._dv_max
        space, buf, vb = self.space, self._get_buf, self._vel_buf
        get, fields = pymunk.batch.get_space_bodies, self._get_fields
        for _ in range(self.substeps):
            dv = v_des - self.vel
            dvn = _norm(dv)
            dv *= np.minimum(1.0, dv_max / np.maximum(dvn, 1e-12))[:, None]
            vb[:n] = self.vel + dv
            pymunk.batch.set_space_bodies(space, self._set_fields, self._set_buf)
            space.step(PHYSICS_DT)
            buf.clear()
            get(space, fields, buf)
            pv = np.frombuffer(buf.float_buf(), np.float64).reshape(-1, 4)[:n]
            if self._all_active:
                self.pos = pv[:, :2].copy()
                self.vel = pv[:, 2:].copy()
            else:
                self.pos = np.where(self.active[:, None], pv[:, :2], self.pos)
                self.vel = np.where(self.active[:, None], pv[:, 2:], 0.0)
        self.t += self.dt
        self.steps += 1
        sp = _norm(self.vel)
        # heading follows the direction of travel; standing or jostled agents keep theirs, and
        # the robot turns at most ROBOT_YAW_RATE (a base does not spin when pushed)
        moving = sp > HEADING_MIN_SPEED
        want = np.where(moving, np.arctan2(self.vel[:, 1], self.vel[:, 0]), self.heading)
        turn = (want - self.heading + np.pi) % (2 * np.pi) - np.pi
        lim = ROBOT_YAW_RATE * self.dt
        turn[0] = min(max(float(turn[0]), -lim), lim)
        self.heading = (self.heading + turn + np.pi) % (2 * np.pi) - np.pi
        self._advance_waypoints()
        if self.leave_at_goal:
            # a pedestrian that reaches its goal leaves the scene (people do not stand at their
            # destination waiting, which would read as yielding to whoever walks by)
            at_goal = (self.wp_index == self._last_wp) & (_norm(self.waypoints[:, -1] - self.pos) < GOAL_LEAVE)
            leave = at_goal & self.active
            leave[0] = False
            if leave.any():
                for i in np.flatnonzero(leave):
                    self.shapes[i].filter = pymunk.ShapeFilter(categories=0, mask=0)
                self.gone |= leave
                self.active &= ~leave
                self.vel[leave] = 0.0
                self._all_active = False

        # robot reward
        geom = self._geometry()
        pairs = geom.pairs
        left = self._path_left()
        progress = self.path_left - left
        self.path_left = left
        nd = pairs.nd[1:, 0] if pairs.dense else _norm(self.pos[1:] - self.pos[0])
        gap = nd - self.radius[1:] - self.radius[0]
        if not self._all_active:
            gap = np.where(self.active[1:], gap, np.inf)
        wall_gap = np.inf
        if geom.wn is not None:
            wall_gap = float((geom.wn[:, 0] - self.radius[0]).min())
        contact = bool((gap < CONTACT_GAP).any() or wall_gap < CONTACT_GAP)
        intrusion = float(np.clip(1.0 - gap / PERSONAL_SPACE, 0.0, 1.0).sum())
        reached = (not self.goal_reached) and left < 0.3
        self.goal_reached |= reached
        return float(progress - 1.0 * contact - 0.1 * intrusion + 5.0 * reached), contact

    # -- observations and state --------------------------------------------------------------
    def _observations(self) -> dict[str, np.ndarray]:
        obs = self.observe_all()
        if len(self.agents) == len(self.possible_agents):
            return dict(zip(self.possible_agents, obs, strict=True))
        live = set(self.agents)
        return {a: obs[i] for i, a in enumerate(self.possible_agents) if a in live}

    def observe_all(self) -> np.ndarray:
        """``[N, obs_dim]`` float32: every agent's observation from one vectorised state."""
        n, k, m = len(self.pos), self.k, self.m
        pos, vel = self.pos, self.vel
        c, s = np.cos(self.heading), np.sin(self.heading)
        out = self._obs_const.copy()
        g = self._target - pos
        out[:, 0] = c * g[:, 0] + s * g[:, 1]
        out[:, 1] = c * g[:, 1] - s * g[:, 0]
        out[:, 2] = c * vel[:, 0] + s * vel[:, 1]
        out[:, 3] = c * vel[:, 1] - s * vel[:, 0]
        geom = self._geometry()
        pairs = geom.pairs
        kk = min(k, n - 1)
        if kk > 0:
            if pairs.dense:
                ok = (pairs.nd < OBS_RANGE) & self._not_self
                if not self._all_active:
                    ok &= self.active[None, :]
                idx = np.argsort(np.where(ok, pairs.nd, np.inf), axis=1, kind="stable")[:, :kk]
                present = ok[self._rows[:, None], idx]
            else:
                idx, present = k_nearest(pos, self.active, kk, OBS_RANGE)
            rel = pos[idx] - pos[:, None, :]
            dvel = vel[idx] - vel[:, None, :]
            cc, ss = c[:, None], s[:, None]
            block = np.empty((n, kk, 6))
            block[..., 0] = cc * rel[..., 0] + ss * rel[..., 1]
            block[..., 1] = cc * rel[..., 1] - ss * rel[..., 0]
            block[..., 2] = cc * dvel[..., 0] + ss * dvel[..., 1]
            block[..., 3] = cc * dvel[..., 1] - ss * dvel[..., 0]
            block[..., 4] = idx == 0
            block[..., 5] = 1.0
            block *= present[..., None]
            out[:, 6:6 + 6 * kk] = block.reshape(n, -1)
        if geom.wn is not None and m > 0:
            mm = min(m, len(self.walls))
            widx = np.argsort(geom.wn, axis=0, kind="stable")[:mm]  # [mm, N] nearest walls
            cols = self._rows[None, :]
            near = (geom.wn[widx, cols] < OBS_RANGE).T
            qx, qy = -geom.wx[widx, cols].T, -geom.wy[widx, cols].T  # closest point minus agent
            cc, ss = c[:, None], s[:, None]
            wb = np.empty((n, mm, 3))
            wb[..., 0] = cc * qx + ss * qy
            wb[..., 1] = cc * qy - ss * qx
            wb[..., 2] = 1.0
            wb *= near[..., None]
            off = 6 + 6 * k
            out[:, off:off + 3 * mm] = wb.reshape(n, -1)
        np.clip(out, self._obs_lo, self._obs_hi, out=out)
        return out.astype(np.float32)

    def state(self) -> np.ndarray:
        goal = self.waypoints[:, -1] if self.spec_now is not None else np.zeros((len(self.possible_agents), 2))
        st = np.concatenate([self.pos, self.vel, self.heading[:, None], goal, self.active[:, None]], 1)
        return np.clip(st, -STATE_BOUND, STATE_BOUND).astype(np.float32).reshape(-1)

    # -- rendering -------------------------------------------------------------------------
    def _log_render(self):
        if self.render_mode != "rerun":
            return
        if self._renderer is None:
            from sim.render_rerun import RerunRenderer

            types = ["robot"] + ["human"] * self.num_peds
            kw = {"path": self.rerun_path} if self.rerun_path is not None else {}
            self._renderer = RerunRenderer(self.walls, types, self.radius, self.recording_name,
                                           spawn=self.rerun_spawn, **kw)
        xy = np.where(self.active[:, None], self.pos, np.nan)  # not yet appeared: not drawn
        self._renderer.log(self.t, xy, self.heading.copy(), {"cause": np.asarray(self.spec_now.modes)})

    def render(self):
        if self.render_mode == "rgb_array":
            return self.render_rgb()
        return None

    def render_rgb(self, size: int = 320) -> np.ndarray:
        """``[size, size, 3]`` uint8 top-down picture: walls grey, robot red, pedestrians by mode."""
        img = np.full((size, size, 3), 255, np.uint8)
        if self.spec_now is None:
            return img
        pts = [self.pos]
        if len(self.walls):
            pts.append(self.walls.reshape(-1, 2))
        allp = np.concatenate(pts)
        lo, hi = allp.min(0) - 1.0, allp.max(0) + 1.0
        scale = (size - 1) / float(max(hi - lo))

        def px(xy):
            u = (xy[..., 0] - lo[0]) * scale
            v = (size - 1) - (xy[..., 1] - lo[1]) * scale
            return np.clip(np.round(u).astype(int), 0, size - 1), np.clip(np.round(v).astype(int), 0, size - 1)

        if len(self.walls):
            t = np.linspace(0.0, 1.0, size)[None, :, None]
            seg = self.walls[:, None, :2] + t * (self.walls[:, None, 2:] - self.walls[:, None, :2])
            u, v = px(seg.reshape(-1, 2))
            img[v, u] = (90, 90, 90)
        palette = np.array([[31, 119, 180], [44, 160, 44], [150, 150, 150], [255, 127, 14],
                            [148, 103, 189]], np.uint8)
        colors = np.where((np.arange(len(self.pos)) == 0)[:, None], np.array([214, 39, 40], np.uint8),
                          palette[np.clip(self.spec_now.modes, 0, len(ACTIONS) - 1)])
        yy, xx = np.mgrid[0:size, 0:size]
        wx = lo[0] + xx / scale
        wy = lo[1] + (size - 1 - yy) / scale
        d2 = (wx[None] - self.pos[:, 0, None, None]) ** 2 + (wy[None] - self.pos[:, 1, None, None]) ** 2
        inside = (d2 <= (self.radius ** 2)[:, None, None]) & self.active[:, None, None]
        hit = inside.any(0)
        who = np.argmax(inside, axis=0)
        img[hit] = colors[who[hit]]
        return img

    def close(self):
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None


def parallel_env(**kwargs) -> CrowdEnv:
    """PettingZoo-style constructor of the parallel environment."""
    return CrowdEnv(**kwargs)


def env(**kwargs):
    """PettingZoo-style AEC constructor (``parallel_to_aec`` of :class:`CrowdEnv`)."""
    from pettingzoo.utils.conversions import parallel_to_aec

    return parallel_to_aec(CrowdEnv(**kwargs))
