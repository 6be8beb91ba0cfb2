"""How heavy-tailed are the edge channels, and what does each edge-scaler kind do to them?

For every store it collects the valid edge entries of (up to ``--max-windows``) training windows,
fits each :class:`stars.graph.EdgeScaler` kind on them and prints, per channel, side by side:

- excess kurtosis (0 for a normal; a scale-free measure of the tails),
- the share of the channel's squared (centred) mass carried by its top 1% of entries,

and, for the position deltas ``d_dx, d_dy`` together, the share of their squared mass in the
entries where the observing agent turns by more than 0.3 rad in that step (body-frame deltas
of a turning observer sweep every other agent around it).

    .venv/bin/python bench/measure_edge_scaling.py syn.h5 ethucy.h5 --max-windows 500
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from stars.graph import EDGE_CHANNELS, EdgeScaler, edge_features, wrap_angle  # noqa: E402
from stars.store import Store  # noqa: E402

KINDS = ("standard", "asinh", "clip")


def collect(path: str, split: str, max_windows: int) -> tuple[np.ndarray, np.ndarray, int]:
    """Valid edge entries ``[E, 8]`` float64 and whether the observer turns > 0.3 rad ``[E]``."""
    feats, turns = [], []
    with Store(path) as s:
        idx = s.indices(split)[: max_windows or None]
        for i in idx:  # store reads are per window; the features are vectorised within one
            w = s[int(i)]
            f, m = edge_features(w.tracks, w.valid)
            th = w.tracks[..., 2]
            step_ok = np.zeros_like(w.valid)
            step_ok[:, 1:] = w.valid[:, 1:] & w.valid[:, :-1]
            dth = np.zeros_like(th)
            dth[:, 1:] = np.abs(wrap_angle(th[:, 1:] - th[:, :-1]))
            turn = np.broadcast_to(((dth > 0.3) & step_ok)[:, None, :], m.shape)  # observer i
            feats.append(f[m])
            turns.append(turn[m])
    return np.concatenate(feats).astype(np.float64), np.concatenate(turns), len(idx)


def tail_stats(y: np.ndarray, turning: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
    z = (y - y.mean(0)) / np.where(y.std(0) > 0, y.std(0), 1.0)
    kurt = (z**4).mean(0) - 3.0
    sq = z**2
    k = max(len(sq) // 100, 1)
    top = np.sort(sq, axis=0)[-k:].sum(0) / sq.sum(0)
    pos = sq[:, 4] + sq[:, 5]
    return kurt, top, float(pos[turning].sum() / pos.sum())


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("stores", nargs="+")
    ap.add_argument("--split", default="train")
    ap.add_argument("--max-windows", type=int, default=500)
    ap.add_argument("--clip-quantile", type=float, default=0.01)
    args = ap.parse_args(argv)
    for path in args.stores:
        x, turning, nw = collect(path, args.split, args.max_windows)
        mask = np.ones(len(x), bool)
        print(f"\n## {Path(path).name}: {nw} {args.split} windows, {len(x):,} valid edge entries; "
              f"observer turning > 0.3 rad in {turning.mean():.1%} of them\n")
        head = " | ".join(EDGE_CHANNELS)
        print(f"| kind | measure | {head} | d_dx,d_dy mass where the observer turns |")
        print("|---|---|" + "---:|" * (len(EDGE_CHANNELS) + 1))
        for kind in KINDS:
            sc = EdgeScaler(kind=kind, clip_quantile=args.clip_quantile).fit(x, mask)
            y = sc.transform(x.astype(np.float32), mask).astype(np.float64)
            kurt, top, turn_share = tail_stats(y, turning)
            print(f"| {kind} | excess kurtosis | " + " | ".join(f"{v:.1f}" for v in kurt) + f" | {turn_share:.0%} |")
            print(f"| {kind} | top-1% share of squared mass | " + " | ".join(f"{v:.0%}" for v in top) + " | |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
