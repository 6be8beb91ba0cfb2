"""The epoch sampler: which windows form each batch of an epoch, for training and reading alike.

One sampler serves every reader of windows (pretraining, validation, encoding, the viewer,
the supervised baseline, :func:`stars.batch.make_loader`). It draws positions of a
:class:`stars.batch.WindowDataset` in one of three ways, and shards the result for DDP:

- **sequential** (``shuffle=False``): dataset order, cut into batches;
- **shuffled**: a seeded permutation, so each window appears once per epoch;
- **class-balanced** (Appendix C.4, the "adaptive" sampler): from the epoch where ``mix(epoch)``
  is positive, windows are drawn with replacement from ``(1 - mix) * uniform + mix * balanced``,
  where ``balanced`` gives every class of ``classes`` (a window's rarest labelled node class)
  the same mass within its group, and every group keeps its share of the epoch;
- **DDP-sharded** (``world_size > 1``): every rank draws the same epoch and takes every
  ``world_size``-th batch from its rank on (:func:`shard`).

``group_batches`` keeps every batch inside one group (STARS-He: one dataset per batch); the
batches of all groups are then interleaved in a seeded order. The epoch's draw depends only on
``(seed, epoch)``, so a resumed run sees the same batches as an uninterrupted one.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator

import numpy as np
import torch

STREAM = 7
"""Last entry of the epoch's ``SeedSequence([seed, epoch, STREAM])`` (kept from the first trainer)."""


def shard(items: list, rank: int, world_size: int, drop_remainder: bool = True) -> list:
    """Rank ``rank``'s share of ``items``: every ``world_size``-th item from ``rank`` on.

    Strided, so the ranks' ``s``-th items are ``items[s*W : (s+1)*W]``: one optimizer step of
    W ranks covers the same consecutive items as W steps of one process. With
    ``drop_remainder`` the last ``len(items) % W`` items are dropped so that every rank takes
    the same number of steps (each step is a collective: an extra one would hang); the epoch's
    draw is reshuffled every epoch, so the dropped items differ from epoch to epoch.
    """
    if world_size <= 1:
        return list(items)
    n = len(items) // world_size * world_size if drop_remainder else len(items)
    return list(items[rank:n:world_size])


def adaptive_mix(epoch: int, sampler: str, warmup: int, ramp: int, max_mix: float) -> float:
    """Weight of the class-balanced distribution at (0-based) ``epoch`` (Appendix C.4).

    0 for the ``"uniform"`` sampler and during the warmup, then rising linearly over ``ramp``
    epochs to ``max_mix``.
    """
    if sampler != "adaptive":
        return 0.0
    return float(max_mix) * float(np.clip((epoch - warmup + 1) / max(ramp, 1), 0.0, 1.0))


class EpochSampler(torch.utils.data.Sampler):
    """Batches of dataset positions per epoch (see the module doc for the modes).

    Args:
        groups: ``[n]`` group of every position (a dataset id); batches stay inside one group
            when ``group_batches``; the class balance is computed within each group.
        batch_size: positions per batch (the last batch of a group may be shorter).
        seed: base seed of the draws.
        shuffle: ``False`` gives the sequential mode (no balancing, no cap).
        group_batches: every batch from one group (He).
        classes: ``[n]`` class of every position (-1 none) or a callable returning it (called
            once, the first time a balanced epoch needs it).
        mix: weight of the balanced distribution, a number or a function of the epoch.
        max_batches: keep only the first ``max_batches`` batches of a shuffled epoch (0 = all).
        rank, world_size: this process in a DDP launch.
        drop_remainder: drop the batches that do not fill a round over all ranks (training);
            ``False`` for evaluation, where ranks may take one batch more than others.
    """

    def __init__(self, groups, batch_size: int, seed: int = 0, shuffle: bool = True,
                 group_batches: bool = False, classes: np.ndarray | Callable[[], np.ndarray] | None = None,
                 mix: float | Callable[[int], float] = 0.0, max_batches: int = 0,
                 rank: int = 0, world_size: int = 1, drop_remainder: bool = True):
        if int(batch_size) < 1:
            raise ValueError(f"batch_size must be at least 1, got {batch_size}")
        if not 0 <= rank < max(world_size, 1):
            raise ValueError(f"rank {rank} outside 0..{world_size - 1}")
        self.groups = np.asarray(groups, dtype=np.int64)
        self.batch_size, self.seed, self.shuffle = int(batch_size), int(seed), bool(shuffle)
        self.group_batches, self.max_batches = bool(group_batches), int(max_batches)
        self.rank, self.world_size, self.drop_remainder = int(rank), int(world_size), bool(drop_remainder)
        self._classes = classes
        self._mix = mix
        self.epoch = 0

    # -- the draw -------------------------------------------------------------------------
    def mix(self, epoch: int) -> float:
        """The class-balanced weight of ``epoch`` (0 when not shuffling)."""
        if not self.shuffle:
            return 0.0
        return float(self._mix(epoch) if callable(self._mix) else self._mix)

    def classes(self) -> np.ndarray:
        if callable(self._classes):
            self._classes = np.asarray(self._classes(), dtype=np.int64)
        if self._classes is None:
            return np.full(len(self.groups), -1, np.int64)
        return np.asarray(self._classes, dtype=np.int64)

    def balanced_p(self, mix: float) -> np.ndarray:
        """``[n]`` draw probabilities of a class-balanced epoch (normalised)."""
        n = len(self.groups)
        cls = self.classes()
        u = np.full(n, 1.0 / max(n, 1))
        p = np.empty(n)
        for g in np.unique(self.groups):
            at = self.groups == g
            cg, ug = cls[at], u[at]
            bal = ug.copy()
            lab = cg >= 0
            if lab.any():
                present, inv, cnt = np.unique(cg[lab], return_inverse=True, return_counts=True)
                bal[lab] = ug[lab].sum() / (len(present) * cnt[inv])
            p[at] = (1 - mix) * ug + mix * bal
        return p / p.sum()

    def draw(self, epoch: int) -> list[np.ndarray]:
        """The whole epoch's batches (the same on every rank), each an array of positions."""
        rng = np.random.default_rng(np.random.SeedSequence([self.seed, int(epoch), STREAM]))
        n = len(self.groups)
        if not self.shuffle:
            chosen = np.arange(n)
        else:
            mix = self.mix(epoch)
            if mix <= 0:
                chosen = rng.permutation(n)
            else:
                chosen = rng.choice(n, size=n, replace=True, p=self.balanced_p(mix))
        bs = self.batch_size
        if not self.group_batches:
            batches = [chosen[s:s + bs] for s in range(0, len(chosen), bs)]
        else:
            batches = []
            for g in np.unique(self.groups):
                mine = chosen[self.groups[chosen] == g]
                batches += [mine[s:s + bs] for s in range(0, len(mine), bs)]
            if self.shuffle:
                batches = [batches[i] for i in rng.permutation(len(batches))]
        if self.shuffle and self.max_batches:
            batches = batches[: self.max_batches]
        return batches

    def batches(self, epoch: int) -> list[np.ndarray]:
        """This rank's batches of ``epoch``."""
        return shard(self.draw(epoch), self.rank, self.world_size, self.drop_remainder)

    # -- torch Sampler (batch_sampler of a DataLoader) -------------------------------------
    def set_epoch(self, epoch: int) -> None:
        """Pin the epoch the next iteration draws."""
        self.epoch = int(epoch)

    def __iter__(self) -> Iterator[list[int]]:
        # a DataLoader pass draws `self.epoch` and moves on, so passes differ like reshuffles;
        # set_epoch() pins one (e.g. when resuming)
        epoch = self.epoch
        self.epoch += 1
        for b in self.batches(epoch):
            yield b.tolist()

    def __len__(self) -> int:
        return len(self.batches(self.epoch))
