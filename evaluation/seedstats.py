"""Spread over pretraining seeds: how much the score of a method varies with its pretraining.

A method measured over a folder of ``stars pretrain --seeds`` runs has rows per pretraining
seed ``k`` and label-subset seed ``s``. The report's main tables pool all ``K x S`` rows (mean ±
std over both); :func:`pretrain_summary` separates the two sources: per pretraining seed the
mean over its label seeds (and, under kfold's pooled rows, repetitions), then the mean and the
standard deviation (ddof = 0, as every ± of the report) of those ``K`` means. That std is what
pretraining itself varies, which the label seeds cannot show (at 100% of the labels they give
one probe and a std of 0).
"""

from __future__ import annotations

import numpy as np

from evaluation.fmt import pct
from evaluation.fmt import row as _row


def pretrain_summary(res) -> list[dict]:
    """``{method, task, metric, fraction, [fold], pretrain_seeds, per_seed, mean, std, n}`` per
    method with ``pretrain_seed`` rows, task, metric, fraction (and fold)."""
    groups: dict[tuple, dict[int, list[float]]] = {}
    for r in res.rows:
        if "pretrain_seed" in r:
            key = (r["method"], r["task"], r["metric"], r["fraction"], r.get("fold"))
            groups.setdefault(key, {}).setdefault(int(r["pretrain_seed"]), []).append(r["value"])
    out = []
    for (m, t, k, f, fold), per in groups.items():
        seeds = sorted(per)
        means = np.array([np.mean(per[s]) for s in seeds], np.float64)
        row = dict(method=m, task=t, metric=k, fraction=f, pretrain_seeds=seeds,
                   per_seed=[float(x) for x in means], mean=float(means.mean()), std=float(means.std()),
                   n=len(seeds))
        if fold is not None:
            row["fold"] = fold
        out.append(row)
    return out


def lookup(psummary, fold: str | None) -> dict:
    """``{(method, task, metric, fraction): row}`` of one fold (``None`` or ``""``: the store's split)."""
    fold = fold or None
    return {(s["method"], s["task"], s["metric"], s["fraction"]): s for s in psummary if s.get("fold") == fold}


def pretrain_table(res, task, psummary, fold: str | None) -> str:
    """Markdown: method x fraction, mean ± std over pretraining seeds of the headline, and each
    seed's mean at the largest fraction (empty when no method of the task has pretraining seeds)."""
    look = lookup(psummary, fold)
    metric, fr = task.headline, res.fractions
    methods = [m for m in res.methods if (m, task.name, metric, fr[0]) in look]
    if not methods:
        return ""
    lines = ["| Method | pretraining seeds | " + " | ".join(pct(f) for f in fr) + " |",
             "|---|---|" + "---|" * len(fr)]
    for m in methods:
        s0 = look[(m, task.name, metric, fr[0])]
        cells = [f"{look[(m, task.name, metric, f)]['mean']:.3f} ± {look[(m, task.name, metric, f)]['std']:.3f}"
                 for f in fr]
        lines.append(f"| {_row(m, res.beyond_paper)} | {', '.join(map(str, s0['pretrain_seeds']))} | "
                     + " | ".join(cells) + " |")
    last = fr[-1]
    per = ["", f"Each pretraining seed's mean over label seeds at {pct(last)} of the labels:", "",
           "| Method | " + " | ".join(f"seed {s}" for s in look[(methods[0], task.name, metric, last)]["pretrain_seeds"])
           + " |"]
    per.append("|---|" + "---|" * len(look[(methods[0], task.name, metric, last)]["pretrain_seeds"]))
    for m in methods:
        s = look[(m, task.name, metric, last)]
        if s["pretrain_seeds"] != look[(methods[0], task.name, metric, last)]["pretrain_seeds"]:
            continue  # another seed set: its row is in the table above
        per.append(f"| {_row(m, res.beyond_paper)} | " + " | ".join(f"{v:.3f}" for v in s["per_seed"]) + " |")
    return "\n".join(lines + per)
