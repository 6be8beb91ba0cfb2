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
falls back on its built-in behaviour, the behaviours of all episodes are consulted.

Arrays, for ``B`` episodes of ``N`` agents (the robot is agent 0)::

    reset(seed)  -> obs [B, N, D] float32, infos {}
    step(acts)   -> obs, rewards [B, N], terminations [B, N], truncations [B, N],
                    infos {"contact": [B] bool, "goal_reached": [B] bool}

All episodes must share one shape (agents, walls, waypoints: :func:`sim.world.shape_key`), which
every built-in family gives at a fixed pedestrian count except ``crowd_parting`` (whose crowd
size varies). There is no autoreset: every episode truncates on the same step, after which
:meth:`CrowdVectorEnv.reset` starts the next batch.
"""

from __future__ import annotations

import numpy as np
from gymnasium import spaces

from scenarios.catalogue import PHYSICS_RATE, EpisodeSpec, Family
from sim.behaviours import BehaviourParams
from sim.observe import Observer, obs_bounds, obs_dim
from sim.world import ACTION_BOUND, World, shape_key
from stars.errors import UserError


class CrowdVectorEnv:
    """``num_envs`` robot-among-pedestrians episodes in lockstep.

    Args:
        num_envs: episodes stepped together (``B``).
        family: a :class:`Family` (or built-in family name) sampled at each reset, ``B`` specs
            in turn from the env's generator, with ``num_pedestrians`` pedestrians (default 4).
        specs: fixed :class:`EpisodeSpec` list instead (every reset starts from them; its
            length sets ``num_envs``).
        control_rate, max_cycles, k_neighbours, k_walls, params, leave_at_goal: as for
            :class:`sim.env.CrowdEnv`.
    """

    metadata = {"name": "stars_crowd_vector_v0", "render_modes": []}

    def __init__(self, num_envs: int | None = None, family: Family | str | None = None,
                 num_pedestrians: int | None = None, specs: list[EpisodeSpec] | None = None,
                 control_rate: float = 10.0, max_cycles: int = 200, k_neighbours: int = 6,
                 k_walls: int = 4, params: BehaviourParams | None = None, leave_at_goal: bool = True):
        if specs is not None:
            specs = list(specs)
            if not specs:
                raise UserError("CrowdVectorEnv: specs is empty")
            if num_envs is not None and int(num_envs) != len(specs):
                raise UserError(f"CrowdVectorEnv: num_envs {num_envs} but {len(specs)} specs")
            self._check_shapes(specs, "specs")
            n_ped = specs[0].num_agents - 1
            num_envs = len(specs)
        else:
            if family is None:
                family = "circular_crossing"
            if isinstance(family, str):
                from scenarios.catalogue import load_catalogue

                cat = load_catalogue()
                if family not in cat:
                    raise UserError(f"CrowdVectorEnv: unknown family {family!r}; known: {', '.join(cat)}")
                family = cat[family]
            n_ped = 4 if num_pedestrians is None else int(num_pedestrians)
            num_envs = 8 if num_envs is None else num_envs
        if int(num_envs) < 1:
            raise UserError(f"CrowdVectorEnv: num_envs must be >= 1, got {num_envs}")
        k = PHYSICS_RATE / control_rate
        if abs(k - round(k)) > 1e-9 or round(k) < 1:
            raise UserError(f"CrowdVectorEnv: control_rate {control_rate} Hz must divide {PHYSICS_RATE:g} Hz")
        self.num_envs = int(num_envs)
        self.fixed_specs = specs
        self.family = family
        self.num_peds = n_ped
        self.control_rate = float(control_rate)
        self.max_cycles = int(max_cycles)
        self.k, self.m = int(k_neighbours), int(k_walls)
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
        specs = (options or {}).get("specs") or self.fixed_specs
        if specs is None:
            specs = [self.family.sample(self._rng, num_pedestrians=self.num_peds) for _ in range(self.num_envs)]
            self._check_shapes(specs, f"family {self.family.name!r}'s samples")
        specs = list(specs)
        if len(specs) != self.num_envs or specs[0].num_agents != len(self.possible_agents):
            raise UserError(f"CrowdVectorEnv.reset: {len(specs)} specs of {specs[0].num_agents} agents; "
                            f"the env holds {self.num_envs} of {len(self.possible_agents)}")
        self._check_shapes(specs, "specs")
        self.specs_now = specs
        self.world = World(specs, self.control_rate, self.params, self.leave_at_goal)
        self._observer = Observer(self.world, self.k, self.m)
        self._done = False
        return self._observer(self.world), {}

    def builtin_actions(self) -> np.ndarray:
        """``[B, N, 2]`` the built-in policies' desired velocities for the current state."""
        return self.world.builtin_actions()

    def step(self, actions: np.ndarray | None = None):
        """Step every episode with desired velocities ``actions [B, N, 2]`` (m/s, world frame).

        ``None``, or a NaN in an agent's row, takes the built-in behaviour's action for it. On a
        step where any agent does, the behaviours of every episode are consulted (their timers,
        triggers and noise advance), so an episode whose agents all acted matches a lone
        ``CrowdEnv`` only while no other episode falls back that step.
        """
        r, contact = self._advance(actions)
        b, n = self.num_envs, len(self.possible_agents)
        rewards = np.zeros((b, n))
        rewards[:, 0] = r
        trunc = np.full((b, n), self._done)
        infos = {"contact": contact, "goal_reached": self.world.goal_reached.copy()}
        return self._observer(self.world), rewards, np.zeros((b, n), bool), trunc, infos

    def advance(self, actions: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`step` without observations: the robots' rewards ``[B]`` and contacts ``[B]``."""
        return self._advance(actions)

    def _advance(self, actions):
        if self._done:
            raise RuntimeError("step() called on finished episodes; call reset()")
        shape = (self.num_envs, len(self.possible_agents), 2)
        if actions is None:
            v = self.world.builtin_actions()
        else:
            v = np.asarray(actions, float)
            if v.shape != shape:
                raise UserError(f"CrowdVectorEnv.step: actions of shape {v.shape}, expected {shape}")
            miss = np.isnan(v).any(-1)
            if miss.any():
                v = np.where(miss[..., None], self.world.builtin_actions(), v)
        r, contact = self.world.advance(v)
        self._done = self.world.steps >= self.max_cycles
        return r, contact

    # -- the state -----------------------------------------------------------------------------
    pos = property(lambda self: self.world.pos, doc="``[B, N, 2]`` positions (m).")
    vel = property(lambda self: self.world.vel, doc="``[B, N, 2]`` velocities (m/s).")
    heading = property(lambda self: self.world.heading, doc="``[B, N]`` headings (rad).")
    active = property(lambda self: self.world.active, doc="``[B, N]`` agents in the scene.")
    steps = property(lambda self: self.world.steps)

    def close(self):
        self.world = None
        self._observer = None
        self._done = True
