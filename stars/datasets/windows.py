"""Cut long per-agent tracks of one group (scene, recording) into fixed-duration windows.

Shared by every importer (CSV, NavWareSet, ETH/UCY). Input is a table of observations, one
row per agent and time, at any (possibly irregular) times. Each group is put once on a
regular grid ``t_min + k / rate`` (``t_min`` = the group's first time):

- positions are linear between the two observations around a grid time, headings follow
  the shortest arc; a grid time is valid only if it falls on an observation or between two
  observations of the same agent at most ``max_gap`` seconds apart (never across a gap);
- agents recorded without heading get headings from motion on that grid
  (:func:`stars.graph.headings_from_motion`, threshold ``min_speed / rate`` metres per step,
  so a standing person keeps the last heading);
- row labels (node or graph) are carried as a step function (the label of the observation
  at or before the grid time).

Windows of ``T = round(duration * rate)`` steps start every ``round(stride * rate)`` steps
(the stride is rounded to whole steps) and lie fully inside the group's grid. A window
holds the agents valid at one step at least and is kept when two agents are observed at a
common step. With an ego agent, windows are kept only where the ego is observed, the ego is
node 0 (optionally typed as the robot), the agents never observed together with it are
dropped, and the others follow nearest first (mean distance over co-valid steps); ``k``
keeps only the ``k`` nearest. Without an ego, robot-type agents come first, then the others in
agent-id order.

A node label of a window is the most frequent label of that agent over its valid steps in
the window (ties: the lower class index); a graph label is the most frequent over all agents
and valid steps.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np

from stars.errors import UserError
from stars.record import DatasetInfo, Scenario

_EPS_T = 1e-6  # seconds: two times closer than this are the same instant


@dataclass
class WindowSpec:
    """How to cut a group's tracks into windows."""

    duration: float
    """Window duration in seconds (``T = round(duration * rate)`` steps)."""
    rate: float
    """Output sampling rate in Hz."""
    stride: float
    """Seconds between window starts (rounded to whole steps)."""
    max_gap: float | None = None
    """Longest time (s) between two observations that is interpolated across; ``None``: 1.5
    times the group's median observation interval."""
    min_speed: float = 0.15
    """Speed (m/s) below which an agent without a recorded heading counts as standing."""
    ego: str | None = None
    """Agent id of the ego agent (node 0 of every window); ``None`` for none."""
    k: int | None = None
    """Keep only the ``k`` agents nearest the ego (besides the ego); ``None`` keeps all."""
    ego_as_robot: bool = False
    """Give the ego agent the robot type (e.g. a pedestrian standing in for a robot)."""

    def __post_init__(self):
        for name in ("duration", "rate", "stride"):
            v = float(getattr(self, name))
            if not np.isfinite(v) or v <= 0:
                raise UserError(f"window {name}: must be a positive number, got {getattr(self, name)}")
        if self.max_gap is not None and not self.max_gap > 0:
            raise UserError(f"max gap: must be positive seconds, got {self.max_gap}")
        if self.k is not None and int(self.k) < 1:
            raise UserError(f"k: must be at least 1, got {self.k}")
        if self.k is not None and self.ego is None:
            raise UserError("k: keeping the nearest agents needs an ego agent (--ego ID)")

    @property
    def num_steps(self) -> int:
        t = int(round(self.duration * self.rate))
        if t < 2:
            raise UserError(f"window: {self.duration} s at {self.rate} Hz is fewer than 2 steps")
        return t

    @property
    def stride_steps(self) -> int:
        return max(1, int(round(self.stride * self.rate)))


def _mode(codes: np.ndarray, num_classes: int) -> np.ndarray:
    """Most frequent code >= 0 along the last axis of ``codes [..., T]`` (-1 where none)."""
    lead = codes.shape[:-1]
    flat = codes.reshape(-1, codes.shape[-1])
    rows = np.repeat(np.arange(flat.shape[0]), flat.shape[1])
    c = flat.reshape(-1)
    keep = c >= 0
    counts = np.zeros((flat.shape[0], max(num_classes, 1)), np.int64)
    np.add.at(counts, (rows[keep], c[keep]), 1)
    out = np.where(counts.max(axis=1) > 0, counts.argmax(axis=1), -1)
    return out.reshape(lead)


def _agent_order(ids: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Distinct agent ids (numeric order when all ids are integers) and each row's index."""
    sid = np.asarray(ids).astype(str)
    uniq, inv = np.unique(sid, return_inverse=True)
    try:
        as_int = np.array([int(u) for u in uniq])
        order = np.argsort(as_int, kind="stable")
        rank = np.empty_like(order)
        rank[order] = np.arange(order.size)
        return uniq[order], rank[inv]
    except ValueError:
        return uniq, inv


def cut_windows(
    info: DatasetInfo,
    spec: WindowSpec,
    group: str,
    agent,
    time,
    x,
    y,
    tau,
    heading=None,
    node_labels: dict[str, np.ndarray] | None = None,
    graph_labels: dict[str, np.ndarray] | None = None,
    meta: dict | None = None,
    where: str = "",
) -> Iterator[Scenario]:
    """Windows of one group as :class:`Scenario` records (validated against ``info``).

    Args:
        info: the dataset (vocabularies; its ``agent_types`` give the meaning of ``tau``).
        spec: duration, rate, stride, gap tolerance, ego and ``k``.
        group: the group name (unit of splitting) given to every window.
        agent, time, x, y, tau: ``[R]`` per observation: agent id, time (s), position (m),
            type code (constant per agent).
        heading: ``[R]`` radians or NaN; an agent with any NaN heading gets headings from motion.
        node_labels, graph_labels: ``{name: [R] int}`` class codes per observation (-1 none).
        meta: extra metadata for every window (``agents``, the ids of the nodes, is added).
        where: prefix for error messages (e.g. the source file).
    """
    where = f"{where}: group {group!r}" if where else f"group {group!r}"
    time = np.asarray(time, np.float64)
    x = np.asarray(x, np.float64)
    y = np.asarray(y, np.float64)
    tau = np.asarray(tau, np.int64)
    r = time.shape[0]
    if not (x.shape == y.shape == tau.shape == (r,)):
        raise UserError(f"{where}: agent, time, x, y and type need one entry per row")
    bad = np.flatnonzero(~(np.isfinite(time) & np.isfinite(x) & np.isfinite(y)))
    if bad.size:
        raise UserError(f"{where}: row {bad[0]}: non-finite time or coordinates")
    if r == 0:
        return
    heading = np.full(r, np.nan) if heading is None else np.asarray(heading, np.float64)
    node_labels = {k: np.asarray(v, np.int64) for k, v in (node_labels or {}).items()}
    graph_labels = {k: np.asarray(v, np.int64) for k, v in (graph_labels or {}).items()}

    ids, inv = _agent_order(agent)
    order = np.lexsort((time, inv))
    inv, time, x, y, tau, heading = inv[order], time[order], x[order], y[order], tau[order], heading[order]
    node_labels = {k: v[order] for k, v in node_labels.items()}
    graph_labels = {k: v[order] for k, v in graph_labels.items()}
    a = ids.size
    first_row = np.searchsorted(inv, np.arange(a), side="left")
    last_row = np.searchsorted(inv, np.arange(a), side="right") - 1

    same = inv[1:] == inv[:-1]
    dup = np.flatnonzero(same & (np.abs(time[1:] - time[:-1]) <= _EPS_T))
    if dup.size:
        raise UserError(f"{where}: agent {ids[inv[dup[0]]]!r} has two observations at time {time[dup[0]]:g}")
    agent_tau = tau[first_row]
    mixed = np.flatnonzero(tau != agent_tau[inv])
    if mixed.size:
        raise UserError(f"{where}: agent {ids[inv[mixed[0]]]!r} changes type between observations")
    robot = info.robot_code

    # Gap tolerance: 1.5 native intervals unless given.
    dts = (time[1:] - time[:-1])[same]
    max_gap = spec.max_gap
    if max_gap is None:
        max_gap = 1.5 * float(np.median(dts)) if dts.size else 1.0 / spec.rate
    max_gap = max(max_gap, 0.0) + _EPS_T

    # Every agent's span on the group grid.
    t_min = float(time.min())
    rate = float(spec.rate)
    g_len = int(np.floor((time.max() - t_min) * rate + 1e-6)) + 1
    k_lo = np.ceil((time[first_row] - t_min) * rate - 1e-6).astype(np.int64)
    k_hi = np.floor((time[last_row] - t_min) * rate + 1e-6).astype(np.int64)
    span = np.maximum(k_hi - k_lo + 1, 0)
    l_max = int(span.max()) if a else 0
    if l_max == 0:
        return

    # Queries: (agent, grid step) for every grid step inside an agent's span.
    qa = np.repeat(np.arange(a), span)
    qk = np.arange(qa.size) - np.repeat(np.cumsum(span) - span, span) + k_lo[qa]
    qt = t_min + qk / rate
    key_span = (time.max() - t_min) + 10.0 * (max_gap + 1.0)
    keys = inv * key_span + (time - t_min)
    lo = np.searchsorted(keys, qa * key_span + (qt - t_min) + _EPS_T, side="right") - 1
    lo = np.clip(lo, first_row[qa], last_row[qa])
    hi = np.minimum(lo + 1, last_row[qa])
    t_a, t_b = time[lo], time[hi]
    exact = np.abs(qt - t_a) <= _EPS_T
    gap = t_b - t_a
    ok = exact | ((hi > lo) & (gap <= max_gap) & (qt >= t_a) & (qt <= t_b + _EPS_T))
    frac = np.where(exact | (gap <= 0), 0.0, (qt - t_a) / np.where(gap > 0, gap, 1.0))
    frac = np.clip(frac, 0.0, 1.0)
    qx = x[lo] + frac * (x[hi] - x[lo])
    qy = y[lo] + frac * (y[hi] - y[lo])
    dh = (heading[hi] - heading[lo] + np.pi) % (2 * np.pi) - np.pi
    qh = (heading[lo] + frac * dh + np.pi) % (2 * np.pi) - np.pi

    col = qk - k_lo[qa]
    px = np.zeros((a, l_max), np.float64)
    py = np.zeros((a, l_max), np.float64)
    ph = np.zeros((a, l_max), np.float64)
    pv = np.zeros((a, l_max), bool)
    px[qa, col], py[qa, col], ph[qa, col], pv[qa, col] = qx, qy, qh, ok
    has_heading = np.ones(a, bool)
    np.logical_and.at(has_heading, inv, np.isfinite(heading))
    if not has_heading.all():
        from stars.graph import headings_from_motion

        need = ~has_heading
        hm = headings_from_motion(np.stack([px[need], py[need]], axis=-1), pv[need], spec.min_speed / rate)
        ph[need] = hm
    ph = np.where(pv, ph, 0.0)

    def carried(codes):
        out = np.full((a, l_max), -1, np.int64)
        out[qa, col] = np.where(ok, codes[lo], -1)
        return out

    p_node = {k: carried(v) for k, v in node_labels.items()}
    p_graph = {k: carried(v) for k, v in graph_labels.items()}

    ego_idx = None
    if spec.ego is not None:
        hit = np.flatnonzero(ids == str(spec.ego))
        if hit.size == 0:
            return
        ego_idx = int(hit[0])

    t_steps, stride = spec.num_steps, spec.stride_steps
    steps = np.arange(t_steps)
    extra_meta = dict(meta or {})
    for start in range(0, g_len - t_steps + 1, stride):
        sel = np.flatnonzero((span > 0) & (k_lo < start + t_steps) & (k_hi >= start))
        if sel.size < 2:
            continue
        cols = start - k_lo[sel, None] + steps
        inside = (cols >= 0) & (cols < span[sel, None])
        cc = np.clip(cols, 0, l_max - 1)
        rows = sel[:, None]
        valid = pv[rows, cc] & inside
        present = valid.any(axis=1)
        sel, cc, valid = sel[present], cc[present], valid[present]
        if ego_idx is not None:
            pos_e = np.flatnonzero(sel == ego_idx)
            if pos_e.size == 0:
                continue
            e = int(pos_e[0])
            xy = np.stack([px[sel[:, None], cc], py[sel[:, None], cc]], axis=-1)
            co = valid & valid[e]
            dist = np.linalg.norm(xy - xy[e], axis=-1)
            n_co = co.sum(axis=1)
            mean_d = np.where(n_co > 0, (dist * co).sum(axis=1) / np.maximum(n_co, 1), np.inf)
            mean_d[e] = -1.0
            others = np.flatnonzero(np.isfinite(mean_d) & (mean_d >= 0))
            others = others[np.argsort(mean_d[others], kind="stable")]
            if spec.k is not None:
                others = others[: int(spec.k)]
            pick = np.concatenate([[e], others])
        else:
            pick = np.argsort(agent_tau[sel] != robot, kind="stable")
        sel, cc, valid = sel[pick], cc[pick], valid[pick]
        if not (valid.sum(axis=0) >= 2).any():
            continue
        rows = sel[:, None]
        tracks = np.stack([px[rows, cc], py[rows, cc], ph[rows, cc]], axis=-1)
        w_tau = agent_tau[sel].copy()
        if ego_idx is not None and spec.ego_as_robot:
            w_tau[0] = robot
        nl = {k: _mode(np.where(valid, v[rows, cc], -1), len(info.node_label_vocabs[k]))
              for k, v in p_node.items()}
        gl = {k: int(_mode(np.where(valid, v[rows, cc], -1).reshape(1, -1), len(info.graph_label_vocabs[k]))[0])
              for k, v in p_graph.items()}
        sc = Scenario(tau=w_tau, tracks=tracks, valid=valid, node_labels=nl, graph_labels=gl,
                      node_attrs=np.zeros((sel.size, info.node_attr_dim), np.float32),
                      group=str(group), rate=rate, t0=t_min + start / rate,
                      meta={**extra_meta, "agents": [str(i) for i in ids[sel]]})
        yield sc.validate(info, where=f"{where}, window at t={t_min + start / rate:g} s")
