"""Classification metrics, vectorised over leading axes of predictions.

Predictions may carry leading axes (e.g. ``[seeds, fractions, n]``) against one reference
``[n]``; every function returns the metric with those leading axes. Definitions follow
scikit-learn's ``f1_score`` (a class with no true and no predicted item scores 0, sklearn's
``zero_division=0``) and SocialNav-SUB's probability of agreement. Average precision (for
rare-positive binary tasks such as pair tasks) follows ``average_precision_score``: the
step-wise area under the precision-recall curve, one step per distinct score.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np


def confusion_counts(y_true: np.ndarray, y_pred: np.ndarray, num_classes: int):
    """``(tp, fp, fn)`` per class, each ``[..., C]``, for ``y_true [n]`` and ``y_pred [..., n]``."""
    y_true = np.asarray(y_true, dtype=np.int64)
    y_pred = np.asarray(y_pred, dtype=np.int64)
    classes = np.arange(num_classes)
    t = y_true[..., None] == classes  # [n, C]
    p = y_pred[..., None] == classes  # [..., n, C]
    tp = (p & t).sum(axis=-2)
    fp = (p & ~t).sum(axis=-2)
    fn = (~p & t).sum(axis=-2)
    return tp, fp, fn


def per_class_f1(y_true: np.ndarray, y_pred: np.ndarray, num_classes: int) -> np.ndarray:
    """F1 of every class ``[..., C]`` (one-vs-rest; 0 where a class has no true and no predicted item)."""
    tp, fp, fn = confusion_counts(y_true, y_pred, num_classes)
    denom = 2 * tp + fp + fn
    return np.where(denom > 0, 2 * tp / np.maximum(denom, 1), 0.0)


def macro_f1(y_true, y_pred, num_classes: int, subset: Sequence[int] | None = None) -> np.ndarray:
    """Mean of the per-class F1 over ``subset`` (all classes when ``None``).

    Items of classes outside the subset still count as false negatives/positives for the
    subset's classes (scikit-learn's ``f1_score(labels=subset, average="macro")``).
    """
    f1 = per_class_f1(y_true, y_pred, num_classes)
    if subset is not None:
        f1 = f1[..., list(subset)]
    return f1.mean(axis=-1)


def binary_f1(y_true, y_pred) -> np.ndarray:
    """F1 of the positive class (index 1) of a binary task."""
    return per_class_f1(y_true, y_pred, 2)[..., 1]


def average_precision(y_true, scores) -> np.ndarray:
    """Average precision of the positive class (index 1) for ``scores [..., n]``; ``nan`` without positives.

    ``AP = sum_k (R_k - R_{k-1}) P_k`` over the distinct score thresholds, highest first
    (scikit-learn's ``average_precision_score``): items with equal scores enter together, so
    every positive of a tie contributes the precision at the end of its tie.
    """
    y = np.asarray(y_true, dtype=np.int64) == 1
    s = np.asarray(scores, dtype=np.float64)
    n = y.shape[0]
    pos = int(y.sum())
    lead = s.shape[:-1]
    if pos == 0 or n == 0:
        return np.full(lead, np.nan)
    order = np.argsort(-s, axis=-1, kind="stable")
    s_sorted = np.take_along_axis(s, order, axis=-1)
    y_sorted = y[order]
    tp = np.cumsum(y_sorted, axis=-1)
    precision = tp / np.arange(1, n + 1)
    # index of the last item of each item's tie (the next distinct-score boundary at or after it)
    last = np.ones(s_sorted.shape, bool)
    last[..., :-1] = s_sorted[..., 1:] != s_sorted[..., :-1]
    end = np.where(last, np.arange(n), n)
    end = np.flip(np.minimum.accumulate(np.flip(end, -1), axis=-1), -1)
    p_end = np.take_along_axis(precision, end, axis=-1)
    return (p_end * y_sorted).sum(axis=-1) / pos


def accuracy(y_true, y_pred) -> np.ndarray:
    return (np.asarray(y_pred) == np.asarray(y_true)).mean(axis=-1)


def reference_shares(answers: np.ndarray, num_classes: int) -> np.ndarray:
    """Answer shares ``[n, C]`` from rater answers ``[n, R]`` (class index, ``-1`` = no answer).

    A single reference label per item (``answers [n]``) gives one-hot rows.
    """
    a = np.asarray(answers, dtype=np.int64)
    if a.ndim == 1:
        a = a[:, None]
    counts = (a[..., None] == np.arange(num_classes)).sum(axis=1).astype(np.float64)
    total = counts.sum(axis=1, keepdims=True)
    if (total == 0).any():
        raise ValueError(f"item {int(np.flatnonzero(total[:, 0] == 0)[0])} has no reference answer")
    return counts / total


def probability_of_agreement(shares: np.ndarray, y_pred: np.ndarray) -> np.ndarray:
    """SocialNav-SUB's PA: mean over items of the reference share of the predicted class.

    ``shares [n, C]`` is the reference answer distribution per item (see
    :func:`reference_shares`); with one reference label per item PA equals accuracy.
    """
    shares = np.asarray(shares, dtype=np.float64)
    y_pred = np.asarray(y_pred, dtype=np.int64)
    n = shares.shape[0]
    return shares[np.arange(n), y_pred].mean(axis=-1)


def task_metrics(y_true, y_pred, classes: Sequence[str], binary: bool,
                 subset: Sequence[int] | None = None, shares: np.ndarray | None = None,
                 scores: np.ndarray | None = None) -> dict[str, np.ndarray]:
    """All metrics of one task, each with the leading axes of ``y_pred``.

    Keys: ``f1`` (positive class, binary tasks) or ``macro_f1`` (over ``subset``), ``f1/<class>``
    per class, ``accuracy`` and ``pa`` (probability of agreement; from ``shares`` when given,
    otherwise from the single reference label, where it equals accuracy), and ``ap`` (average
    precision of the positive class) when a binary task's positive-class ``scores`` are given.
    """
    c = len(classes)
    per = per_class_f1(y_true, y_pred, c)
    out: dict[str, np.ndarray] = {}
    if binary:
        out["f1"] = per[..., 1]
    else:
        sel = list(range(c)) if subset is None else list(subset)
        out["macro_f1"] = per[..., sel].mean(axis=-1)
    for k, name in enumerate(classes):
        out[f"f1/{name}"] = per[..., k]
    out["accuracy"] = accuracy(y_true, y_pred)
    if shares is None:
        shares = reference_shares(y_true, c)
    out["pa"] = probability_of_agreement(shares, y_pred)
    if binary and scores is not None:
        out["ap"] = average_precision(y_true, scores)
    return out
