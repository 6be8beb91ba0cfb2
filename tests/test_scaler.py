"""Edge scalers: the robust kinds against numpy's own quantiles, streaming equals one fit,
round trips, and per-dataset scalers on a mixed batch."""

import json

import numpy as np
import pytest

from stars.errors import UserError
from stars.graph import DELTA_CHANNELS, DatasetScalers, EdgeScaler, load_scaler


def heavy(n=40_000, seed=0):
    """Pose-like channels (normal, uniform) and heavy-tailed deltas: Student t with 2.5 degrees
    of freedom, one of them exactly zero 70% of the time (as headings held between moves)."""
    rng = np.random.default_rng(seed)
    x = np.empty((n, 8), np.float32)
    x[:, 0] = rng.normal(1.0, 4.0, n)
    x[:, 1] = rng.normal(-0.5, 3.0, n)
    x[:, 2] = np.cos(rng.uniform(-np.pi, np.pi, n))
    x[:, 3] = np.sin(rng.uniform(-np.pi, np.pi, n))
    x[:, 4] = 0.1 * rng.standard_t(2.5, n) - 0.05
    x[:, 5] = 0.2 * rng.standard_t(2.5, n)
    x[:, 6] = np.where(rng.random(n) < 0.7, 0.0, 0.3 * rng.standard_t(2.5, n))
    x[:, 7] = 0.05 * rng.standard_t(2.5, n)
    return x


def excess_kurtosis(v):
    z = (v - v.mean()) / v.std()
    return float((z**4).mean() - 3)


def test_histogram_quantiles_match_numpy():
    x = heavy()
    sc = EdgeScaler(kind="asinh").fit(x, np.ones(len(x), bool))
    for q in (0.01, 0.1, 0.25, 0.5, 0.75, 0.9, 0.99):
        want = np.quantile(x.astype(np.float64), q, axis=0)
        got = sc.quantile(q)
        # one log bin is 2.3% wide; values within 1e-6 of zero share the zero bin
        np.testing.assert_allclose(got, want, rtol=0.025, atol=2e-6, err_msg=f"q={q}")


def test_streaming_fit_equals_one_fit():
    x = heavy()
    mask = np.random.default_rng(3).random(len(x)) > 0.2
    x[~mask] = 1e6  # masked entries never count
    for kind in ("asinh", "clip"):
        one = EdgeScaler(kind=kind).fit(x, mask)
        parts = EdgeScaler(kind=kind)
        for s in range(0, len(x), 7_000):
            parts.partial_fit(x[s:s + 7_000], mask[s:s + 7_000])
        np.testing.assert_array_equal(one.hist, parts.hist)
        for k, v in one.params().items():
            np.testing.assert_array_equal(v, parts.params()[k], err_msg=k)


def test_asinh_equals_its_definition_and_tames_the_tails():
    x = heavy()
    mask = np.ones(len(x), bool)
    sc = EdgeScaler(kind="asinh").fit(x, mask)
    y = sc.transform(x, mask)
    x64 = x.astype(np.float64)
    for c in range(8):
        if c in DELTA_CHANNELS:
            # independent recomputation with numpy's exact quantiles
            med = np.median(x64[:, c])
            q = np.quantile(x64[:, c], [0.10, 0.25, 0.75, 0.90])
            s = (q[2] - q[1]) / 1.349 if q[2] - q[1] > 1e-6 else (q[3] - q[0]) / 2.563
            u = np.arcsinh((x64[:, c] - med) / s)
            want = (u - u.mean()) / u.std()
            np.testing.assert_allclose(y[:, c], want, atol=0.05)
            assert abs(y[:, c].mean()) < 0.02 and abs(y[:, c].std() - 1) < 0.02
            assert excess_kurtosis(y[:, c]) < excess_kurtosis(x64[:, c]) / 3
        else:  # the pose channels stay standard-scaled
            np.testing.assert_allclose(y[:, c], (x64[:, c] - x64[:, c].mean()) / x64[:, c].std(), atol=1e-4)
    assert np.isfinite(y).all()


def test_clip_bounds_each_tail_at_its_quantile():
    x = heavy()
    mask = np.ones(len(x), bool)
    sc = EdgeScaler(kind="clip", clip_quantile=0.02).fit(x, mask)
    y = sc.transform(x, mask)
    for c in DELTA_CHANNELS:
        if c == 6:
            continue  # 70% zeros: its quantiles are mostly zero
        top = y[:, c] >= y[:, c].max() - 1e-6
        bottom = y[:, c] <= y[:, c].min() + 1e-6
        assert 0.015 < top.mean() < 0.025 and 0.015 < bottom.mean() < 0.025
        assert abs(y[:, c].std() - 1) < 0.02


def test_torch_transform_matches_numpy():
    torch = pytest.importorskip("torch")
    x = heavy(2_000).reshape(20, 100, 8)
    mask = np.random.default_rng(1).random((20, 100)) > 0.3
    for kind in ("standard", "asinh", "clip"):
        sc = EdgeScaler(kind=kind).fit(x, mask)
        a = sc.transform(x, mask)
        b = sc.transform(torch.from_numpy(x), torch.from_numpy(mask)).numpy()
        np.testing.assert_allclose(a, b, rtol=1e-5, atol=1e-5)
        assert not a[~mask].any()


def test_round_trip_and_unchanged_standard_file(tmp_path):
    x = heavy(5_000)
    mask = np.ones(len(x), bool)
    std = EdgeScaler().fit(x, mask)
    assert "scaling" not in std.to_dict() and "hist" not in std.to_dict()  # the file as before
    for kind in ("standard", "asinh", "clip"):
        sc = EdgeScaler(kind=kind, clip_quantile=0.05).fit(x, mask)
        back = load_scaler(sc.save(tmp_path / f"{kind}.json"))
        assert isinstance(back, EdgeScaler) and back.kind == kind
        np.testing.assert_array_equal(back.transform(x, mask), sc.transform(x, mask))


def test_per_dataset_scalers_on_a_mixed_batch(tmp_path):
    a, b = heavy(3_000, seed=1).reshape(30, 100, 8), 5.0 * heavy(3_000, seed=2).reshape(30, 100, 8)
    mask = np.ones((30, 100), bool)
    scalers = DatasetScalers.new(["a", "b"], kind="asinh")
    scalers["a"].fit(a, mask)
    scalers["b"].fit(b, mask)
    batch = np.stack([a[0], b[0], a[1], b[1]])
    got = scalers.transform(batch, np.ones((4, 100), bool), ["a", "b", "a", "b"])
    np.testing.assert_array_equal(got[1], scalers["b"].transform(b[0], mask[0]))
    np.testing.assert_array_equal(got[2], scalers["a"].transform(a[1], mask[0]))
    back = load_scaler(scalers.save(tmp_path / "scaler.json"))
    assert isinstance(back, DatasetScalers)
    np.testing.assert_array_equal(back.transform(batch, np.ones((4, 100), bool), ["a", "b", "a", "b"]), got)
    with pytest.raises(UserError, match="'c'"):
        scalers["c"]


def test_bad_kinds_and_files_are_user_errors(tmp_path):
    with pytest.raises(UserError, match="kind"):
        EdgeScaler(kind="robustest")
    with pytest.raises(UserError, match="clip_quantile"):
        EdgeScaler(kind="clip", clip_quantile=0.7)
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({"kind": "stars.DatasetScalers", "datasets": {}}))
    with pytest.raises(UserError, match="bad.json"):
        load_scaler(bad)
