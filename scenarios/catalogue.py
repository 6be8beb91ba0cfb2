"""The scenario catalogue: families declared in TOML, validated on load, sampled per episode.

A family file (see ``docs/simulator.md`` for the full format) names a layout, the robot's start,
goal, speed and style ranges, and one or more pedestrian groups with counts, start and goal
regions, speeds, timing and a mixture of robot-relative modes. ``load_family(path)`` checks
every key and range and raises :class:`stars.errors.UserError` naming the file and key.
``Family.sample(rng)`` draws one :class:`EpisodeSpec`: plain arrays the simulator turns into
bodies. Nothing here imports the simulator.
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from scenarios.layouts import LATERAL_MODES, LAYOUT_PARAMS, LAYOUTS, Layout
from stars.errors import UserError
from stars.vocab import ACTIONS

FAMILIES_DIR = Path(__file__).parent / "families"
"""Where the built-in catalogue lives (one ``*.toml`` file per family)."""

PHYSICS_RATE = 20.0
"""Internal physics rate (Hz) of the simulator; a recording rate must divide it."""

ROBOT_RADIUS = 0.3
PED_RADIUS = (0.2, 0.26)
ROBOT_MASS = 30.0
PED_MASS = 70.0
ROBOT_MAX_ACCEL = 1.5
PED_MAX_ACCEL = 2.5
SAME_DIRECTION_MODES = ("follow", "overtake")
"""Modes that need the pedestrian to travel the robot's way, starting behind it."""
MAX_START_DENSITY = 1.0
"""Most pedestrians per square metre a group's start region may hold, counting those beyond
the first (``(count_max - 1) / area``: one pedestrian needs no room, each further one 1 m^2).
At this density the sampler still places everyone apart and contacts stay within centimetres;
denser starts begin overlapped (tens of centimetres) and a packed box pushes bodies through
walls (measured in docs/simulator.md)."""

_TOP_KEYS = {"name", "description", "reference", "layout", "window", "robot", "pedestrians", "weight",
             "robot_styles"}
_WINDOW_KEYS = {"length", "rate"}
_ROBOT_KEYS = {"start", "goal", "via", "speed", "clearance", "hesitation", "jerkiness"}
_GROUP_KEYS = {"count", "start", "goal", "via", "speed", "delay", "modes", "focus", "name",
               "leader", "link", "pause", "yield_to_pedestrian", "same_count", "present",
               "unseen_by_robot", "overtake_lane", "noise"}
LINKS = ("beside", "behind", "queue")
"""How a linked group's pedestrians move with their leaders (``link`` key; docs/simulator.md,
"Context families"): ``beside`` keeps the offset it starts at from its leader (a group in
formation: the leader's sidestep or stop moves it too), ``behind`` keeps a gap behind its leader
(a companion following), ``queue`` chains the group: its first pedestrian keeps a gap behind
the leader, each next one behind the one before it."""
LINK_CODE = {"beside": 1, "behind": 2, "queue": 2}
"""``EpisodeSpec.link`` codes (0: no leader); a queue is a chain of ``behind`` links."""
_REGION_KINDS = {"rect", "ring", "robot_relative", "antipode", "offset", "near"}


def _fail(where: str, key: str, msg: str):
    raise UserError(f"{where}: {key}: {msg}")


def _number(where, key, v, lo=-math.inf, hi=math.inf) -> float:
    if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
        _fail(where, key, f"expected a finite number, got {v!r}")
    if not lo <= v <= hi:
        _fail(where, key, f"{v} outside the allowed range [{lo}, {hi}]")
    return float(v)


def _range(where, key, v, lo=-math.inf, hi=math.inf, integer=False) -> tuple[float, float]:
    """A ``[min, max]`` pair (or a single number meaning ``[v, v]``) within ``[lo, hi]``."""
    if isinstance(v, int | float) and not isinstance(v, bool):
        v = [v, v]
    if not isinstance(v, list) or len(v) != 2:
        _fail(where, key, f"expected [min, max], got {v!r}")
    a = _number(where, key, v[0], lo, hi)
    b = _number(where, key, v[1], lo, hi)
    if a > b:
        _fail(where, key, f"impossible range: min {a} > max {b}")
    if integer and (a != int(a) or b != int(b)):
        _fail(where, key, f"expected whole numbers, got {v!r}")
    return a, b


def _check_keys(where: str, prefix: str, d, allowed: set[str]):
    if not isinstance(d, dict):
        _fail(where, prefix, f"expected a table, got {type(d).__name__}")
    unknown = sorted(set(d) - allowed)
    if unknown:
        _fail(where, f"{prefix}.{unknown[0]}" if prefix else unknown[0],
              f"unknown key (allowed: {', '.join(sorted(allowed))})")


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


def _region(where, key, d, goal: bool) -> Region:
    if not isinstance(d, dict) or len(d) == 0:
        _fail(where, key, "expected a table such as { rect = [x0, x1, y0, y1] }")
    kinds = set(d) & _REGION_KINDS
    extra = set(d) - _REGION_KINDS - {"center", "angles", "by", "only"}
    if extra:
        _fail(where, f"{key}.{sorted(extra)[0]}",
              f"unknown key (allowed: {', '.join(sorted(_REGION_KINDS | {'center', 'angles', 'by', 'only'}))})")
    if len(kinds) != 1:
        _fail(where, key, f"give exactly one of {sorted(_REGION_KINDS)}, got {sorted(kinds)}")
    kind = kinds.pop()
    if kind in ("antipode", "offset") and not goal:
        _fail(where, f"{key}.{kind}", "only a goal can be placed relative to its start")
    for part in ("by", "only"):
        if part in d and kind != "near":
            _fail(where, f"{key}.{part}", "only a near start has it")
    if kind == "near":
        if goal:
            _fail(where, f"{key}.near", "only a start can be placed by another group's pedestrians")
        if not isinstance(d["near"], str) or not d["near"]:
            _fail(where, f"{key}.near", f"expected a group's name, got {d['near']!r}")
        if "by" not in d:
            _fail(where, f"{key}.by", "missing (a near start needs by = [a0, a1, l0, l1])")
        by = d["by"]
        if not isinstance(by, list) or len(by) != 4:
            _fail(where, f"{key}.by", f"expected [a0, a1, l0, l1], got {by!r}")
        only = d.get("only", "")
        if "only" in d and only not in ACTIONS:
            _fail(where, f"{key}.only", f"expected one of {', '.join(ACTIONS)}, got {only!r}")
        return Region("near", _range(where, f"{key}.by", by[:2]) + _range(where, f"{key}.by", by[2:]),
                      group=d["near"], only=only)
    center = (0.0, 0.0)
    if "center" in d:
        c = d["center"]
        if not isinstance(c, list) or len(c) != 2:
            _fail(where, f"{key}.center", f"expected [x, y], got {c!r}")
        center = (_number(where, f"{key}.center", c[0]), _number(where, f"{key}.center", c[1]))
    v = d[kind]
    if kind == "antipode":
        if v is not True:
            _fail(where, f"{key}.antipode", "expected true")
        return Region(kind, (), center)
    if "angles" in d and kind != "ring":
        _fail(where, f"{key}.angles", "only a ring has angles")
    if kind == "ring":
        r = _range(where, f"{key}.ring", v, 0.0)
        ang = _range(where, f"{key}.angles", d.get("angles", [-180.0, 180.0]), -360.0, 360.0)
        return Region(kind, r, center, ang)
    if not isinstance(v, list) or len(v) != 4:
        _fail(where, f"{key}.{kind}", f"expected [x0, x1, y0, y1], got {v!r}")
    a = _range(where, f"{key}.{kind}", v[:2])
    b = _range(where, f"{key}.{kind}", v[2:])
    return Region(kind, a + b, center)


def _via(where, key, v) -> tuple[tuple[float, float], ...]:
    if not isinstance(v, list) or any(not isinstance(p, list) or len(p) != 2 for p in v):
        _fail(where, key, f"expected a list of [x, y] points, got {v!r}")
    return tuple((_number(where, key, p[0]), _number(where, key, p[1])) for p in v)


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


@dataclass(frozen=True)
class Family:
    """One scenario family of the catalogue (after validation)."""

    name: str
    description: str
    layout: Layout
    robot: RobotSpec
    groups: tuple[GroupSpec, ...]
    window: float = 8.0
    """Window length, seconds."""
    rate: float = 5.0
    """Recording rate, Hz."""
    reference: str = ""
    path: str = ""
    weight: float = 1.0
    """Weight of the family in the draw among the families that can express a window's focus
    intent (the default mix makes the one-pedestrian families rare this way)."""
    robot_styles: tuple[str, ...] | None = None
    """The robot style profiles (``--robot-style``) its windows may draw from; ``None``: all;
    ``()``: none, the family's own robot (a family whose labels hang on the robot's timing)."""

    @property
    def has_context(self) -> bool:
        """Does a group link pedestrians to leaders, or give them pauses or pedestrian yield
        targets (a context family, docs/simulator.md; its windows carry pair labels)?"""
        return any(g.leader or g.pause is not None or g.yield_to_pedestrian is not None or g.unseen_by_robot
                   or g.overtake_lane is not None or g.noise != 1.0
                   for g in self.groups)

    @property
    def modes(self) -> tuple[str, ...]:
        """The modes any of its pedestrians can take, in vocabulary order."""
        have = {m for g in self.groups for m, w in g.modes.items() if w > 0}
        return tuple(m for m in ACTIONS if m in have)

    @property
    def count_range(self) -> tuple[int, int]:
        return (sum(g.count[0] for g in self.groups), sum(g.count[1] for g in self.groups))

    def summary(self) -> str:
        lo, hi = self.count_range
        n = f"{lo}" if lo == hi else f"{lo}-{hi}"
        return (f"{self.name:<24} {self.layout.name:<9} {n:<6} {','.join(self.modes):<42}"
                f" {self.description}")

    def expected_counts(self, focus: str | None = None,
                        mode_weights: dict[str, float] | None = None) -> np.ndarray:
        """``[len(ACTIONS)]`` mean number of pedestrians that :meth:`sample` assigns each mode.

        Mid-range group counts; a focus group that allows ``focus`` takes it, every other group
        its mixture times ``mode_weights`` (as in :meth:`sample`).
        """
        share = []  # per group: its pedestrians' expected label shares
        for g in self.groups:
            if focus is not None and g.focus and g.modes.get(focus, 0) > 0:
                share.append(np.eye(len(ACTIONS))[ACTIONS.index(focus)])
                continue
            w = np.array([g.modes.get(m, 0.0) * (1.0 if mode_weights is None else mode_weights.get(m, 0.0))
                          for m in ACTIONS])
            if w.sum() <= 0:
                w = np.array([g.modes.get(m, 0.0) for m in ACTIONS])
            share.append(w / max(w.sum(), 1e-12))
        out = np.zeros(len(ACTIONS))
        for k, g in enumerate(self.groups):
            # a group led by another takes its leaders' labels (a chain: the first leader's)
            out += (g.count[0] + g.count[1]) / 2 * share[self.lead_group(k)]
        return out

    def group_index(self, name: str) -> int:
        """Index of the group called ``name``."""
        return next(k for k, g in enumerate(self.groups) if g.name == name)

    def lead_group(self, k: int) -> int:
        """The group whose labels group ``k``'s pedestrians take: itself, or the end of its
        chain of named leaders (validated acyclic on load)."""
        for _ in range(len(self.groups)):
            if self.groups[k].leader in ("", "first"):
                return k
            k = self.group_index(self.groups[k].leader)
        raise AssertionError("leader cycle")

    def sample(self, rng: np.random.Generator, focus: str | None = None,
               mode_weights: dict[str, float] | None = None,
               num_pedestrians: int | None = None) -> EpisodeSpec:
        """Draw one episode: positions, goals, speeds, modes, the robot's style.

        ``focus``: every pedestrian of a ``focus = true`` group that allows this mode takes it.
        ``mode_weights``: multiplies each group's mixture (a label mix). ``num_pedestrians``
        forces the total count (spread over the groups in proportion to their largest counts),
        for fixed-size environments.
        """
        r = self.robot
        r_start = r.start.sample(rng)
        r_goal = r.goal.sample(rng, start=r_start)
        first = np.array(r.via[0]) if r.via else r_goal
        d = first - r_start
        r_dir = d / max(np.linalg.norm(d), 1e-9)
        counts = [int(rng.integers(g.count[0], g.count[1] + 1)) for g in self.groups]
        if num_pedestrians is not None:
            # spread a forced total over the groups in proportion to their largest counts
            cap = np.array([max(g.count[1], 1e-9) for g in self.groups], float)
            raw = cap / cap.sum() * int(num_pedestrians)
            counts = np.floor(raw).astype(int)
            counts[np.argsort(-(raw - counts), kind="stable")[: int(num_pedestrians) - counts.sum()]] += 1
            counts = counts.tolist()
        else:  # a same_count group has as many pedestrians as its model (after its own draw, so
            # the stream is the one a plain count would use)
            for k, g in enumerate(self.groups):
                if g.same_count:
                    counts[k] = counts[self.group_index(g.same_count)]
        there = [True] * len(self.groups)
        # one draw: such groups appear together (a forced total keeps every group)
        if num_pedestrians is None and any(g.present < 1.0 for g in self.groups):
            u = rng.random()
            there = [u < g.present for g in self.groups]
            counts = [c if t else 0 for c, t in zip(counts, there, strict=True)]
        pos, goal, speed, radius, delay, modes, vias = [r_start], [r_goal], [rng.uniform(*r.speed)], [ROBOT_RADIUS], [0.0], [-1], [r.via]
        group_of = [-1]
        first_of, placed_by = [], [-1]  # each group's first index in pos; near starts' partners
        for gi, g in enumerate(self.groups):
            first_of.append(len(pos))
            partners = []
            if g.start.kind == "near":  # one by each (qualifying) pedestrian of its group
                h = self.group_index(g.start.group)
                partners = [first_of[h] + k for k in range(counts[h])
                            if not g.start.only or modes[first_of[h] + k] == ACTIONS.index(g.start.only)]
                counts[gi] = (min(counts[gi], len(partners)) if num_pedestrians is not None
                              else len(partners) if there[gi] else 0)
            c = counts[gi]
            names = [m for m in ACTIONS if g.modes.get(m, 0) > 0]
            w = np.array([g.modes[m] * (1.0 if mode_weights is None else mode_weights.get(m, 0.0))
                          for m in names])
            if w.sum() <= 0:
                w = np.array([g.modes[m] for m in names])
            for k in range(c):
                rad = rng.uniform(*PED_RADIUS)
                anchor = pos[partners[k]] if partners else None
                placed_by.append(partners[k] if partners else -1)
                # rejection sampling keeps start points apart (contacts at t=0 would kick bodies)
                for _try in range(30):
                    p = g.start.sample(rng, robot_start=r_start, robot_dir=r_dir, anchor=anchor)
                    gap = np.linalg.norm(np.array(pos) - p, axis=1) - np.array(radius) - rad
                    if gap.min() > 0.15 and self.layout.inside(p, rad):
                        break
                pos.append(p)
                goal.append(g.goal.sample(rng, start=p, robot_start=r_start, robot_dir=r_dir))
                speed.append(rng.uniform(*g.speed))
                radius.append(rad)
                delay.append(rng.uniform(*g.delay))
                m = rng.choice(len(names), p=w / w.sum())
                mode = names[m]
                if focus is not None and g.focus and g.modes.get(focus, 0) > 0:
                    mode = focus
                modes.append(ACTIONS.index(mode))
                vias.append(g.via)
                group_of.append(gi)
        n = len(pos)
        nv = max(len(v) for v in vias) + 1
        waypoints = np.zeros((n, nv, 2))
        for i, v in enumerate(vias):
            pts = [*(np.array(p) for p in v), goal[i]]
            pts += [goal[i]] * (nv - len(pts))
            waypoints[i] = np.array(pts)
        is_robot = np.arange(n) == 0
        style = {k: float(rng.uniform(*getattr(r, k))) for k in ("clearance", "hesitation", "jerkiness")}
        modes = np.array(modes, np.int64)
        context = (self._context(rng, counts, modes, np.array(pos, float), np.array(placed_by)) if self.has_context
                   else dict(modes=modes, leader=None, link=None, yield_target=None, pause=None, unseen=None,
                             lane=None, noise=None))
        return EpisodeSpec(
            family=self.name, layout=self.layout.name, walls=self.layout.walls.copy(),
            pos=np.array(pos, float), waypoints=waypoints, speed=np.array(speed, float),
            radius=np.array(radius, float), mass=np.where(is_robot, ROBOT_MASS, PED_MASS),
            max_speed=np.where(is_robot, 1.2 * np.array(speed), np.maximum(1.9, 1.4 * np.array(speed))),
            max_accel=np.where(is_robot, ROBOT_MAX_ACCEL, PED_MAX_ACCEL),
            delay=np.array(delay, float), modes=context["modes"],
            group=np.array(group_of, np.int64), style=style,
            leader=context["leader"], link=context["link"], yield_target=context["yield_target"],
            pause=context["pause"], unseen=context["unseen"], lane=context["lane"],
            noise=context["noise"],
            focus=-1 if focus is None else ACTIONS.index(focus),
            noise_seed=int(rng.integers(2**63 - 1)), window=self.window, rate=self.rate,
        )

    def _context(self, rng: np.random.Generator, counts: list[int], modes: np.ndarray,
                 pos: np.ndarray, placed_by: np.ndarray) -> dict:
        """Leaders, links, non-robot pauses and yields toward a pedestrian of one episode
        (``pos``: the start positions, which order a queue; ``placed_by``: the pedestrian a
        ``near`` start was placed by, -1 for others).

        Draws from ``rng`` only for groups with a ``pause`` or ``yield_to_pedestrian`` key (so
        families without them sample exactly as before). Linked pedestrians' modes become
        not_consider: they ignore the robot and move with their leader.
        """
        n = len(modes)
        leader, link = np.full(n, -1, np.int64), np.zeros(n, np.int64)
        target, pause = np.zeros(n, np.int64), np.full((n, 2), np.nan)
        unseen = np.zeros(n, bool)
        lane = np.full(n, np.nan) if any(g.overtake_lane is not None for g in self.groups) else None
        noise = np.ones(n) if any(g.noise != 1.0 for g in self.groups) else None
        first = 1 + np.concatenate([[0], np.cumsum(counts)[:-1]]).astype(int)
        nc, yd = ACTIONS.index("not_consider"), ACTIONS.index("yield")
        for k, (g, c) in enumerate(zip(self.groups, counts, strict=True)):
            idx = first[k] + np.arange(c)
            unseen[idx] = g.unseen_by_robot
            if g.overtake_lane is not None:
                lane[idx] = g.overtake_lane
            if noise is not None:
                noise[idx] = g.noise
            if g.leader and c:
                if g.leader == "first":
                    heads, members = idx[:1], idx[1:]
                else:
                    lk = self.group_index(g.leader)
                    heads, members = first[lk] + np.arange(counts[lk]), idx
                if len(heads) and len(members):
                    if g.link == "queue":  # each behind the one before it, the first behind a head,
                        # in order of start distance from the head
                        d = np.linalg.norm(pos[members] - pos[heads[0]], axis=1)
                        chain = members[np.argsort(d, kind="stable")]
                        leader[chain] = np.concatenate([heads[:1], chain[:-1]])
                    else:  # each with the head nearest its start
                        d = np.linalg.norm(pos[members][:, None] - pos[heads][None], axis=-1)
                        leader[members] = heads[np.argmin(d, axis=1)]
                    link[members] = LINK_CODE[g.link]
                    modes[members] = nc
            own = idx[leader[idx] < 0]
            yielding = own[modes[own] == yd]
            if g.yield_to_pedestrian is not None and len(yielding):
                lk = self.group_index(g.yield_to_pedestrian[0])
                hit = rng.random(len(yielding)) < g.yield_to_pedestrian[1]
                tg = self.groups[lk]
                if tg.start.kind == "near" and tg.start.group == g.name:  # the one placed by it
                    own_p = np.full(n, 0, np.int64)
                    ps = first[lk] + np.arange(counts[lk])
                    own_p[placed_by[ps]] = ps
                    target[yielding[hit]] = own_p[yielding[hit]]
                elif counts[lk]:  # without that person they give way to the robot
                    target[yielding[hit]] = first[lk]
            free = own[modes[own] == nc]
            if g.pause is not None and len(free):
                chance, a0, a1, s0, s1 = g.pause
                u = rng.random((len(free), 3))
                hit = u[:, 0] < chance
                pause[free[hit], 0] = (a0 + (a1 - a0) * u[:, 1])[hit]
                pause[free[hit], 1] = (s0 + (s1 - s0) * u[:, 2])[hit]
        return {"modes": modes, "leader": leader, "link": link, "yield_target": target, "pause": pause,
                "unseen": unseen, "lane": lane, "noise": noise}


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


def _parse_group(where, i, g, layout: Layout, r_start, r_dir) -> GroupSpec:
    key = f"pedestrians[{i}]"
    _check_keys(where, key, g, _GROUP_KEYS)
    led = g.get("leader", "")
    if not isinstance(led, str):
        _fail(where, f"{key}.leader", f"expected \"first\" or a group's name, got {led!r}")
    same = g.get("same_count", "")
    if not isinstance(same, str) or ("same_count" in g and not same):
        _fail(where, f"{key}.same_count", f"expected a group's name, got {same!r}")
    if same and "count" in g:
        _fail(where, f"{key}.count", "give count or same_count, not both")
    if "start" in g:
        start = _region(where, f"{key}.start", g["start"], goal=False)
    near = "start" in g and start.kind == "near"
    if near and (same or "count" in g):
        _fail(where, f"{key}.{'same_count' if same else 'count'}",
              "a group that starts near another has one pedestrian by each of its pedestrians; leave it out")
    for req in ("count", "start", "goal") + (() if led not in ("", "first") else ("modes",)):
        if req not in g and not (req == "count" and (same or near)):
            _fail(where, f"{key}.{req}", "missing")
    count = (0, 0) if same or near else _range(where, f"{key}.count", g["count"], 0, 200, integer=True)
    goal = _region(where, f"{key}.goal", g["goal"], goal=True)
    modes = g.get("modes", {"not_consider": 1.0})
    if led not in ("", "first") and modes != {"not_consider": 1.0}:
        _fail(where, f"{key}.modes", f"a group led by {led!r} takes its leaders' labels; "
              "leave modes out (its pedestrians ignore the robot)")
    _check_keys(where, f"{key}.modes", modes, set(ACTIONS))
    weights = {m: _number(where, f"{key}.modes.{m}", w, 0.0) for m, w in modes.items()}
    if sum(weights.values()) <= 0:
        _fail(where, f"{key}.modes", "needs at least one mode with a positive weight")
    for m, w in weights.items():
        if w > 0 and m not in layout.modes:
            _fail(where, f"{key}.modes.{m}",
                  f"layout {layout.name!r} cannot express {m!r} (narrowest passage "
                  f"{layout.min_width} m; {', '.join(LATERAL_MODES)} need >= 2.4 m)")
    s_c = start.centre(robot_start=r_start, robot_dir=r_dir)
    g_c = goal.centre(start_centre=s_c, robot_start=r_start, robot_dir=r_dir)
    for m in SAME_DIRECTION_MODES:
        if weights.get(m, 0) <= 0:
            continue
        if s_c is None or g_c is None:
            _fail(where, f"{key}.modes.{m}", f"{m!r} needs start and goal regions with a fixed "
                  "place (rect, robot_relative or offset), travelling the robot's way")
        travel = g_c - s_c
        if travel @ r_dir < 0.7 * np.linalg.norm(travel):
            _fail(where, f"{key}.modes.{m}", f"{m!r} needs the group to travel the robot's way "
                  f"(group direction {np.round(travel, 2).tolist()}, robot {np.round(r_dir, 2).tolist()})")
        if (s_c - r_start) @ r_dir > 0:
            _fail(where, f"{key}.modes.{m}", f"{m!r} needs the group to start behind the robot")
    via = _via(where, f"{key}.via", g.get("via", []))
    speed = _range(where, f"{key}.speed", g.get("speed", [1.1, 1.4]), 0.05, 2.5)
    delay = _range(where, f"{key}.delay", g.get("delay", [0.0, 0.0]), 0.0, 3600.0)
    focus = g.get("focus", True)
    if not isinstance(focus, bool):
        _fail(where, f"{key}.focus", f"expected true or false, got {focus!r}")
    if led not in ("", "first"):
        if g.get("focus", False):
            _fail(where, f"{key}.focus", f"a group led by {led!r} takes its leaders' labels, not the focus")
        focus = False
    link = g.get("link", "beside")
    if link not in LINKS:
        _fail(where, f"{key}.link", f"expected one of {', '.join(LINKS)}, got {link!r}")
    if "link" in g and not led:
        _fail(where, f"{key}.link", "a link needs a leader (leader = \"first\" or a group's name)")
    pause = None
    if "pause" in g:
        pz = g["pause"]
        _check_keys(where, f"{key}.pause", pz, {"chance", "at", "seconds"})
        for req in ("chance", "seconds"):
            if req not in pz:
                _fail(where, f"{key}.pause.{req}", "missing")
        at = _range(where, f"{key}.pause.at", pz.get("at", [0.0, 0.0]), 0.0, 600.0)
        sec = _range(where, f"{key}.pause.seconds", pz["seconds"], 0.1, 600.0)
        pause = (_number(where, f"{key}.pause.chance", pz["chance"], 0.0, 1.0), *at, *sec)
    ytp = None
    if "yield_to_pedestrian" in g:
        yt = g["yield_to_pedestrian"]
        _check_keys(where, f"{key}.yield_to_pedestrian", yt, {"group", "share"})
        if not isinstance(yt.get("group"), str):
            _fail(where, f"{key}.yield_to_pedestrian.group", "expected a group's name")
        ytp = (yt["group"], _number(where, f"{key}.yield_to_pedestrian.share", yt.get("share", 1.0), 0.0, 1.0))
    present = _number(where, f"{key}.present", g.get("present", 1.0), 0.0, 1.0)
    unseen = g.get("unseen_by_robot", False)
    if not isinstance(unseen, bool):
        _fail(where, f"{key}.unseen_by_robot", f"expected true or false, got {unseen!r}")
    noise = _number(where, f"{key}.noise", g.get("noise", 1.0), 0.0, 10.0)
    lane = None
    if "overtake_lane" in g:
        lane = _number(where, f"{key}.overtake_lane", g["overtake_lane"], 0.6, 5.0)
        if weights.get("overtake", 0) <= 0:
            _fail(where, f"{key}.overtake_lane", "only a group that may overtake has a passing lane")
    if not (same or near):  # a same_count group is checked once its count is known (_check_context)
        _check_density(where, key, count[1], start)
    for part, reg in (("start", start), ("goal", goal)):
        pts = reg.corners(robot_start=r_start, robot_dir=r_dir)
        if len(pts) and not layout.inside(pts).all():
            bad = pts[~layout.inside(pts)][0]
            _fail(where, f"{key}.{part}", f"region reaches outside the {layout.name!r} layout's free "
                  f"space (point {np.round(bad, 2).tolist()})")
    return GroupSpec(count=(int(count[0]), int(count[1])), start=start, goal=goal, modes=weights,
                     via=via, speed=speed, delay=delay, focus=focus, name=str(g.get("name", "")),
                     leader=led, link=link, pause=pause, yield_to_pedestrian=ytp, same_count=same,
                     present=present, unseen_by_robot=unseen, overtake_lane=lane,
                     noise=noise)


def _check_context(where: str, groups: tuple[GroupSpec, ...]) -> tuple[GroupSpec, ...]:
    """Leaders, yield targets and same_count name existing groups, once each; chains of leaders
    end. Returns the groups with each same_count group's count range set to its model's."""
    names = [g.name for g in groups]
    for i, g in enumerate(groups):
        for what, ref in (("leader", g.leader), ("yield_to_pedestrian.group",
                                                 g.yield_to_pedestrian[0] if g.yield_to_pedestrian else ""),
                          ("same_count", g.same_count), ("start.near", g.start.group)):
            if not ref or (what == "leader" and ref == "first"):
                continue
            if names.count(ref) != 1:
                _fail(where, f"pedestrians[{i}].{what}", f"expected the name of one other group, got {ref!r} "
                      f"(groups: {', '.join(repr(n) for n in names)})")
            if ref == g.name:
                _fail(where, f"pedestrians[{i}].{what}", f"a group cannot name itself ({ref!r}); "
                      "use leader = \"first\" for a group led by its first pedestrian")
    for i in range(len(groups)):
        seen, k = {i}, i
        while groups[k].leader not in ("", "first"):
            k = names.index(groups[k].leader)
            if k in seen:
                _fail(where, f"pedestrians[{i}].leader", "leaders form a cycle")
            seen.add(k)
    out = list(groups)
    for i, g in enumerate(groups):
        if g.same_count:
            model = groups[names.index(g.same_count)]
            if model.same_count:
                _fail(where, f"pedestrians[{i}].same_count", f"{g.same_count!r} takes its count from "
                      "another group itself; name a group with a count")
            out[i] = replace(g, count=model.count)
            _check_density(where, f"pedestrians[{i}]", model.count[1], g.start)
    for i, g in enumerate(groups):
        if g.start.kind == "near":  # placed by pedestrians already placed: a group listed before
            k = names.index(g.start.group)
            if k > i:
                _fail(where, f"pedestrians[{i}].start.near", f"{g.start.group!r} must be listed before this group")
            out[i] = replace(g, count=(0, out[k].count[1]) if g.start.only else out[k].count)
    return tuple(out)


def start_area(region: Region) -> float | None:
    """Area (m^2) of a start region (``None`` for a kind without a fixed area)."""
    v = region.values
    if region.kind in ("rect", "robot_relative"):
        return (v[1] - v[0]) * (v[3] - v[2])
    if region.kind == "ring":
        share = min(abs(region.angles[1] - region.angles[0]), 360.0) / 360.0
        return share * math.pi * (v[1] ** 2 - v[0] ** 2)
    return None


def start_density(most: float, region: Region) -> float | None:
    """Pedestrians beyond the first per m^2 of ``region`` (``inf`` for several on no area;
    ``None`` for a region kind without a fixed area)."""
    area = start_area(region)
    if area is None:
        return None
    extra = max(most - 1, 0)
    if extra == 0:
        return 0.0
    return math.inf if area <= 0 else extra / area


def _check_density(where: str, key: str, most: float, start: Region):
    """A group's start region holds at most ``MAX_START_DENSITY`` pedestrians per m^2 (beyond the first)."""
    dens = start_density(most, start)
    if dens is not None and dens > MAX_START_DENSITY:
        area = start_area(start)
        what = "a region of no area" if area <= 0 else f"{dens:.2f} per m^2 beyond the first"
        _fail(where, f"{key}.count", f"up to {int(most)} pedestrians in a start region of {area:.2f} m^2 "
              f"({what}); at most {MAX_START_DENSITY:g} per m^2 (enlarge {key}.start or lower the count)")


def parse_family(data: dict, where: str, default_name: str = "") -> Family:
    """Validate a parsed TOML document and build the :class:`Family` (errors name ``where``)."""
    _check_keys(where, "", data, _TOP_KEYS)
    name = data.get("name", default_name)
    if not isinstance(name, str) or not name.replace("_", "").replace("-", "").isalnum():
        _fail(where, "name", f"expected a word (letters, digits, _ or -), got {name!r}")
    lay = data.get("layout")
    if not isinstance(lay, dict) or "name" not in lay:
        _fail(where, "layout.name", "missing (one of " + ", ".join(LAYOUTS) + ")")
    if lay["name"] not in LAYOUTS:
        _fail(where, "layout.name", f"unknown layout {lay['name']!r}; known: {', '.join(LAYOUTS)}")
    allowed = LAYOUT_PARAMS[lay["name"]]
    _check_keys(where, "layout", lay, set(allowed) | {"name"})
    params = {k: _number(where, f"layout.{k}", v, *allowed[k]) for k, v in lay.items() if k != "name"}
    layout = LAYOUTS[lay["name"]](**params)
    win = data.get("window", {})
    _check_keys(where, "window", win, _WINDOW_KEYS)
    length = _number(where, "window.length", win.get("length", 8.0), 0.5, 600.0)
    rate = check_rate(win.get("rate", 5.0), f"{where}: window.rate")
    rob = data.get("robot")
    if rob is None:
        _fail(where, "robot", "missing")
    _check_keys(where, "robot", rob, _ROBOT_KEYS)
    for req in ("start", "goal"):
        if req not in rob:
            _fail(where, f"robot.{req}", "missing")
    r_start = _region(where, "robot.start", rob["start"], goal=False)
    r_goal = _region(where, "robot.goal", rob["goal"], goal=True)
    if r_start.kind == "robot_relative" or r_goal.kind == "robot_relative":
        _fail(where, "robot.start", "the robot cannot be placed relative to itself")
    r_via = _via(where, "robot.via", rob.get("via", []))
    robot = RobotSpec(
        start=r_start, goal=r_goal, via=r_via,
        speed=_range(where, "robot.speed", rob.get("speed", [0.8, 1.0]), 0.05, 2.5),
        clearance=_range(where, "robot.clearance", rob.get("clearance", [0.5, 0.5]), 0.0, 3.0),
        hesitation=_range(where, "robot.hesitation", rob.get("hesitation", [0.0, 0.0]), 0.0, 1.0),
        jerkiness=_range(where, "robot.jerkiness", rob.get("jerkiness", [0.0, 0.0]), 0.0, 1.0),
    )
    rs = r_start.centre()
    if rs is None:
        rs = np.array(r_start.center)
    rg = np.array(r_via[0]) if r_via else r_goal.centre(start_centre=rs)
    if rg is None:
        rg = 2 * np.array(r_goal.center) - rs
    d = rg - rs
    if np.linalg.norm(d) < 1e-6:
        _fail(where, "robot.goal", "the robot's goal coincides with its start")
    r_dir = d / np.linalg.norm(d)
    for part, reg in (("start", r_start), ("goal", r_goal)):
        pts = reg.corners()
        if len(pts) and not layout.inside(pts).all():
            _fail(where, f"robot.{part}", f"region reaches outside the {layout.name!r} layout's free space")
    peds = data.get("pedestrians")
    if not isinstance(peds, list) or not peds:
        _fail(where, "pedestrians", "expected at least one [[pedestrians]] group")
    groups = tuple(_parse_group(where, i, g, layout, rs, r_dir) for i, g in enumerate(peds))
    groups = _check_context(where, groups)
    if sum(g.count[1] for g in groups) < 1:
        _fail(where, "pedestrians", "the groups' counts allow no pedestrian at all")
    desc = data.get("description", "")
    ref = data.get("reference", "")
    if not isinstance(desc, str) or not isinstance(ref, str):
        _fail(where, "description", "expected a string")
    weight = _number(where, "weight", data.get("weight", 1.0), 0.0, 1e6)
    styles = data.get("robot_styles")
    if styles is not None and (not isinstance(styles, list) or not all(isinstance(x, str) for x in styles)):
        _fail(where, "robot_styles", f"expected a list of robot style profile names, got {styles!r}")
    return Family(name=name, description=desc, layout=layout, robot=robot, groups=groups,
                  window=length, rate=rate, reference=ref, path=where, weight=weight,
                  robot_styles=None if styles is None else tuple(styles))


def check_rate(rate, where: str) -> float:
    """A recording rate must be positive and divide the physics rate (20 Hz)."""
    if isinstance(rate, bool) or not isinstance(rate, int | float) or not rate > 0:
        raise UserError(f"{where}: expected a positive rate in Hz, got {rate!r}")
    k = PHYSICS_RATE / rate
    if abs(k - round(k)) > 1e-9 or round(k) < 1:
        raise UserError(f"{where}: {rate} Hz does not divide the {PHYSICS_RATE:g} Hz physics rate "
                        "(use e.g. 20, 10, 5, 4, 2.5, 2 or 1)")
    return float(rate)


def load_family(path: str | Path) -> Family:
    """Read and validate one family file; errors name the file and key."""
    path = Path(path)
    return parse_family(read_toml(path), str(path), default_name=path.stem)


def read_toml(path: str | Path) -> dict:
    """A TOML file as a dict; every way it can fail is one :class:`UserError` naming the file."""
    path = Path(path)
    try:
        raw = path.read_bytes()
    except FileNotFoundError:
        raise UserError(f"{path}: no such scenario file") from None
    except IsADirectoryError:
        raise UserError(f"{path}: is a folder, not a scenario file") from None
    except OSError as e:
        raise UserError(f"{path}: cannot read ({e.strerror or e})") from None
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as e:
        line = raw[: e.start].count(b"\n") + 1
        raise UserError(f"{path}: not UTF-8 text (byte 0x{raw[e.start]:02x} on line {line}); "
                        "TOML files are UTF-8") from None
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise UserError(f"{path}: not valid TOML ({e})") from None
    except RecursionError:
        # tomllib parses nested arrays and inline tables recursively
        raise UserError(f"{path}: not valid TOML (arrays or tables nested too deeply)") from None


def load_catalogue(paths=None) -> dict[str, Family]:
    """Families by name, in file-name order.

    ``paths``: ``None`` (the built-in catalogue), or files and folders (every ``*.toml`` in a
    folder). Two families with the same name are an error.
    """
    if paths is None:
        paths = [FAMILIES_DIR]
    if isinstance(paths, str | Path):
        paths = [paths]
    files: list[Path] = []
    for p in map(Path, paths):
        if p.is_dir():
            files += sorted(p.glob("*.toml"))
        elif p.exists():
            files.append(p)
        else:
            raise UserError(f"{p}: no such scenario file or folder")
    out: dict[str, Family] = {}
    for f in files:
        fam = load_family(f)
        if fam.name in out:
            raise UserError(f"{f}: name: family {fam.name!r} is already defined in {out[fam.name].path}")
        out[fam.name] = fam
    if not out:
        raise UserError(f"no scenario families found in {', '.join(map(str, paths))}")
    return out


def focus_weights(families: list[Family], label_mix: dict[str, float]) -> dict[str, float]:
    """Probabilities of drawing each focus intent so that windows carry pedestrians in the
    proportions of ``label_mix``, counting everyone: focus groups *and* the others (background
    crowds, the second group of a two-group family), which take their own mixtures.

    A window focused on ``m`` picks uniformly among the families that can express it; its
    expected per-mode counts (:meth:`Family.expected_counts`) form column ``m`` of ``A``, and
    the weights solve ``A p = label_mix`` by non-negative least squares (normalised). Intents
    no family can focus on get 0. Counts are assigned modes: a mode that never engages is
    stored as not_consider, so measured not_consider counts run a little higher.
    """
    from scipy.optimize import nnls

    names = [m for m in ACTIONS if any(g.focus and g.modes.get(m, 0) > 0 for f in families for g in f.groups)]
    if not names:
        return {m: 0.0 for m in ACTIONS}
    cols = []
    for m in names:
        ks = [f for f in families if any(g.focus and g.modes.get(m, 0) > 0 for g in f.groups)]
        w = np.array([f.weight for f in ks], float)
        rows = [f.expected_counts(m, label_mix) for f in ks]
        if np.all(w == w[0]) or w.sum() <= 0:  # as the family draw: uniform
            cols.append(np.mean(rows, axis=0))
        else:
            cols.append(np.average(rows, axis=0, weights=w))
    a = np.stack(cols, 1)
    t = np.array([max(float(label_mix.get(m, 0.0)), 0.0) for m in ACTIONS])
    p, _ = nnls(a, t / max(t.sum(), 1e-12))
    p = np.where(np.array([label_mix.get(m, 0.0) > 0 for m in names]), p, 0.0)
    if p.sum() <= 0:
        p = np.array([float(label_mix.get(m, 0.0) > 0) for m in names])
    p = p / p.sum()
    out = dict.fromkeys(ACTIONS, 0.0)
    out.update({m: float(w) for m, w in zip(names, p, strict=True)})
    return out


def select(catalogue: dict[str, Family], names: str | list[str] | None) -> list[Family]:
    """Pick families by name (comma-separated string or list); ``None`` = all, in catalogue order."""
    if names is None or names == "" or names == "all":
        return list(catalogue.values())
    given = names
    if isinstance(names, str):
        names = [n.strip() for n in names.split(",") if n.strip()]
    else:
        names = [str(n).strip() for n in names if str(n).strip()]
    if not names:
        raise UserError(f"--scenarios: no family named in {given!r}; known: {', '.join(catalogue)}")
    missing = [n for n in names if n not in catalogue]
    if missing:
        raise UserError(f"--scenarios: unknown family {missing[0]!r}; known: {', '.join(catalogue)}")
    return [catalogue[n] for n in names]
