"""What an experiment measured: every row, the notes, and the out-of-fold predictions.

A :class:`TaskData` is one task under one protocol fold (the store's split is one fold named
``""``); :meth:`Results.add` scores a method's predictions ``[S, F, n_test]`` on it with
:func:`evaluation.metrics.task_metrics` and appends one row per metric, seed and fraction.

A method measured over pretraining seeds (a folder of ``stars pretrain --seeds`` runs given as
one ``--run``) hands its runs' predictions stacked, ``[K S, F, n_test]``, with the pretraining
seed of each: its rows carry ``pretrain_seed`` beside the label-subset ``seed``, and its headline
interval resamples the test groups for the mean over all ``K S``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from evaluation.metrics import per_class_f1, task_metrics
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
    """Name of the fold: the held-out group (leave-one-group-out), ``r<repeat>f<k>`` (kfold);
    ``""`` under the store's split."""
    repeat: int = 0
    """Repetition of the k-fold partition the fold belongs to (0 otherwise)."""

    @property
    def y_train(self):
        return self.items.y[self.train]

    @property
    def y_val(self):
        return self.items.y[self.val]

    @property
    def y_test(self):
        return self.items.y[self.test]

    @property
    def test_units(self) -> np.ndarray:
        """What the bootstrap resamples: the test items' groups, or the items when groups are unknown."""
        return self.items.group[self.test] if self.items.group is not None else self.test


@dataclass
class Results:
    """Every number of an experiment."""

    rows: list[dict] = field(default_factory=list)
    """``{method, task, metric, fraction, seed, value}`` (and ``fold``, ``repeat`` under the other protocols,
    ``pretrain_seed`` for a method measured over pretraining seeds)."""
    methods: list[str] = field(default_factory=list)
    tasks: list[Task] = field(default_factory=list)
    fractions: list[float] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)
    """What was skipped and why, and other remarks for the report."""
    latent_stats: list[dict] = field(default_factory=list)
    """``{method, task, silhouette, knn_accuracy, k, png}``."""
    extra: dict = field(default_factory=dict)
    protocol: str = "split"
    """``split``, ``leave-one-group-out`` or ``kfold``."""
    n_boot: int = 1000
    """Resamples of the bootstrap intervals (0: none)."""
    intervals: list[dict] = field(default_factory=list)
    """``{method, task, metric, fold, fraction, lo, hi, units, n_units}``: 95% bootstrap interval of
    each headline (see :mod:`evaluation.bootstrap`)."""
    headline: dict[str, str] = field(default_factory=dict)
    """``{task: fold of its headline rows}``: ``""`` (the store's split), ``mean`` or ``pooled``."""
    interval_units: dict[tuple[str, str], int] = field(default_factory=dict)
    """``{(task, fold): groups resampled}`` (an interval needs two at least)."""

    folds: dict[str, list[str]] = field(default_factory=dict)
    """``{task: [folds scored]}`` (empty under the store's split)."""
    oof: dict[tuple, list] = field(default_factory=dict, repr=False)
    """``{(method, task): [(fold data, preds, scores, seeds)]}``, the out-of-fold predictions
    :meth:`add_pooled` scores at once."""
    fold_classes: dict[tuple[str, str], int] = field(default_factory=dict, repr=False)
    """``{(task, fold): classes among its test items}``."""
    pretrain_seeds: dict[str, list[int]] = field(default_factory=dict)
    """``{method: its pretraining seeds}`` of the methods whose rows carry ``pretrain_seed``."""
    random_of: dict[str, str] = field(default_factory=dict)
    """``{random-encoder row: the STARS row of the run whose architecture it copies}``."""
    beyond_paper: dict[str, str] = field(default_factory=dict)
    """``{row: what it reads}`` of the rows that go beyond the paper (the edge-aware readout)."""
    class_counts: dict[str, dict] = field(default_factory=dict)
    """``{task: {"all": items per class, "folds": {fold: {train, val, test: items per class}}}}``
    (the store's split is the fold ``""``); see :meth:`record_classes`."""
    chance: dict[str, float] = field(default_factory=dict)
    """``{task: chance level of its headline on the headline's scored items}`` (:mod:`evaluation.chance`)."""

    def add(self, method: str, td: TaskData, preds: np.ndarray, seeds: list[int],
            scores: np.ndarray | None = None, pretrain_seeds: list[int] | None = None):
        """Score ``preds [S, F, n_test]`` (and positive-class ``scores``, pair tasks) and append the rows.

        Rows of a fold carry ``fold``; under the store's split the headline gets its interval and,
        when classes are missing from the test split, ``macro_f1_present``. ``pretrain_seeds``
        (one per entry of ``seeds``): the pretraining seed of each prediction row, for a method
        measured over pretraining seeds.
        """
        t = td.task
        scores = scores if t.level == "pair" else None
        m = task_metrics(td.y_test, preds, t.classes, t.binary, t.subset, scores=scores)
        if method not in self.methods:
            self.methods.append(method)
        if pretrain_seeds is not None:
            pretrain_seeds = [int(p) for p in pretrain_seeds]
            self.pretrain_seeds[method] = sorted(set(pretrain_seeds) | set(self.pretrain_seeds.get(method, [])))
        extra = {"fold": td.fold} if td.fold else {}
        if td.fold:
            self.oof.setdefault((method, t.name), []).append((td, preds, scores, list(seeds), pretrain_seeds))
            self.fold_classes[(t.name, td.fold)] = len(np.unique(td.y_test))
        else:
            m.update(self._present(t, td.y_test, preds))
            self._interval(method, t, "", td.y_test, preds, td.test_units, scores)
        self._rows(method, t.name, m, seeds, extra, pretrain_seeds)

    def add_probe(self, method: str, td: TaskData, out: tuple, seeds: list[int]):
        """:meth:`add` for a probe's ``(predictions, scores)``."""
        self.add(method, td, out[0], seeds, out[1])

    def _rows(self, method, task_name, metrics, seeds, extra, pretrain_seeds=None):
        for name, v in metrics.items():
            for s, seed in enumerate(seeds):
                ps = {} if pretrain_seeds is None else {"pretrain_seed": int(pretrain_seeds[s])}
                for f, frac in enumerate(self.fractions):
                    self.rows.append(dict(method=method, task=task_name, metric=name, fraction=frac,
                                          seed=int(seed), value=float(v[s, f]), **ps, **extra))

    def _present(self, t: Task, y: np.ndarray, preds) -> dict[str, np.ndarray]:
        """``{"macro_f1_present": ...}`` when classes of the macro F1 are missing from ``y`` (and a note)."""
        sel = list(range(len(t.classes))) if t.subset is None else list(t.subset)
        have = set(np.unique(y).tolist())
        missing = [t.classes[c] for c in sel if c not in have]
        if not missing:
            return {}
        where = "the pooled out-of-fold items hold" if self.protocol != "split" else "the test split holds"
        if t.binary:
            text = (f"{t.name}: {where} no {missing[0]!r} item"
                    + (": its F1 is 0 for every method." if missing[0] == t.classes[1] else "."))
            if text not in self.notes:
                self.notes.append(text)
            return {}
        present = [c for c in sel if c in have]
        text = (f"{t.name}: {where} {len(present)} of the {len(sel)} classes of the macro F1 (none of "
                f"{', '.join(map(repr, missing))}); a class without items has F1 0 for every method, so the "
                f"macro F1 is at most {len(present) / len(sel):.3f}; `macro_f1_present` (the table after "
                "the headline) averages over the present classes only.")
        if text not in self.notes:
            self.notes.append(text)
        per = per_class_f1(y, preds, len(t.classes))
        return {"macro_f1_present": per[..., present].mean(axis=-1)}

    def _interval(self, method, t: Task, fold: str, y, preds, units, scores=None):
        if not self.n_boot or (t.headline == "ap" and scores is None):
            return
        from evaluation.bootstrap import interval

        lo, hi, n_units = interval(t, y, preds, units, self.n_boot, scores)
        if not self._enough_units(t, fold, n_units):
            return
        for f, frac in enumerate(self.fractions):
            self.intervals.append(dict(method=method, task=t.name, metric=t.headline, fold=fold, fraction=frac,
                                       lo=float(lo[f]), hi=float(hi[f]), units="groups", n_units=int(n_units)))

    def _enough_units(self, t: Task, fold: str, n_units: int) -> bool:
        """Record how many groups the task's headline intervals resample; False for one group
        (resampling one group cannot show how scores vary between groups)."""
        self.interval_units[(t.name, fold)] = int(n_units)
        return n_units >= 2

    def add_fold_means(self):
        """Rows ``fold = "mean"``: per method, task, metric, fraction and seed, the mean over the
        folds whose test items hold two classes at least (a fold of one class caps its macro F1
        at 1/C and says nothing of the others)."""
        acc: dict[tuple, list[float]] = {}
        for r in self.rows:
            fold = r.get("fold", "")
            if fold not in ("", "mean", "pooled") and self.fold_classes.get((r["task"], fold), 2) >= 2:
                key = (r["method"], r["task"], r["metric"], r["fraction"], r["seed"], r.get("pretrain_seed"))
                acc.setdefault(key, []).append(r["value"])
        for (m, t, k, f, s, p), v in acc.items():
            self.rows.append(dict(method=m, task=t, metric=k, fraction=f, seed=s,
                                  value=float(np.mean(v)), **({} if p is None else {"pretrain_seed": p}),
                                  fold="mean"))

    def add_pooled(self):
        """Rows ``fold = "pooled"``: per method, task and seed (and repetition, kfold), the
        out-of-fold predictions (and scores) of every fold concatenated and scored once.

        Only for a method scored on every fold of the task (with the same seeds); the AP only
        where every fold has scores.
        """
        for (method, task_name), parts in self.oof.items():
            if [p[0].fold for p in parts] != self.folds.get(task_name, []):
                continue
            seeds, pseeds = parts[0][3], parts[0][4]
            if any(p[3] != seeds or p[4] != pseeds for p in parts):
                continue
            t = parts[0][0].task
            repeats: dict[int, list] = {}
            for p in parts:
                repeats.setdefault(p[0].repeat, []).append(p)
            pooled = []
            for rep, ps in sorted(repeats.items()):
                test = np.concatenate([p[0].test for p in ps])
                y = ps[0][0].items.y[test]
                preds = np.concatenate([np.asarray(p[1]) for p in ps], axis=-1)
                scores = None
                if t.level == "pair" and all(p[2] is not None for p in ps):
                    scores = np.concatenate([np.asarray(p[2]) for p in ps], axis=-1)
                m = task_metrics(y, preds, t.classes, t.binary, t.subset, scores=scores)
                m.update(self._present(t, y, preds))
                self._rows(method, task_name, m, seeds,
                           {"fold": "pooled", **({"repeat": rep} if self.protocol == "kfold" else {})}, pseeds)
                pooled.append((test, preds, scores))
            self._pooled_interval(method, t, parts[0][0].items, pooled)

    def _pooled_interval(self, method, t: Task, items: Items, pooled):
        """Interval of the pooled headline, the repetitions' predictions stacked as more seeds."""
        orders = [np.argsort(test, kind="stable") for test, _, _ in pooled]
        tests = [test[o] for (test, _, _), o in zip(pooled, orders, strict=True)]
        if any(not np.array_equal(tests[0], x) for x in tests[1:]):
            return  # repetitions of different items: no common resample
        preds = np.concatenate([p[..., o] for (_, p, _), o in zip(pooled, orders, strict=True)], axis=0)
        scores = None
        if all(s is not None for _, _, s in pooled):
            scores = np.concatenate([s[..., o] for (_, _, s), o in zip(pooled, orders, strict=True)], axis=0)
        test = tests[0]
        units = items.group[test] if items.group is not None else test
        self._interval(method, t, "pooled", items.y[test], preds, units, scores)

    def record_classes(self, tds: list[TaskData]):
        """Items per class of every task (all its items) and of each fold's train/val/test."""
        for td in tds:
            C = len(td.task.classes)
            c = self.class_counts.setdefault(td.task.name, {
                "all": np.bincount(td.items.y, minlength=C).tolist(), "folds": {}})
            c["folds"][td.fold] = {part: np.bincount(td.items.y[idx], minlength=C).tolist()
                                   for part, idx in (("train", td.train), ("val", td.val), ("test", td.test))}

    def _chance(self, t: Task) -> float | None:
        """Chance level of the headline: on the test split, the pooled items, or per fold (mean)."""
        from evaluation.chance import chance_level

        folds = self.class_counts.get(t.name, {}).get("folds", {})
        if not folds:
            return None
        fold = self.headline.get(t.name, "")
        if fold == "":
            return chance_level(t, folds[""]["test"]) if "" in folds else None
        names = [f for f in self.folds.get(t.name, []) if f in folds]
        if fold == "pooled":  # every item once (kfold: one repetition's folds)
            if self.protocol == "kfold" and names:
                first = names[0].split("f")[0]
                names = [f for f in names if f.split("f")[0] == first]
            return chance_level(t, np.sum([folds[f]["test"] for f in names], axis=0)) if names else None
        vals = [chance_level(t, folds[f]["test"]) for f in names if np.count_nonzero(folds[f]["test"]) >= 2]
        return float(np.mean(vals)) if vals else None

    def finish(self):
        """After every method: pooled and mean rows, each task's headline, its intervals and chance level."""
        self._finish_folds()
        for t in self.tasks:
            c = self._chance(t)
            if c is not None:
                self.chance[t.name] = c

    def _finish_folds(self):
        if self.protocol == "split":
            self.headline = {t.name: "" for t in self.tasks}
            return
        self.add_pooled()
        self.add_fold_means()
        for t in self.tasks:
            folds = self.folds.get(t.name, [])
            single = [f for f in folds if self.fold_classes.get((t.name, f), 2) < 2]
            if self.protocol == "kfold" or single:
                self.headline[t.name] = "pooled"
            else:
                self.headline[t.name] = "mean"
                self._mean_intervals(t, folds)
            if single and self.protocol == "leave-one-group-out":
                kept = len(folds) - len(single)
                self.notes.append(
                    f"{t.name}: {len(single)} of the {len(folds)} held-out groups hold one class only (a label "
                    "constant within groups gives every fold one class, and a fold's macro F1 is then at "
                    f"most 1/{len(t.classes)}): the headline is the pooled figure (every group's out-of-fold "
                    "predictions scored at once); "
                    + (f"the mean over groups counts the {kept} groups with two classes or more."
                       if kept else "no mean over groups is given."))

    def _mean_intervals(self, t: Task, folds: list[str]):
        """Interval of the mean over folds: the folds (one group each) resampled."""
        if not self.n_boot or not folds:
            return
        from evaluation.bootstrap import fold_mean_interval

        vals: dict[str, dict[tuple, float]] = {}
        for r in self.rows:
            if r["task"] == t.name and r["metric"] == t.headline and r.get("fold") in folds:
                seed = (r.get("pretrain_seed", -1), r["seed"])
                vals.setdefault(r["method"], {})[(r["fold"], seed, r["fraction"])] = r["value"]
        for method, v in vals.items():
            seeds = sorted({k[1] for k in v})
            try:
                a = np.array([[[v[(g, s, f)] for f in self.fractions] for s in seeds] for g in folds])
            except KeyError:
                continue  # not scored on every fold
            lo, hi, k = fold_mean_interval(t.name, a, self.n_boot)
            if not self._enough_units(t, "mean", k):
                continue
            for f, frac in enumerate(self.fractions):
                self.intervals.append(dict(method=method, task=t.name, metric=t.headline, fold="mean",
                                           fraction=frac, lo=float(lo[f]), hi=float(hi[f]), units="groups",
                                           n_units=int(k)))
