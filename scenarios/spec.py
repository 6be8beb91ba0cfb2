"""The parts of a scenario family and the episode drawn from it, as plain data.

The physics rate and the bodies' radii, masses and accelerations, :class:`Region` (where a
start or goal point is drawn), :class:`RobotSpec` and :class:`GroupSpec` (a family's robot and
pedestrian groups, as ``scenarios.schema`` validates them), the link kinds, and
:class:`EpisodeSpec` (one sampled episode: plain arrays the simulator turns into bodies).
Nothing here imports the simulator.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np

from stars.errors import UserError
from stars.vocab import ACTIONS

PHYSICS_RATE = 20.0
"""Internal physics rate (Hz) of the simulator; a recording rate must divide it."""

ROBOT_RADIUS = 0.3
PED_RADIUS = (0.2, 0.26)
ROBOT_MASS = 30.0
PED_MASS = 70.0
ROBOT_MAX_ACCEL = 1.5
PED_MAX_ACCEL = 2.5
LINKS = ("beside", "behind", "queue")
"""How a linked group's pedestrians move with their leaders (``link`` key; docs/simulator.md,
"Context families"): ``beside`` keeps the offset it starts at from its leader (a group in
formation: the leader's sidestep or stop moves it too), ``behind`` keeps a gap behind its leader
(a companion following), ``queue`` chains the group: its first pedestrian keeps a gap behind
the leader, each next one behind the one before it."""
LINK_CODE = {"beside": 1, "behind": 2, "queue": 2}
"""``EpisodeSpec.link`` codes (0: no leader); a queue is a chain of ``behind`` links."""


@dataclass(frozen=True)
class Region:
    """Where a start or goal point is drawn. ``kind`` is one of:

    - ``rect [x0, x1, y0, y1]``: uniform in the rectangle;
    - ``ring [r0, r1]`` (+ ``center``, ``angles [a0, a1]`` degrees): uniform angle in ``angles``
      (default all round), radius uniform in ``[r0, r1]``;
    - ``robot_relative [a0, a1, l0, l1]``: ``a`` metres along the robot's start-to-goal
      direction and ``l`` to its left, from the robot's start (a start behind the robot has a < 0);
    - ``antipode`` (goals only): the start point mirrored through ``center``;
    - ``offset [dx0, dx1, dy0, dy1]`` (goals only): the start point plus a uniform offset;
    - ``near`` (starts only): one pedestrian by each pedestrian of the group ``group`` (only
      those whose mode is ``only``, when given), at its start plus ``values`` = ``by [a0, a1,
      l0, l1]``: ``a`` metres along the robot's start direction and ``l`` to its left (a
      person paired with another, such as one who steps out in front of it).
    """

    kind: str
    values: tuple[float, ...] = ()
    center: tuple[float, float] = (0.0, 0.0)
    angles: tuple[float, float] = (-180.0, 180.0)
    """``ring`` only: the range of polar angles (degrees) start points are drawn from."""
    group: str = ""
    """``near`` only: the group by whose pedestrians this group's start."""
    only: str = ""
    """``near`` only: a mode; ``""``: by every pedestrian of ``group``."""

    def sample(self, rng: np.random.Generator, start=None, robot_start=None, robot_dir=None, anchor=None):
        v = self.values
        if self.kind == "rect":
            return np.array([rng.uniform(v[0], v[1]), rng.uniform(v[2], v[3])])
        if self.kind == "ring":
            r, a = rng.uniform(v[0], v[1]), math.radians(rng.uniform(*self.angles))
            return np.array(self.center) + r * np.array([math.cos(a), math.sin(a)])
        if self.kind == "robot_relative":
            a, lat = rng.uniform(v[0], v[1]), rng.uniform(v[2], v[3])
            n = np.array([-robot_dir[1], robot_dir[0]])
            return robot_start + a * robot_dir + lat * n
        if self.kind == "antipode":
            return 2 * np.array(self.center) - start
        if self.kind == "offset":
            return start + np.array([rng.uniform(v[0], v[1]), rng.uniform(v[2], v[3])])
        if self.kind == "near":  # anchor: the start of the pedestrian it is placed by
            a, lat = rng.uniform(v[0], v[1]), rng.uniform(v[2], v[3])
            return anchor + a * robot_dir + lat * np.array([-robot_dir[1], robot_dir[0]])
        raise AssertionError(self.kind)

    def centre(self, start_centre=None, robot_start=None, robot_dir=None) -> np.ndarray | None:
        """A representative point (for validation); ``None`` where it has no fixed place."""
        v = self.values
        if self.kind == "rect":
            return np.array([(v[0] + v[1]) / 2, (v[2] + v[3]) / 2])
        if self.kind == "robot_relative" and robot_dir is not None:
            n = np.array([-robot_dir[1], robot_dir[0]])
            return robot_start + (v[0] + v[1]) / 2 * robot_dir + (v[2] + v[3]) / 2 * n
        if self.kind == "offset" and start_centre is not None:
            return start_centre + np.array([(v[0] + v[1]) / 2, (v[2] + v[3]) / 2])
        return None

    def corners(self, robot_start=None, robot_dir=None) -> np.ndarray:
        """Extreme points of the region (for the free-space check)."""
        v = self.values
        if self.kind == "rect":
            return np.array([[x, y] for x in v[:2] for y in v[2:]])
        if self.kind == "ring":
            a = np.radians(np.linspace(self.angles[0], self.angles[1], 16))
            u = np.stack([np.cos(a), np.sin(a)], 1)
            return np.concatenate([np.array(self.center) + r * u for r in v[:2]])
        if self.kind == "robot_relative" and robot_dir is not None:
            n = np.array([-robot_dir[1], robot_dir[0]])
            return np.array([robot_start + a * robot_dir + lat * n for a in v[:2] for lat in v[2:]])
        return np.zeros((0, 2))


@dataclass(frozen=True)
class RobotSpec:
    """The robot's start, goal, speed and style ranges."""

    start: Region
    goal: Region
    via: tuple[tuple[float, float], ...] = ()
    speed: tuple[float, float] = (0.8, 1.0)
    """Preferred speed range, m/s."""
    clearance: tuple[float, float] = (0.5, 0.5)
    """Extra distance (m) the robot keeps from pedestrians and walls."""
    hesitation: tuple[float, float] = (0.0, 0.0)
    """Probability per second of a short stop (0..1)."""
    jerkiness: tuple[float, float] = (0.0, 0.0)
    """Standard deviation of the robot's velocity-command noise, as a fraction of its speed."""


@dataclass(frozen=True)
class GroupSpec:
    """A group of pedestrians sharing start and goal regions, speeds, timing and a mode mixture."""

    count: tuple[int, int]
    start: Region
    goal: Region
    modes: dict[str, float]
    """Mode -> weight (the mixture each pedestrian's mode is drawn from)."""
    via: tuple[tuple[float, float], ...] = ()
    speed: tuple[float, float] = (1.1, 1.4)
    delay: tuple[float, float] = (0.0, 0.0)
    """Seconds before the pedestrian appears (not valid, not in the physics, until then)."""
    focus: bool = True
    """Whether the group takes the window's focus intent (balanced label mixes) when it allows it."""
    name: str = ""
    leader: str = ""
    """Context: ``""`` (none), ``"first"`` (the group's first pedestrian leads the others) or the
    name of the group whose pedestrians lead this one's (each follows the one nearest its start;
    a queue chains from the first); linked pedestrians ignore the robot,
    move with their leader (``link``) and take its label (docs/labels.md, "Context labels")."""
    link: str = "beside"
    """How linked pedestrians move with their leader: one of :data:`LINKS`."""
    pause: tuple[float, float, float, float, float] | None = None
    """``(chance, at_min, at_max, seconds_min, seconds_max)``: a not_consider pedestrian of the
    group stops once, for a reason other than the robot, with this chance, at a time drawn from
    ``at`` (postponed while the robot is near), for ``seconds``; ``None``: never."""
    yield_to_pedestrian: tuple[str, float] | None = None
    """``(group, share)``: this share of the group's yielding pedestrians give way to a
    pedestrian of ``group`` instead of the robot: the one placed by it, when ``group`` starts
    ``near`` this group, else ``group``'s first, when the group has one there (yield toward a
    person: not_consider toward the robot)."""
    same_count: str = ""
    """Context: the name of a group whose drawn count this group takes (``count`` left out):
    pedestrians present together, e.g. a pair walking either side of the robot."""
    unseen_by_robot: bool = False
    """Context: the robot's planner leaves these pedestrians out of its avoidance (bodies still
    collide): a person its perception misses, so that the robot's own path does not tell
    whether that person is there."""
    present: float = 1.0
    """Context: the share of episodes in which the group is there at all; every group with a
    share below 1 shares one draw per episode (so such groups appear together); 1: no draw."""
    noise: float = 1.0
    """Context: a multiple of the pedestrians' own velocity noise (``BehaviourParams.ped_noise``):
    0 for a leader whose companions move at its velocity, so that they carry their own noise
    only, as they do walking by themselves."""
    overtake_lane: float | None = None
    """Context: an overtaker's passing lane, metres from the robot's centre line (``None``: the
    behaviour model's, ``overtake_lane`` plus both radii), so that one starting on that line
    passes without a sideways step (a companion beside it keeps its place)."""


@dataclass
class EpisodeSpec:
    """One sampled episode: what the simulator needs to build bodies and policies (agent 0 = robot)."""

    family: str
    layout: str
    walls: np.ndarray
    """``[W, 4]`` wall segments."""
    pos: np.ndarray
    """``[N, 2]`` start positions."""
    waypoints: np.ndarray
    """``[N, V, 2]`` via points then the goal (padded by repeating the goal)."""
    speed: np.ndarray
    """``[N]`` preferred speeds, m/s."""
    radius: np.ndarray
    mass: np.ndarray
    max_speed: np.ndarray
    max_accel: np.ndarray
    delay: np.ndarray
    """``[N]`` seconds before each agent appears."""
    modes: np.ndarray
    """``[N]`` mode index into ``stars.vocab.ACTIONS`` (``-1`` for the robot)."""
    group: np.ndarray
    style: dict = field(default_factory=dict)
    """The robot's style: clearance, hesitation, jerkiness."""
    focus: int = -1
    noise_seed: int = 0
    """Seed of the behaviours' noise stream (drawn per agent and step, whatever the modes)."""
    window: float = 8.0
    rate: float = 5.0
    leader: np.ndarray | None = None
    """``[N]`` the agent each pedestrian moves with (``-1``: none); ``None`` (and so the three
    below): not a context family."""
    link: np.ndarray | None = None
    """``[N]`` how it moves with its leader: 0 none, 1 beside (keeps its offset), 2 behind."""
    yield_target: np.ndarray | None = None
    """``[N]`` whom a yield-mode pedestrian gives way to: 0 the robot, ``j >= 1`` pedestrian ``j``."""
    pause: np.ndarray | None = None
    """``[N, 2]`` (earliest start s, seconds) of a stop not caused by the robot; NaN: none."""
    unseen: np.ndarray | None = None
    """``[N]`` bool: the robot's planner leaves this pedestrian out (``unseen_by_robot``)."""
    lane: np.ndarray | None = None
    """``[N]`` an overtaker's passing lane (m from the robot's centre line, ``overtake_lane``);
    NaN or ``None``: the behaviour model's."""
    noise: np.ndarray | None = None
    """``[N]`` multiple of each pedestrian's own velocity noise (``noise``); ``None``: 1."""

    def context(self) -> dict[str, np.ndarray]:
        """``leader, link, yield_target, pause, unseen, lane, noise`` with their defaults filled in (no context)."""
        n = self.num_agents
        return {"leader": np.full(n, -1, np.int64) if self.leader is None else np.asarray(self.leader, np.int64),
                "link": np.zeros(n, np.int64) if self.link is None else np.asarray(self.link, np.int64),
                "yield_target": (np.zeros(n, np.int64) if self.yield_target is None
                                 else np.asarray(self.yield_target, np.int64)),
                "pause": np.full((n, 2), np.nan) if self.pause is None else np.asarray(self.pause, float),
                "unseen": np.zeros(n, bool) if self.unseen is None else np.asarray(self.unseen, bool),
                "lane": np.full(n, np.nan) if self.lane is None else np.asarray(self.lane, float),
                "noise": np.ones(n) if self.noise is None else np.asarray(self.noise, float)}

    @property
    def num_agents(self) -> int:
        return int(self.pos.shape[0])

    @property
    def goal(self) -> np.ndarray:
        return self.waypoints[:, -1]

    def with_mode(self, agent: int, mode: str) -> EpisodeSpec:
        """The same episode with one pedestrian's mode switched (a counterfactual partner)."""
        if not 1 <= agent < self.num_agents:
            raise UserError(f"with_mode: agent {agent} is not a pedestrian (1..{self.num_agents - 1})")
        if mode not in ACTIONS:
            raise UserError(f"with_mode: unknown mode {mode!r}; known: {', '.join(ACTIONS)}")
        modes = self.modes.copy()
        modes[agent] = ACTIONS.index(mode)
        return replace(self, modes=modes)
