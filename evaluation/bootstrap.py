"""Bootstrap intervals of headline scores, resampling test groups (or items).

A headline is the mean over seeds of one metric (macro F1, positive-class F1 or average
precision) of predictions ``[S, F, n]``. Its 95% interval resamples the *units* of the test
set with replacement, ``n_boot`` times: the groups (scenes) its items come from when they are
known, since items of one scene are not independent, else the items. Each resample weights
every item by how often its unit was drawn, recomputes the metric per seed and fraction and
averages over seeds; the interval is the 2.5 and 97.5 percentiles. Every method of a task
draws the same resamples (the generator is seeded from the task's name), so the intervals of
two methods are comparable.

The weighted metrics are exact: a weight ``k`` counts an item ``k`` times, so they equal
:mod:`evaluation.metrics` on the materialised resample (tested).
"""

from __future__ import annotations

import warnings
import zlib

import numpy as np

BOOT_STREAM = 0xB007
LEVEL = 0.95
FEW_UNITS = 10
"""Fewer groups than this get a note: a percentile bootstrap of few clusters is rough."""
AP_CHUNK = 128
"""Resamples per step of the average precision (bounds the memory at ``AP_CHUNK x n``)."""


def task_rng(task_name: str, seed: int = 0) -> np.random.Generator:
    """The resampling generator of one task, shared by its methods."""
    return np.random.default_rng(np.random.SeedSequence([BOOT_STREAM, seed, zlib.crc32(task_name.encode())]))


def unit_draws(units: np.ndarray, n_boot: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """``(unit index [n] of each item, counts [n_boot, U] of each unit in each resample)``."""
    names, idx = np.unique(np.asarray(units).astype(str), return_inverse=True)
    U = len(names)
    counts = rng.multinomial(U, np.full(U, 1.0 / U), size=n_boot).astype(np.float64)
    return idx, counts


def weighted_f1(y: np.ndarray, preds: np.ndarray, num_classes: int, unit: np.ndarray,
                counts: np.ndarray) -> np.ndarray:
    """Per-class F1 ``[B, S, F, C]`` of ``preds [S, F, n]`` under unit weights ``counts [B, U]``.

    The confusion counts are summed per unit first (``[U, S F C]``), then weighted: the cost is
    ``B x U x S F C``, not per item.
    """
    preds = np.asarray(preds, np.int64)
    y = np.asarray(y, np.int64)
    S, F, n = preds.shape
    C, U, SF = num_classes, counts.shape[1], S * F
    sf = np.arange(SF).reshape(S, F, 1)
    hit = preds == y  # [S, F, n]
    key_true = (unit[None, None, :] * SF + sf) * C + y  # [S, F, n]
    key_pred = (unit[None, None, :] * SF + sf) * C + preds
    tp_u = np.bincount(key_true[hit], minlength=U * SF * C).reshape(U, SF * C)
    pred_u = np.bincount(key_pred.ravel(), minlength=U * SF * C).reshape(U, SF * C)
    true_u = np.bincount(unit * C + y, minlength=U * C).reshape(U, C)
    tp = (counts @ tp_u).reshape(-1, S, F, C)
    pred = (counts @ pred_u).reshape(-1, S, F, C)
    true = (counts @ true_u)[:, None, None, :]
    denom = pred + true  # = 2 tp + fp + fn
    return np.where(denom > 0, 2 * tp / np.maximum(denom, 1e-300), 0.0)


def weighted_ap(y: np.ndarray, scores: np.ndarray, unit: np.ndarray, counts: np.ndarray,
                path: str | None = None) -> np.ndarray:
    """Average precision ``[B, S, F]`` of the positive class under unit weights (nan: no positive drawn).

    As :func:`evaluation.metrics.average_precision`: items of one score enter together, each
    positive contributes the precision at the end of its tie. ``path``: ``units`` (the counts
    of each unit before each positive's tie end, then one product with the draws; for few
    units) or ``items`` (weighted cumulative sums over the items); by default the cheaper.
    """
    pos = np.asarray(y, np.int64) == 1
    s = np.asarray(scores, np.float64)
    S, F, n = s.shape
    B, U = counts.shape
    P = int(pos.sum())
    if path is None:
        path = "units" if U * P <= 50 * n else "items"  # a product beats item-wide passes by far
    out = np.full((B, S, F), np.nan)
    for si in range(S):
        for fi in range(F):
            order = np.argsort(-s[si, fi], kind="stable")
            ss, ps, us = s[si, fi][order], pos[order], unit[order]
            last = np.ones(n, bool)
            last[:-1] = ss[1:] != ss[:-1]
            end = np.where(last, np.arange(n), n)
            end = np.minimum.accumulate(end[::-1])[::-1]  # last index of each item's tie
            fn = _ap_units if path == "units" else _ap_items
            out[:, si, fi] = fn(ps, us, end, counts)
    return out


def _ap_items(ps, us, end, counts) -> np.ndarray:
    B = counts.shape[0]
    out = np.full(B, np.nan)
    for b0 in range(0, B, AP_CHUNK):
        w = counts[b0:b0 + AP_CHUNK][:, us]  # [b, n]
        tp = np.cumsum(w * ps, axis=1)
        seen = np.cumsum(w, axis=1)
        prec = np.where(seen > 0, tp / np.maximum(seen, 1e-300), 0.0)[:, end]
        total = tp[:, -1]
        with np.errstate(invalid="ignore", divide="ignore"):
            out[b0:b0 + AP_CHUNK] = np.where(total > 0, (prec * w * ps).sum(1) / total, np.nan)
    return out


def _ap_units(ps, us, end, counts) -> np.ndarray:
    n, U = len(ps), counts.shape[1]
    kp = np.flatnonzero(ps)  # positions of the positives
    if not len(kp):
        return np.full(counts.shape[0], np.nan)
    e = end[kp]
    q = np.arange(U)[:, None] * (n + 1) + e[None, :]  # [U, P]: (unit, tie end) as one sort key

    def upto(positions):
        """``[U, P]``: items of each unit among ``positions`` at or before each tie end."""
        keys = np.sort(us[positions] * (n + 1) + positions)
        start = np.searchsorted(keys, np.arange(U) * (n + 1))
        return np.searchsorted(keys, q, side="right") - start[:, None]

    seen = counts @ upto(np.arange(n))  # [B, P]
    tp = counts @ upto(kp)
    w = counts[:, us[kp]]  # weight of each positive
    total = w.sum(axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        num = np.where(w > 0, w * tp / np.maximum(seen, 1e-300), 0.0).sum(axis=1)
        return np.where(total > 0, num / total, np.nan)


def headline_values(task, y, preds, unit, counts, scores=None) -> np.ndarray:
    """The task's headline metric ``[B, S, F]`` on every resample."""
    if task.headline == "ap":
        return weighted_ap(y, scores, unit, counts)
    f1 = weighted_f1(y, preds, len(task.classes), unit, counts)
    if task.binary:
        return f1[..., 1]
    sel = list(range(len(task.classes))) if task.subset is None else list(task.subset)
    return f1[..., sel].mean(axis=-1)


def percentile_interval(values: np.ndarray, level: float = LEVEL) -> tuple[np.ndarray, np.ndarray]:
    """``(lo, hi)`` over axis 0 of ``values [B, ...]``, ignoring resamples without a value
    (nan where none has one)."""
    a = (1 - level) / 2
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # all-nan columns: nan, said by the value
        lo, hi = np.nanpercentile(values, [100 * a, 100 * (1 - a)], axis=0)
    return lo, hi


def interval(task, y, preds, units, n_boot: int, scores=None, seed: int = 0):
    """95% interval ``(lo [F], hi [F])`` of the seed-mean headline of ``preds [S, F, n]``, and the
    number of units resampled."""
    unit, counts = unit_draws(units, n_boot, task_rng(task.name, seed))
    v = headline_values(task, y, preds, unit, counts, scores)  # [B, S, F]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # a resample without a positive: nan AP
        m = np.nanmean(v, axis=1)
    lo, hi = percentile_interval(m)
    return lo, hi, counts.shape[1]


def fold_mean_interval(task_name: str, fold_values: np.ndarray, n_boot: int, seed: int = 0):
    """95% interval of a mean over folds: ``fold_values [K, S, F]`` (one group per fold), the folds
    resampled with replacement."""
    rng = task_rng(task_name, seed)
    K = fold_values.shape[0]
    idx = rng.integers(0, K, size=(n_boot, K))
    m = fold_values[idx].mean(axis=(1, 2))  # [B, F]
    return (*percentile_interval(m), K)
