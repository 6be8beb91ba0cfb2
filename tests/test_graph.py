"""Graph construction against hand-computed cases and the properties the paper relies on."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from stars.errors import UserError
from stars.graph import (
    EdgeScaler,
    edge_features,
    edge_mask,
    headings_from_motion,
    interpolate,
    resample,
    resample_to_steps,
    wrap_angle,
)

HALF_PI = np.pi / 2


def test_hand_computed_pose_and_deltas():
    # i at (0,0) heading +y; j at (1,0) heading +x, then j moves to (1,1).
    tracks = np.array(
        [
            [[0, 0, HALF_PI], [0, 0, HALF_PI]],
            [[1, 0, 0], [1, 1, 0]],
        ]
    )
    feats, mask = edge_features(tracks, np.ones((2, 2), bool))
    np.testing.assert_allclose(feats[0, 1, 0], [0, -1, 0, -1, 0, 0, 0, 0], atol=1e-6)
    # At t=1, j is at (1,1): in i's frame (forward = +y, left = -x) that is 1 ahead, 1 right.
    np.testing.assert_allclose(feats[0, 1, 1], [1, -1, 0, -1, 1, 0, 0, 0], atol=1e-6)
    # The reverse edge: i seen from j (heading +x). At t=0 i is 1 behind, turned +90 degrees.
    np.testing.assert_allclose(feats[1, 0, 0], [-1, 0, 0, 1, 0, 0, 0, 0], atol=1e-6)
    np.testing.assert_allclose(feats[1, 0, 1], [-1, -1, 0, 1, 0, -1, 0, 0], atol=1e-6)
    assert mask.tolist() == [[[False, False], [True, True]], [[True, True], [False, False]]]
    assert feats.dtype == np.float32 and feats.shape == (2, 2, 2, 8)


def test_gap_gives_zero_delta_at_reentry():
    t = 6
    tracks = np.zeros((2, t, 3))
    tracks[1, :, 0] = np.arange(t) + 1.0  # j walks along +x, one metre per step
    valid = np.ones((2, t), bool)
    valid[1, 2:4] = False  # j leaves for two steps
    feats, mask = edge_features(tracks, valid)
    e = feats[0, 1]
    assert mask[0, 1].tolist() == [True, True, False, False, True, True]
    np.testing.assert_allclose(e[:, 0], [1, 2, 0, 0, 5, 6])
    # deltas: zero at t=0 (start), 1 at t=1, zero in the gap, zero at re-entry t=4, 1 at t=5
    np.testing.assert_allclose(e[:, 4], [0, 1, 0, 0, 0, 1])
    assert not feats[:, :, 2:4].any()


def _rigid(tracks, angle, shift):
    c, s = np.cos(angle), np.sin(angle)
    out = tracks.copy()
    out[..., 0] = c * tracks[..., 0] - s * tracks[..., 1] + shift[0]
    out[..., 1] = s * tracks[..., 0] + c * tracks[..., 1] + shift[1]
    out[..., 2] = tracks[..., 2] + angle
    return out


scene = st.integers(2, 6).flatmap(
    lambda n: st.integers(1, 8).flatmap(
        lambda t: st.tuples(
            arrays(np.float64, (n, t, 3), elements=st.floats(-20, 20)),
            arrays(bool, (n, t)),
        )
    )
)


@settings(max_examples=60, deadline=None)
@given(scene, st.floats(-np.pi, np.pi), st.tuples(st.floats(-50, 50), st.floats(-50, 50)))
def test_rigid_motion_invariance(sc, angle, shift):
    tracks, valid = sc
    a, ma = edge_features(tracks, valid)
    b, mb = edge_features(_rigid(tracks, angle, shift), valid)
    np.testing.assert_array_equal(ma, mb)
    np.testing.assert_allclose(a, b, atol=2e-4 * (1 + np.abs(tracks[..., :2]).max() + max(map(abs, shift))))


@settings(max_examples=60, deadline=None)
@given(scene, st.randoms(use_true_random=False))
def test_permutation_equivariance(sc, rnd):
    tracks, valid = sc
    perm = np.array(rnd.sample(range(tracks.shape[0]), tracks.shape[0]))
    a, ma = edge_features(tracks, valid)
    b, mb = edge_features(tracks[perm], valid[perm])
    np.testing.assert_array_equal(b, a[perm][:, perm])
    np.testing.assert_array_equal(mb, ma[perm][:, perm])


@settings(max_examples=60, deadline=None)
@given(scene)
def test_invalid_pairs_are_zero_and_masked(sc):
    tracks, valid = sc
    feats, mask = edge_features(tracks, valid)
    expected = valid[:, None] & valid[None, :] & ~np.eye(len(valid), dtype=bool)[:, :, None]
    np.testing.assert_array_equal(mask, expected)
    assert not feats[~mask].any()
    assert np.isfinite(feats).all()


def test_batched_equals_per_window():
    rng = np.random.default_rng(3)
    tracks = rng.normal(size=(3, 4, 5, 7, 3))
    valid = rng.random((3, 4, 5, 7)) > 0.2
    feats, mask = edge_features(tracks, valid)
    assert feats.shape == (3, 4, 5, 5, 7, 8)
    np.testing.assert_array_equal(feats[2, 1], edge_features(tracks[2, 1], valid[2, 1])[0])
    np.testing.assert_array_equal(mask, edge_mask(valid))


def test_headings_from_motion_holds_while_standing():
    xy = np.array([[[0, 0], [0, 0], [1, 0], [1, 0], [1, 1], [1, 1.001]]], float)
    valid = np.ones((1, 6), bool)
    h = headings_from_motion(xy, valid, min_step=0.03)
    # before the first move: first move's heading (0); standing: held; 1 mm jitter: held.
    np.testing.assert_allclose(h[0], [0, 0, 0, 0, HALF_PI, HALF_PI])


def test_headings_never_across_gap_and_never_moving():
    xy = np.array([[[0, 0], [0, 1], [5, 1], [6, 1]], [[2, 2]] * 4], float)
    valid = np.array([[True, True, False, True], [True] * 4])
    h = headings_from_motion(xy, valid)
    # step 3 follows a gap: no displacement there, so the heading from step 1 (+y) is held.
    np.testing.assert_allclose(h[0], [HALF_PI, HALF_PI, 0, HALF_PI])
    np.testing.assert_allclose(h[1], 0)


def test_resample_linear_shortest_arc_and_gaps():
    tracks = np.zeros((1, 5, 3))
    tracks[0, :, 0] = np.arange(5)
    tracks[0, :, 2] = [3.0, 3.1, -3.1, -3.0, -2.9]  # crosses +-pi between steps 1 and 2
    valid = np.ones((1, 5), bool)
    out, ok = resample(tracks, valid, rate_in=1.0, rate_out=2.0)
    assert out.shape == (1, 9, 3) and ok.all()
    np.testing.assert_allclose(out[0, :, 0], np.arange(9) / 2, atol=1e-6)
    # halfway between 3.1 and -3.1 the short way round is pi, not 0
    assert abs(abs(out[0, 3, 2]) - np.pi) < 1e-5
    valid[0, 2] = False
    out, ok = resample(tracks, valid, 1.0, 2.0)
    assert ok[0].tolist() == [True, True, True, False, False, False, True, True, True]
    assert not out[0, 3:6].any()


def test_interpolate_rows_of_several_agents_never_across_a_gap_or_into_the_next_agent():
    # agent 0 at t = 0, 1, 3 (x = 0, 10, 30); agent 1 at t = 0.5, 1.5 with x = 5, 7; its heading
    # row after agent 0's last one is NaN (recorded without heading) and must not leak into it.
    t = np.array([0.0, 1.0, 3.0, 0.5, 1.5])
    vals = np.array([[0, 0.0], [10, 3.0], [30, 3.1], [5, np.nan], [7, np.nan]])
    seg = np.array([0, 0, 0, 1, 1])
    q_seg = np.array([0, 0, 0, 0, 0, 1, 1, 1])
    q_t = np.array([0.5, 2.0, 3.0 + 1e-7, -1.0, 3.5, 1.0, 0.5, 2.0])
    out, ok, lo = interpolate(t, vals, q_t, segment=seg, q_segment=q_seg, max_gap=1.5, angles=(1,))
    assert ok.tolist() == [True, False, True, False, False, True, True, False]
    # halfway 0 -> 10; on the last row (within eps); 6 halfway between agent 1's rows
    np.testing.assert_allclose(out[ok, 0], [5.0, 30.0, 6.0, 5.0])
    assert lo.tolist() == [0, -1, 2, -1, -1, 3, 3, -1]
    assert out[0, 1] == pytest.approx(1.5) and out[2, 1] == pytest.approx(3.1)
    assert np.isfinite(out[q_seg == 0]).all() and not out[~ok].any()     # agent 1's own NaN stays its own
    # headings go the short way round: 3.0 -> -3.0 passes through pi
    h, ok, _ = interpolate(np.array([0.0, 1.0]), np.array([[3.0], [-3.0]]), np.array([0.5]), angles=(0,))
    assert ok.all() and abs(abs(h[0, 0]) - np.pi) < 1e-9


def test_resample_down_and_to_steps():
    tracks = np.zeros((2, 21, 3))
    tracks[:, :, 1] = np.linspace(0, 2, 21)
    valid = np.ones((2, 21), bool)
    out, ok = resample(tracks, valid, rate_in=10.0, rate_out=5.0)
    assert out.shape == (2, 11, 3)
    np.testing.assert_allclose(out[0, :, 1], np.linspace(0, 2, 11), atol=1e-6)
    out, ok = resample_to_steps(tracks, valid, 41)
    np.testing.assert_allclose(out[1, :, 1], np.linspace(0, 2, 41), atol=1e-6)


def test_wrap_angle():
    np.testing.assert_allclose(wrap_angle(np.array([np.pi + 0.1, -np.pi - 0.1, 0.5])), [-np.pi + 0.1, np.pi - 0.1, 0.5])


def test_scaler_masked_fit_partial_fit_and_roundtrip(tmp_path):
    rng = np.random.default_rng(0)
    feats = rng.normal(3.0, 2.0, size=(50, 8)).astype(np.float32)
    mask = rng.random(50) > 0.3
    feats[~mask] = 1e6  # must not leak into the statistics
    sc = EdgeScaler().fit(feats, mask)
    np.testing.assert_allclose(sc.mean, feats[mask].mean(0), rtol=1e-5)
    np.testing.assert_allclose(sc.std, feats[mask].std(0), rtol=1e-4)
    part = EdgeScaler().partial_fit(feats[:20], mask[:20]).partial_fit(feats[20:], mask[20:])
    np.testing.assert_allclose(part.mean, sc.mean, rtol=1e-6)
    z = sc.transform(feats, mask)
    np.testing.assert_allclose(z[mask].mean(0), 0, atol=1e-4)
    assert not z[~mask].any()
    back = EdgeScaler.load(sc.save(tmp_path / "scaler.json"))
    np.testing.assert_array_equal(back.mean, sc.mean)
    np.testing.assert_array_equal(back.std, sc.std)


def test_scaler_torch_transform_matches_numpy():
    torch = pytest.importorskip("torch")
    rng = np.random.default_rng(1)
    feats = rng.normal(size=(4, 3, 8)).astype(np.float32)
    mask = rng.random((4, 3)) > 0.5
    sc = EdgeScaler().fit(feats, np.ones((4, 3), bool))
    a = sc.transform(feats, mask)
    b = sc.transform(torch.from_numpy(feats), torch.from_numpy(mask)).numpy()
    np.testing.assert_allclose(a, b, rtol=1e-6, atol=1e-6)


def test_scaler_load_rejects_bad_files(tmp_path):
    bad = tmp_path / "bad.json"
    bad.write_text('{"kind": "something else"}')
    with pytest.raises(UserError, match="bad.json"):
        EdgeScaler.load(bad)
    with pytest.raises(UserError, match="not found"):
        EdgeScaler.load(tmp_path / "missing.json")
