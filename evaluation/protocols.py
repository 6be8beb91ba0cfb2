"""Protocols: which items train, validate and test a task's methods.

``split`` uses the store's train/val/test (one fold per task); ``leave-one-group-out`` holds
each group (scene) out in turn (:func:`logo_folds`). Every fold carries the seeds' nested
label subsets of its training items (:func:`evaluation.subsets.entry_levels`), shared by every
method.
"""

from __future__ import annotations

import numpy as np

from evaluation.results import Results, TaskData
from evaluation.subsets import entry_levels
from evaluation.tasks import Items, LabelTable, Task, task_items
from stars.errors import UserError

PROTOCOLS = ("split", "leave-one-group-out")
"""``split``: the store's train/val/test; ``leave-one-group-out``: each group (scene) is the test
set in turn, the probe trains on the others (see :func:`logo_folds`)."""
INNER_VAL_STREAM = 0x10C0  # separates the inner validation draw of a fold from other seeds
LOGO_MIN_MEDIAN_TEST = 20
"""Leave-one-group-out refuses a task whose median held-out group holds fewer items: with a
handful of test items a fold's F1 is quantised (one item: macro F1 at most 1/C) and the mean over
folds says nothing."""
LOGO_MAX_GROUPS = 50
"""Leave-one-group-out refuses a task with items in more groups (one probe sweep per group, and
such stores are generated ones with a group per window: use their split)."""


def task_folds(exp, table: LabelTable, tasks: list[Task], res: Results) -> list[TaskData]:
    """Every task's folds under ``exp.protocol``, task by task; notes and fold names go to ``res``."""
    fractions, seeds = list(exp.fractions), exp.seed_list
    logo = exp.protocol == "leave-one-group-out"
    tds: list[TaskData] = []
    for t in tasks:
        items = task_items(table, t, where=str(exp.data), check_splits=not logo)
        if logo:
            folds, notes = logo_folds(items, fractions, seeds, exp.inner_val_fraction, where=str(exp.data),
                                      all_groups=table.groups)
            tds.extend(folds)
            res.notes.extend(notes)
            res.folds[t.name] = [td.fold for td in folds]
            continue
        train, val, test = items.index("train"), items.index("val"), items.index("test")
        levels = entry_levels(items.y[train], fractions, seeds)
        tds.append(TaskData(t, items, train, val, test, levels, len(fractions)))
    if logo:
        res.notes.append(
            "Protocol: leave one group (scene) out. Each group with items is the test set in turn; the "
            f"probe trains on the other groups, {exp.inner_val_fraction:g} of their windows (seeded) kept "
            "for early stopping. Tables show the mean over the held-out groups (per seed); the per-group "
            "table follows, with the pooled figure (every group's out-of-fold predictions scored at once).")
        res.extra["inner_val_fraction"] = float(exp.inner_val_fraction)
    return tds


def fold_counts(res: Results, tds: list[TaskData], protocol: str) -> None:
    """Item counts per task (and per fold) into ``res.extra``, after the methods ran."""
    F = len(res.fractions)
    res.extra["counts"] = {td.task.name: {"train": int(len(td.train)), "val": int(len(td.val)),
                                          "test": int(len(td.test)),
                                          "subset_sizes": [int((td.levels[0] <= f).sum()) for f in range(F)]}
                           for td in tds if not td.fold}
    if protocol == "split":
        return
    res.extra["protocol"] = protocol
    res.extra["fold_counts"] = {td.task.name: {} for td in tds}
    for td in tds:
        res.extra["fold_counts"][td.task.name][td.fold] = {
            "train": int(len(td.train)), "val": int(len(td.val)), "test": int(len(td.test)),
            "test_positive": int((td.y_test == 1).sum()) if td.task.binary else None,
            "subset_sizes": [int((td.levels[0] <= f).sum()) for f in range(F)]}


def logo_folds(items: Items, fractions, seeds, inner_val_fraction: float, where: str = "store",
               all_groups=None, min_median_test: int = LOGO_MIN_MEDIAN_TEST,
               max_groups: int = LOGO_MAX_GROUPS) -> tuple[list[TaskData], list[str]]:
    """Leave-one-group-out folds of a task: each group (scene) with items is the test set in turn.

    The probe trains on the other groups' items; a seeded share ``inner_val_fraction`` of their
    windows (at least one; drawn from ``SeedSequence([INNER_VAL_STREAM, fold])``, the same for
    every seed and method) is the validation set for early stopping. Windows, not items, are
    drawn, so the pairs or nodes of one window are never split between training and validation;
    the test group never enters either. Returns the folds and a note per group that was skipped
    (a binary task's group without a positive, a training side of one window or of one class)
    and, given ``all_groups`` (every group of the store), one naming the groups without items.

    Refuses (:class:`UserError`) a task whose folds are too small to score: median held-out
    items per group below ``min_median_test``, or items in more than ``max_groups`` groups.
    """
    if items.group is None:
        raise UserError(f"{where}: leave-one-group-out needs the windows' groups")
    groups, sizes = np.unique(items.group, return_counts=True)
    groups = groups.tolist()
    name = items.task.name
    if len(groups) < 2:
        raise UserError(f"{where}: task {name!r}: leave-one-group-out needs items in two "
                        f"groups at least; all are in {groups}")
    med = float(np.median(sizes))
    if med < min_median_test or len(groups) > max_groups:
        raise UserError(f"{where}: task {name!r}: leave-one-group-out would hold out {len(groups)} groups "
                        f"with a median of {med:g} labelled items each (needs at least {min_median_test} "
                        f"and at most {max_groups} groups): the folds are too small to score; "
                        "use --protocol split (the store's train/val/test)")
    folds, notes = [], []
    if all_groups is not None:
        empty = sorted(set(np.asarray(all_groups).astype(str).tolist()) - set(groups))
        if empty:
            notes.append(f"{name}: groups with no labelled item of the task (no fold): {', '.join(empty)}.")
    for k, g in enumerate(groups):
        test = np.flatnonzero(items.group == g)
        rest = np.flatnonzero(items.group != g)
        if items.task.binary and not (items.y[test] == 1).any():
            notes.append(f"{name}: group {g!r} not scored (no {items.task.classes[1]!r} item).")
            continue
        wins = np.unique(items.window[rest])
        rng = np.random.default_rng(np.random.SeedSequence([INNER_VAL_STREAM, k]))
        n_val = int(min(len(wins) - 1, max(1, round(inner_val_fraction * len(wins)))))
        val_w = wins[rng.permutation(len(wins))[:n_val]]
        is_val = np.isin(items.window[rest], val_w)
        train, val = rest[~is_val], rest[is_val]
        why = []
        if not len(val):
            why.append(f"the other groups' items lie in {len(wins)} window, none left for the inner "
                       "validation set")
        if len(np.unique(items.y[train])) < 2:
            why.append("the other groups' training items hold one class only")
        if why:
            notes.append(f"{name}: group {g!r} not scored ({'; '.join(why)}).")
            continue
        levels = entry_levels(items.y[train], fractions, seeds)
        folds.append(TaskData(items.task, items, train, val, test, levels, len(fractions), fold=g))
    if not folds:
        raise UserError(f"{where}: task {name!r}: no group can be held out ({'; '.join(notes)})")
    return folds, notes

