"""What an experiment measured: every row, the notes, and the out-of-fold predictions.

A :class:`TaskData` is one task under one protocol fold (the store's split is one fold named
``""``); :meth:`Results.add` scores a method's predictions ``[S, F, n_test]`` on it with
:func:`evaluation.metrics.task_metrics` and appends one row per metric, seed and fraction.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from evaluation.metrics import task_metrics
from evaluation.tasks import Items, Task


@dataclass
class TaskData:
    """A task's items and the seeds' nested subsets, shared by every method."""

    task: Task
    items: Items
    train: np.ndarray
    val: np.ndarray
    test: np.ndarray
    levels: np.ndarray
    """``[S, n_train]`` entry levels (:func:`evaluation.subsets.entry_levels`)."""
    num_fractions: int
    fold: str = ""
    """Held-out group of a leave-one-group-out fold (``""`` under the store's split)."""

    @property
    def y_train(self):
        return self.items.y[self.train]

    @property
    def y_val(self):
        return self.items.y[self.val]

    @property
    def y_test(self):
        return self.items.y[self.test]


@dataclass
class Results:
    """Every number of an experiment."""

    rows: list[dict] = field(default_factory=list)
    """``{method, task, metric, fraction, seed, value}``."""
    methods: list[str] = field(default_factory=list)
    tasks: list[Task] = field(default_factory=list)
    fractions: list[float] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)
    """What was skipped and why, and other remarks for the report."""
    latent_stats: list[dict] = field(default_factory=list)
    """``{method, task, silhouette, knn_accuracy, k, png}``."""
    extra: dict = field(default_factory=dict)

    folds: dict[str, list[str]] = field(default_factory=dict)
    """Leave-one-group-out: ``{task: [held-out groups scored]}`` (empty under the store's split)."""
    oof: dict[tuple, list] = field(default_factory=dict, repr=False)
    """Leave-one-group-out: ``{(method, task): [(fold data, preds, scores, seeds)]}``, the
    out-of-fold predictions :meth:`add_pooled` scores at once."""

    def add(self, method: str, td: TaskData, preds: np.ndarray, seeds: list[int],
            scores: np.ndarray | None = None):
        """Score ``preds [S, F, n_test]`` (and positive-class ``scores``, pair tasks) and append the rows.

        Rows of a leave-one-group-out fold carry ``fold`` (the held-out group).
        """
        t = td.task
        m = task_metrics(td.y_test, preds, t.classes, t.binary, t.subset,
                         scores=scores if t.level == "pair" else None)
        if method not in self.methods:
            self.methods.append(method)
        extra = {"fold": td.fold} if td.fold else {}
        if td.fold:
            self.oof.setdefault((method, t.name), []).append((td, preds, scores, list(seeds)))
        for name, v in m.items():
            for s, seed in enumerate(seeds):
                for f, frac in enumerate(self.fractions):
                    self.rows.append(dict(method=method, task=t.name, metric=name, fraction=frac,
                                          seed=int(seed), value=float(v[s, f]), **extra))

    def add_probe(self, method: str, td: TaskData, out: tuple, seeds: list[int]):
        """:meth:`add` for a probe's ``(predictions, scores)``."""
        self.add(method, td, out[0], seeds, out[1])

    def add_fold_means(self):
        """Rows ``fold = "mean"``: per method, task, metric, fraction and seed, the mean over the folds."""
        acc: dict[tuple, list[float]] = {}
        for r in self.rows:
            if r.get("fold", "") not in ("", "mean", "pooled"):
                acc.setdefault((r["method"], r["task"], r["metric"], r["fraction"], r["seed"]), []).append(r["value"])
        for (m, t, k, f, s), v in acc.items():
            self.rows.append(dict(method=m, task=t, metric=k, fraction=f, seed=s,
                                  value=float(np.mean(v)), fold="mean"))


    def add_pooled(self):
        """Rows ``fold = "pooled"``: per method, task and seed, the out-of-fold predictions (and
        scores) of every held-out group concatenated and scored once.

        Only for a method scored on every fold of the task (with the same seeds); the AP only
        where every fold has scores.
        """
        for (method, task_name), parts in self.oof.items():
            if [p[0].fold for p in parts] != self.folds.get(task_name, []):
                continue
            seeds = parts[0][3]
            if any(p[3] != seeds for p in parts):
                continue
            t = parts[0][0].task
            y = np.concatenate([p[0].y_test for p in parts])
            preds = np.concatenate([np.asarray(p[1]) for p in parts], axis=-1)
            scores = None
            if t.level == "pair" and all(p[2] is not None for p in parts):
                scores = np.concatenate([np.asarray(p[2]) for p in parts], axis=-1)
            m = task_metrics(y, preds, t.classes, t.binary, t.subset, scores=scores)
            for name, v in m.items():
                for s, seed in enumerate(seeds):
                    for f, frac in enumerate(self.fractions):
                        self.rows.append(dict(method=method, task=task_name, metric=name, fraction=frac,
                                              seed=int(seed), value=float(v[s, f]), fold="pooled"))
