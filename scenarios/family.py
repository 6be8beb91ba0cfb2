"""A scenario family (after validation) and its episode sampler.

:class:`Family` holds one validated family file (``scenarios.schema.parse_family`` builds it)
and ``Family.sample(rng)`` draws one :class:`scenarios.spec.EpisodeSpec` from it: positions,
goals, speeds, modes, the robot's style and, for a context family, the leaders, links, pauses
and pedestrian yield targets (``Family._context``). Nothing here imports the simulator.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from scenarios.layouts import Layout
from scenarios.spec import (
    LINK_CODE,
    PED_MASS,
    PED_MAX_ACCEL,
    PED_RADIUS,
    ROBOT_MASS,
    ROBOT_MAX_ACCEL,
    ROBOT_RADIUS,
    EpisodeSpec,
    GroupSpec,
    RobotSpec,
)
from stars.vocab import ACTIONS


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
        forces the total count (spread over the groups in proportion to their largest counts;
        the share of a ``near`` group beyond its partners walks in the next group that starts on
        its own), for fixed-size environments.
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
                if num_pedestrians is not None:
                    short = counts[gi] - len(partners)
                    counts[gi] = min(counts[gi], len(partners))
                    # a forced total holds: who finds no partner walks in the next group
                    # that starts on its own (none left: the episode comes out short)
                    later = next((k for k in range(gi + 1, len(self.groups))
                                  if self.groups[k].start.kind != "near"), None)
                    if short > 0 and later is not None:
                        counts[later] += short
                else:
                    counts[gi] = len(partners) if there[gi] else 0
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
