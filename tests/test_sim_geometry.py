"""Dense and sparse (k-d tree) pair geometry give the same forces, observations and labels."""

import numpy as np
import pytest

import sim.geometry as geo
import stars.label_neighbours as neighbours
import stars.labels as labels
from sim.env import CrowdEnv
from sim.geometry import k_nearest, pair_geometry


def _crowd(n, seed=0, side=None):
    rng = np.random.default_rng(seed)
    side = side or np.sqrt(n / 0.3)
    return rng.uniform(-side / 2, side / 2, (n, 2))


@pytest.mark.parametrize("n,side", [(120, None), (300, 10.0)])  # a spread crowd; a jam (10^4 pairs)
def test_sparse_pairs_are_the_close_dense_pairs(n, side):
    pos = _crowd(n, side=side)
    dense = pair_geometry(pos[None], 3.0, dense_max=10**6)
    sparse = pair_geometry(pos[None], 3.0, dense_max=10)
    assert dense.dense and not sparse.dense
    close = np.argwhere((dense.nd[0] <= 3.0) & ~np.eye(n, dtype=bool))  # [j, i] pairs
    got = set(zip(sparse.i.tolist(), sparse.j.tolist(), strict=True))
    assert {(int(i), int(j)) for j, i in close} <= got
    # the same values for the same pair, and sorted by (i, j)
    assert np.array_equal(sparse.nd, dense.nd[0][sparse.j, sparse.i])
    assert np.array_equal(sparse.d[:, 0], dense.ox[0][sparse.j, sparse.i])
    assert np.all(np.diff(sparse.i * 1000 + sparse.j) > 0)
    assert np.array_equal(np.lexsort((sparse.j, sparse.i)), np.arange(len(sparse.i)))  # lexsort's order


def test_k_nearest_matches_brute_force():
    pos = _crowd(200, seed=1)
    cand = np.random.default_rng(2).random(200) > 0.2
    idx, present = k_nearest(pos, cand, 6, 2.5)
    d = np.linalg.norm(pos[None] - pos[:, None], axis=-1)
    key = np.where(cand[None] & ~np.eye(200, dtype=bool) & (d < 2.5), d, np.inf)
    ref = np.argsort(key, axis=1, kind="stable")[:, :6]
    ref_present = np.isfinite(np.take_along_axis(key, ref, 1))
    assert np.array_equal(present, ref_present)
    assert np.array_equal(np.where(present, idx, 0), np.where(ref_present, ref, 0))


def _env(monkeypatch, dense: bool):
    monkeypatch.setattr(geo, "DENSE_MAX", 10**6 if dense else 8)
    env = CrowdEnv(family="crowd_navigation", num_pedestrians=60, max_cycles=30, leave_at_goal=False)
    env.reset(seed=3)
    return env


def test_dense_and_sparse_steps_agree(monkeypatch):
    """Same start, built-in policies: actions, observations and states agree to 1e-9 step by step."""
    a = _env(monkeypatch, True)
    pa = a.world.geometry().pairs
    b = _env(monkeypatch, False)
    pb = b.world.geometry().pairs
    assert pa.dense and not pb.dense
    while a.agents:
        monkeypatch.setattr(geo, "DENSE_MAX", 10**6)
        va = a.builtin_actions()
        oa = a.observe_all()
        a.step_array(va)
        monkeypatch.setattr(geo, "DENSE_MAX", 8)
        vb = b.builtin_actions()
        ob = b.observe_all()
        b.step_array(vb)
        np.testing.assert_allclose(va, vb, rtol=0, atol=1e-9)
        np.testing.assert_allclose(oa, ob, rtol=0, atol=1e-5)  # float32 observations
        np.testing.assert_allclose(a.pos, b.pos, rtol=0, atol=1e-9)


@pytest.mark.parametrize("n", [5, 30])
def test_labeller_neighbour_paths_are_identical(monkeypatch, n):
    """The labeller's pairwise tests over all pairs and over close pairs only: equal evidence."""
    rng = np.random.default_rng(n)
    tracks = np.cumsum(rng.normal(0, 0.12, (n, 40, 3)), 1)
    tracks[..., :2] += rng.uniform(-2.5, 2.5, (n, 1, 2))
    valid = rng.random((n, 40)) > 0.05
    for params in (None, labels.LabelParams(attribution_slack_m=0.5, avoid_crowd_m=0.4)):
        monkeypatch.setattr(neighbours, "LABEL_DENSE_MAX", 10**6)
        a = labels.explain_actions(tracks, valid, 0, 5.0, params).as_dict()
        monkeypatch.setattr(neighbours, "LABEL_DENSE_MAX", 0)
        b = labels.explain_actions(tracks, valid, 0, 5.0, params).as_dict()
        for k in a:
            np.testing.assert_array_equal(a[k], b[k], err_msg=k)
