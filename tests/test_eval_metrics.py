"""Metrics against scikit-learn and hand-computed probabilities of agreement."""

import numpy as np
import pytest
from sklearn.metrics import f1_score

from evaluation.metrics import (
    binary_f1,
    macro_f1,
    per_class_f1,
    probability_of_agreement,
    reference_shares,
    task_metrics,
)


@pytest.mark.parametrize("seed", range(6))
def test_f1_matches_sklearn(seed):
    rng = np.random.default_rng(seed)
    c = int(rng.integers(2, 6))
    n = int(rng.integers(5, 60))
    y = rng.integers(0, c, n)
    p = rng.integers(0, c, (3, n))  # leading axis: three prediction sets
    ours = per_class_f1(y, p, c)
    for k in range(3):
        ref = f1_score(y, p[k], labels=list(range(c)), average=None, zero_division=0)
        np.testing.assert_allclose(ours[k], ref, atol=1e-12)
        sub = sorted(rng.choice(c, size=max(1, c - 1), replace=False).tolist())
        np.testing.assert_allclose(macro_f1(y, p[k], c, sub),
                                   f1_score(y, p[k], labels=sub, average="macro", zero_division=0), atol=1e-12)
        np.testing.assert_allclose(macro_f1(y, p[k], c),
                                   f1_score(y, p[k], labels=list(range(c)), average="macro", zero_division=0),
                                   atol=1e-12)


def test_binary_f1_matches_sklearn_including_degenerate():
    rng = np.random.default_rng(1)
    y = rng.integers(0, 2, 40)
    for p in (rng.integers(0, 2, 40), np.zeros(40, int), np.ones(40, int)):
        assert binary_f1(y, p) == pytest.approx(f1_score(y, p, zero_division=0))
    # no positives anywhere: sklearn's zero_division=0 gives 0
    assert binary_f1(np.zeros(5, int), np.zeros(5, int)) == 0.0


def test_probability_of_agreement_single_reference_is_accuracy():
    y = np.array([0, 1, 2, 1, 0])
    p = np.array([0, 2, 2, 1, 1])
    assert probability_of_agreement(reference_shares(y, 3), p) == pytest.approx(3 / 5)


def test_probability_of_agreement_multi_rater_hand_computed():
    # item 0: raters a, a, b -> predicted a: 2/3
    # item 1: raters b, b, b, c -> predicted c: 1/4
    # item 2: rater c -> predicted a: 0
    # item 3: raters a, c (one rater missing) -> predicted c: 1/2
    answers = np.array([[0, 0, 1, -1], [1, 1, 1, 2], [2, -1, -1, -1], [0, 2, -1, -1]])
    shares = reference_shares(answers, 3)
    np.testing.assert_allclose(shares[1], [0, 0.75, 0.25])
    pa = probability_of_agreement(shares, np.array([0, 2, 0, 2]))
    assert pa == pytest.approx((2 / 3 + 1 / 4 + 0 + 1 / 2) / 4)


def test_task_metrics_keys_and_shapes():
    y = np.array([0, 1, 1, 0, 1])
    p = np.array([[0, 1, 0, 0, 1], [1, 1, 1, 1, 1]])
    m = task_metrics(y, p, ("low", "high"), binary=True)
    assert m["f1"].shape == (2,)
    assert m["f1"][0] == pytest.approx(f1_score(y, p[0]))
    assert m["pa"][1] == pytest.approx(0.6)
    m = task_metrics(y, p, ("a", "b"), binary=False, subset=[1])
    assert m["macro_f1"][0] == pytest.approx(f1_score(y, p[0], labels=[1], average="macro"))
