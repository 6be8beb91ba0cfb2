"""The report's opening summary: the headline per task, its chance level, and automatic caveats.

Each task is read at its headline (the store's split, or the mean or pooled figure of the fold
protocols) from the numbers the report already computed (:class:`TaskView`). The caveats:

- ``baseline-above``: a baseline (any row that is neither STARS nor a random encoder) has a
  higher mean than the best STARS row at some label fraction; names both and the gap, at the
  largest gap, and whether the 95% bootstrap intervals there overlap;
- ``random-within-noise``: a random encoder (the run's architecture, untrained) is within noise
  of its pretrained run, or above it. *Within noise* at a fraction means at least one of: their
  95% bootstrap intervals overlap; the gap is at most the two seed stds combined
  (``sqrt(s_a^2 + s_b^2)``); the gap is at most their stds over pretraining seeds combined;
- ``at-chance``: no STARS row scores above the chance level (:mod:`evaluation.chance`);
- ``dominant-class``: one class holds more than :data:`DOMINANT` of the task's items;
- ``missing-classes``: a split (train, validation, test) has no item of some class; under the
  fold protocols, the training items of some folds lack a class.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from evaluation.fmt import METRIC_NAMES, beyond_footnote, md, pct, row

DOMINANT = 0.9
"""A class holding more than this share of a task's items gets a caveat."""
TOL = 5e-4
"""Means closer than this are equal (the report prints three decimals)."""


@dataclass
class TaskView:
    """One task's headline numbers, as the report shows them."""

    task: object
    fractions: list[float]
    mean: dict[str, np.ndarray]
    """``{method: [F]}`` mean of the headline."""
    std: dict[str, np.ndarray]
    """``{method: [F]}`` std over seeds (label seeds, and pretraining seeds where there are some)."""
    ci: dict[tuple[str, float], tuple[float, float]] = field(default_factory=dict)
    """``{(method, fraction): (lo, hi)}`` 95% bootstrap interval."""
    pretrain_std: dict[str, np.ndarray] = field(default_factory=dict)
    """``{method: [F]}`` std over pretraining seeds of the per-seed means."""
    chance: float | None = None


def is_stars(m: str) -> bool:
    return m.startswith("STARS-")


def is_random_encoder(m: str) -> bool:
    return m.startswith("Random encoder")


def _ci(v: TaskView, m: str, f: float):
    c = v.ci.get((m, f))
    return c if c is not None and np.isfinite(c).all() else None


def _overlap(v: TaskView, a: str, b: str, f: float) -> bool | None:
    ca, cb = _ci(v, a, f), _ci(v, b, f)
    if ca is None or cb is None:
        return None
    return ca[0] <= cb[1] and cb[0] <= ca[1]


def _best(v: TaskView, methods: list[str], k: int) -> tuple[str, float]:
    m = max(methods, key=lambda x: v.mean[x][k])
    return m, float(v.mean[m][k])


def baseline_above(v: TaskView) -> dict | None:
    stars = [m for m in v.mean if is_stars(m)]
    others = [m for m in v.mean if not is_stars(m) and not is_random_encoder(m)]
    if not stars or not others:
        return None
    above = []
    for k, f in enumerate(v.fractions):
        s, ms = _best(v, stars, k)
        b, mb = _best(v, others, k)
        if mb > ms + TOL:
            above.append((mb - ms, f, b, mb, s, ms))
    if not above:
        return None
    gap, f, b, mb, s, ms = max(above)
    names = sorted({a[2] for a in above})
    who = f"{names[0]} scores" if len(names) == 1 else "a baseline scores"
    at = ", ".join(pct(a[1]) + ("" if len(names) == 1 else f" ({a[2]})") for a in sorted(above, key=lambda a: a[1]))
    ov = _overlap(v, b, s, f)
    noise = "" if ov is None else ("; their 95% intervals overlap" if ov else "; their 95% intervals do not overlap")
    text = (f"**{v.task.name}**: {md(who)} above every STARS row at {len(above)} of {len(v.fractions)} label "
            f"fractions ({at}); the largest gap, at {pct(f)}: {md(b)} {mb:.3f} vs {md(s)} {ms:.3f} "
            f"(+{gap:.3f}{noise}).")
    return dict(kind="baseline-above", task=v.task.name, baseline=b, stars=s, fraction=f, gap=float(gap),
                fractions=[a[1] for a in sorted(above, key=lambda a: a[1])], text=text)


def _within(v: TaskView, r: str, s: str, k: int, f: float) -> list[str]:
    """The measures by which ``r`` and ``s`` are within noise at fraction ``k`` (empty: apart)."""
    gap = abs(float(v.mean[r][k] - v.mean[s][k]))
    why = []
    if _overlap(v, r, s, f):
        why.append("overlapping 95% intervals")
    if gap <= np.hypot(v.std[r][k], v.std[s][k]) + TOL:
        why.append("the seed std")
    if (r in v.pretrain_std or s in v.pretrain_std) and gap <= np.hypot(
            v.pretrain_std.get(r, np.zeros(len(v.fractions)))[k],
            v.pretrain_std.get(s, np.zeros(len(v.fractions)))[k]) + TOL:
        why.append("the std over pretraining seeds")
    return why


def random_within_noise(v: TaskView, random_of: dict[str, str]) -> list[dict]:
    out = []
    for r, s in random_of.items():
        if r not in v.mean or s not in v.mean:
            continue
        within, above, how = [], [], []
        for k, f in enumerate(v.fractions):
            why = _within(v, r, s, k, f)
            d = float(v.mean[r][k] - v.mean[s][k])
            if why:
                within.append((f, d))
                how += [w for w in why if w not in how]
            elif d > TOL:
                above.append((f, float(v.mean[r][k]), float(v.mean[s][k])))
        if not within and not above:
            continue
        parts = []
        if within:
            gaps = [d for _, d in within]
            span = f"{gaps[0]:+.3f}" if len(gaps) == 1 else f"from {min(gaps):+.3f} to {max(gaps):+.3f}"
            parts.append(f"within noise of {md(s)} at {', '.join(pct(f) for f, _ in within)} (gap {span}; "
                         f"within noise by {', '.join(how)})")
        if above:
            parts.append("above it beyond noise at " + ", ".join(f"{pct(f)} ({a:.3f} vs {b:.3f})" for f, a, b in above))
        text = (f"**{v.task.name}**: {md(r)}, the untrained architecture, is " + " and ".join(parts)
                + ": pretraining shows no gain there.")
        out.append(dict(kind="random-within-noise", task=v.task.name, random=r, stars=s,
                        within=[f for f, _ in within], above=[a[0] for a in above], text=text))
    return out


def at_chance(v: TaskView) -> dict | None:
    stars = [m for m in v.mean if is_stars(m)]
    if v.chance is None or not stars:
        return None
    low = [f for k, f in enumerate(v.fractions) if _best(v, stars, k)[1] <= v.chance + TOL]
    if not low:
        return None
    return dict(kind="at-chance", task=v.task.name, fractions=low, chance=v.chance,
                text=f"**{v.task.name}**: no STARS row scores above the chance level ({v.chance:.3f}) at "
                     f"{', '.join(pct(f) for f in low)}.")


def dominant_class(task, counts: dict) -> dict | None:
    allc = np.asarray(counts.get("all", []), np.int64)
    if not allc.size or allc.sum() == 0:
        return None
    c = int(allc.argmax())
    share = allc[c] / allc.sum()
    if share <= DOMINANT:
        return None
    return dict(kind="dominant-class", task=task.name, cls=task.classes[c], share=float(share),
                items=int(allc.sum()),
                text=f"**{task.name}**: class {task.classes[c]!r} holds {share:.1%} of the task's {int(allc.sum())} "
                     "items: a constant guess is already close to a high accuracy, and the other classes' "
                     "scores rest on few items.")


SPLIT_NAMES = {"train": "training", "val": "validation", "test": "test"}


def missing_classes(task, counts: dict, protocol: str) -> dict | None:
    folds = counts.get("folds", {})
    if protocol == "split" and "" in folds:
        parts = []
        for part in ("train", "val", "test"):
            miss = [task.classes[c] for c, n in enumerate(folds[""][part]) if n == 0]
            if miss:
                parts.append(f"the {SPLIT_NAMES[part]} split has no item of {', '.join(map(repr, miss))}")
        if not parts:
            return None
        return dict(kind="missing-classes", task=task.name,
                    text=f"**{task.name}**: " + "; ".join(parts) + " (a class the probe never saw, or cannot be "
                         "scored on, caps what any method shows).")
    lacking: dict[str, int] = {}
    for f in folds.values():
        for c, n in enumerate(f["train"]):
            if n == 0:
                lacking[task.classes[c]] = lacking.get(task.classes[c], 0) + 1
    if not lacking:
        return None
    return dict(kind="missing-classes", task=task.name,
                text=f"**{task.name}**: the training items of some folds lack a class ("
                     + ", ".join(f"{c!r}: {k} of {len(folds)} folds" for c, k in lacking.items())
                     + "); their probes cannot predict it.")


def caveats(res, views: list[TaskView]) -> list[dict]:
    """Every caveat of the report, task by task (``{kind, task, text, ...}``)."""
    out = []
    for v in views:
        t = v.task
        found = [baseline_above(v), *random_within_noise(v, res.random_of), at_chance(v),
                 dominant_class(t, res.class_counts.get(t.name, {})),
                 missing_classes(t, res.class_counts.get(t.name, {}), res.protocol)]
        out += [c for c in found if c is not None]
    return out


def _best_cell(v: TaskView, methods: list[str], k: int, beyond=(), shown=None) -> str:
    if not methods:
        return "-"
    m, x = _best(v, methods, k)
    if shown is not None:
        shown.append(m)
    return f"{row(m, beyond)} {x:.3f}"


def summary_markdown(res, views: list[TaskView], found: list[dict]) -> str:
    """The opening section: per task its chance level and best rows at the smallest and largest
    fraction, then the caveats."""
    fr = res.fractions
    ks = sorted({0, len(fr) - 1})
    head = "| Task | headline | chance | " + " | ".join(f"{pct(fr[k])}: best STARS | {pct(fr[k])}: best other"
                                                        for k in ks) + " |"
    lines = ["## Summary", "", head, "|---|---|---|" + "---|---|" * len(ks)]
    beyond, shown = getattr(res, "beyond_paper", {}), []
    for v in views:
        stars = [m for m in v.mean if is_stars(m)]
        others = [m for m in v.mean if not is_stars(m)]
        ch = "-" if v.chance is None else f"{v.chance:.3f}"
        cells = [f"{_best_cell(v, stars, k, beyond, shown)} | {_best_cell(v, others, k, beyond, shown)}"
                 for k in ks]
        metric = METRIC_NAMES.get(v.task.headline, v.task.headline)
        lines.append(f"| {v.task.name} | {metric} | {ch} | " + " | ".join(cells) + " |")
    lines += ["", "Chance: the headline of the best predictor that ignores its input (best constant "
              "class or stratified guess; average precision: the positive share), on the scored items.", ""]
    if any(m in beyond for m in shown):
        lines += [beyond_footnote(list(dict.fromkeys(shown)), beyond), ""]
    if found:
        lines += ["Caveats (found automatically):", ""] + [f"- {c['text']}" for c in found]
    else:
        lines += ["Caveats (found automatically): none of the checks fired (a baseline above STARS, a random "
                  "encoder within noise of its run, STARS at chance, a class above 90% of a task's items, a "
                  "split missing a class)."]
    return "\n".join(lines) + "\n"
