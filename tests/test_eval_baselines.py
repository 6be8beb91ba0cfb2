"""Raw inputs and the simple baselines."""

import numpy as np
import torch

from evaluation.baselines import AEConfig, MLPConfig, mlp_sweep, train_autoencoder, weighted_random
from evaluation.raw import ego_motion, window_vectors
from evaluation.subsets import entry_levels
from stars.graph import edge_features

torch.set_num_threads(1)


def test_ego_motion_straight_walk():
    t = np.arange(5) * 0.5
    tracks = np.zeros((1, 5, 3), np.float32)
    tracks[0, :, 0] = 2.0 + np.cos(0.3) * t
    tracks[0, :, 1] = -1.0 + np.sin(0.3) * t
    tracks[0, :, 2] = 0.3
    e = ego_motion(tracks, np.ones((1, 5), bool))[0]
    np.testing.assert_allclose(e[:, 0], t, atol=1e-5)  # forward in its own first frame
    np.testing.assert_allclose(e[:, 1], 0, atol=1e-5)
    np.testing.assert_allclose(e[:, 2:4], [[1, 0]] * 5, atol=1e-6)
    np.testing.assert_allclose(e[1:, 4], 0.5, atol=1e-5)
    assert (e[0, 4:] == 0).all()


def test_window_vectors_hold_the_robot_edges():
    rng = np.random.default_rng(0)
    tracks = rng.normal(size=(4, 6, 3)).astype(np.float32)
    valid = np.ones((4, 6), bool)
    valid[3, :2] = False
    tau = np.array([1, 0, 1, 1])  # robot is node 1
    v = window_vectors(tracks, valid, tau, robot_code=0)
    feats, mask = edge_features(tracks, valid)
    t = 6
    assert v.shape == (4, 24 * t)
    np.testing.assert_allclose(v[2, 8 * t:16 * t], feats[1, 2].reshape(-1))  # node 2 seen from the robot
    np.testing.assert_allclose(v[2, 16 * t:], feats[2, 1].reshape(-1))  # the robot seen from node 2
    # the robot's block is the per-step mean over the valid pedestrians
    m = mask[1, [0, 2, 3]][..., None]
    ref = (feats[1, [0, 2, 3]] * m).sum(0) / np.maximum(m.sum(0), 1)
    np.testing.assert_allclose(v[1, 8 * t:16 * t], ref.reshape(-1), atol=1e-6)


def test_weighted_random_follows_the_subset_distribution():
    y = np.array([0] * 80 + [1] * 20)
    levels = entry_levels(y, (1.0,), [0, 1])
    p = weighted_random(y, levels, 1, 20000, 2, [0, 1])
    assert abs(p.mean() - 0.2) < 0.01
    assert (p[0] != p[1]).any()
    np.testing.assert_array_equal(p, weighted_random(y, levels, 1, 20000, 2, [0, 1]))


def test_mlp_learns_a_nonlinear_rule_and_is_seeded():
    rng = np.random.default_rng(0)
    x = rng.normal(size=(600, 2)).astype(np.float32)
    y = (x[:, 0] * x[:, 1] > 0).astype(np.int64)  # XOR-like: no linear probe can do this
    levels = entry_levels(y[:400], (1.0,), [0, 1])
    cfg = MLPConfig(hidden=32, max_epochs=60, lr=1e-2)
    a = mlp_sweep(x[:400], y[:400], levels, 1, x[400:500], y[400:500], x[500:], 2, True, [0, 1], cfg)
    assert (a[:, 0] == y[500:]).mean() > 0.85
    b = mlp_sweep(x[:400], y[:400], levels, 1, x[400:500], y[400:500], x[500:], 2, True, [0, 1], cfg)
    np.testing.assert_array_equal(a, b)


def test_autoencoder_reconstructs_low_rank_data():
    rng = np.random.default_rng(1)
    z = rng.normal(size=(500, 3))
    x = (z @ rng.normal(size=(3, 20))).astype(np.float32)
    ae, hist = train_autoencoder(x[:400], x[400:], AEConfig(d_latent=3, hidden=32, max_epochs=60), seed=0)
    assert hist[-1] < 0.2 * hist[0]
    assert ae.encode(x).shape == (500, 3)
