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


def paired_gaps(psummary, random_of: dict, fold: str | None = None) -> list[dict]:
    """Pretrained minus its random encoder, paired by pretraining seed.

    For every ``{random row: STARS row}`` of ``random_of`` measured over the same pretraining
    seeds, per task, metric and fraction: ``per_seed`` = each seed's mean over label seeds of the
    STARS row minus that of the random encoder drawn from the same seed, and their ``mean`` and
    ``std`` (ddof 0). Pairing removes what a seed shares between the two (its label subsets are
    the same; so is the scaler), so this std is what the *gain* varies with pretraining.
    """
    look = lookup(psummary, fold)
    out = []
    for rnd, stars in random_of.items():
        for (m, t, k, f), a in look.items():
            if m != stars or (rnd, t, k, f) not in look:
                continue
            b = look[(rnd, t, k, f)]
            if a["pretrain_seeds"] != b["pretrain_seeds"]:
                continue
            d = np.asarray(a["per_seed"]) - np.asarray(b["per_seed"])
            out.append(dict(method=stars, random=rnd, task=t, metric=k, fraction=f,
                            pretrain_seeds=a["pretrain_seeds"], per_seed=[float(x) for x in d],
                            mean=float(d.mean()), std=float(d.std())))
    return out


def paired_gap_table(res, task, psummary, fold: str | None = None) -> str:
    """Markdown: one row per STARS method with a seed-paired random encoder, mean ± std of the
    paired gaps of the headline per fraction (empty when there is none)."""
    gaps = [g for g in paired_gaps(psummary, res.random_of, fold)
            if g["task"] == task.name and g["metric"] == task.headline]
    if not gaps:
        return ""
    by = {(g["method"], g["fraction"]): g for g in gaps}
    fr = res.fractions
    lines = ["| Method minus its random encoder | pretraining seeds | " + " | ".join(pct(f) for f in fr) + " |",
             "|---|---|" + "---|" * len(fr)]
    for m in [m for m in res.methods if any((m, f) in by for f in fr)]:
        g0 = next(by[(m, f)] for f in fr if (m, f) in by)
        cells = [f"{by[(m, f)]['mean']:+.3f} ± {by[(m, f)]['std']:.3f}" if (m, f) in by else "" for f in fr]
        lines.append(f"| {_row(m, res.beyond_paper)} | {', '.join(map(str, g0['pretrain_seeds']))} | "
                     + " | ".join(cells) + " |")
    return "\n".join(lines)
