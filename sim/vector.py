"""``CrowdVectorEnv``: ``num_envs`` episodes of :class:`sim.env.CrowdEnv` stepped in lockstep, as
arrays.

A single ``CrowdEnv`` step costs about 0.4 ms of fixed Python overhead (a few hundred small
NumPy calls for the behaviours, the physics hand-off, the reward and the observations), whatever
the crowd size. Here one call steps every episode: the same arrays with a leading episode axis,
so that overhead is shared, and an episode's step costs a fraction of it (``bench/bench_sim.py``
measures both). This is how batched rollouts and ``stars generate`` step the simulator
(:class:`sim.world.World`), with observations added for learning a robot policy.

Each episode is bit for bit what one ``CrowdEnv`` with its spec gives (the same observations,
rewards and states): the episodes share no state and every draw comes from an episode's own
streams. One difference, documented on :meth:`CrowdVectorEnv.step`: on a step where any agent
falls back on its built-in behaviour, the behaviours of all episodes are consulted. Above
:data:`sim.geometry.DENSE_MAX` agents a lone env forms sparse pairs and a batch dense ones, whose
sums differ in the last bits: there the two agree closely, not exactly.

Arrays, for ``B`` episodes of ``N`` agents (the robot is agent 0)::

    reset(seed)  -> obs [B, N, D] float32, infos {}
    step(acts)   -> obs, rewards [B, N], terminations [B, N], truncations [B, N],
                    infos {"contact": [B] bool, "goal_reached": [B] bool}

All episodes must share one shape (agents, walls, waypoints: :func:`sim.world.shape_key`), which
every built-in family gives at a fixed pedestrian count. There is no autoreset: every episode truncates on the same step, after which
:meth:`CrowdVectorEnv.reset` starts the next batch.
"""

from __future__ import annotations

import numpy as np
from gymnasium import spaces

from scenarios.catalogue import EpisodeSpec, Family
from sim.behaviours import BehaviourParams
from sim.env import control_substeps, resolve_family
from sim.observe import Observer, obs_bounds, obs_dim
from sim.world import ACTION_BOUND, World, shape_key
from stars.errors import UserError, whole_number


class CrowdVectorEnv:
    """``num_envs`` robot-among-pedestrians episodes in lockstep.

    Args:
        num_envs: episodes stepped together (``B``; default 8, or ``len(specs)``).
        family: a :class:`Family` (or built-in family name, default ``circular_crossing``)
            sampled at each reset, ``B`` specs in turn from the env's generator.
        num_pedestrians: pedestrians of every sampled episode (default 4).
        specs: fixed :class:`EpisodeSpec` list instead of a family (every reset starts from
            them; its length sets ``num_envs``).
        control_rate, max_cycles, k_neighbours, k_walls, params, leave_at_goal: as for
            :class:`sim.env.CrowdEnv`.
    """

    metadata = {"name": "stars_crowd_vector_v0", "render_modes": []}

    def __init__(self, num_envs: int | None = None, family: Family | str | None = None,
                 num_pedestrians: int | None = None, specs: list[EpisodeSpec] | None = None,
                 control_rate: float = 10.0, max_cycles: int = 200, k_neighbours: int = 6,
                 k_walls: int = 4, params: BehaviourParams | None = None, leave_at_goal: bool = True):
        if specs is not None:
            if family is not None:
                raise UserError("CrowdVectorEnv: give specs or family, not both")
            specs = list(specs)
            if not specs:
                raise UserError("CrowdVectorEnv: specs is empty")
            if num_envs is not None and num_envs != len(specs):
                raise UserError(f"CrowdVectorEnv: num_envs {num_envs} but {len(specs)} specs")
            self._check_shapes(specs, "specs")
            n_ped = specs[0].num_agents - 1
            num_envs = len(specs)
        else:
            family = resolve_family(family, "CrowdVectorEnv")
            n_ped = 4 if num_pedestrians is None else _whole("num_pedestrians", num_pedestrians, 0)
            num_envs = 8 if num_envs is None else num_envs
        num_envs = _whole("num_envs", num_envs, 1)
        control_substeps(control_rate, "CrowdVectorEnv")
        self.num_envs = int(num_envs)
        self.fixed_specs = specs
        self.family = family
        self.num_peds = n_ped
        self.control_rate = float(control_rate)
        self.max_cycles = _whole("max_cycles", max_cycles, 1)
        self.k, self.m = _whole("k_neighbours", k_neighbours, 0), _whole("k_walls", k_walls, 0)
        self.params = params or BehaviourParams()
        self.leave_at_goal = bool(leave_at_goal)
        self.possible_agents = ["robot"] + [f"ped_{i}" for i in range(n_ped)]
        b, n = self.num_envs, n_ped + 1
        self.obs_dim = obs_dim(self.k, self.m)
        lo, hi = obs_bounds(self.k, self.m)
        # created once: the same objects on every access
        self.single_observation_space = spaces.Box(lo, hi, dtype=np.float32)
        self.single_action_space = spaces.Box(-ACTION_BOUND, ACTION_BOUND, shape=(2,), dtype=np.float32)
        self.observation_space = spaces.Box(np.broadcast_to(lo, (b, n, self.obs_dim)),
                                            np.broadcast_to(hi, (b, n, self.obs_dim)), dtype=np.float32)
        self.action_space = spaces.Box(-ACTION_BOUND, ACTION_BOUND, shape=(b, n, 2), dtype=np.float32)
        self._rng = np.random.default_rng()
        self.specs_now: list[EpisodeSpec] | None = None
        self.world: World | None = None
        self._observer: Observer | None = None
        self._done = True

    @staticmethod
    def _check_shapes(specs, what: str):
        if not specs:
            raise UserError(f"CrowdVectorEnv: {what} is empty")
        keys = [shape_key(s) for s in specs]
        if len(set(keys)) > 1:
            raise UserError(f"CrowdVectorEnv: {what} differ in shape (agents, walls, waypoints): "
                            f"{sorted(set(keys))}; one vector env steps episodes of one shape")

    # -- episodes ----------------------------------------------------------------------------
    def reset(self, seed: int | None = None, options: dict | None = None):
        """Start ``num_envs`` episodes: ``options["specs"]``, the fixed specs, or ``num_envs``
        draws from the family (in turn, from the generator ``seed`` resets)."""
        if seed is not None:
            self._rng = np.random.default_rng(seed)
        options = dict(options or {})
        given = options.pop("specs", None)
        if options:
            raise UserError(f"CrowdVectorEnv.reset: unknown option(s) {', '.join(map(repr, options))}; "
                            "the one option is 'specs' (a list of num_envs EpisodeSpecs)")
        n = len(self.possible_agents)
        if given is not None:
            specs, what = list(given), "options['specs']"
            self._check_shapes(specs, what)
        elif self.fixed_specs is not None:
            specs, what = self.fixed_specs, "specs"  # checked when the env was made
        else:
            specs = [self.family.sample(self._rng, num_pedestrians=self.num_peds) for _ in range(self.num_envs)]
            what = f"the samples of family {self.family.name}"
            drawn = sorted({s.num_agents - 1 for s in specs} - {n - 1})
            if drawn:
                raise UserError(f"CrowdVectorEnv.reset: family {self.family.name} drew {drawn[0]} pedestrians "
                                f"for num_pedestrians={self.num_peds} (a forced total it cannot always meet)")
            self._check_shapes(specs, what)
        if len(specs) != self.num_envs or specs[0].num_agents != n:
            raise UserError(f"CrowdVectorEnv.reset: {what} holds {len(specs)} episode(s) of {specs[0].num_agents} "
                            f"agents; the env holds {self.num_envs} of {n}")
        self.specs_now = specs
        self.world = World(specs, self.control_rate, self.params, self.leave_at_goal)
        self._observer = Observer(self.world, self.k, self.m)
        self._done = False
        return self._observer(), {}

    def builtin_actions(self) -> np.ndarray:
        """``[B, N, 2]`` the built-in policies' desired velocities for the current state."""
        return self._world().builtin_actions()

    def step(self, actions: np.ndarray | None = None):
        """Step every episode with desired velocities ``actions [B, N, 2]`` (m/s, world frame).

        ``None``, or a NaN in either component of an agent's row, takes the built-in
        behaviour's action for it (a lone ``CrowdEnv`` takes it for an agent left out of its
        dict; a NaN given to it counts as 0). Infinite components are clipped to the action
        bound. On a step where any agent falls back, the behaviours of every episode are
        consulted (their timers, triggers and noise streams advance): an episode that gives
        every action stays equal to a lone ``CrowdEnv``, but once another episode has fallen
        back on a step where it did not, its own later fallbacks differ from the lone env's.

        Returns ``obs [B, N, D]`` float32, ``rewards [B, N]`` (the robot's in column 0,
        pedestrians' 0), ``terminations [B, N]`` (all false), ``truncations [B, N]`` and
        ``infos {"contact": [B], "goal_reached": [B]}``.
        """
        r, contact = self._advance(actions)
        b, n = self.num_envs, len(self.possible_agents)
        rewards = np.zeros((b, n))
        rewards[:, 0] = r
        trunc = np.full((b, n), self._done)
        infos = {"contact": contact, "goal_reached": self.world.goal_reached.copy()}
        return self._observer(), rewards, np.zeros((b, n), bool), trunc, infos

    def advance(self, actions: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`step` without observations: the robots' rewards ``[B]`` and contacts ``[B]``."""
        return self._advance(actions)

    def _advance(self, actions):
        if self._done:
            raise RuntimeError("step() called before reset() or after truncation; call reset()")
        shape = (self.num_envs, len(self.possible_agents), 2)
        if actions is None:
            v = self.world.builtin_actions()
        else:
            try:
                v = np.asarray(actions, float)
            except (TypeError, ValueError):
                raise UserError(f"CrowdVectorEnv.step: actions must be a numeric array {shape} "
                                f"(NaN: the built-in action), got {type(actions).__name__}") from None
            if v.shape != shape:
                raise UserError(f"CrowdVectorEnv.step: actions of shape {v.shape}, expected {shape}")
            miss = np.isnan(v).any(-1)
            if miss.any():
                v = np.where(miss[..., None], self.world.builtin_actions(), v)
        r, contact = self.world.advance(v)
        self._done = self.world.steps >= self.max_cycles
        return r, contact

    # -- the state -----------------------------------------------------------------------------
    def _world(self) -> World:
        if self.world is None:
            raise RuntimeError("CrowdVectorEnv: no episodes yet; call reset()")
        return self.world

    pos = property(lambda self: self._world().pos, doc="``[B, N, 2]`` positions (m).")
    vel = property(lambda self: self._world().vel, doc="``[B, N, 2]`` velocities (m/s).")
    heading = property(lambda self: self._world().heading, doc="``[B, N]`` headings (rad).")
    active = property(lambda self: self._world().active, doc="``[B, N]`` agents in the scene.")
    gone = property(lambda self: self._world().gone, doc="``[B, N]`` pedestrians that left at their goal.")
    steps = property(lambda self: self._world().steps, doc="Steps since the last reset.")

    def close(self):
        self.world = None
        self._observer = None
        self._done = True


def _whole(name: str, v, lo: int) -> int:
    return whole_number(f"CrowdVectorEnv: {name}", v, lo)
