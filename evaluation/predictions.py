"""Scoring per-item predictions made elsewhere (e.g. the SocialNav-SUB VLMs) with our metrics.

CSV format (header required; one row per item):

- ``prediction``: the predicted class name;
- ``reference``: the reference answer — one class name, or several raters' answers separated by
  ``;`` (``avoid;avoid;follow``), whose shares are the reference distribution of the probability
  of agreement (PA); the per-class F1 uses the most frequent answer (ties: the first listed);
- optional ``method`` (default ``predictions``) and ``task`` (default ``task``) group the rows;
- optional ``item``: an identifier, only checked for duplicates within a method and task.

Classes are the union of the names that occur, sorted, unless given (``--classes``). A task with
two classes, one of them named in ``--positive``, is scored by the F1 of that class; otherwise by
the macro F1 over ``--macro-classes`` (default: all).
"""

from __future__ import annotations

import csv
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from evaluation.metrics import reference_shares, task_metrics
from stars.errors import UserError


def read_predictions(path) -> list[dict]:
    path = Path(path)
    if not path.exists():
        raise UserError(f"{path}: predictions file not found")
    with path.open(newline="") as fh:
        reader = csv.DictReader(fh)
        if reader.fieldnames is None:
            raise UserError(f"{path}: empty file")
        fields = [f.strip() for f in reader.fieldnames]
        for need in ("prediction", "reference"):
            if need not in fields:
                raise UserError(f"{path}: missing column {need!r} (columns: {fields})")
        rows = []
        for k, r in enumerate(reader, start=2):
            r = {(a or "").strip(): (b or "").strip() for a, b in r.items()}
            if not r["prediction"] or not r["reference"]:
                raise UserError(f"{path}, line {k}: empty prediction or reference")
            r["_line"] = k
            rows.append(r)
    if not rows:
        raise UserError(f"{path}: no rows")
    return rows


def score_predictions(path, classes: Sequence[str] | None = None, macro_classes: Sequence[str] | None = None,
                      positive: str | None = None) -> list[dict]:
    """Rows ``{method, task, metric, value, n}`` for every method and task of the file."""
    rows = read_predictions(path)
    groups: dict[tuple[str, str], list[dict]] = {}
    for r in rows:
        groups.setdefault((r.get("method") or "predictions", r.get("task") or "task"), []).append(r)
    out = []
    for (method, task), rs in sorted(groups.items()):
        answers = [[a.strip() for a in r["reference"].split(";") if a.strip()] for r in rs]
        names = sorted({r["prediction"] for r in rs} | {a for ans in answers for a in ans})
        cls = list(classes) if classes else names
        index = {c: k for k, c in enumerate(cls)}
        for r, ans in zip(rs, answers, strict=True):
            for c in [r["prediction"], *ans]:
                if c not in index:
                    raise UserError(f"{path}, line {r['_line']}: class {c!r} not in {cls}")
        ids = [r.get("item") for r in rs if r.get("item")]
        if len(ids) != len(set(ids)):
            dup = next(i for i in ids if ids.count(i) > 1)
            raise UserError(f"{path}: item {dup!r} appears twice for method {method!r}, task {task!r}")
        width = max(len(a) for a in answers)
        a = np.full((len(rs), width), -1, np.int64)
        for i, ans in enumerate(answers):
            a[i, :len(ans)] = [index[c] for c in ans]
        shares = reference_shares(a, len(cls))
        # majority answer, ties to the first listed
        counts = shares * np.array([len(x) for x in answers])[:, None]
        first_pos = np.full((len(rs), len(cls)), width, np.int64)
        for i, ans in enumerate(answers):
            for p, c in enumerate(ans):
                first_pos[i, index[c]] = min(first_pos[i, index[c]], p)
        y_true = np.lexsort((first_pos, -counts), axis=1)[:, 0] if len(cls) > 1 else np.zeros(len(rs), np.int64)
        y_pred = np.array([index[r["prediction"]] for r in rs])
        binary = len(cls) == 2 and positive is not None and positive in cls
        if binary and cls.index(positive) != 1:
            cls = cls[::-1]
            y_true, y_pred, shares = 1 - y_true, 1 - y_pred, shares[:, ::-1]
        subset = None
        if macro_classes:
            bad = [c for c in macro_classes if c not in cls]
            if bad:
                raise UserError(f"--macro-classes: {bad} not among the classes {cls}")
            subset = [cls.index(c) for c in macro_classes]
        m = task_metrics(y_true, y_pred, cls, binary, subset, shares=shares)
        for k, v in m.items():
            out.append(dict(method=method, task=task, metric=k, value=float(v), n=len(rs)))
    return out
