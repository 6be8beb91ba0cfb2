"""The observation table: what every source (CSV, NavWareSet, ETH/UCY) parses into.

One row per agent and time, as column arrays, plus the list of *recordings*. A recording is
the set of rows put on one time grid (a CSV group, a NavWareSet track file, an ETH/UCY
file); its ``group`` is the unit of splitting (several recordings may share one, e.g. the
track files of one NavWareSet scene). :func:`stars.datasets.windows.cut_windows` turns a
table into windows; readers only fill the table.

Columns (``[R]`` each): ``recording`` (index into ``recordings``), ``agent`` (id, unique
within a recording), ``time`` (s), ``x``, ``y`` (m, one world frame per recording),
``heading`` (rad; NaN: from motion, for the whole agent), ``tau`` (type code, constant per
agent), ``line`` (the row's line in its source file, 0 when unknown; errors name it), and
per label name ``node_labels`` / ``graph_labels`` (class codes, -1 none) and ``pair_groups``
(a pair label from group membership: ``>= 0`` a group, ``-1`` alone, ``-2`` not annotated).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from stars.errors import UserError

EPS_T = 1e-6
"""Seconds: two observations of one agent closer than this are a duplicate (an error)."""

EPS_GRID = 1e-9
"""Seconds: an observation this close to a grid time is on it (times computed from frame ids
or nanoseconds carry float error; 1 ns is below any recording's resolution)."""

NOT_ANNOTATED = -2
"""``pair_groups`` code of an agent whose group membership is unknown (pair label -1)."""


@dataclass
class Recording:
    """One recording: the rows put on one time grid."""

    group: str
    """The unit of splitting (scene, participant) given to its windows."""
    source: str
    """Where its rows come from, for messages (a file, ``file: group 'g'``)."""
    max_gap: float | None = None
    """Longest time (s) interpolated across in this recording; ``None``: the window spec's."""
    declared: dict[str, int] = field(default_factory=dict)
    """Agents (id -> type code) the recording holds even if never observed (empty node slots
    under ``keep_absent``)."""


@dataclass
class Observations:
    """Observation rows of one or more recordings (see the module docstring)."""

    recordings: list[Recording]
    """The recordings the ``recording`` column indexes."""
    recording: np.ndarray
    """``[R]`` int64 recording of every row."""
    agent: np.ndarray
    """``[R]`` str agent id."""
    time: np.ndarray
    """``[R]`` float64 seconds."""
    x: np.ndarray
    """``[R]`` float64 metres."""
    y: np.ndarray
    """``[R]`` float64 metres."""
    tau: np.ndarray
    """``[R]`` int64 agent-type code."""
    heading: np.ndarray | None = None
    """``[R]`` float64 radians, NaN where from motion (``None``: all from motion)."""
    line: np.ndarray | None = None
    """``[R]`` int64 line in the source file (``None``: unknown)."""
    node_labels: dict[str, np.ndarray] = field(default_factory=dict)
    """``{name: [R] int64}`` node-label codes (-1 none), carried as a step function."""
    graph_labels: dict[str, np.ndarray] = field(default_factory=dict)
    """``{name: [R] int64}`` graph-label codes (-1 none)."""
    pair_groups: dict[str, np.ndarray] = field(default_factory=dict)
    """``{name: [R] int64}`` group membership giving a pair label (see the module docstring)."""
    robot_code: int = 0
    """The ``tau`` code of the robot type (robots come first in a window without an ego)."""

    def __post_init__(self):
        self.recording = np.asarray(self.recording, np.int64)
        r = self.recording.shape[0]
        self.agent = np.asarray(self.agent).astype(str)
        self.time = np.asarray(self.time, np.float64)
        self.x = np.asarray(self.x, np.float64)
        self.y = np.asarray(self.y, np.float64)
        self.tau = np.asarray(self.tau, np.int64)
        self.heading = np.full(r, np.nan) if self.heading is None else np.asarray(self.heading, np.float64)
        self.line = np.zeros(r, np.int64) if self.line is None else np.asarray(self.line, np.int64)
        for d in (self.node_labels, self.graph_labels, self.pair_groups):
            for k in d:
                d[k] = np.asarray(d[k], np.int64)
        cols = [self.agent, self.time, self.x, self.y, self.tau, self.heading, self.line,
                *self.node_labels.values(), *self.graph_labels.values(), *self.pair_groups.values()]
        if any(c.shape != (r,) for c in cols):
            raise ValueError("Observations: every column needs one entry per row")
        if r and not (0 <= self.recording.min() and self.recording.max() < len(self.recordings)):
            raise ValueError("Observations: recording index out of range")

    def __len__(self) -> int:
        return int(self.recording.shape[0])

    def where(self, row: int) -> str:
        """``source: line L`` (or ``source: group 'g'``) of a row, for messages."""
        rec = self.recordings[int(self.recording[row])]
        ln = int(self.line[row])
        return f"{rec.source}: line {ln}" if ln > 0 else f"{rec.source}: group {rec.group!r}"

    def select(self, rows: np.ndarray) -> Observations:
        """The table restricted to ``rows`` (same recordings)."""
        return Observations(
            recordings=self.recordings, recording=self.recording[rows], agent=self.agent[rows],
            time=self.time[rows], x=self.x[rows], y=self.y[rows], tau=self.tau[rows],
            heading=self.heading[rows], line=self.line[rows],
            node_labels={k: v[rows] for k, v in self.node_labels.items()},
            graph_labels={k: v[rows] for k, v in self.graph_labels.items()},
            pair_groups={k: v[rows] for k, v in self.pair_groups.items()}, robot_code=self.robot_code)

    def replace(self, **columns) -> Observations:
        """A copy with some columns replaced (e.g. positions moved to another frame)."""
        kw = {k: getattr(self, k) for k in ("recordings", "recording", "agent", "time", "x", "y", "tau",
                                            "heading", "line", "node_labels", "graph_labels", "pair_groups",
                                            "robot_code")}
        kw.update(columns)
        return Observations(**kw)


def agent_order(ids: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Distinct agent ids (numeric order when all are integers, else string order) and each
    row's rank among them."""
    sid = np.asarray(ids).astype(str)
    uniq, inv = np.unique(sid, return_inverse=True)
    try:
        as_int = np.array([int(u) for u in uniq])
    except ValueError:
        return uniq, inv
    order = np.argsort(as_int, kind="stable")
    rank = np.empty_like(order)
    rank[order] = np.arange(order.size)
    return uniq[order], rank[inv]


@dataclass
class RecordingRows:
    """The rows of one recording sorted by (agent, time), with its agents."""

    index: int
    """Recording index in the table."""
    rows: np.ndarray
    """``[R_r]`` table rows, sorted by agent rank then time."""
    ids: np.ndarray
    """``[A]`` distinct agent ids in agent order."""
    rank: np.ndarray
    """``[R_r]`` agent rank of every row (sorted, so each agent's rows are contiguous)."""
    agent_tau: np.ndarray
    """``[A]`` type code of every agent."""


def recording_rows(table: Observations) -> list[RecordingRows]:
    """Every recording's rows (sorted by agent, time), checked: finite values, one type per
    agent, no two observations of an agent at one instant (errors name the source line)."""
    bad = np.flatnonzero(~(np.isfinite(table.time) & np.isfinite(table.x) & np.isfinite(table.y)))
    if bad.size:
        raise UserError(f"{table.where(bad[0])}: non-finite time or coordinates")
    bad = np.flatnonzero(np.isinf(table.heading))
    if bad.size:
        raise UserError(f"{table.where(bad[0])}: heading is not a finite number")
    by_rec = np.argsort(table.recording, kind="stable")
    bounds = np.searchsorted(table.recording[by_rec], np.arange(len(table.recordings) + 1))
    out = []
    for i in range(len(table.recordings)):
        rows = by_rec[bounds[i]:bounds[i + 1]]
        declared = table.recordings[i].declared
        ids, rank = agent_order(np.concatenate([table.agent[rows], np.asarray(list(declared), dtype=str)]))
        rank, decl_rank = rank[:rows.size], rank[rows.size:]
        order = np.lexsort((table.time[rows], rank))
        rows, rank = rows[order], rank[order]
        t = table.time[rows]
        same = rank[1:] == rank[:-1]
        dup = np.flatnonzero(same & (np.abs(t[1:] - t[:-1]) <= EPS_T))
        if dup.size:
            a, b = rows[dup[0]], rows[dup[0] + 1]
            a, b = (a, b) if table.line[a] <= table.line[b] else (b, a)
            also = f" (also line {table.line[a]})" if table.line[a] > 0 else ""
            raise UserError(f"{table.where(b)}: agent {str(table.agent[b])!r} has two observations at time "
                            f"{table.time[b]:g}{also}")
        agent_tau = np.zeros(ids.size, np.int64)
        agent_tau[decl_rank] = np.asarray(list(declared.values()), np.int64)
        agent_tau[rank[::-1]] = table.tau[rows][::-1]  # an agent's first row decides
        mixed = np.flatnonzero(table.tau[rows] != agent_tau[rank])
        if mixed.size:
            r = rows[mixed[0]]
            raise UserError(f"{table.where(r)}: agent {str(table.agent[r])!r} changes type between observations")
        out.append(RecordingRows(index=i, rows=rows, ids=ids, rank=rank, agent_tau=agent_tau))
    return out
