"""Cut an observation table into windows: the one windowing path of every importer.

:func:`cut_windows` takes an :class:`~stars.datasets.table.Observations` table (CSV,
NavWareSet and ETH/UCY all parse into one) and a :class:`WindowSpec`:

1. **resampling** (:mod:`stars.datasets.grid`): each recording on its grid ``t0 + k / rate``;
   positions linear and headings shortest-arc between the two observations around a grid time,
   never across a gap longer than the gap tolerance; headings from motion where none was
   recorded; row labels carried as a step function (the label at or before the grid time);
2. **window starts**: windows of ``T = round(duration * rate)`` steps every
   ``round(stride * rate)`` steps inside the grid; with ``align_end`` one more window ends at
   the grid's last step when the strided ones stop short of it; with ``pad`` a recording
   shorter than a window gives one window at its start, padded with invalid steps;
3. **nodes**: the agents seen in the window (all the recording's agents with
   ``keep_absent``). With an ego (``ego``: an agent id, seen in the window; or ``ego_policy``:
   ``each`` agent seen at every step in turn, the ``central`` one, closest on average to the
   centroid of everyone seen, or a ``random`` one, ``SeedSequence([seed, recording, start])``),
   the ego is node 0 (robot-typed with ``ego_as_robot``), agents never seen together with it
   are dropped, the others follow nearest first (mean distance over co-valid steps, ties in
   agent order) and ``k`` keeps the ``k`` nearest. Without an ego, robot-type agents come
   first, then the others in agent order (numeric when every id is an integer);
4. a window is kept when two of its nodes are seen at a common step; ``max_windows`` keeps a
   seeded uniform subset (``default_rng(seed)``), in order.

A node label of a window is the most frequent label of that agent over its valid steps in the
window (ties: the lower class), a graph label the most frequent over all nodes and valid
steps; a pair label from ``pair_groups`` is 1 for two nodes of one group, 0 otherwise, -1 on
the diagonal and for agents not annotated.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np

from stars.datasets.grid import MAX_GRID_STEPS, Grid, max_gap_of, to_grid
from stars.datasets.table import NOT_ANNOTATED, Observations, recording_rows
from stars.errors import UserError
from stars.record import Scenario

EGO_POLICIES = ("each", "central", "random")


@dataclass
class WindowSpec:
    """How to cut an observation table into windows."""

    duration: float
    """Window duration in seconds (``T = round(duration * rate)`` steps)."""
    rate: float
    """Output sampling rate in Hz."""
    stride: float
    """Seconds between window starts (rounded to whole steps)."""
    max_gap: float | None = None
    """Longest time (s) between two observations that is interpolated across; ``None``: the
    recording's own, else 1.5 times its median observation interval."""
    min_speed: float = 0.15
    """Speed (m/s) below which an agent without a recorded heading counts as standing."""
    ego: str | None = None
    """Agent id of the ego agent (node 0 of every window); ``None`` for none."""
    ego_policy: str | None = None
    """Choose the ego per window among the agents seen at every step: ``each``, ``central``
    or ``random`` (instead of a fixed ``ego``)."""
    k: int | None = None
    """Keep only the ``k`` agents nearest the ego (besides the ego); ``None`` keeps all."""
    ego_as_robot: bool = False
    """Give the ego agent the robot type (e.g. a pedestrian standing in for a robot)."""
    align_end: bool = False
    """Add a window aligned to the end of the grid when the strided ones stop short of it."""
    pad: bool = False
    """A recording shorter than a window gives one window, padded with invalid steps."""
    keep_absent: bool = False
    """Keep every agent of the recording in every window, even unseen in it."""
    max_windows: int | None = None
    """Keep at most this many windows (a seeded uniform subset, in order); ``None``: all."""
    seed: int = 0
    """Seed of the ``random`` ego policy and of the ``max_windows`` subset."""
    max_grid_steps: int = MAX_GRID_STEPS
    """Budget of agent-steps one recording may resample to; more is refused."""

    def __post_init__(self):
        for name in ("duration", "rate", "stride"):
            v = float(getattr(self, name))
            if not np.isfinite(v) or v <= 0:
                raise UserError(f"window {name}: must be a positive number, got {getattr(self, name)}")
        if self.max_gap is not None and not self.max_gap > 0:
            raise UserError(f"max gap: must be positive seconds, got {self.max_gap}")
        if self.k is not None and int(self.k) < 1:
            raise UserError(f"k: must be at least 1, got {self.k}")
        if self.ego_policy is not None and self.ego_policy not in EGO_POLICIES:
            raise UserError(f"ego policy: expected one of {list(EGO_POLICIES)}, got {self.ego_policy!r}")
        if self.ego is not None and self.ego_policy is not None:
            raise UserError("ego: give an agent id or an ego policy, not both")
        if self.k is not None and self.ego is None and self.ego_policy is None:
            raise UserError("k: keeping the nearest agents needs an ego agent (--ego ID)")
        if self.max_windows is not None and int(self.max_windows) < 1:
            raise UserError(f"max windows: must be at least 1, got {self.max_windows}")
        if int(self.seed) < 0:
            raise UserError(f"seed: must be a non-negative integer, got {self.seed}")

    @property
    def num_steps(self) -> int:
        t = int(round(self.duration * self.rate))
        if t < 2:
            raise UserError(f"window: {self.duration} s at {self.rate} Hz is fewer than 2 steps")
        return t

    @property
    def stride_steps(self) -> int:
        return max(1, int(round(self.stride * self.rate)))


@dataclass
class Window:
    """One cut window: its record (``meta`` empty, not yet validated) and where it came from."""

    scenario: Scenario
    recording: int
    """Index of its recording in the table."""
    start: int
    """First step on the recording's grid."""
    grid_steps: int
    """Steps of the recording's grid."""
    agents: list[str]
    """Agent ids of the nodes, in node order."""


def _mode(codes: np.ndarray, num_classes: int) -> np.ndarray:
    """Most frequent code >= 0 along the last axis of ``codes [..., T]`` (-1 where none)."""
    lead = codes.shape[:-1]
    flat = codes.reshape(-1, codes.shape[-1])
    k = max(num_classes, 1)
    code = flat + k * np.arange(flat.shape[0])[:, None]
    counts = np.bincount(code[flat >= 0], minlength=flat.shape[0] * k).reshape(flat.shape[0], k)
    out = np.where(counts.max(axis=1) > 0, counts.argmax(axis=1), -1)
    return out.reshape(lead)


@dataclass
class _Dense:
    """The grid entries of one window as dense arrays over its candidate agents."""

    sel: np.ndarray
    """``[n]`` agent ranks."""
    xyh: np.ndarray
    """``[n, T, 3]``."""
    valid: np.ndarray
    row: np.ndarray
    """``[n, T]`` table row carried at each valid step (-1 elsewhere)."""


def _dense(g: Grid, start: int, t: int, keep_absent: bool, budget: int = MAX_GRID_STEPS,
           where: str = "") -> _Dense:
    if keep_absent:
        sel = np.arange(g.rec.ids.size)
    else:
        sel = np.flatnonzero((g.first < start + t) & (g.last >= start))
    base = sel * (g.num_steps + 1)
    lo = np.searchsorted(g.key, base + start)
    cnt = np.searchsorted(g.key, base + min(start + t, g.num_steps)) - lo
    if not keep_absent:
        sel, lo, cnt = sel[cnt > 0], lo[cnt > 0], cnt[cnt > 0]
    n = sel.size
    if n * t > budget:  # a padded window is T steps long whatever the recording's length
        raise UserError(f"{where}a window of {t} steps with {n} agents would need {n * t:.3g} agent-steps, over "
                        f"the budget of {budget:.3g}; use a shorter --window or a lower --rate")
    idx = np.repeat(lo - np.cumsum(cnt) + cnt, cnt) + np.arange(int(cnt.sum()))
    r, c = np.repeat(np.arange(n), cnt), g.step[idx] - start
    xyh = np.zeros((n, t, 3))
    valid = np.zeros((n, t), bool)
    row = np.full((n, t), -1, np.int64)
    xyh[r, c], valid[r, c], row[r, c] = g.xyh[idx], True, g.row[idx]
    return _Dense(sel, xyh, valid, row)


def _stored_xy(d: _Dense) -> np.ndarray:
    """Positions as the store will hold them (float32): distances that order nodes and pick
    egos are computed on these, so they can be recomputed from a store."""
    return d.xyh[..., :2].astype(np.float32).astype(np.float64)


def _starts(g: Grid, spec: WindowSpec) -> np.ndarray:
    """Window starts that hold a valid step (the others could never be kept)."""
    k_len, t, s = g.num_steps, spec.num_steps, spec.stride_steps
    steps = np.unique(g.step)
    if steps.size == 0:
        return np.zeros(0, np.int64)
    out = []
    if k_len >= t:
        m_max = (k_len - t) // s
        m_lo = np.maximum(-((t - 1 - steps) // s), 0)       # ceil((k - t + 1) / s)
        m_hi = np.minimum(steps // s, m_max)
        ok = m_lo <= m_hi
        m_lo, m_hi = m_lo[ok], m_hi[ok]
        cnt = m_hi - m_lo + 1
        m = np.repeat(m_lo, cnt) + (np.arange(int(cnt.sum())) - np.repeat(np.cumsum(cnt) - cnt, cnt))
        out.append(np.unique(m) * s)
        if spec.align_end and k_len > t and m_max * s + t < k_len and steps[-1] >= k_len - t:
            out.append(np.array([k_len - t]))
    elif spec.pad:
        out.append(np.zeros(1, np.int64))
    return np.unique(np.concatenate(out)) if out else np.zeros(0, np.int64)


def _mean_distance(xy: np.ndarray, valid: np.ndarray, e: int) -> np.ndarray:
    """``[n]`` mean distance to node ``e`` over the steps both are seen (inf if never)."""
    co = valid & valid[e]
    d = np.where(co, np.hypot(*(xy - xy[e]).transpose(2, 0, 1)), 0.0)
    n_co = co.sum(axis=1)
    return np.where(n_co > 0, d.sum(axis=1) / np.maximum(n_co, 1), np.inf)


def _egos(d: _Dense, xy: np.ndarray, spec: WindowSpec, ego_rank: int | None, key: tuple[int, int]) -> list:
    """Positions (in ``d.sel``) of the window's ego(s); ``[None]`` without an ego."""
    if spec.ego is not None:
        hit = np.flatnonzero(d.sel == ego_rank) if ego_rank is not None else []
        return [int(hit[0])] if len(hit) else []
    if spec.ego_policy is None:
        return [None]
    cand = np.flatnonzero(d.valid.all(axis=1))
    if cand.size == 0 or spec.ego_policy == "each":
        return [int(c) for c in cand]
    if spec.ego_policy == "random":
        rng = np.random.default_rng(np.random.SeedSequence([int(spec.seed), *key]))
        return [int(cand[int(rng.integers(cand.size))])]
    w = d.valid[..., None].astype(np.float64)
    centroid = (xy * w).sum(axis=0) / np.maximum(w.sum(axis=0), 1.0)
    both = d.valid[cand] & d.valid.any(axis=0)
    dist = np.where(both, np.hypot(*(xy[cand] - centroid).transpose(2, 0, 1)), 0.0)
    n = both.sum(axis=1)
    mean = np.where(n > 0, dist.sum(axis=1) / np.maximum(n, 1), np.inf)
    return [int(cand[int(np.argmin(mean))])]


def _nodes(d: _Dense, xy: np.ndarray, e: int | None, spec: WindowSpec, agent_tau: np.ndarray,
           robot: int) -> np.ndarray | None:
    """Node order (positions in ``d.sel``), or ``None`` when the window is not kept."""
    if e is None:
        pick = np.argsort(agent_tau[d.sel] != robot, kind="stable")
    else:
        mean = _mean_distance(xy, d.valid, e)
        mean[e] = np.inf
        others = np.flatnonzero(np.isfinite(mean))
        others = others[np.argsort(mean[others], kind="stable")]
        if spec.k is not None:
            others = others[: int(spec.k)]
        pick = np.concatenate([[e], others]).astype(np.int64)
    return pick if (d.valid[pick].sum(axis=0) >= 2).any() else None


class _Cutter:
    """Windows of one table under one spec (shared state of :func:`cut_windows`)."""

    def __init__(self, table: Observations, spec: WindowSpec):
        self.table, self.spec = table, spec
        self.t = spec.num_steps
        self.recs = recording_rows(table)
        self.classes = {k: int(v.max()) + 1 if v.size else 0
                        for k, v in {**table.node_labels, **table.graph_labels}.items()}

    def grid(self, r: int) -> Grid:
        rec, spec = self.recs[r], self.spec
        gap = max_gap_of(self.table, rec, spec.max_gap, spec.rate)
        return to_grid(self.table, rec, spec.rate, gap, spec.min_speed, spec.max_grid_steps)

    def ego_rank(self, g: Grid) -> int | None:
        if self.spec.ego is None:
            return None
        hit = np.flatnonzero(g.rec.ids == str(self.spec.ego))
        return int(hit[0]) if hit.size else None

    def keys(self, r: int, g: Grid) -> Iterator[tuple[int, int | None, _Dense, np.ndarray, np.ndarray]]:
        """``(start, ego position, dense, xy, node order)`` of every kept window of a recording."""
        ego_rank = self.ego_rank(g)
        if self.spec.ego is not None and ego_rank is None:
            return
        robot = self.table.robot_code
        src = self.table.recordings[r]
        where = f"{src.source}: group {src.group!r}: "
        for start in _starts(g, self.spec):
            d = _dense(g, int(start), self.t, self.spec.keep_absent, self.spec.max_grid_steps, where)
            xy = _stored_xy(d)
            for e in _egos(d, xy, self.spec, ego_rank, (r, int(start))):
                pick = _nodes(d, xy, e, self.spec, g.rec.agent_tau, robot)
                if pick is not None:
                    yield int(start), e, d, xy, pick

    def window(self, r: int, g: Grid, start: int, d: _Dense, pick: np.ndarray, has_ego: bool) -> Window:
        table, spec = self.table, self.spec
        sel, valid, row = d.sel[pick], d.valid[pick], d.row[pick]
        tau = g.rec.agent_tau[sel].copy()
        if has_ego and spec.ego_as_robot:
            tau[0] = table.robot_code
        safe = np.maximum(row, 0)
        node = {k: _mode(np.where(valid, v[safe], -1), self.classes[k]) for k, v in table.node_labels.items()}
        graph = {k: int(_mode(np.where(valid, v[safe], -1).reshape(1, -1), self.classes[k])[0])
                 for k, v in table.graph_labels.items()}
        first = safe[np.arange(sel.size), np.argmax(valid, axis=1)]
        pair = {}
        for k, v in table.pair_groups.items():
            gid = np.where(valid.any(axis=1), v[first], NOT_ANNOTATED)
            same = ((gid[:, None] == gid[None, :]) & (gid[:, None] >= 0)).astype(np.int64)
            known = (gid[:, None] != NOT_ANNOTATED) & (gid[None, :] != NOT_ANNOTATED)
            same = np.where(known, same, -1)
            np.fill_diagonal(same, -1)
            pair[k] = same
        sc = Scenario(tau=tau, tracks=d.xyh[pick], valid=valid, node_labels=node, graph_labels=graph,
                      pair_labels=pair, group=table.recordings[r].group, rate=float(spec.rate),
                      t0=g.t0 + start / spec.rate)
        return Window(sc, recording=r, start=start, grid_steps=g.num_steps, agents=[str(i) for i in g.rec.ids[sel]])


def cut_windows(table: Observations, spec: WindowSpec, stats: dict | None = None) -> Iterator[Window]:
    """The windows of ``table`` under ``spec``, recording by recording (module docstring).

    ``stats`` (optional) receives ``candidates``: windows before the ``max_windows`` subset.
    """
    cut = _Cutter(table, spec)
    if spec.max_windows is None:
        n = 0
        for r in range(len(cut.recs)):
            g = cut.grid(r)
            for start, e, d, _, pick in cut.keys(r, g):
                n += 1
                yield cut.window(r, g, start, d, pick, e is not None)
        if stats is not None:
            stats["candidates"] = n
        return
    grids = [cut.grid(r) for r in range(len(cut.recs))]
    keys = [(r, start, None if e is None else int(d.sel[e]))
            for r, g in enumerate(grids) for start, e, d, _, _ in cut.keys(r, g)]
    if stats is not None:
        stats["candidates"] = len(keys)
    if len(keys) > spec.max_windows:
        keep = np.sort(np.random.default_rng(spec.seed).choice(len(keys), size=spec.max_windows, replace=False))
        keys = [keys[i] for i in keep]
    for r, start, ego in keys:
        g = grids[r]
        d = _dense(g, start, cut.t, spec.keep_absent)
        xy = _stored_xy(d)
        e = None if ego is None else int(np.flatnonzero(d.sel == ego)[0])
        pick = _nodes(d, xy, e, spec, g.rec.agent_tau, table.robot_code)
        yield cut.window(r, g, start, d, pick, e is not None)
