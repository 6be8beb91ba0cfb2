"""``World``: ``B`` episodes of one shape stepped in lockstep (the simulator's core).

Each episode is one robot (agent 0) and its pedestrians as circular pymunk bodies in a pymunk
space of its own (walls are static segments); the episodes of a world share only the shape of
their arrays (agents ``N``, walls ``W``, waypoints ``V``), so that the behaviours, the speed
and acceleration limits, the headings, the waypoints and the reward run as one array
operation over all of them. Every operation is elementwise or per episode (BLAS products go
through batched ``matmul``, which calls the same kernel per episode; sums run along the same
axes with the same lengths), so an episode's trajectory is bit for bit the one it has alone
(tests/test_sim_batch.py). :class:`sim.env.CrowdEnv` is a world of one episode; batched
rollouts (:func:`sim.rollout.rollout_batch`) make ``stars generate`` fast.

Physics runs at a fixed 0.05 s step; one world step is one control period (``control_rate``
Hz, 10 Hz = 2 physics steps) during which each agent's desired velocity is tracked under its
acceleration limit; only velocities are written to pymunk (in bulk, ``pymunk.batch``), and
positions and velocities are read back in bulk.
"""

from __future__ import annotations

import math

import numpy as np
import pymunk
import pymunk.batch

from scenarios.catalogue import PHYSICS_RATE
from sim.behaviours import _EPS, _ONE, _ZERO, BehaviourParams, CrowdBehaviour, _norm
from sim.geometry import StateGeometry, _c

PHYSICS_DT = 1.0 / PHYSICS_RATE
ACTION_BOUND = 2.5
"""Bound (m/s) of every action component; each agent's own max speed clamps it further."""
CONTACT_GAP = 0.02
PERSONAL_SPACE = 0.5
GOAL_LEAVE = 0.3
"""A pedestrian within this distance (m) of its final goal leaves the scene (no longer valid)."""
HEADING_MIN_SPEED = 0.25
"""Below this speed (m/s) an agent keeps its heading."""
ROBOT_YAW_RATE = 1.5
"""Largest turn rate (rad/s) of the robot's heading."""
_NO_CONTACT = pymunk.ShapeFilter(categories=0, mask=0)
# the constants above and the step's literals as 0-d arrays (sim.geometry._c: the same values,
# a cheaper call than with a Python float)
_BOUND, _NEG_BOUND = _c(ACTION_BOUND), _c(-ACTION_BOUND)
_CONTACT, _SPACE, _MIN_SPEED = _c(CONTACT_GAP), _c(PERSONAL_SPACE), _c(HEADING_MIN_SPEED)
_PI, _TWO_PI, _DV_EPS = _c(np.pi), _c(2 * np.pi), _c(1e-12)
_GOAL_REACHED, _INTRUSION_W, _GOAL_BONUS = _c(0.3), _c(0.1), _c(5.0)


def _direct_calls():
    """pymunk's C entry points behind ``pymunk.batch`` and ``Space.step``, or ``None``.

    At crowd sizes pymunk's Python wrappers cost three times the physics itself; the world
    calls the same C functions directly (the same arithmetic) once a space has taken its first
    step through the public API. If pymunk's internals are not as expected, everything goes
    through the public API.
    """
    try:
        from pymunk._chipmunk_cffi import ffi, lib

        return (ffi, lib.cpSpaceEachBody, lib.cpSpaceStep,
                ffi.addressof(lib, "pmSpaceBodySetIteratorFuncBatched"),
                ffi.addressof(lib, "pmSpaceBodyGetIteratorFuncBatched"))
    except (ImportError, AttributeError):
        return None


DIRECT = _direct_calls()


def shape_key(spec) -> tuple[int, int, int]:
    """Episodes with the same key can share a world: (agents, walls, waypoints)."""
    return (int(spec.num_agents), int(np.asarray(spec.walls).reshape(-1, 4).shape[0]),
            int(np.asarray(spec.waypoints).shape[1]))


def _dot(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    return (x[:, None, :] @ y[:, :, None])[:, 0, 0]


class World:
    """``B`` episodes (``specs``, all of one :func:`shape_key`) in lockstep.

    Args:
        specs: :class:`scenarios.catalogue.EpisodeSpec` list.
        control_rate: steps per second (must divide 20 Hz; checked by the caller).
        params: behaviour constants of the built-in policies.
        leave_at_goal: pedestrians leave the scene (stop being valid) at their goal.

    State (``[B, N, ...]``): ``pos``, ``vel``, ``heading``, ``active`` (in the scene), ``gone``
    (left at the goal), ``wp_index``; per episode ``goal_reached``, ``path_left``; shared
    ``t`` (s) and ``steps``.
    """

    def __init__(self, specs, control_rate: float = 10.0, params: BehaviourParams | None = None,
                 leave_at_goal: bool = True):
        specs = list(specs)
        keys = {shape_key(s) for s in specs}
        if len(keys) != 1:
            raise ValueError(f"World: episodes of different shapes {sorted(keys)}")
        self.specs = specs
        self.substeps = int(round(PHYSICS_RATE / control_rate))
        self.dt = self.substeps * PHYSICS_DT
        self.params = params or BehaviourParams()
        self.leave_at_goal = bool(leave_at_goal)
        stack = lambda k, dt=float: np.stack([np.asarray(getattr(s, k), dt) for s in specs])  # noqa: E731
        self.radius = stack("radius")
        self.max_speed = stack("max_speed")
        self.max_accel = stack("max_accel")
        self.delay = stack("delay")
        self.waypoints = stack("waypoints")
        self.walls = np.stack([np.asarray(s.walls, float).reshape(-1, 4) for s in specs])
        b, n = self.radius.shape
        self.b, self.n = b, n
        self._r0, self._r1 = self.radius[:, :1], self.radius[:, 1:]
        self._dv_max = self.max_accel * PHYSICS_DT
        self._noise = [np.random.default_rng(np.random.SeedSequence([s.noise_seed, 1])) for s in specs]
        self.behaviour = CrowdBehaviour(specs, self.dt, self.params)
        self.t = 0.0
        self.steps = 0
        self.active = self.delay <= 0.0
        self.gone = np.zeros((b, n), bool)  # pedestrians that reached their goal and left
        self._all_active = bool(self.active.all())
        self._pending = int((~self.active).sum())  # delayed agents yet to appear
        self.pos = stack("pos").copy()
        first = self.waypoints[:, :, 0] - self.pos
        self.heading = np.arctan2(first[..., 1], first[..., 0])
        # start walking: agents begin at their preferred speed toward their first waypoint
        e = first / np.maximum(np.linalg.norm(first, axis=-1, keepdims=True), 1e-9)
        self.vel = np.where(self.active[..., None], e * stack("speed")[..., None], 0.0)
        self.goal_reached = np.zeros(b, bool)
        self._bi = np.arange(b)[:, None]
        self._ni = np.arange(n)[None, :]
        self._last_wp = self.waypoints.shape[2] - 1
        self.wp_index = np.zeros((b, n), np.int64)
        # remaining route length of each robot from each of its via points on
        wp0 = self.waypoints[:, 0]
        seg = _norm(np.diff(wp0, axis=1))
        self._legs = np.array([[float(seg[k, j:].sum()) if j < wp0.shape[1] - 1 else 0.0
                                for j in range(wp0.shape[1])] for k in range(b)])
        self._geom_step = -1
        self._reach = _c(self.params.waypoint_reach)
        self._yaw_lim, self._neg_yaw_lim = _c(ROBOT_YAW_RATE * self.dt), _c(-(ROBOT_YAW_RATE * self.dt))
        self._build_spaces()
        self.target = self.waypoints[self._bi, self._ni, self.wp_index]
        self._advance_waypoints()
        self.path_left = self._path_left()

    # -- physics ---------------------------------------------------------------------------
    def _build_spaces(self):
        self.spaces, self.shapes, self._put, self._get = [], [], [], []
        fields = pymunk.batch.BodyFields
        self._get_fields = fields.POSITION | fields.VELOCITY
        self._set_fields = fields.VELOCITY
        rows = self.n + (self.walls.shape[1] > 0)  # the static body comes last, with walls
        self._vel_buf = np.zeros((self.b, rows, 2))
        self._out = np.empty((self.b, self.n, 4))
        for k, spec in enumerate(self.specs):
            space = pymunk.Space()
            space.gravity = (0.0, 0.0)
            # pymunk's defaults are in pixels; in metres a 0.1 slop would allow 10 cm overlaps
            space.collision_slop = 0.005
            space.iterations = 20
            space.collision_bias = 1e-5
            shapes = []
            for i in range(self.n):
                body = pymunk.Body(float(spec.mass[i]), math.inf)
                body.position = tuple(self.pos[k, i])
                body.velocity = tuple(self.vel[k, i])
                shape = pymunk.Circle(body, float(self.radius[k, i]))
                shape.elasticity = 0.0
                shape.friction = 0.0
                if not self.active[k, i]:
                    shape.filter = _NO_CONTACT
                space.add(body, shape)
                shapes.append(shape)
            for w in self.walls[k]:
                seg = pymunk.Segment(space.static_body, tuple(w[:2]), tuple(w[2:]), 0.02)
                seg.elasticity = 0.0
                seg.friction = 0.0
                space.add(seg)
            get = pymunk.batch.Buffer()
            # native body order: our bodies in insertion order, then (with walls) the static
            # body; checked once here so a pymunk change cannot silently scramble agents
            pymunk.batch.get_space_bodies(space, self._get_fields, get)
            pv = np.frombuffer(get.float_buf(), np.float64).reshape(-1, 4)
            if pv.shape[0] != rows or not np.array_equal(pv[: self.n, :2], self.pos[k]):
                raise RuntimeError("pymunk.batch body order differs from insertion order")
            self._vel_buf[k] = pv[:, 2:]
            put = pymunk.batch.Buffer()
            put.set_float_buf(self._vel_buf[k])
            self.spaces.append(space)
            self.shapes.append(shapes)
            self._put.append(put)
            self._get.append(get)
        self._direct = self._direct_handles()
        self._views = [None] * self.b
        self._stepped = False

    def _direct_handles(self):
        """Per space, what the direct C calls need (``None``: use the public API)."""
        if DIRECT is None:
            return None
        ffi = DIRECT[0]
        try:
            out = []
            for space, put, get in zip(self.spaces, self._put, self._get, strict=True):
                d_put, d_get = ffi.new("pmBatchedData *"), ffi.new("pmBatchedData *")
                for d, buf, f in ((d_put, put, self._set_fields), (d_get, get, self._get_fields)):
                    d.fields = f.value
                    d.floatArray = buf._float_arr
                    d.intArray = buf._int_arr
                out.append((space._space, d_put, put._float_arr, d_get, get._float_arr))
            return out
        except (AttributeError, TypeError):
            return None

    def _physics(self, v_des: np.ndarray):
        """The substeps of one control period toward the desired velocities ``[B, N, 2]``."""
        n, out, vb = self.n, self._out, self._vel_buf
        dv_max = self._dv_max
        vb_agents = vb[:, :n]
        vel = self.vel
        last = self.substeps - 1
        for s in range(self.substeps):
            dv = v_des - vel
            dvn = _norm(dv)
            np.maximum(dvn, _DV_EPS, out=dvn)
            np.divide(dv_max, dvn, out=dvn)
            dv *= np.minimum(dvn, _ONE, out=dvn)[..., None]
            np.add(vel, dv, out=vb_agents)
            if self._direct is not None and self._stepped:
                self._step_direct(out)
            else:
                self._step_public(out)
            # between substeps only the velocities are needed (read before ``out`` is written
            # again); the state keeps arrays of its own
            if self._all_active:
                vel = out[..., 2:] if s < last else out[..., 2:].copy()
            else:
                vel = np.where(self.active[..., None], out[..., 2:], 0.0)
        if self._all_active:
            self.pos = out[..., :2].copy()
        else:
            self.pos = np.where(self.active[..., None], out[..., :2], self.pos)
        self.vel = vel

    def _step_direct(self, out: np.ndarray):
        """One physics step of every space through pymunk's C functions (what
        ``pymunk.batch.set_space_bodies``, ``Space.step`` and ``get_space_bodies`` call)."""
        n = self.n
        ffi, each, step, f_put, f_get = DIRECT
        views = self._views
        for k, (cs, d_put, a_put, d_get, a_get) in enumerate(self._direct):
            num = a_put.num  # what set_space_bodies does: read the buffer from its start
            a_put.num = 0
            each(cs, f_put, d_put)
            a_put.num = num
            step(cs, PHYSICS_DT)
            a_get.num = 0  # Buffer.clear()
            each(cs, f_get, d_get)
            if views[k] is None or views[k][0] != a_get.arr:
                # a numpy view of the read-back buffer, made again only if pymunk moved it
                views[k] = (a_get.arr, np.frombuffer(ffi.buffer(a_get.arr, 32 * n), np.float64).reshape(n, 4))
            out[k] = views[k][1]

    def _step_public(self, out: np.ndarray):
        n = self.n
        put, get = pymunk.batch.set_space_bodies, pymunk.batch.get_space_bodies
        for k, space in enumerate(self.spaces):
            put(space, self._set_fields, self._put[k])
            space.step(PHYSICS_DT)
            buf = self._get[k]
            buf.clear()
            get(space, self._get_fields, buf)
            out[k] = np.frombuffer(buf.float_buf(), np.float64)[: 4 * n].reshape(n, 4)
        self._stepped = True  # pymunk's first-step checks ran through its own step()

    # -- steps -----------------------------------------------------------------------------
    def geometry(self) -> StateGeometry:
        """Pair and wall geometry of the current state, formed once per step and shared by the
        behaviours, the reward and the observations."""
        if self._geom_step != self.steps:
            self._geom = self.behaviour.geometry(self.pos)
            self._geom_step = self.steps
        return self._geom

    def builtin_actions(self) -> np.ndarray:
        """``[B, N, 2]`` the built-in policies' desired velocities for the current state."""
        if self.b == 1:  # the same draws as below, without the copies
            rng = self._noise[0]
            noise = rng.standard_normal((1, self.n, 2))
            uniform = rng.random((1, self.n))
        else:
            noise = np.empty((self.b, self.n, 2))
            uniform = np.empty((self.b, self.n))
            for k, rng in enumerate(self._noise):  # one fixed-shape draw per episode and step
                noise[k] = rng.standard_normal((self.n, 2))
                uniform[k] = rng.random(self.n)
        self.behaviour.t = self.t
        return self.behaviour.act(self.pos, self.vel, self.heading, self.target, self.active,
                                  noise, uniform, self._final_arg, self.geometry())

    def advance(self, v_des: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """One control period with desired velocities ``[B, N, 2]``; returns the robots'
        rewards ``[B]`` and whether each robot was in contact ``[B]``."""
        v_des = np.maximum(np.asarray(v_des, float), _NEG_BOUND)  # a new array: the caller's is kept
        np.minimum(v_des, _BOUND, out=v_des)
        bad = np.isnan(v_des)
        if np.count_nonzero(bad):
            v_des[bad] = 0.0
        speed = _norm(v_des)
        np.maximum(speed, _EPS, out=speed)
        np.divide(self.max_speed, speed, out=speed)
        v_des *= np.minimum(speed, _ONE, out=speed)[..., None]
        if self._pending:
            # appear delayed agents (their bodies collide from now on)
            appear = ~self.active & ~self.gone & (self.delay <= self.t + 1e-9)
            for k, i in np.argwhere(appear):
                self.shapes[k][i].filter = pymunk.ShapeFilter()
            self.active |= appear
            self._pending -= int(appear.sum())
            self._all_active = bool(self.active.all())
        if not self._all_active:
            v_des = np.where(self.active[..., None], v_des, 0.0)
        self._physics(v_des)
        self.t += self.dt
        self.steps += 1
        sp = _norm(self.vel)
        # heading follows the direction of travel; standing or jostled agents keep theirs, and
        # the robot turns at most ROBOT_YAW_RATE (a base does not spin when pushed)
        moving = sp > _MIN_SPEED
        turn = np.where(moving, np.arctan2(self.vel[..., 1], self.vel[..., 0]), self.heading)
        turn -= self.heading  # in place below: (want - heading + pi) % 2 pi - pi
        turn += _PI
        np.remainder(turn, _TWO_PI, out=turn)
        turn -= _PI
        turn[:, 0] = np.minimum(np.maximum(turn[:, 0], self._neg_yaw_lim), self._yaw_lim)
        heading = self.heading + turn  # a new array: earlier headings handed out stay as they were
        heading += _PI
        np.remainder(heading, _TWO_PI, out=heading)
        heading -= _PI
        self.heading = heading
        self._advance_waypoints()
        if self.leave_at_goal:
            # a pedestrian that reaches its goal leaves the scene (people do not stand at their
            # destination waiting, which would read as yielding to whoever walks by)
            at_goal = (self.wp_index == self._last_wp) & (_norm(self.waypoints[:, :, -1] - self.pos) < GOAL_LEAVE)
            leave = at_goal & self.active
            leave[:, 0] = False
            if np.count_nonzero(leave):
                for k, i in np.argwhere(leave):
                    self.shapes[k][i].filter = _NO_CONTACT
                self.gone |= leave
                self.active &= ~leave
                self.vel[leave] = 0.0
                self._all_active = False
        return self._reward()

    def _advance_waypoints(self):
        last = self._last_wp
        changed = False
        for _ in range(last):  # at most V - 1 advances per step; V is tiny
            wp = self.target
            near = _norm(wp - self.pos) < self._reach
            if not np.count_nonzero(near):  # most steps: no one is at a via point
                break
            nxt = self.waypoints[self._bi, self._ni, np.minimum(self.wp_index + 1, last)]
            # a via point counts as passed once the agent is near it and past it along the next
            # leg (so an agent pushed back through a door aims at the door again, not the wall)
            past = ((self.pos - wp) * (nxt - wp)).sum(-1) > 0
            reach = near & past & (self.wp_index < last)
            if not np.count_nonzero(reach):
                break
            self.wp_index = self.wp_index + reach
            self.target = self.waypoints[self._bi, self._ni, self.wp_index]
            changed = True
        if changed or self.steps == 0:
            self._final = self.wp_index == last
            # every agent on its last leg: the behaviours need no per-agent choice
            self._final_arg = None if np.count_nonzero(self._final) == self._final.size else self._final
            # the robot's route beyond its current via point (changes only with wp_index)
            self._legs_now = self._legs[self._bi[:, 0], self.wp_index[:, 0]]

    def _path_left(self) -> np.ndarray:
        d = self.target[:, 0] - self.pos[:, 0]  # target[:, 0]: the robot's current waypoint
        return np.sqrt(_dot(d, d)) + self._legs_now

    def _reward(self) -> tuple[np.ndarray, np.ndarray]:
        """The robots' rewards: progress along the route (m) - 1 per contact - 0.1 x the
        personal-space intrusion + 5 on first reaching the goal."""
        geom = self.geometry()
        pairs = geom.pairs
        left = self._path_left()
        progress = self.path_left - left
        self.path_left = left
        r0, r1 = self._r0, self._r1
        nd = pairs.nd[:, 0, 1:] if pairs.dense else _norm(self.pos[:, 1:] - self.pos[:, :1])
        gap = nd - r1
        gap -= r0
        if not self._all_active:
            gap = np.where(self.active[:, 1:], gap, np.inf)
        contact = np.logical_or.reduce(gap < _CONTACT, -1)
        if geom.wn is not None:
            contact |= np.minimum.reduce(geom.wn[:, :, 0] - r0, -1) < _CONTACT
        intrusion = gap / _SPACE
        np.subtract(_ONE, intrusion, out=intrusion)
        # np.clip's values, without its Python wrapper
        np.minimum(np.maximum(intrusion, _ZERO, out=intrusion), _ONE, out=intrusion)
        intrusion = np.add.reduce(intrusion, -1)
        reached = ~self.goal_reached & (left < _GOAL_REACHED)
        self.goal_reached |= reached
        progress -= contact  # 1 per contact (the bool counts as 1.0)
        progress -= _INTRUSION_W * intrusion
        progress += _GOAL_BONUS * reached
        return progress, contact
