"""Graph construction: STARS edge features, the edge mask, headings, resampling, the scaler.

Definitions (paper Sec. 3.1, Eq. 1; Appendix B.1.2). For every ordered pair ``i != j`` and
step ``t`` where both agents are valid, the edge ``e_ij,t`` holds the pose of ``j`` in ``i``'s
body frame and its per-step backward differences::

    [dx, dy, cos dtheta, sin dtheta, d(dx), d(dy), d(cos dtheta), d(sin dtheta)]

with ``(dx, dy) = R(-theta_i) (p_j - p_i)`` and ``dtheta = theta_j - theta_i``. A delta is zero
at the first step of each contiguous co-valid segment of the pair, so an agent that leaves and
re-enters contributes no jump across the gap. The edge mask is
``M[i, j, t] = m[i, t] m[j, t] [i != j]``; features are zero wherever ``M`` is false.

Everything is vectorised over any leading batch axes, pairs and steps (no Python loops).
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from stars.errors import UserError

EDGE_DIM = 8
EDGE_CHANNELS = ("dx", "dy", "cos_dtheta", "sin_dtheta", "d_dx", "d_dy", "d_cos_dtheta", "d_sin_dtheta")


def edge_mask(valid: np.ndarray) -> np.ndarray:
    """``valid [..., N, T]`` -> edge mask ``M [..., N, N, T]`` (``m_i m_j [i != j]``)."""
    valid = np.asarray(valid, dtype=bool)
    n = valid.shape[-2]
    m = valid[..., :, None, :] & valid[..., None, :, :]
    m &= ~np.eye(n, dtype=bool)[:, :, None]
    return m


def edge_features(tracks: np.ndarray, valid: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Edge features and mask of a window (or a batch of windows).

    Args:
        tracks: ``[..., N, T, 3]`` x, y, heading in one world frame.
        valid: ``[..., N, T]`` valid mask.

    Returns:
        ``feats [..., N, N, T, 8]`` float32, entry ``[i, j]`` = j seen from i, and
        ``mask [..., N, N, T]`` bool.
    """
    tracks = np.asarray(tracks, dtype=np.float32)
    valid = np.asarray(valid, dtype=bool)
    lead = valid.shape[:-2]
    if not lead:
        return _edge_features_window(tracks, valid)
    # Window by window: the per-window temporaries stay in cache, which is several times
    # faster than one pass over a large batch (the work is memory-bound).
    n, t = valid.shape[-2:]
    flat_tracks = tracks.reshape((-1, n, t, 3))
    flat_valid = valid.reshape((-1, n, t))
    feats = np.empty((flat_valid.shape[0], n, n, t, EDGE_DIM), np.float32)
    mask = np.empty((flat_valid.shape[0], n, n, t), bool)
    for b in range(flat_valid.shape[0]):
        _edge_features_window(flat_tracks[b], flat_valid[b], out=feats[b], out_mask=mask[b])
    return feats.reshape(lead + feats.shape[1:]), mask.reshape(lead + mask.shape[1:])


def _edge_features_window(
    tracks: np.ndarray, valid: np.ndarray, out: np.ndarray | None = None, out_mask: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """One window: ``tracks [N, T, 3]``, ``valid [N, T]``; optionally written into ``out``.

    Planar quantities are complex numbers: with ``p = x + iy`` and ``z = exp(i theta)``, the
    pose of j in i's frame is ``(p_j - p_i) conj(z_i)`` (= dx + i dy) and
    ``z_j conj(z_i)`` (= cos dtheta + i sin dtheta). A complex64 array viewed as float32 is
    exactly the interleaved channel layout ``[dx, dy, cos, sin, ...]``.
    """
    mask = edge_mask(valid)
    if out_mask is not None:
        out_mask[...] = mask
    p = (tracks[..., 0] + 1j * tracks[..., 1]).astype(np.complex64)
    th = tracks[..., 2]
    z = (np.cos(th) + 1j * np.sin(th)).astype(np.complex64)
    mf = mask.astype(np.float32)
    zi_conj = np.conj(z)[:, None, :] * mf  # masked: invalid pairs become exactly zero
    rel = p[None, :, :] - p[:, None, :]
    rel *= zi_conj
    rot = z[None, :, :] * zi_conj
    # Backward differences; zero at the first step of each co-valid segment.
    step_ok = mf[..., 1:] * mf[..., :-1]
    out = np.empty(mask.shape + (4,), np.complex64) if out is None else out.view(np.complex64)
    out[..., 0] = rel
    out[..., 1] = rot
    out[..., 0, 2:] = 0
    d = rel[..., 1:] - rel[..., :-1]
    d *= step_ok
    out[..., 1:, 2] = d
    d = rot[..., 1:] - rot[..., :-1]
    d *= step_ok
    out[..., 1:, 3] = d
    return out.view(np.float32), mask


def wrap_angle(a: np.ndarray) -> np.ndarray:
    """Wrap angles to ``[-pi, pi)``."""
    return (np.asarray(a) + np.pi) % (2 * np.pi) - np.pi


def headings_from_motion(xy: np.ndarray, valid: np.ndarray, min_step: float = 0.03) -> np.ndarray:
    """Headings for agents recorded without one, from their motion.

    Rule: at a step ``t`` whose previous step is also valid and where the agent moved at least
    ``min_step`` metres since it, the heading is the direction of that displacement
    (``atan2`` of ``p_t - p_{t-1}``). Elsewhere (standing still, first step of a segment) the
    last such heading is held; steps before the agent's first movement take its first
    movement heading; an agent that never moves gets heading 0. Displacements are never taken
    across an invalid gap. Invalid steps get 0.

    Args:
        xy: ``[..., N, T, 2]`` positions in metres.
        valid: ``[..., N, T]`` valid mask.
        min_step: minimum displacement per step (m) that counts as motion; scale it with the
            sampling rate (0.03 m is 0.15 m/s at 5 Hz).

    Returns:
        ``[..., N, T]`` headings in radians.
    """
    xy = np.asarray(xy, dtype=np.float64)
    valid = np.asarray(valid, dtype=bool)
    t = valid.shape[-1]
    d = np.zeros_like(xy)
    d[..., 1:, :] = xy[..., 1:, :] - xy[..., :-1, :]
    both = np.zeros_like(valid)
    both[..., 1:] = valid[..., 1:] & valid[..., :-1]
    moving = both & (np.hypot(d[..., 0], d[..., 1]) >= min_step)
    raw = np.arctan2(d[..., 1], d[..., 0])
    idx = np.where(moving, np.arange(t), -1)
    last = np.maximum.accumulate(idx, axis=-1)  # last moving step at or before t
    first = np.where(moving.any(axis=-1), np.argmax(moving, axis=-1), 0)[..., None]
    src = np.where(last >= 0, last, first)
    heading = np.take_along_axis(raw, src, axis=-1)
    heading = np.where(moving.any(axis=-1, keepdims=True), heading, 0.0)
    return np.where(valid, heading, 0.0)


def interpolate(
    time: np.ndarray,
    values: np.ndarray,
    q_time: np.ndarray,
    *,
    segment: np.ndarray | None = None,
    q_segment: np.ndarray | None = None,
    max_gap=np.inf,
    angles: tuple[int, ...] = (),
    eps: float = 1e-6,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The one resampler: values of observation rows at query times, never across a gap.

    Rows are observations of segments (agents): ``time [R]`` sorted within each segment, the
    segments contiguous (sorted by ``(segment, time)``). For a query of segment ``s`` at time
    ``q``: ``lo`` is the last row of ``s`` at or before ``q + eps``. The query is *exact* when
    ``|q - t_lo| <= eps`` (the row's values); otherwise it is interpolated between ``lo`` and the
    next row of ``s`` when the two are at most ``max_gap + eps`` apart (linear; the ``angles``
    channels along the shortest arc); anything else is invalid. Headings are always wrapped to
    ``[-pi, pi)``.

    Args:
        time: ``[R]`` row times; values: ``[R, C]``.
        q_time: ``[Q]`` query times (same unit as ``time``).
        segment, q_segment: ``[R]``, ``[Q]`` integer segment of each row and query (default:
            one segment).
        max_gap: longest interval interpolated across (scalar or ``[Q]``).
        angles: channels that are angles (radians).
        eps: times this close are the same instant.

    Returns:
        ``out [Q, C]`` float64 (0 where invalid), ``ok [Q]`` and ``lo [Q]`` (the row at or
        before each valid query, -1 where none), so row attributes can be carried along.
    """
    time = np.asarray(time, dtype=np.float64)
    values = np.asarray(values, dtype=np.float64)
    q_time = np.asarray(q_time, dtype=np.float64)
    r, q = time.shape[0], q_time.shape[0]
    c = values.shape[1] if values.ndim == 2 else 1
    if r == 0 or q == 0:
        return np.zeros((q, c)), np.zeros(q, bool), np.full(q, -1, np.int64)
    segment = np.zeros(r, np.int64) if segment is None else np.asarray(segment, np.int64)
    q_segment = np.zeros(q, np.int64) if q_segment is None else np.asarray(q_segment, np.int64)
    # One sort places every query after the rows of its segment at or before q + eps.
    kind = np.concatenate([np.zeros(r, np.int8), np.ones(q, np.int8)])
    order = np.lexsort((kind, np.concatenate([time, q_time + eps]), np.concatenate([segment, q_segment])))
    rows_before = np.cumsum(kind[order] == 0)
    at = np.empty(q, np.int64)
    is_q = order >= r
    at[order[is_q] - r] = np.flatnonzero(is_q)
    lo = rows_before[at] - 1
    lo_c = np.clip(lo, 0, r - 1)
    has_lo = (lo >= 0) & (segment[lo_c] == q_segment)
    hi = np.minimum(lo_c + 1, r - 1)
    has_hi = has_lo & (lo_c + 1 < r) & (segment[hi] == q_segment)
    t_lo, t_hi = time[lo_c], time[hi]
    exact = has_lo & (np.abs(q_time - t_lo) <= eps)
    gap = t_hi - t_lo
    inside = has_hi & ~exact & (gap <= np.asarray(max_gap, np.float64) + eps)
    frac = np.where(inside, (q_time - t_lo) / np.where(gap > 0, gap, 1.0), 0.0)
    frac = np.clip(frac, 0.0, 1.0)[:, None]
    a = values[lo_c]
    d = np.where(inside[:, None], values[hi] - a, 0.0)  # the next row may be another segment's
    for ch in angles:
        d[:, ch] = wrap_angle(d[:, ch])
    out = a + frac * d
    for ch in angles:
        out[:, ch] = wrap_angle(out[:, ch])
    ok = exact | inside
    return np.where(ok[:, None], out, 0.0), ok, np.where(ok, lo, -1)


def _resample_steps(tracks: np.ndarray, valid: np.ndarray, pos: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Sample ``tracks [N, T, 3]`` at fractional step positions ``pos [T']`` (:func:`interpolate`
    with the valid steps as rows: a sample between two steps needs both valid)."""
    tracks = np.asarray(tracks, dtype=np.float64)
    valid = np.asarray(valid, dtype=bool)
    n = valid.shape[0]
    pos = np.asarray(pos, dtype=np.float64)
    agent, step = np.nonzero(valid)
    out, ok, _ = interpolate(step.astype(np.float64), tracks[agent, step], np.tile(pos, n),
                             segment=agent, q_segment=np.repeat(np.arange(n), pos.size),
                             max_gap=1.0, angles=(2,), eps=1e-9)
    return out.reshape(n, pos.size, 3).astype(np.float32), ok.reshape(n, pos.size)


def resample(
    tracks: np.ndarray,
    valid: np.ndarray,
    rate_in: float,
    rate_out: float,
    t0: float = 0.0,
    num_steps: int | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Resample a window to another rate (:func:`interpolate` on its valid steps).

    Input step ``s`` is at time ``s / rate_in``; output step ``k`` at ``t0 + k / rate_out``
    (``t0`` relative to the input's first step). By default the output covers the input's
    span: ``num_steps = floor((T - 1) * rate_out / rate_in) + 1``.

    Args:
        tracks: ``[N, T, 3]``; valid: ``[N, T]``.

    Returns:
        ``tracks [N, T', 3]`` float32 and ``valid [N, T']``.
    """
    if rate_in <= 0 or rate_out <= 0:
        raise ValueError(f"rates must be positive, got rate_in={rate_in}, rate_out={rate_out}")
    t = np.asarray(tracks).shape[-2]
    if num_steps is None:
        num_steps = int(np.floor((t - 1 - t0 * rate_in) * rate_out / rate_in + 1e-9)) + 1
    pos = (t0 + np.arange(num_steps) / rate_out) * rate_in
    return _resample_steps(tracks, valid, pos)


def resample_to_steps(tracks: np.ndarray, valid: np.ndarray, num_steps: int) -> tuple[np.ndarray, np.ndarray]:
    """Resample a window to ``num_steps`` equally spaced steps over the same time span.

    This is the paper's unification of window lengths (SNS: 20 -> 40 steps) for STARS-Ho.
    """
    t = np.asarray(tracks).shape[-2]
    if num_steps == t:
        return np.asarray(tracks, np.float32), np.asarray(valid, bool)
    pos = np.linspace(0.0, t - 1, num_steps) if num_steps > 1 else np.zeros(1)
    return _resample_steps(tracks, valid, pos)


SCALER_KINDS = ("standard", "asinh", "clip")
DELTA_CHANNELS = (4, 5, 6, 7)
"""The temporal-delta channels, heavy tailed (docs/graph.md, "Scaling"): where robust kinds act."""

# Quantiles come from a fixed histogram per channel: a zero bin for |x| < 1e-6 and 100 log-spaced
# bins per decade of |x| from 1e-6 to 1e4 on each side (larger values fall in the last bin).
# Counts add, so partial_fit over a stream equals one fit over the union exactly.
_LOG_MIN, _PER_DECADE, _NB = -6, 100, 1000  # _NB: bins per sign (10 decades)


def _bin_index(x: np.ndarray) -> np.ndarray:
    """``x [E, C]`` float64 -> histogram bin ``[E, C]`` in ``[0, 2 _NB]``, ascending in value."""
    with np.errstate(divide="ignore"):
        lvl = np.floor((np.log10(np.abs(x)) - _LOG_MIN) * _PER_DECADE)
    lvl = np.clip(np.nan_to_num(lvl, nan=-1.0, neginf=-1.0), -1, _NB - 1).astype(np.int64)
    return np.where(lvl < 0, _NB, np.where(x > 0, _NB + 1 + lvl, _NB - 1 - lvl))


def _bin_edges() -> np.ndarray:
    mags = 10.0 ** (_LOG_MIN + np.arange(_NB + 1) / _PER_DECADE)
    return np.concatenate([-mags[::-1], mags])  # 2 _NB + 2 edges; the zero bin is (-1e-6, 1e-6)


def _quantile(counts: np.ndarray, q: float) -> float:
    """Quantile ``q`` of one channel's histogram, linear within the bin."""
    edges, cum = _bin_edges(), np.cumsum(counts)
    target = q * cum[-1]
    k = int(np.searchsorted(cum, target, side="left"))
    below = cum[k - 1] if k else 0.0
    frac = (target - below) / max(counts[k], 1)
    lo, hi = (0.0, 0.0) if k == _NB else (edges[k], edges[k + 1])
    return float(lo + frac * (hi - lo))


@dataclass
class EdgeScaler:
    """Per-channel scaler of edge features, fitted on valid (masked) training edges.

    ``kind`` (docs/graph.md, "Scaling"):

    - ``"standard"`` (the paper): ``(x - mean) / std`` on every channel;
    - ``"asinh"``: on ``channels`` (default the four deltas) ``y = asinh((x - median) / s)``,
      ``s`` a robust scale (IQR / 1.349; where that is ~0, a wider quantile range), then ``y``
      standardised; the other channels standard;
    - ``"clip"``: on ``channels`` ``x`` clipped to its ``[q, 1 - q]`` quantiles
      (``q = clip_quantile``), then standardised; the other channels standard.

    Moments are float64 sums and quantiles come from a fixed per-channel histogram, so
    ``partial_fit`` over a stream of batches equals one ``fit`` over their union. The robust
    channels' median, scale and output moments are read off the histogram (bins 2.3% wide).
    Channels with (near) zero variance are divided by 1.
    """

    count: float = 0.0
    sum: np.ndarray | None = None
    sumsq: np.ndarray | None = None
    kind: str = "standard"
    channels: tuple[int, ...] = DELTA_CHANNELS
    clip_quantile: float = 0.01
    hist: np.ndarray | None = None

    def __post_init__(self):
        if self.kind not in SCALER_KINDS:
            raise UserError(f"edge scaler kind must be one of {', '.join(SCALER_KINDS)}, got {self.kind!r}")
        if not 0.0 < float(self.clip_quantile) < 0.5:
            raise UserError(f"edge scaler clip_quantile must be in (0, 0.5), got {self.clip_quantile}")
        self.channels = tuple(sorted({int(c) for c in self.channels}))
        if any(not 0 <= c < EDGE_DIM for c in self.channels):
            raise UserError(f"edge scaler channels must be in 0..{EDGE_DIM - 1}, got {list(self.channels)}")
        self._params = None

    def partial_fit(self, feats: np.ndarray, mask: np.ndarray) -> EdgeScaler:
        f = np.asarray(feats, dtype=np.float64)[np.asarray(mask, dtype=bool)]  # [E, 8]
        if self.sum is None:
            self.sum = np.zeros(EDGE_DIM)
            self.sumsq = np.zeros(EDGE_DIM)
        self.count += f.shape[0]
        self.sum += f.sum(axis=0)
        self.sumsq += np.square(f).sum(axis=0)
        if self.kind != "standard":
            if self.hist is None:
                self.hist = np.zeros((EDGE_DIM, 2 * _NB + 1), np.int64)
            idx = _bin_index(f) + np.arange(EDGE_DIM) * (2 * _NB + 1)
            self.hist += np.bincount(idx.ravel(), minlength=self.hist.size).reshape(self.hist.shape)
        self._params = None
        return self

    def fit(self, feats: np.ndarray, mask: np.ndarray) -> EdgeScaler:
        self.count, self.sum, self.sumsq, self.hist = 0.0, None, None, None
        return self.partial_fit(feats, mask)

    @property
    def fitted(self) -> bool:
        return self.sum is not None and self.count > 0

    @property
    def mean(self) -> np.ndarray:
        """Mean of every channel's raw values (what ``"standard"`` subtracts)."""
        self._check()
        return (self.sum / self.count).astype(np.float32)

    @property
    def std(self) -> np.ndarray:
        """Standard deviation of every channel's raw values (what ``"standard"`` divides by)."""
        self._check()
        var = np.maximum(self.sumsq / self.count - np.square(self.sum / self.count), 0.0)
        std = np.sqrt(var)
        return np.where(std > 1e-8, std, 1.0).astype(np.float32)

    def quantile(self, q: float) -> np.ndarray:
        """``[8]`` per-channel quantile ``q`` from the histogram (robust kinds only)."""
        self._check()
        if self.hist is None:
            raise ValueError("a 'standard' edge scaler keeps no histogram")
        return np.array([_quantile(h, q) for h in self.hist])

    def params(self) -> dict[str, np.ndarray]:
        """``[8]`` each: ``y = (f((x - center) / scale) - mean) / std`` with ``f`` = asinh,
        clip to ``[lo, hi]`` or identity per channel (``robust`` marks the robust channels)."""
        self._check()
        if self._params is None:
            center, scale = np.zeros(EDGE_DIM), np.ones(EDGE_DIM)
            lo, hi = np.full(EDGE_DIM, -np.inf), np.full(EDGE_DIM, np.inf)
            mean, std = self.mean.astype(np.float64), self.std.astype(np.float64)
            robust = np.zeros(EDGE_DIM, bool)
            if self.kind != "standard":
                robust[list(self.channels)] = True
                edges = _bin_edges()
                mid = 0.5 * (edges[:-1] + edges[1:])
                mid[_NB] = 0.0
                for c in self.channels:
                    h = self.hist[c].astype(np.float64)
                    if self.kind == "asinh":
                        center[c] = _quantile(h, 0.5)
                        scale[c] = self._robust_scale(h, c)
                        u = np.arcsinh((mid - center[c]) / scale[c])
                    else:
                        lo[c], hi[c] = _quantile(h, self.clip_quantile), _quantile(h, 1 - self.clip_quantile)
                        u = np.clip(mid, lo[c], hi[c])
                    mean[c] = (h * u).sum() / h.sum()
                    sd = np.sqrt(max((h * (u - mean[c]) ** 2).sum() / h.sum(), 0.0))
                    std[c] = sd if sd > 1e-8 else 1.0
            self._params = dict(center=center, scale=scale, lo=lo, hi=hi, mean=mean, std=std, robust=robust)
        return self._params

    def _robust_scale(self, h: np.ndarray, c: int) -> float:
        # IQR / 1.349, else the 10-90% range / 2.563, else 1-99% / 4.653 (each the normal's
        # standard deviation): a delta channel that is mostly exactly 0 has no IQR
        for q, div in ((0.25, 1.349), (0.10, 2.563), (0.01, 4.653)):
            s = (_quantile(h, 1 - q) - _quantile(h, q)) / div
            if s > 1e-6:
                return s
        return float(self.std[c])

    def _check(self):
        if not self.fitted:
            raise ValueError("EdgeScaler is not fitted (no valid edges seen)")

    def transform(self, feats, mask):
        """Scale ``feats [..., 8]``; entries where ``mask [...]`` is false stay zero.

        Works on numpy arrays and torch tensors alike (returns the same kind).
        """
        torch_in = hasattr(feats, "new_tensor")
        if self.kind == "standard":
            mean, std = self.mean, self.std
            if torch_in:
                m, s = feats.new_tensor(mean), feats.new_tensor(std)
                return ((feats - m) / s) * mask[..., None].to(feats.dtype)
            return (((np.asarray(feats) - mean) / std) * np.asarray(mask)[..., None]).astype(np.float32)
        p = {k: v.astype(np.float32) if v.dtype != bool else v for k, v in self.params().items()}
        if torch_in:
            import torch

            t = {k: feats.new_tensor(v) if v.dtype != bool else torch.as_tensor(v, device=feats.device)
                 for k, v in p.items()}
            u = (feats - t["center"]) / t["scale"]
            u = torch.where(t["robust"], torch.asinh(u) if self.kind == "asinh" else
                            torch.minimum(torch.maximum(feats, t["lo"]), t["hi"]), u)
            return ((u - t["mean"]) / t["std"]) * mask[..., None].to(feats.dtype)
        x = np.asarray(feats, np.float32)
        u = (x - p["center"]) / p["scale"]
        u = np.where(p["robust"], np.arcsinh(u) if self.kind == "asinh" else np.clip(x, p["lo"], p["hi"]), u)
        return (((u - p["mean"]) / p["std"]) * np.asarray(mask)[..., None]).astype(np.float32)

    def to_dict(self) -> dict:
        self._check()
        d = {
            "kind": "stars.EdgeScaler",
            "channels": list(EDGE_CHANNELS),
            "count": self.count,
            "sum": self.sum.tolist(),
            "sumsq": self.sumsq.tolist(),
            "mean": self.mean.tolist(),
            "std": self.std.tolist(),
        }
        if self.kind != "standard":  # a standard scaler's file stays as it always was
            nz = [np.flatnonzero(h) for h in self.hist]
            d.update(scaling=self.kind, robust_channels=list(self.channels),
                     clip_quantile=float(self.clip_quantile),
                     hist=[{"bins": b.tolist(), "counts": h[b].tolist()} for b, h in zip(nz, self.hist, strict=True)],
                     params={k: v.tolist() for k, v in self.params().items()})
        return d

    @classmethod
    def from_dict(cls, d: dict, where: str = "scaler") -> EdgeScaler:
        try:
            if d.get("kind") != "stars.EdgeScaler":
                raise KeyError("kind")
            sc = cls(count=float(d["count"]), sum=np.asarray(d["sum"], np.float64),
                     sumsq=np.asarray(d["sumsq"], np.float64), kind=d.get("scaling", "standard"),
                     channels=tuple(d.get("robust_channels", DELTA_CHANNELS)),
                     clip_quantile=float(d.get("clip_quantile", 0.01)))
            if sc.kind != "standard":
                sc.hist = np.zeros((EDGE_DIM, 2 * _NB + 1), np.int64)
                for c, h in enumerate(d["hist"]):
                    sc.hist[c, np.asarray(h["bins"], np.int64)] = np.asarray(h["counts"], np.int64)
        except (KeyError, TypeError, ValueError, AttributeError, IndexError) as e:
            raise UserError(f"{where}: not a STARS edge scaler (bad or missing field {e})") from None
        if sc.sum.shape != (EDGE_DIM,) or sc.sumsq.shape != (EDGE_DIM,) or sc.count <= 0:
            raise UserError(f"{where}: edge scaler has wrong shapes or no data")
        return sc

    def save(self, path: str | os.PathLike) -> Path:
        """Write as JSON, atomically."""
        from stars.io import write_json_atomic

        return write_json_atomic(path, self.to_dict())

    @classmethod
    def load(cls, path: str | os.PathLike) -> EdgeScaler:
        return cls.from_dict(_read_json(path, "scaler"), where=str(path))


def _read_json(path, what: str) -> dict:
    path = Path(path)
    try:
        return json.loads(path.read_text())
    except FileNotFoundError:
        raise UserError(f"{path}: {what} file not found") from None
    except (OSError, json.JSONDecodeError) as e:
        raise UserError(f"{path}: cannot read {what} ({e})") from None


@dataclass
class DatasetScalers:
    """One :class:`EdgeScaler` per dataset, as the paper scales each dataset on its own.

    ``DatasetScalers.new(["sean", "sns"], kind="asinh")`` makes unfitted ones; ``[name]`` gives a
    dataset's scaler (to ``partial_fit`` it on that dataset's training edges, or to hand to
    ``collate`` for a one-dataset batch); :meth:`transform` scales a mixed batch window by window.
    """

    scalers: dict[str, EdgeScaler]

    @classmethod
    def new(cls, names, **kwargs) -> DatasetScalers:
        return cls({str(n): EdgeScaler(**kwargs) for n in names})

    def __getitem__(self, name: str) -> EdgeScaler:
        if name not in self.scalers:
            raise UserError(f"no edge scaler for dataset {name!r} (have {', '.join(sorted(self.scalers))})")
        return self.scalers[name]

    def __contains__(self, name) -> bool:
        return name in self.scalers

    @property
    def fitted(self) -> bool:
        return bool(self.scalers) and all(s.fitted for s in self.scalers.values())

    def transform(self, feats, mask, datasets):
        """Scale a batch ``feats [B, ..., 8]`` whose window ``b`` belongs to ``datasets[b]``."""
        names = list(datasets)
        if len(names) != feats.shape[0]:
            raise ValueError(f"{len(names)} dataset names for a batch of {feats.shape[0]} windows")
        out = feats * 0 if hasattr(feats, "new_tensor") else np.zeros_like(np.asarray(feats, np.float32))
        for name in sorted(set(names)):  # a loop over the batch's datasets, not its windows
            rows = np.flatnonzero(np.asarray(names) == name)
            out[rows] = self[name].transform(feats[rows], mask[rows])
        return out

    def to_dict(self) -> dict:
        return {"kind": "stars.DatasetScalers", "datasets": {k: v.to_dict() for k, v in self.scalers.items()}}

    @classmethod
    def from_dict(cls, d: dict, where: str = "scalers") -> DatasetScalers:
        if d.get("kind") != "stars.DatasetScalers" or not isinstance(d.get("datasets"), dict) or not d["datasets"]:
            raise UserError(f"{where}: not a STARS per-dataset edge scaler file")
        return cls({k: EdgeScaler.from_dict(v, where=f"{where} [{k}]") for k, v in d["datasets"].items()})

    def save(self, path: str | os.PathLike) -> Path:
        """Write as JSON, atomically."""
        from stars.io import write_json_atomic

        return write_json_atomic(path, self.to_dict())

    @classmethod
    def load(cls, path: str | os.PathLike) -> DatasetScalers:
        return cls.from_dict(_read_json(path, "scaler"), where=str(path))


def load_scaler(path: str | os.PathLike) -> EdgeScaler | DatasetScalers:
    """A ``scaler.json`` of either kind: one shared :class:`EdgeScaler` or :class:`DatasetScalers`."""
    d = _read_json(path, "scaler")
    if d.get("kind") == "stars.DatasetScalers":
        return DatasetScalers.from_dict(d, where=str(path))
    return EdgeScaler.from_dict(d, where=str(path))
