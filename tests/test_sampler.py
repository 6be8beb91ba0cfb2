"""The epoch sampler (stars.sampler, read through stars.batch): sequential, shuffled, class-balanced
and DDP-sharded modes, checked against the properties each mode promises."""

import numpy as np
import pytest
import torch
from scipy import stats

from stars.batch import Loader, WindowDataset, make_loader
from stars.config import get_config
from stars.model.testing import random_scenarios, synthetic_info
from stars.sampler import EpochSampler, adaptive_mix, shard
from stars.store import write_store


def flat(batches) -> np.ndarray:
    return np.concatenate(batches) if batches else np.zeros(0, np.int64)


def test_sequential_is_dataset_order():
    s = EpochSampler(np.zeros(11), 4, shuffle=False)
    assert [b.tolist() for b in s.draw(0)] == [[0, 1, 2, 3], [4, 5, 6, 7], [8, 9, 10]]
    assert [b.tolist() for b in s.draw(5)] == [b.tolist() for b in s.draw(0)]  # no epoch dependence
    # He: batches stay in one group; groups in ascending order, each in dataset order
    g = np.array([1, 0, 1, 0, 0, 1, 1])
    s = EpochSampler(g, 2, shuffle=False, group_batches=True)
    assert [b.tolist() for b in s.draw(0)] == [[1, 3], [4], [0, 2], [5, 6]]


@pytest.mark.parametrize("group_batches", [False, True])
def test_shuffled_covers_each_window_once_per_epoch(group_batches):
    groups = np.repeat([0, 1, 2], [50, 31, 22])
    s = EpochSampler(groups, 8, seed=3, group_batches=group_batches)
    orders = []
    for epoch in range(4):
        batches = s.draw(epoch)
        got = flat(batches)
        assert sorted(got.tolist()) == list(range(len(groups)))  # each position exactly once
        assert all(len(b) <= 8 for b in batches)
        if group_batches:
            assert all(len(set(groups[b])) == 1 for b in batches)
        orders.append(got.tolist())
    assert len({tuple(o) for o in orders}) == 4  # a new order every epoch
    again = EpochSampler(groups, 8, seed=3, group_batches=group_batches)
    assert flat(again.draw(2)).tolist() == orders[2]  # a function of (seed, epoch) only
    assert flat(EpochSampler(groups, 8, seed=4, group_batches=group_batches).draw(2)).tolist() != orders[2]


def test_max_batches_caps_a_shuffled_epoch_only():
    s = EpochSampler(np.zeros(40), 4, max_batches=3)
    assert len(s.draw(0)) == 3
    assert len(EpochSampler(np.zeros(40), 4, shuffle=False, max_batches=3).draw(0)) == 10


def test_class_balanced_draws_classes_near_uniformly():
    """With mix 1, every labelled class gets the same mass: the drawn class counts fit a uniform
    distribution (chi-square, fixed seed), although the windows hold the classes 80:15:5."""
    cls = np.repeat([0, 1, 2], [80, 15, 5])
    s = EpochSampler(np.zeros(100), 10, seed=0, classes=cls, mix=1.0)
    drawn = np.concatenate([cls[flat(s.draw(e))] for e in range(30)])  # 3000 draws
    counts = np.bincount(drawn, minlength=3)
    assert stats.chisquare(counts).pvalue > 1e-3, counts
    assert stats.chisquare(np.bincount(cls, minlength=3) * 30).pvalue < 1e-12  # the data are far from it
    # mix 0.5: half uniform over windows, half uniform over classes
    half = EpochSampler(np.zeros(100), 10, seed=0, classes=cls, mix=0.5)
    drawn = np.concatenate([cls[flat(half.draw(e))] for e in range(30)])
    want = 0.5 * np.array([0.8, 0.15, 0.05]) + 0.5 / 3
    assert stats.chisquare(np.bincount(drawn, minlength=3), want * len(drawn)).pvalue > 1e-3


def test_class_balance_keeps_each_groups_share_and_unlabelled_windows_mass():
    # group 0: 60 windows (40 unlabelled, 18 of class 0, 2 of class 1); group 1: 40 windows of class 1
    groups = np.repeat([0, 1], [60, 40])
    cls = np.concatenate([np.full(40, -1), np.zeros(18, int), np.ones(2, int), np.ones(40, int)])
    s = EpochSampler(groups, 10, seed=1, classes=cls, mix=1.0, group_batches=True)
    p = s.balanced_p(1.0)
    # hand-computed: unlabelled windows keep 1/100 each; group 0's labelled mass 20/100 is split
    # evenly over its two classes; group 1's single class keeps 1/100 per window
    np.testing.assert_allclose(p[:40], 0.01)
    np.testing.assert_allclose(p[40:58], 0.1 / 18)
    np.testing.assert_allclose(p[58:60], 0.1 / 2)
    np.testing.assert_allclose(p[60:], 0.01)
    drawn = np.concatenate([flat(s.draw(e)) for e in range(40)])
    assert stats.chisquare(np.bincount(groups[drawn]), [0.6 * len(drawn), 0.4 * len(drawn)]).pvalue > 1e-3


def test_adaptive_mix_schedule():
    mix = [adaptive_mix(e, "adaptive", warmup=2, ramp=4, max_mix=0.8) for e in range(8)]
    # two warmup epochs of 0, then a quarter of max_mix more per epoch
    assert mix == pytest.approx([0.0, 0.0, 0.2, 0.4, 0.6, 0.8, 0.8, 0.8])
    assert adaptive_mix(50, "uniform", 0, 1, 1.0) == 0.0
    s = EpochSampler(np.zeros(5), 2, mix=lambda e: 0.5, shuffle=False)
    assert s.mix(3) == 0.0  # the sequential mode never balances


@pytest.mark.parametrize("world", [2, 3])
@pytest.mark.parametrize("group_batches", [False, True])
def test_ddp_shards_are_disjoint_and_drawn_identically_on_every_rank(world, group_batches):
    groups = np.repeat([0, 1], [45, 32])
    ranks = [EpochSampler(groups, 4, seed=9, group_batches=group_batches, rank=r, world_size=world)
             for r in range(world)]
    for epoch in (0, 1):
        draws = [s.draw(epoch) for s in ranks]
        assert all([b.tolist() for b in d] == [b.tolist() for b in draws[0]] for d in draws)
        full = draws[0]
        mine = [s.batches(epoch) for s in ranks]
        assert len({len(m) for m in mine}) == 1  # every rank takes the same number of steps
        kept = len(full) // world * world
        for r, m in enumerate(mine):
            assert [b.tolist() for b in m] == [b.tolist() for b in full[r:kept:world]]
        windows = [set(flat(m).tolist()) for m in mine]
        for a in range(world):
            for b in range(a + 1, world):
                assert not windows[a] & windows[b]  # no window on two ranks
        assert set().union(*windows) == set(flat(full[:kept]).tolist())
    # evaluation: nothing dropped, the shards cover the epoch
    ev = [EpochSampler(groups, 4, shuffle=False, rank=r, world_size=world, drop_remainder=False)
          for r in range(world)]
    assert sorted(flat([b for s in ev for b in s.batches(0)]).tolist()) == list(range(len(groups)))
    assert shard(list(range(7)), 1, 3) == [1, 4]


@pytest.fixture(scope="module")
def store(tmp_path_factory):
    info = synthetic_info("alpha", d_v=5, robot_attrs=True, window_steps=8)
    return write_store(tmp_path_factory.mktemp("s") / "a.h5", info, random_scenarios(24, info, 8, seed=1),
                       split_fractions=(0.6, 0.2, 0.2), seed=0)


def test_loader_batches_are_the_sampler_draw_collated(store):
    cfg = get_config("tiny-ho", {"batch_size": 3})
    ds = WindowDataset.for_config(store, cfg, "train", cache=True)
    loader = Loader.for_config(ds, cfg, seed=2)
    draw = loader.draw(1)
    got = list(loader.batches(1))
    assert len(got) == len(draw) == loader.num_batches(1)
    for b, pos in zip(got, draw, strict=True):
        assert b.window_index.tolist() == ds.window_index[pos].tolist()
        assert b.num_steps == cfg.num_steps  # Ho: resampled to the common window
    sub = ds.subset([4, 0])
    assert sub.window_index.tolist() == [ds.window_index[4], ds.window_index[0]]
    assert sub[0].scenario is ds[4].scenario  # the cache is shared


def test_make_loader_passes_draw_successive_epochs(store):
    ds = WindowDataset(store, split="train")
    loader = make_loader(ds, batch_size=4, shuffle=True, seed=5)

    def order():
        return torch.cat([b.window_index for b in loader]).tolist()

    first, second = order(), order()
    assert sorted(first) == sorted(second) == sorted(ds.window_index.tolist())
    assert first != second  # a reshuffle per pass
    loader.batch_sampler.set_epoch(0)
    assert order() == first  # set_epoch pins an epoch
