"""Protocols: which items train, validate and test a task's methods.

- ``split``: the store's train/val/test (one fold per task);
- ``leave-one-group-out``: each group (scene) is the test set in turn (:func:`logo_folds`);
- ``kfold``: repeated stratified group k-fold, e.g. 5 x 5 (:func:`kfold_folds`), for stores of a
  few dozen groups: each repetition deals the groups to ``k`` folds, stratified by each group's
  most frequent class, and every fold is the test set once.

Under the last two a seeded share of the training groups' windows is held back for early
stopping (:func:`inner_split`). Every fold carries the seeds' nested label subsets of its
training items (:func:`evaluation.subsets.entry_levels`), shared by every method.
"""

from __future__ import annotations

import numpy as np

from evaluation.results import Results, TaskData
from evaluation.subsets import entry_levels
from evaluation.tasks import Items, LabelTable, Task, task_items
from stars.errors import UserError

PROTOCOLS = ("split", "leave-one-group-out", "kfold")
"""``split``: the store's train/val/test; ``leave-one-group-out``: each group (scene) is the test
set in turn, the probe trains on the others (see :func:`logo_folds`); ``kfold``: repeated
stratified group k-fold (see :func:`kfold_folds`)."""
INNER_VAL_STREAM = 0x10C0  # separates the inner validation draw of a fold from other seeds
KFOLD_STREAM = 0x6F0D  # the k-fold partitions' draws
LOGO_MIN_MEDIAN_TEST = 20
"""Leave-one-group-out refuses a task whose median held-out group holds fewer items: with a
handful of test items a fold's F1 is quantised (one item: macro F1 at most 1/C) and the mean over
folds says nothing."""
LOGO_MAX_GROUPS = 50
"""Leave-one-group-out refuses a task with items in more groups (one probe sweep per group, and
such stores are generated ones with a group per window: use their split)."""


def task_folds(exp, table: LabelTable, tasks: list[Task], res: Results) -> list[TaskData]:
    """Every task's folds under ``exp.protocol``, task by task; notes and fold names go to ``res``."""
    fractions, seeds, where = list(exp.fractions), exp.seed_list, str(exp.data)
    tds: list[TaskData] = []
    for t in tasks:
        items = task_items(table, t, where=where, check_splits=exp.protocol == "split")
        if exp.protocol == "split":
            train, val, test = items.index("train"), items.index("val"), items.index("test")
            levels = entry_levels(items.y[train], fractions, seeds)
            tds.append(TaskData(t, items, train, val, test, levels, len(fractions)))
            continue
        if exp.protocol == "kfold":
            folds, notes = kfold_folds(items, fractions, seeds, exp.inner_val_fraction, exp.folds,
                                       exp.repeats, where=where)
        else:
            folds, notes = logo_folds(items, fractions, seeds, exp.inner_val_fraction, where=where,
                                      all_groups=table.groups)
        tds.extend(folds)
        res.notes.extend(notes)
        res.folds[t.name] = [td.fold for td in folds]
    if exp.protocol == "kfold":
        res.notes.append(
            f"Protocol: repeated stratified group k-fold, {exp.folds} folds x {exp.repeats} repetitions. Each "
            "repetition deals the groups (scenes) to the folds, stratified by each group's most frequent "
            "class (seeded); every fold is the test set once, the probe trains on the other folds' groups, "
            f"{exp.inner_val_fraction:g} of their windows (seeded) kept for early stopping. The headline is the "
            "pooled figure: per repetition, every fold's out-of-fold predictions scored at once; mean ± std "
            "over repetitions and seeds.")
        res.extra["inner_val_fraction"] = float(exp.inner_val_fraction)
        res.extra["kfold"] = {"folds": int(exp.folds), "repeats": int(exp.repeats)}
    if exp.protocol == "leave-one-group-out":
        # a fold whose test items hold one class makes its task's headline the pooled figure
        pooled = any(len(np.unique(td.y_test)) < 2 for td in tds)
        res.notes.append(
            "Protocol: leave one group (scene) out. Each group with items is the test set in turn; the "
            f"probe trains on the other groups, {exp.inner_val_fraction:g} of their windows (seeded) kept "
            "for early stopping. Tables show the mean over the held-out groups (per seed)"
            + (", or the pooled figure for a task whose groups hold one class (see its note)" if pooled else "")
            + "; the per-group table follows, with the pooled figure (every group's out-of-fold "
            "predictions scored at once).")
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
                        f"with a median of {med:g} labelled items each; it needs a median of at least "
                        f"{min_median_test} items per group and at most {max_groups} groups, or the folds "
                        "are too small to score: use --protocol split (the store's train/val/test) or "
                        "--protocol kfold (groups dealt to a few folds)")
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
        td, why = inner_split(items, test, rest, fractions, seeds, inner_val_fraction, [INNER_VAL_STREAM, k], g)
        if why:
            notes.append(f"{name}: group {g!r} not scored ({why}).")
            continue
        folds.append(td)
    if not folds:
        raise UserError(f"{where}: task {name!r}: no group can be held out ({'; '.join(notes)})")
    return folds, notes



def inner_split(items: Items, test, rest, fractions, seeds, inner_val_fraction: float, stream: list[int],
                fold: str, repeat: int = 0) -> tuple[TaskData | None, str]:
    """A fold testing ``test``: a seeded share of the windows of ``rest`` (at least one; drawn from
    ``SeedSequence(stream)``, the same for every seed and method) validates, the others train.

    Windows, not items, are drawn, so the pairs or nodes of one window are never split between
    training and validation. Returns ``(fold, "")`` or ``(None, why it cannot be scored)``.
    """
    wins = np.unique(items.window[rest])
    rng = np.random.default_rng(np.random.SeedSequence(stream))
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
        return None, "; ".join(why)
    levels = entry_levels(items.y[train], fractions, seeds)
    return TaskData(items.task, items, train, val, test, levels, len(fractions), fold=fold, repeat=repeat), ""


def group_classes(items: Items) -> tuple[np.ndarray, np.ndarray]:
    """``(groups, most frequent class of each)``; ties go to the lower class index."""
    groups, gi = np.unique(items.group, return_inverse=True)
    counts = np.zeros((len(groups), len(items.task.classes)), np.int64)
    np.add.at(counts, (gi, items.y), 1)
    return groups, counts.argmax(axis=1)


def stratified_group_folds(group_class: np.ndarray, k: int, rng: np.random.Generator) -> np.ndarray:
    """Fold ``[G]`` of each group: the groups of each class, in a seeded order, dealt round-robin
    to the ``k`` folds, the count running on from class to class. Every fold gets a group of each
    class that has ``k`` groups or more, and fold sizes (in groups) differ by one at most."""
    order = rng.permutation(len(group_class))
    fold = np.empty(len(group_class), np.int64)
    start = 0
    for c in np.unique(group_class):
        gs = order[group_class[order] == c]
        fold[gs] = (start + np.arange(len(gs))) % k
        start += len(gs)
    return fold


def kfold_folds(items: Items, fractions, seeds, inner_val_fraction: float, k: int = 5, repeats: int = 5,
                where: str = "store") -> tuple[list[TaskData], list[str]]:
    """Repeated stratified group k-fold: ``repeats`` partitions of the groups into ``k`` folds
    (:func:`stratified_group_folds`, drawn from ``SeedSequence([KFOLD_STREAM, repeat])``); fold
    ``f`` of repetition ``r`` (named ``r<r>f<f>``) tests its groups' items and trains on the rest
    (:func:`inner_split`). A repetition with a fold that cannot be trained is left out whole, with
    a note, so that every repetition's pooled predictions cover every item once.
    """
    name = items.task.name
    if items.group is None:
        raise UserError(f"{where}: --protocol kfold needs the windows' groups")
    if k < 2 or repeats < 1:
        raise UserError(f"{where}: --folds must be >= 2 and --repeats >= 1, got {k} and {repeats}")
    groups, cls = group_classes(items)
    if len(groups) < k:
        raise UserError(f"{where}: task {name!r}: --protocol kfold with {k} folds needs items in {k} groups "
                        f"at least; they are in {len(groups)} (use --folds {max(2, len(groups))})")
    gi = np.searchsorted(groups, items.group)
    folds, notes = [], []
    for r in range(repeats):
        fold_of = stratified_group_folds(cls, k, np.random.default_rng(np.random.SeedSequence([KFOLD_STREAM, r])))
        item_fold = fold_of[gi]
        rep, why = [], ""
        for f in range(k):
            test, rest = np.flatnonzero(item_fold == f), np.flatnonzero(item_fold != f)
            td, why = inner_split(items, test, rest, fractions, seeds, inner_val_fraction,
                                  [INNER_VAL_STREAM, KFOLD_STREAM, r, f], f"r{r}f{f}", repeat=r)
            if td is None:
                why = f"fold {f}: {why}"
                break
            rep.append(td)
        if len(rep) == k:
            folds.extend(rep)
        else:
            notes.append(f"{name}: repetition {r} left out ({why}).")
    if not folds:
        raise UserError(f"{where}: task {name!r}: no repetition of the {k} folds can be trained ({'; '.join(notes)})")
    return folds, notes
