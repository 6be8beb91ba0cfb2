"""What a ``stars generate`` run kept: label counts, cause/observed agreement (overall, per class,
per family) and the robot labels' shares (:class:`Summary`), and the per-window checks it uses."""

from __future__ import annotations

import numpy as np

from stars.vocab import ACTIONS, NODE_LABEL_CAUSE, NODE_LABEL_OBSERVED, ROBOT_LABELS

AGREEMENT_WARN = 0.9
"""Per-family, per-class cause/observed agreement below which ``stars generate`` warns."""
AGREEMENT_MIN_PEDESTRIANS = 20
"""Classes with fewer labelled pedestrians in a family are not warned about (too few to tell)."""


def agrees(sc) -> bool:
    """Every labelled pedestrian's observed label equals its cause (``--agree-only`` keeps it)."""
    c, o = sc.node_labels[NODE_LABEL_CAUSE], sc.node_labels[NODE_LABEL_OBSERVED]
    lab = o >= 0
    return bool(np.array_equal(c[lab], o[lab]))


def _confusion(sc) -> np.ndarray:
    cm = np.zeros((len(ACTIONS), len(ACTIONS)), np.int64)
    c, o = sc.node_labels[NODE_LABEL_CAUSE], sc.node_labels[NODE_LABEL_OBSERVED]
    ok = (c >= 0) & (o >= 0)
    np.add.at(cm, (c[ok], o[ok]), 1)
    return cm


def _per_class(cm: np.ndarray) -> dict:
    return {m: (float(cm[i, i] / cm[i].sum()) if cm[i].sum() else None) for i, m in enumerate(ACTIONS)}


class Summary:
    """Running label counts and cause/observed agreement (overall and per family)."""

    def __init__(self):
        self.confusion = np.zeros((len(ACTIONS), len(ACTIONS)), np.int64)
        self.family_confusion: dict[str, np.ndarray] = {}
        """Per family, the confusion of its kept windows."""
        self.rejected: dict[str, np.ndarray] = {}
        """Per family, the confusion of the windows ``--agree-only`` dropped (for its error)."""
        self.families: dict[str, int] = {}
        self.graph = {k: [0, 0] for k in ROBOT_LABELS}
        self.windows = 0
        self.dropped = 0
        self.tried = 0
        """Window indices looked at (kept or dropped)."""
        self.empty = 0
        """Later windows of an episode not written: no step saw two agents together."""
        self.agents: list[int] = []

    def add(self, sc):
        self.windows += 1
        self.tried += 1
        self.agents.append(int(sc.tracks.shape[0]))
        fam = sc.meta["family"]
        self.families[fam] = self.families.get(fam, 0) + 1
        cm = _confusion(sc)
        self.confusion += cm
        self.family_confusion[fam] = self.family_confusion.get(fam, 0) + cm
        for k, v in sc.graph_labels.items():
            if v >= 0:
                self.graph[k][v] += 1

    def drop(self, sc):
        """``sc`` disagreed under ``--agree-only``."""
        self.dropped += 1
        self.tried += 1
        fam = sc.meta["family"]
        self.rejected[fam] = self.rejected.get(fam, 0) + _confusion(sc)

    def merge(self, other: Summary):
        """Add ``other``'s counts (a later shard's)."""
        self.confusion += other.confusion
        for own, theirs in ((self.family_confusion, other.family_confusion), (self.rejected, other.rejected)):
            for fam, cm in theirs.items():
                own[fam] = own.get(fam, 0) + cm
        for fam, n in other.families.items():
            self.families[fam] = self.families.get(fam, 0) + n
        for k, (lo, hi) in other.graph.items():
            self.graph[k][0] += lo
            self.graph[k][1] += hi
        self.windows += other.windows
        self.dropped += other.dropped
        self.tried += other.tried
        self.empty += other.empty
        self.agents.extend(other.agents)

    def low_agreement(self, threshold: float = AGREEMENT_WARN,
                      min_pedestrians: int = AGREEMENT_MIN_PEDESTRIANS) -> list[str]:
        """One line per family and class whose cause/observed agreement is below ``threshold``
        (classes with fewer than ``min_pedestrians`` labelled pedestrians in the family left out)."""
        out = []
        for fam in sorted(self.family_confusion):
            cm = self.family_confusion[fam]
            for i, m in enumerate(ACTIONS):
                n = int(cm[i].sum())
                if n >= min_pedestrians and cm[i, i] / n < threshold:
                    out.append(f"warning: {fam}: cause {m!r} agrees with the observed label for "
                               f"{cm[i, i] / n:.3f} of {n} pedestrians (below {threshold:g})")
        return out

    def disagreeing(self) -> str:
        """``family/class (n)`` of the pedestrians in dropped windows whose observed label
        differed from their cause, most first."""
        items = []
        for fam, cm in self.rejected.items():
            for i, m in enumerate(ACTIONS):
                n = int(cm[i].sum() - cm[i, i])
                if n:
                    items.append((-n, fam, m))
        return ", ".join(f"{fam}/{m} ({-n})" for n, fam, m in sorted(items)) or "none"

    def to_dict(self) -> dict:
        cm = self.confusion
        agree = _per_class(cm)
        return {
            "windows": self.windows, "dropped_disagreeing": self.dropped, "empty_windows": self.empty,
            "families": dict(sorted(self.families.items())),
            "cause_counts": {m: int(cm[i].sum()) for i, m in enumerate(ACTIONS)},
            "observed_counts": {m: int(cm[:, i].sum()) for i, m in enumerate(ACTIONS)},
            "agreement_per_class": agree,
            "agreement_per_family": {
                fam: {"agreement_per_class": _per_class(c),
                      "cause_counts": {m: int(c[i].sum()) for i, m in enumerate(ACTIONS)}}
                for fam, c in sorted(self.family_confusion.items())},
            "agreement": float(np.trace(cm) / max(cm.sum(), 1)),
            "confusion_rows_cause_cols_observed": cm.tolist(),
            "robot_labels_low_high": self.graph,
            "agents_per_window": ({"min": min(self.agents), "median": float(np.median(self.agents)),
                                   "max": max(self.agents)} if self.agents else None),
        }

    def text(self) -> str:
        d = self.to_dict()
        lines = [f"windows {d['windows']} (dropped as disagreeing: {d['dropped_disagreeing']})",
                 f"{'class':<13} {'cause':>7} {'observed':>9} {'agree':>7}"]
        for m in ACTIONS:
            a = d["agreement_per_class"][m]
            lines.append(f"{m:<13} {d['cause_counts'][m]:>7} {d['observed_counts'][m]:>9} "
                         f"{'-' if a is None else f'{a:.3f}':>7}")
        lines.append(f"overall agreement {d['agreement']:.3f}; robot labels (low, high): "
                     + ", ".join(f"{k} {v[0]}/{v[1]}" for k, v in d["robot_labels_low_high"].items()))
        return "\n".join(lines)
