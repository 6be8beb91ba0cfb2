"""Label subsets: stratified, nested across fractions, seeded."""

import numpy as np
import pytest

from evaluation.subsets import (
    DEFAULT_FRACTIONS,
    check_fractions,
    entry_levels,
    subset_masks,
    subset_size,
)
from stars.errors import UserError


def _labels(seed=0, n=700):
    return np.random.default_rng(seed).choice(5, size=n, p=[0.05, 0.1, 0.6, 0.2, 0.05])


def test_nested_and_stratified():
    y = _labels()
    lev = entry_levels(y, DEFAULT_FRACTIONS, seeds=range(4))
    masks = subset_masks(lev, len(DEFAULT_FRACTIONS))
    for s in range(4):
        for f in range(len(DEFAULT_FRACTIONS) - 1):
            assert not (masks[s, f] & ~masks[s, f + 1]).any(), "smaller subset must be inside the larger"
        assert masks[s, -1].all(), "100% holds every training label"
        for f, frac in enumerate(DEFAULT_FRACTIONS):
            for c in range(5):
                n_c = int((y == c).sum())
                assert int((masks[s, f] & (y == c)).sum()) == max(1, round(frac * n_c))


def test_seeded_and_different_across_seeds():
    y = _labels(3)
    a = entry_levels(y, DEFAULT_FRACTIONS, seeds=[0, 1])
    b = entry_levels(y, DEFAULT_FRACTIONS, seeds=[0, 1])
    np.testing.assert_array_equal(a, b)
    assert (a[0] != a[1]).any()
    # a seed's subsets do not depend on which other seeds are drawn with it
    np.testing.assert_array_equal(entry_levels(y, DEFAULT_FRACTIONS, seeds=[1])[0], a[1])


def test_fraction_below_one_leaves_items_out():
    y = _labels(n=100)
    lev = entry_levels(y, (0.1, 0.5), seeds=[0])
    assert (lev == 2).sum() > 0


def test_subset_size_rules():
    assert subset_size(0, 0.5) == 0
    assert subset_size(3, 0.01) == 1
    assert subset_size(10, 1.0) == 10


@pytest.mark.parametrize("bad", [0, -0.1, 1.5, "x"])
def test_bad_fraction(bad):
    with pytest.raises(UserError, match="fraction"):
        check_fractions([0.5, bad])
