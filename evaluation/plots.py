"""The data-efficiency plot of a task: headline against the labelled fraction, one line per method.

Every method keeps its colour across reports (:mod:`evaluation.style`); the band is the mean ±
std over seeds, clipped to [0, 1] (the metric's range); a dotted black line marks the task's
chance level (:mod:`evaluation.chance`) when it is known. A row beyond the paper (the edge-aware
readout) says so in the legend.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from evaluation.fmt import METRIC_NAMES, pct
from evaluation.style import CHANCE_COLOUR, method_style


def efficiency_figure(res, task, look: dict, fold_label: str = "", chance: float | None = None):
    """The figure (matplotlib, Agg) of ``task`` from ``look`` (``{(method, task, metric, fraction):
    summary row}`` of the headline fold)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    shown = [m for m in res.methods if (m, task.name, task.headline, res.fractions[0]) in look]
    many = len(shown) > 8  # legend beside the axes
    fig, ax = plt.subplots(figsize=(9.5 if many else 6.5, 4.2))
    x = np.asarray(res.fractions) * 100
    for m in shown:
        mean = np.array([look[(m, task.name, task.headline, f)]["mean"] for f in res.fractions])
        std = np.array([look[(m, task.name, task.headline, f)]["std"] for f in res.fractions])
        st = method_style(m)
        ax.plot(x, mean, marker=st["marker"], linestyle=st["linestyle"], color=st["color"],
                label=m + (" (beyond the paper)" if m in getattr(res, "beyond_paper", {}) else ""))
        ax.fill_between(x, np.clip(mean - std, 0.0, 1.0), np.clip(mean + std, 0.0, 1.0), alpha=0.15,
                        color=st["color"])
    if chance is not None:
        ax.axhline(chance, color=CHANCE_COLOUR, linestyle=":", linewidth=1.2, label=f"chance ({chance:.3f})")
    if len(x) > 1:
        ax.set_xscale("log")
        ax.minorticks_off()  # the fractions are the ticks (no "3 x 10^1" between them)
    ax.set_xticks(x)
    ax.set_xticklabels([pct(f) for f in res.fractions])
    ax.set_xlabel("labelled training data")
    ax.set_ylabel(METRIC_NAMES.get(task.headline, task.headline) + fold_label)
    ax.set_title(task.label)
    ax.grid(alpha=0.3)
    if many:
        ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0))
    else:
        ax.legend(fontsize=7, loc="best")
    fig.tight_layout()
    return fig


def save_figure(fig, out: Path) -> Path:
    import matplotlib.pyplot as plt

    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out
