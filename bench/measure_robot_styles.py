"""Robot label shares of a generated mix, overall and per robot style profile.

Runs ``stars generate`` (``--robot-style varied`` unless told otherwise) into a temporary store
and prints, for each of competence, surprise and intention, the share of "high" windows and the
minority share, overall and per profile (``meta["robot_style"]``), plus the joint counts:

    .venv/bin/python bench/measure_robot_styles.py --count 400 --seed 0
    .venv/bin/python bench/measure_robot_styles.py --count 400 --seed 0 --robot-style family
    .venv/bin/python bench/measure_robot_styles.py --scenarios crowd_navigation,robot_crowding

Every extra option goes to ``stars generate`` as it is.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
from collections import Counter, defaultdict
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from stars.cli import main  # noqa: E402
from stars.vocab import ROBOT_LABELS  # noqa: E402


def shares(path: Path) -> tuple[dict, dict]:
    """``({profile: [[c, s, i], ...]}, {"windows": n})`` from a store's graph labels and meta."""
    from stars.store import Store

    rows = defaultdict(list)
    with Store(path) as st:
        labels = {k: st.graph_label_array(k) for k in ROBOT_LABELS}
        for i in range(len(st)):
            prof = st[i].meta.get("robot_style", "(family)")
            rows[prof].append(tuple(int(labels[k][i]) for k in ROBOT_LABELS))
    return rows, {"windows": sum(len(v) for v in rows.values())}


def report(rows: dict) -> str:
    allr = [r for v in rows.values() for r in v]
    out = [f"{'profile':<12} {'windows':>7} " + " ".join(f"{k + ' high':>16}" for k in ROBOT_LABELS)]

    def line(name, rs):
        n = len(rs)
        hi = [sum(r[j] for r in rs) / max(n, 1) for j in range(len(ROBOT_LABELS))]
        return f"{name:<12} {n:>7} " + " ".join(f"{h:>16.3f}" for h in hi)

    for name in sorted(rows):
        out.append(line(name, rows[name]))
    out.append(line("all", allr))
    n = max(len(allr), 1)
    mino = {k: min(sum(r[j] for r in allr), n - sum(r[j] for r in allr)) / n for j, k in enumerate(ROBOT_LABELS)}
    out.append("minority share: " + ", ".join(f"{k} {v:.3f}" for k, v in mino.items()))
    joint = Counter(allr)
    out.append("joint (competence, surprise, intention): "
               + ", ".join(f"{''.join(map(str, k))} {v}" for k, v in sorted(joint.items())))
    return "\n".join(out)


def run(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--count", default="400")
    ap.add_argument("--seed", default="0")
    ap.add_argument("--json", action="store_true", help="print the per-profile label rows as JSON too")
    args, extra = ap.parse_known_args(argv)
    with tempfile.TemporaryDirectory() as d:
        out = Path(d) / "s.h5"
        rc = main(["generate", "--count", args.count, "--seed", args.seed, "--no-progress", *extra, "--out", str(out)])
        if rc:
            return rc
        rows, _ = shares(out)
    print(report(rows))
    if args.json:
        print(json.dumps({k: v for k, v in rows.items()}))
    return 0


if __name__ == "__main__":
    sys.exit(run())
