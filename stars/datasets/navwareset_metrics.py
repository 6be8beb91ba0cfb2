"""NavWareSet's published robot metrics, recomputed from a store (``import navwareset --check``).

The authors publish per-group robot metrics (``NavWareSet_Quantitative_Analysis_Results.csv``,
written by the NavWareSet-Quant notebook). :func:`compare` rebuilds every track from its
stored windows (:func:`stitch`), computes the per-track figures with
:func:`stars.labels.robot_metrics` and aggregates them as the notebook does
(:func:`group_metrics`).

``python -m stars.datasets.navwareset_metrics STORE.h5 [--published CSV]`` prints the
comparison for a store written by the importer.
"""

from __future__ import annotations

import argparse
import csv
import sys
from pathlib import Path

import numpy as np

from stars.datasets.navwareset import BEHAVIOURS, ROBOTS, SCENARIOS
from stars.errors import UserError

METRICS = ("Vavg", "PLavg", "PSC", "DHmin")
PUBLISHED_COLUMNS = {"Vavg": "Vavg[1]", "PLavg": "PLavg (avg) [1]", "PSC": "PSC [2]",
                     "DHmin": "DHmin avg [3]"}


def stitch(scenarios) -> dict[str, tuple[np.ndarray, np.ndarray, tuple[int, int, int], float]]:
    """Rebuild every source track from its windows: ``{source: (tracks, valid, labels, rate)}``.

    Windows of one track sample the same grid, so overlapping windows agree and their union is
    the whole resampled track.
    """
    out: dict = {}
    for s in scenarios:
        src = s.meta["source"]
        if src not in out:
            k = int(s.meta["track_steps"])
            lab = (s.graph_labels["scenario"], s.graph_labels["robot_model"], s.graph_labels["behaviour"])
            out[src] = (np.zeros((s.num_agents, k, 3), np.float32), np.zeros((s.num_agents, k), bool), lab, s.rate)
        tr, ok, _, _ = out[src]
        a = int(s.meta["start_step"])
        b = min(a + s.num_steps, tr.shape[1])
        sl = s.valid[:, : b - a]
        tr[:, a:b][sl] = s.tracks[:, : b - a][sl]
        ok[:, a:b] |= sl
    return out


def group_metrics(scenarios) -> dict[tuple[int, int, int], dict[str, float]]:
    """Per (scenario, robot_model, behaviour), aggregated as the notebook does: Vavg (total path
    / total duration), PLavg (mean path length per track), PSC (mean over tracks, %), DHmin
    (mean over tracks of the minimum clearance) and the number of tracks.

    Per-track figures are :func:`stars.labels.robot_metrics` (the one implementation). A track
    where nobody is ever seen has no PSC (NaN there); the notebook sets it to 0 and keeps it
    in the mean, so it counts as 0 here; its DHmin is left out of the mean, as the notebook
    does (``np.nanmean``).
    """
    from stars.labels import robot_metrics

    per: dict[tuple[int, int, int], list[dict]] = {}
    for tr, ok, lab, rate in stitch(scenarios).values():
        per.setdefault(lab, []).append(robot_metrics(tr, ok, 0, rate))
    out = {}
    for lab, ms in per.items():
        dist = sum(m["path_length"] for m in ms)
        dur = sum(m["duration"] for m in ms)
        dh = [m["min_clearance"] for m in ms if np.isfinite(m["min_clearance"])]
        out[lab] = {"Vavg": dist / dur if dur > 0 else 0.0,
                    "PLavg": float(np.mean([m["path_length"] for m in ms])),
                    "PSC": float(np.mean([np.nan_to_num(m["psc_violation_pct"], nan=0.0) for m in ms])),
                    "DHmin": float(np.mean(dh)) if dh else float("nan"),
                    "tracks": len(ms)}
    return out


def read_published(path: Path) -> dict[tuple[int, int, int], dict[str, float]]:
    """``NavWareSet_Quantitative_Analysis_Results.csv`` keyed like :func:`group_metrics`."""
    path = Path(path)
    with open(path, newline="", encoding="utf-8") as f:
        rows = list(csv.DictReader(f))
    out = {}
    for ln, r in enumerate(rows, start=2):
        try:
            sc = SCENARIOS.index(r["Scenario"].strip().lower().replace(" ", "_"))
            rb = ROBOTS.index(r["Robot"].strip().lower())
            bh = BEHAVIOURS.index(r["Robot Behavior"].strip().lower().replace("-", "_"))
            out[(sc, rb, bh)] = {k: float(r[c]) for k, c in PUBLISHED_COLUMNS.items()}
        except (KeyError, ValueError) as e:
            raise UserError(f"{path}:{ln}: cannot read published metrics ({e})") from None
    return out


def compare(scenarios, published: Path) -> list[dict]:
    """One row per published group: ours, theirs and the relative error of every metric."""
    ours = group_metrics(scenarios)
    rows = []
    for key, ref in sorted(read_published(published).items()):
        row = {"scenario": SCENARIOS[key[0]], "robot": ROBOTS[key[1]], "behaviour": BEHAVIOURS[key[2]]}
        mine = ours.get(key)
        row["tracks"] = mine["tracks"] if mine else 0
        for m in METRICS:
            row[m] = mine[m] if mine else float("nan")
            row[m + "_published"] = ref[m]
            row[m + "_rel_err"] = (row[m] - ref[m]) / ref[m] if ref[m] else float("nan")
        rows.append(row)
    return rows


def format_table(rows: list[dict]) -> str:
    """The comparison as a Markdown table (ours / published, relative error in %)."""
    head = "| scenario | robot | behaviour | tracks | " + " | ".join(
        f"{m} ours / published (err)" for m in METRICS) + " |"
    lines = [head, "|" + "---|" * (4 + len(METRICS))]
    for r in rows:
        cells = [f"{r[m]:.3f} / {r[m + '_published']:.3f} ({100 * r[m + '_rel_err']:+.1f}%)" for m in METRICS]
        lines.append(f"| {r['scenario']} | {r['robot']} | {r['behaviour']} | {r['tracks']} | " + " | ".join(cells) + " |")
    worst = max((abs(r[m + "_rel_err"]) for r in rows for m in METRICS), default=float("nan"))
    lines.append("")
    lines.append(f"largest relative error: {100 * worst:.1f}%")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    """Print the published-metric comparison for an existing store."""
    p = argparse.ArgumentParser(prog="python -m stars.datasets.navwareset_metrics",
                                description="compare a NavWareSet store's robot metrics with the published table")
    p.add_argument("store", type=Path)
    p.add_argument("--published", type=Path, required=True,
                   help="NavWareSet_Quantitative_Analysis_Results.csv (in the NavWareSet folder)")
    a = p.parse_args(argv)
    from stars.store import Store

    try:
        with Store(a.store) as st:
            table = format_table(compare([st[i] for i in range(len(st))], a.published))
    except UserError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    print(table)
    return 0


if __name__ == "__main__":
    sys.exit(main())
