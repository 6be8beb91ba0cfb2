"""Put one recording on its regular time grid, by the observed rows.

The grid of a recording is ``t0 + k / rate`` (``t0`` = its first time, ``k = 0 .. K-1``,
``K = floor((t_last - t0) * rate) + 1``). Only grid steps near an observation are computed:
each row proposes the steps up to the next row of its agent when the two are at most
``max_gap`` apart (else only a step on the row itself), and :func:`stars.graph.interpolate`
(the one resampler) decides validity and values. Memory therefore grows with the rows, not
with the time span: one stray row at ``t = 1e6`` s adds one step, not five million. A
recording whose rows would propose more than ``budget`` agent-steps (nanosecond times read
as seconds, a huge ``--max-gap``) is refused in one line naming its time range.

Agents recorded without heading get headings from motion
(:func:`stars.graph.headings_from_motion`, moving = at least ``min_speed`` m/s), computed on
their valid steps only (a gap holds the last heading, as on the full grid).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from stars.datasets.table import EPS_GRID, EPS_T, Observations, RecordingRows
from stars.errors import UserError

MAX_GRID_STEPS = 10_000_000
"""Default budget of agent-steps one recording may propose: resampling peaks at about 240 bytes
per agent-step (measured: 4 M steps, 0.96 GB), so about 2.4 GB."""


@dataclass
class Grid:
    """A recording on its grid, as its valid entries only (sorted by agent, then step)."""

    rec: RecordingRows
    t0: float
    """Time (s) of grid step 0: the recording's first observation."""
    rate: float
    num_steps: int
    """``K``: steps from ``t0`` to the last observation."""
    agent: np.ndarray
    """``[E]`` agent rank of every valid entry."""
    step: np.ndarray
    """``[E]`` grid step."""
    xyh: np.ndarray
    """``[E, 3]`` x, y, heading (float64)."""
    row: np.ndarray
    """``[E]`` the table row at or before the entry (its labels are carried)."""
    first: np.ndarray
    """``[A]`` first valid step of every agent (``num_steps`` when none)."""
    last: np.ndarray
    """``[A]`` last valid step (-1 when none)."""

    def dense(self) -> tuple[np.ndarray, np.ndarray]:
        """``(tracks [A, K, 3] float32, valid [A, K])`` over the whole span (it allocates the
        span: for inspection and tests, not for the import path)."""
        tracks = np.zeros((self.rec.ids.size, self.num_steps, 3), np.float32)
        valid = np.zeros((self.rec.ids.size, self.num_steps), bool)
        tracks[self.agent, self.step], valid[self.agent, self.step] = self.xyh, True
        return tracks, valid

    @property
    def key(self) -> np.ndarray:
        """``[E]`` sorted ``agent * (K + 1) + step`` (cached)."""
        if not hasattr(self, "_key"):
            self._key = self.agent * (self.num_steps + 1) + self.step
        return self._key


def max_gap_of(table: Observations, rec: RecordingRows, default: float | None, rate: float) -> float:
    """The recording's gap tolerance: its own, else ``default``, else 1.5 times its median
    observation interval (one grid step when no agent has two rows)."""
    own = table.recordings[rec.index].max_gap
    if own is not None:
        return float(own)
    if default is not None:
        return float(default)
    t = table.time[rec.rows]
    same = rec.rank[1:] == rec.rank[:-1]
    dts = (t[1:] - t[:-1])[same]
    return 1.5 * float(np.median(dts)) if dts.size else 1.0 / rate


def to_grid(table: Observations, rec: RecordingRows, rate: float, max_gap: float,
            min_speed: float = 0.15, budget: int = MAX_GRID_STEPS) -> Grid:
    """Resample one recording's rows onto its grid (see the module docstring)."""
    rows, a = rec.rows, rec.rank
    src = table.recordings[rec.index]
    t = table.time[rows]
    n_agents = rec.ids.size
    if rows.size == 0:
        z = np.zeros(0, np.int64)
        return Grid(rec, 0.0, rate, 0, z, z, np.zeros((0, 3)), z, np.zeros(n_agents, np.int64),
                    np.full(n_agents, -1, np.int64))
    t0, t1 = float(t.min()), float(t.max())
    u = (t - t0) * rate
    span = (t1 - t0) * rate
    if not span < 2.0**52 or (span + 2) * max(n_agents, 1) >= 2.0**62:
        raise UserError(f"{src.source}: group {src.group!r}: times {t0:.6g} .. {t1:.6g} s span {span:.3g} steps "
                        f"at {rate:g} Hz, too many for a grid; are the times in seconds?")
    k_len = int(np.floor(span + 1e-6)) + 1
    nxt = np.append(a[1:] == a[:-1], False)
    gap = np.append(t[1:] - t[:-1], np.inf)
    bridge = nxt & (gap <= max_gap + EPS_GRID)
    u_end = np.where(bridge, np.append(u[1:], 0.0), u)
    margin = EPS_T * rate + 1e-6
    k_a = np.ceil(u - margin)
    k_b = np.floor(u_end + margin)
    count = np.maximum(k_b - k_a + 1, 0.0)
    if count.sum() > budget:
        raise UserError(f"{src.source}: group {src.group!r}: the {rate:g} Hz grid over times {t0:.6g} .. {t1:.6g} s "
                        f"(a span of {t1 - t0:.4g} s; gaps up to {max_gap:.4g} s are bridged) would need "
                        f"{count.sum():.3g} agent-steps, over the budget of {budget:.3g}; are the times in seconds?")
    count = count.astype(np.int64)
    qa = np.repeat(a, count)
    qk = np.repeat(k_a.astype(np.int64), count) + (np.arange(qa.size) - np.repeat(np.cumsum(count) - count, count))
    keys = np.unique(qa * (k_len + 1) + qk)
    qa, qk = keys // (k_len + 1), keys % (k_len + 1)
    vals = np.stack([table.x[rows], table.y[rows], table.heading[rows]], axis=1)
    out, ok, lo = _interp(t, vals, t0 + qk / rate, a, qa, max_gap)
    qa, qk, out, lo = qa[ok], qk[ok], out[ok], lo[ok]
    has_heading = np.ones(n_agents, bool)
    np.logical_and.at(has_heading, a, np.isfinite(table.heading[rows]))
    need = ~has_heading[qa]
    if need.any():
        out[need, 2] = motion_headings(qa[need], qk[need], out[need, :2], min_speed / rate)
    first = np.full(n_agents, k_len, np.int64)
    last = np.full(n_agents, -1, np.int64)
    np.minimum.at(first, qa, qk)
    np.maximum.at(last, qa, qk)
    return Grid(rec=rec, t0=t0, rate=float(rate), num_steps=k_len, agent=qa, step=qk, xyh=out,
                row=rows[lo], first=first, last=last)


def _interp(t, vals, q_time, seg, q_seg, max_gap):
    from stars.graph import interpolate

    return interpolate(t, vals, q_time, segment=seg, q_segment=q_seg, max_gap=max_gap, angles=(2,), eps=EPS_GRID)


def motion_headings(agent: np.ndarray, step: np.ndarray, xy: np.ndarray, min_step: float) -> np.ndarray:
    """Headings from motion of grid entries sorted by (agent, step).

    Each agent's entries are laid out in order with one invalid column per gap and passed to
    :func:`stars.graph.headings_from_motion` in buckets of similar length (so an agent with
    many entries does not pad everyone else), which gives what the full grid would.
    """
    from stars.graph import headings_from_motion

    e = agent.size
    out = np.zeros(e)
    if e == 0:
        return out
    new = np.insert(agent[1:] != agent[:-1], 0, True)
    brk = np.insert(~new[1:] & (step[1:] != step[:-1] + 1), 0, False)
    head = np.maximum.accumulate(np.where(new, np.arange(e), 0))
    cum = np.cumsum(brk)
    col = np.arange(e) - head + cum - cum[head]
    seg = np.cumsum(new) - 1
    seg_len = np.zeros(seg[-1] + 1, np.int64)
    np.maximum.at(seg_len, seg, col + 1)
    bucket = np.ceil(np.log2(np.maximum(seg_len, 1))).astype(np.int64)
    for b in np.unique(bucket):
        segs = np.flatnonzero(bucket == b)
        local = np.full(seg_len.size, -1, np.int64)
        local[segs] = np.arange(segs.size)
        m = local[seg] >= 0
        r, c = local[seg[m]], col[m]
        dense = np.zeros((segs.size, 2**int(b), 2))
        ok = np.zeros((segs.size, 2**int(b)), bool)
        dense[r, c], ok[r, c] = xy[m], True
        out[m] = headings_from_motion(dense, ok, min_step)[r, c]
    return out
