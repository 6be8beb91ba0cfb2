"""The context certificate (evaluation.certificate): features, invariances, and the gap on
synthetic stores whose labels are decided by the pedestrian itself or by another agent."""

import numpy as np
import pytest

from evaluation.certificate import (
    CONTEXT_CHANNELS,
    CertificateConfig,
    CertificateRow,
    certificate,
    context_features,
    format_table,
    local_features,
    time_blocks,
)
from evaluation.raw import window_vectors
from stars.errors import UserError
from stars.graph import edge_features
from stars.record import DatasetInfo, Scenario
from stars.store import Store, write_store

T = 20
RATE = 5.0


def info(pairs=False):
    return DatasetInfo(name="cert", node_label_vocabs={"own": ("away", "toward"), "other": ("away", "toward"),
                                                       "unused": ("a", "b", "c")},
                       pair_label_vocabs={"same_group": ("no", "yes")} if pairs else {},
                       rate=RATE, window_steps=T)


def motion(rng, start, toward):
    """A track from ``start`` at 0.3 m/s: toward the robot at the origin, or across (along +-y)."""
    if toward:
        d = -start / np.linalg.norm(start)
    else:
        d = np.array([0.0, rng.choice([-1.0, 1.0])])
    d = d + rng.normal(0, 0.08, 2)
    xy = start + np.arange(T)[:, None] / RATE * 0.3 * d + rng.normal(0, 0.01, (T, 2))
    heading = np.full(T, np.arctan2(d[1], d[0]))
    return np.concatenate([xy, heading[:, None]], axis=1)


def window(rng, w, pairs=2, with_pair_labels=False):
    """Robot (node 0) still at the origin facing +x; ``pairs`` pairs of companions 0.7 m apart in front.

    Every pedestrian's own motion is a coin flip. Label ``own`` = its own motion; label
    ``other`` = its companion's motion (independent of its own).
    """
    n = 1 + 2 * pairs
    tracks = np.zeros((n, T, 3))
    own = rng.integers(0, 2, n)
    own[0] = -1
    lateral = rng.permutation(np.arange(pairs) * 6.0 - 3.0 * (pairs - 1))
    for p in range(pairs):
        centre = np.array([rng.uniform(4, 7), lateral[p] + rng.uniform(-0.5, 0.5)])
        off = rng.normal(size=2)
        off *= 0.35 / np.linalg.norm(off)
        for k, s in ((1 + 2 * p, centre + off), (2 + 2 * p, centre - off)):
            tracks[k] = motion(rng, s, own[k])
    partner = np.r_[0, np.arange(1, n) + np.where(np.arange(1, n) % 2 == 1, 1, -1)]
    other = np.r_[-1, own[partner[1:]]]
    kw = {}
    if with_pair_labels:
        g = np.zeros((n, n), np.int64)
        g[np.arange(1, n), partner[1:]] = 1
        kw["pair_labels"] = {"same_group": g}
    return Scenario(tau=np.r_[0, np.ones(n - 1, int)], tracks=tracks, valid=np.ones((n, T), bool),
                    node_attrs=np.zeros((n, 0)), node_labels={"own": own, "other": other},
                    group=f"w{w}", rate=RATE, **kw)


def build(path, windows=160, seed=0, pairs=False):
    rng = np.random.default_rng(seed)
    ws = [window(rng, w, with_pair_labels=pairs) for w in range(windows)]
    # A larger test split than the default 10%: the assertions compare F1 on it.
    splits = np.array(["train"] * int(windows * 0.6) + ["val"] * int(windows * 0.05)
                      + ["test"] * (windows - int(windows * 0.6) - int(windows * 0.05)))
    return write_store(path, info(pairs), ws, splits=splits)


@pytest.fixture(scope="module")
def rows(tmp_path_factory):
    path = build(tmp_path_factory.mktemp("cert") / "s.h5", pairs=True)
    return {r.task: r for r in certificate(path, tasks=["own", "other"])}


def test_own_motion_label_needs_no_context(rows, tmp_path):
    r = rows["own"]
    assert r.local_f1 > 0.9 and r.whole_f1 > 0.9, r
    assert abs(r.gap) <= 0.05, r
    assert r.n_train == 96 * 4 and r.n_test == 56 * 4
    # Not only by the nesting (weight 0 wins ties): forced to use the context, the whole probe
    # still reads the pedestrian's own motion.
    path = build(tmp_path / "s.h5", pairs=False)
    (forced,) = certificate(path, tasks=["own"], config=CertificateConfig(min_gain=-1.0))
    assert forced.context_weight > 0 and forced.whole_f1 > 0.9, forced
    assert abs(forced.gap) <= 0.05, forced


def test_label_decided_by_another_agent_needs_context(rows):
    r = rows["other"]
    assert r.local_f1 < 0.65, r  # chance is 0.5: its own motion says nothing
    assert r.whole_f1 > 0.8, r
    assert r.gap >= 0.15 and r.context_weight > 0, r
    # the store's same_group pair label names the companion: the ground-truth context
    assert r.context_f1 is not None and r.context_f1 >= r.local_f1 + 0.15, r


def test_format_table(rows):
    text = format_table([rows["own"], rows["other"]])
    lines = text.strip().splitlines()
    assert lines[0].startswith("| task | local F1 | whole F1 | gap | context F1 |")
    assert len(lines) == 4 and lines[2].startswith("| own | ")
    r = rows["other"]
    assert f"| {r.local_f1:.3f} | {r.whole_f1:.3f} | {r.gap:+.3f} |" in lines[3]
    nan = CertificateRow("x", float("nan"), float("nan"), float("nan"), 0, 0, "not fitted")
    assert "| x | - | - | - | 0 | 0 | not fitted |" in format_table([nan])


def random_window(rng, n, t):
    tracks = rng.normal(0, 3, (n, t, 3))
    valid = rng.random((n, t)) > 0.2
    return tracks.astype(np.float32), valid


@pytest.mark.parametrize("seed", range(5))
def test_context_equivariant_under_relabelling(seed):
    """Relabelling the agents (robot included) relabels the rows, nothing else; so a
    pedestrian's context does not depend on how the other pedestrians are numbered."""
    rng = np.random.default_rng(seed)
    n, t = 6, 7
    tracks, valid = random_window(rng, n, t)
    robot = int(rng.integers(n))
    ctx = context_features(tracks[None], valid[None], np.array([robot]))[0]
    assert ctx.shape == (n, CONTEXT_CHANNELS * t)
    perm = rng.permutation(n)
    ctx_p = context_features(tracks[perm][None], valid[perm][None], np.array([int(np.flatnonzero(perm == robot)[0])]))[0]
    np.testing.assert_allclose(ctx_p, ctx[perm], rtol=1e-5, atol=1e-5)
    # only the others reordered: pedestrian i's row is unchanged
    i = next(k for k in range(n) if k != robot)
    others = [k for k in range(n) if k not in (i, robot)]
    q = np.arange(n)
    q[others] = rng.permutation(others)
    ctx_q = context_features(tracks[q][None], valid[q][None], np.array([robot]))[0]
    np.testing.assert_allclose(ctx_q[i], ctx[i], rtol=1e-5, atol=1e-5)


def test_context_pools_by_hand():
    """Robot 0, pedestrian 1 with others 2 (near) and 3 (far); 4 never valid."""
    rng = np.random.default_rng(3)
    tracks, _ = random_window(rng, 5, 3)
    tracks[1, :, :2] = [0, 0]
    tracks[2, :, :2] = [0.3, 0]
    tracks[3, :, :2] = [9.0, 0]
    valid = np.ones((5, 3), bool)
    valid[4] = False
    ctx = context_features(tracks[None], valid[None], np.array([0]))[0].reshape(5, 3, CONTEXT_CHANNELS)
    e, _ = edge_features(tracks, valid)
    mean = np.concatenate([(e[1, 2] + e[1, 3]) / 2, (e[2, 1] + e[3, 1]) / 2, (e[0, 2] + e[0, 3]) / 2,
                           (e[2, 0] + e[3, 0]) / 2], axis=-1)
    d2, d3 = 0.3, 9.0
    w3 = np.exp(-(d3 - d2) / 0.5) / (1 + np.exp(-(d3 - d2) / 0.5))
    near = np.concatenate([(1 - w3) * e[1, 2] + w3 * e[1, 3], (1 - w3) * e[2, 1] + w3 * e[3, 1],
                           (1 - w3) * e[0, 2] + w3 * e[0, 3], (1 - w3) * e[2, 0] + w3 * e[3, 0]], axis=-1)
    np.testing.assert_allclose(ctx[1, :, :32], mean, atol=1e-5)
    np.testing.assert_allclose(ctx[1, :, 32:64], near, atol=1e-5)
    np.testing.assert_allclose(ctx[1, :, 64], np.log(3.0), atol=1e-6)
    assert not ctx[4].any()  # never valid: no context
    # the robot's own edges never count as "another pedestrian": with 2 and 3 gone, 1 has none
    valid[2:4] = False
    ctx = context_features(tracks[None], valid[None], np.array([0]))[0]
    assert not ctx[1].any()


def test_batched_equals_window_by_window_and_local_is_raw_layout():
    rng = np.random.default_rng(7)
    n, t, b = 5, 6, 3
    wins = [random_window(rng, n, t) for _ in range(b)]
    tracks = np.stack([w[0] for w in wins])
    valid = np.stack([w[1] for w in wins])
    for k in range(b):
        valid[k, 0] = True  # the robot
    robot = np.array([0, 2, 4])
    ctx = context_features(tracks, valid, robot)
    loc = local_features(tracks, valid, robot)
    for k in range(b):
        np.testing.assert_allclose(ctx[k], context_features(tracks[k:k + 1], valid[k:k + 1], robot[k:k + 1])[0],
                                   atol=1e-6)
        tau = np.ones(n, int)
        tau[robot[k]] = 0
        raw = window_vectors(tracks[k], valid[k], tau, robot_code=0)
        ped = tau == 1
        np.testing.assert_allclose(loc[k][ped], raw[ped], atol=1e-6)


def test_time_blocks():
    x = np.arange(2 * 5 * 3, dtype=np.float32).reshape(2, 5 * 3)
    out = time_blocks(x, 5, 2).reshape(2, 3, 3)
    z = x.reshape(2, 5, 3)
    np.testing.assert_allclose(out[:, 0], z[:, :2].mean(1))
    np.testing.assert_allclose(out[:, 1], z[:, 2:4].mean(1))
    np.testing.assert_allclose(out[:, 2], z[:, 4])


def test_seeded_subset_deterministic_and_bad_input(tmp_path):
    path = build(tmp_path / "s.h5", windows=60, seed=1)
    a = certificate(path, tasks=["own"], max_windows=30, seed=4)
    b = certificate(Store(path), tasks=["own"], max_windows=30, seed=4)
    assert a == b
    assert a[0].n_train + a[0].n_test <= 30 * 4
    assert a[0].context_f1 is None  # no pair labels in this store
    (unused,) = certificate(path, tasks=["unused"])
    assert unused.notes == "no labelled pedestrian" and np.isnan(unused.local_f1)
    with pytest.raises(UserError, match="max_windows must be >= 1"):
        certificate(path, max_windows=0)
    with pytest.raises(UserError, match="'nope' is not a node label"):
        certificate(path, tasks=["nope"])
    with pytest.raises(UserError, match="no such store"):
        certificate(tmp_path / "missing.h5")
