"""Nested, stratified labelled-data subsets of the training labels (the paper's label fractions).

For every seed, each class's training items are put in a random order (from
``SeedSequence([seed, SUBSET_STREAM])``); the subset of fraction ``f`` takes the first
``max(1, round(f * n_c))`` items of every class ``c`` (all of them at ``f = 1``). Subsets are
therefore stratified, nested across fractions (a smaller fraction's subset is contained in every
larger one's), and a function of the labels and the seed only, so every method of a seed sees
exactly the same labelled items.

The subsets are encoded as an *entry level* per training item: the index of the smallest
fraction whose subset contains it (``len(fractions)`` = in none). The batched probe uses this to
visit each item once per seed instead of once per fraction.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from stars.errors import UserError

DEFAULT_FRACTIONS: tuple[float, ...] = (0.01, 0.05, 0.10, 0.25, 0.50, 1.00)
SUBSET_STREAM = 0x5AB5E7  # separates subset draws from other uses of the same seed


def check_fractions(fractions: Sequence[float]) -> tuple[float, ...]:
    """Sorted, unique fractions in (0, 1]; :class:`UserError` naming the bad value otherwise."""
    out = []
    for f in fractions:
        try:
            v = float(f)
        except (TypeError, ValueError):
            raise UserError(f"fraction {f!r} is not a number") from None
        if not (0.0 < v <= 1.0):
            raise UserError(f"fraction {f!r} is outside (0, 1]")
        out.append(v)
    if not out:
        raise UserError("no label fractions given")
    return tuple(sorted(set(out)))


def subset_size(n: int, fraction: float) -> int:
    """Items of a class with ``n`` training items kept at ``fraction`` (at least one)."""
    if n == 0:
        return 0
    return int(min(n, max(1, round(fraction * n))))


def entry_levels(labels: np.ndarray, fractions: Sequence[float], seeds: Sequence[int]) -> np.ndarray:
    """``[S, n]`` int: per seed, the index of the smallest fraction whose subset holds each item.

    ``labels [n]`` are the training items' class labels (non-negative). Fractions must be sorted.
    """
    labels = np.asarray(labels, dtype=np.int64)
    fractions = tuple(fractions)
    if list(fractions) != sorted(fractions):
        raise ValueError("fractions must be sorted")
    n = labels.shape[0]
    levels = np.full((len(seeds), n), len(fractions), dtype=np.int64)
    classes = np.unique(labels)
    for s, seed in enumerate(seeds):
        rng = np.random.default_rng(np.random.SeedSequence([int(seed), SUBSET_STREAM]))
        for c in classes:  # a handful of classes, not items
            idx = np.flatnonzero(labels == c)
            order = idx[rng.permutation(idx.shape[0])]
            sizes = np.array([subset_size(idx.shape[0], f) for f in fractions])
            # rank r enters at the first fraction whose size exceeds r
            ranks = np.arange(idx.shape[0])
            levels[s, order] = np.searchsorted(sizes, ranks, side="right")
    return levels


def subset_masks(levels: np.ndarray, num_fractions: int) -> np.ndarray:
    """``[S, F, n]`` bool membership from :func:`entry_levels`."""
    return levels[:, None, :] <= np.arange(num_fractions)[None, :, None]
