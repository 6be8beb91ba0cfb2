"""``CrowdEnv``: a PettingZoo ``ParallelEnv`` of one robot among pedestrians, on pymunk.

Agents are ``"robot"`` and ``"ped_0" .. "ped_{P-1}"``, circular dynamic bodies (radius, mass,
speed and acceleration limits); walls are static pymunk segments; pymunk resolves contacts so
bodies do not overlap. Physics runs at a fixed 0.05 s step; one environment step is one control
period (``control_rate`` Hz, default 10 Hz = 2 physics steps) during which each agent's action,
a desired planar velocity (``Box(-2.5, 2.5, (2,))`` m/s), is tracked under its acceleration
limit. The physics, the built-in behaviours and the reward are :class:`sim.world.World`'s (one
episode here; batched rollouts step many at once). An agent missing from ``step()``'s actions
(or given ``None``) takes its built-in behaviour's action for that step.

Observation (``Box``, float32): agent ``i``'s egocentric view, 6 + 6k + 3m values (k = 6
neighbours, m = 4 walls by default: 54), laid out in :mod:`sim.observe` and formed there for
all agents at once from the state's shared pair geometry (:mod:`sim.geometry`). The robot's
reward per step: progress along its route (m), minus 1 per contact, minus the personal-space
intrusion (sum over pedestrians of ``max(0, 1 - gap / 0.5)`` x 0.1), plus 5 on first reaching
its goal. Pedestrians' rewards are 0. Episodes truncate after ``max_cycles`` steps (no
terminations). :class:`sim.vector.CrowdVectorEnv` steps many such episodes in lockstep, as
arrays: one step's Python overhead shared by all of them.

``state()`` is the flat global state ``[N x (x, y, vx, vy, heading, goal x, goal y, active)]``.
``render_mode="rgb_array"`` draws a top-down picture with numpy alone; ``"rerun"`` logs every
step to a rerun recording (``sim.render_rerun``, needs the ``viz`` extra): to ``rerun_path``
(an ``.rrd`` file) if given, to a spawned viewer with ``rerun_spawn=True``, else to a viewer
already running. Any other ``render_mode`` is refused.
"""

from __future__ import annotations

import numpy as np
from gymnasium import spaces
from pettingzoo import ParallelEnv

from scenarios.catalogue import PHYSICS_RATE, EpisodeSpec, Family
from sim.behaviours import BehaviourParams
from sim.observe import OBS_RANGE, VEL_BOUND, Observer, obs_bounds, obs_dim
from sim.world import ACTION_BOUND, World
from stars.errors import UserError
from stars.vocab import ACTIONS

__all__ = ["CrowdEnv", "OBS_RANGE", "STATE_BOUND", "VEL_BOUND", "control_substeps", "env", "parallel_env",
           "resolve_family"]

STATE_BOUND = 100.0


def resolve_family(family: Family | str | None, who: str) -> Family:
    """``family`` as a :class:`Family`: itself, a built-in family by name, or (``None``) the
    default ``circular_crossing``; an unknown name is refused by ``who``."""
    if family is None:
        family = "circular_crossing"
    if isinstance(family, str):
        from scenarios.catalogue import load_catalogue

        cat = load_catalogue()
        if family not in cat:
            raise UserError(f"{who}: unknown family {family!r}; known: {', '.join(cat)}")
        family = cat[family]
    return family


def control_substeps(control_rate, who: str) -> int:
    """Physics steps per control period; ``who`` refuses a rate that does not divide 20 Hz."""
    if isinstance(control_rate, int | float) and not isinstance(control_rate, bool) and control_rate > 0:
        k = PHYSICS_RATE / control_rate
        if abs(k - round(k)) <= 1e-9 and round(k) >= 1:
            return int(round(k))
    raise UserError(f"{who}: control_rate {control_rate} Hz must divide {PHYSICS_RATE:g} Hz")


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
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise UserError(f"CrowdEnv: unknown render_mode {render_mode!r}; known: "
                            f"{', '.join(self.metadata['render_modes'])} or None")
        if spec is None:
            family = resolve_family(family, "CrowdEnv")
            n_ped = 4 if num_pedestrians is None else int(num_pedestrians)
        else:
            n_ped = spec.num_agents - 1
        self.substeps = control_substeps(control_rate, "CrowdEnv")
        self.dt = self.substeps / PHYSICS_RATE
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
        self.obs_dim = obs_dim(self.k, self.m)
        lo, hi = obs_bounds(self.k, self.m)
        obs_space = spaces.Box(lo, hi, dtype=np.float32)
        act_space = spaces.Box(-ACTION_BOUND, ACTION_BOUND, shape=(2,), dtype=np.float32)
        # one object per agent, created once: the same object on every call
        self._obs_spaces = {a: obs_space for a in self.possible_agents}
        self._act_spaces = {a: act_space for a in self.possible_agents}
        self.state_space = spaces.Box(-STATE_BOUND, STATE_BOUND, shape=(n * 8,), dtype=np.float32)
        self._rng = np.random.default_rng()
        self._renderer = None
        self.spec_now: EpisodeSpec | None = None
        self.world: World | None = None

    # -- spaces ----------------------------------------------------------------------------
    def observation_space(self, agent):
        return self._obs_spaces[agent]

    def action_space(self, agent):
        return self._act_spaces[agent]

    # -- the state, as one episode of the world ---------------------------------------------
    pos = property(lambda self: self.world.pos[0], doc="``[N, 2]`` positions (m).")
    vel = property(lambda self: self.world.vel[0], doc="``[N, 2]`` velocities (m/s).")
    heading = property(lambda self: self.world.heading[0], doc="``[N]`` headings (rad).")
    active = property(lambda self: self.world.active[0], doc="``[N]`` agents in the scene.")
    gone = property(lambda self: self.world.gone[0], doc="``[N]`` pedestrians that left at their goal.")
    radius = property(lambda self: self.world.radius[0])
    max_speed = property(lambda self: self.world.max_speed[0])
    max_accel = property(lambda self: self.world.max_accel[0])
    delay = property(lambda self: self.world.delay[0])
    waypoints = property(lambda self: self.world.waypoints[0])
    wp_index = property(lambda self: self.world.wp_index[0])
    walls = property(lambda self: self.world.walls[0], doc="``[W, 4]`` wall segments.")
    t = property(lambda self: self.world.t, doc="Seconds since the episode began.")
    steps = property(lambda self: self.world.steps)
    goal_reached = property(lambda self: bool(self.world.goal_reached[0]))
    path_left = property(lambda self: float(self.world.path_left[0]), doc="The robot's remaining route (m).")
    behaviour = property(lambda self: self.world.behaviour)

    # -- episode ---------------------------------------------------------------------------
    def reset(self, seed: int | None = None, options: dict | None = None):
        if seed is not None:
            self._rng = np.random.default_rng(seed)
        options = options or {}
        spec = options.get("spec") or self.fixed_spec
        if spec is None:
            spec = self.family.sample(self._rng, num_pedestrians=self.num_peds)
        if spec.num_agents != len(self.possible_agents):
            drew = "" if options.get("spec") or self.fixed_spec is not None else (
                f" (family {self.family.name} drew {spec.num_agents - 1} pedestrians for num_pedestrians="
                f"{self.num_peds}: a forced total it cannot always meet)")
            raise UserError(f"CrowdEnv.reset: spec has {spec.num_agents} agents, env expects "
                            f"{len(self.possible_agents)}{drew}")
        self.spec_now = spec
        self.world = World([spec], self.control_rate, self.params, self.leave_at_goal)
        self._observer = Observer(self.world, self.k, self.m)
        self.agents = list(self.possible_agents)
        self._log_render()
        return self._observations(), {a: {} for a in self.agents}

    def target(self) -> np.ndarray:
        """``[N, 2]`` each agent's current waypoint."""
        return self.world.target[0].copy()

    def builtin_actions(self) -> np.ndarray:
        """``[N, 2]`` the built-in policies' desired velocities for the current state."""
        return self.world.builtin_actions()[0]

    def step(self, actions: dict):
        """PettingZoo step: ``actions[agent]`` is a desired velocity (m/s, world frame).

        An agent missing from ``actions`` (or given ``None``) takes its built-in behaviour's
        action for this step; the behaviours (their timers, mode triggers and noise) are
        consulted only on steps where some agent falls back on them.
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
        r_robot, contact = self._advance(v_des)
        obs = self._observations()
        rewards = dict.fromkeys(self.agents, 0.0)
        rewards["robot"] = r_robot
        trunc = self.world.steps >= self.max_cycles
        terminations = dict.fromkeys(self.agents, False)
        truncations = dict.fromkeys(self.agents, trunc)
        infos = {a: {} for a in self.agents}
        infos["robot"] = {"contact": contact, "goal_reached": self.goal_reached}
        if trunc:
            self.agents = []
        return obs, rewards, terminations, truncations, infos

    def advance(self, v_des: np.ndarray) -> tuple[float, bool]:
        """:meth:`step_array` without observations or dicts (rollouts that need neither).

        Returns the robot's reward and whether it was in contact.
        """
        out = self._advance(v_des)
        if self.world.steps >= self.max_cycles:
            self.agents = []
        return out

    def _advance(self, v_des) -> tuple[float, bool]:
        if not self.agents:
            raise RuntimeError("step() called on a finished episode; call reset()")
        r, contact = self.world.advance(np.asarray(v_des, float)[None])
        if self.render_mode == "rerun":
            self._log_render()
        return float(r[0]), bool(contact[0])

    # -- observations and state --------------------------------------------------------------
    def _observations(self) -> dict[str, np.ndarray]:
        obs = self.observe_all()
        if len(self.agents) == len(self.possible_agents):
            return dict(zip(self.possible_agents, obs, strict=True))
        live = set(self.agents)
        return {a: obs[i] for i, a in enumerate(self.possible_agents) if a in live}

    def observe_all(self) -> np.ndarray:
        """``[N, obs_dim]`` float32: every agent's observation from one vectorised state."""
        return self._observer()[0]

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
