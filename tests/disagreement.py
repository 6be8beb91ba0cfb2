"""Seeds whose first windows disagree, for the ``--agree-only`` tests: found by search, so that a
change of the catalogue's mix moves the seed, not the test."""

from __future__ import annotations

from pathlib import Path

import sim.generate as gen
from stars.store import Store


def agreement(path) -> list[bool]:
    """Per window of the store, in window-index order: do all its observed labels equal the cause?"""
    with Store(path) as st:
        scs = sorted((st[i] for i in range(len(st))), key=lambda sc: sc.meta["index"])
        return [gen.agrees(sc) for sc in scs]


def seed_with_disagreement(folder: Path, first: int, count: int | None = None, min_agreeing: int = 0,
                           seeds=range(40), **kw) -> int:
    """The smallest seed of ``seeds`` whose plain run of ``count`` windows (default ``first``;
    ``kw`` as for :class:`sim.generate.GenerateConfig`) has a disagreeing window among its first
    ``first`` and at least ``min_agreeing`` agreeing ones."""
    folder.mkdir(parents=True, exist_ok=True)
    for s in seeds:
        out = folder / f"search-{s}.h5"
        gen.generate_store(gen.GenerateConfig(out=out, count=count or first, seed=s, progress=False,
                                              summary_file=False, **kw))
        ok = agreement(out)
        out.unlink()
        if not all(ok[:first]) and sum(ok) >= min_agreeing:
            return s
    raise AssertionError(f"no seed in {seeds} has a disagreeing window among its first {first} ({kw})")
